"""Decoder tests: every intact frame is recovered exactly, none is invented, over random chunking,
inserted garbage and corrupted checksums. Frames are built here, independently of the library's
encoders, from the protocol descriptions in issue 7."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from jaxcal.devices import (
    ILD1700Decoder,
    NDIDecoder,
    NDIFrame,
    NDIReply,
    RobotStreamDecoder,
    crc16,
    encode_bx,
    encode_ild1700,
    encode_robot_pose,
    encode_tx,
    euler_to_matrix,
    matrix_to_euler,
)

FAST = settings(max_examples=60, deadline=None)


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    """Split ``data`` at the given (unsorted, possibly repeated) positions."""
    pos = sorted({c % (len(data) + 1) for c in cuts}) if data else []
    out, prev = [], 0
    for p in pos + [len(data)]:
        out.append(data[prev:p])
        prev = p
    return out


def feed_all(decoder, data: bytes, cuts: list[int]) -> list:
    out = []
    for chunk in chunked(data, cuts):
        out += decoder.feed(chunk)
    return out


# ----------------------------------------------------------------------------------------------
# ILD1700


def ild_word(d: int) -> bytes:
    return bytes([0x80 | (d >> 7), d & 0x7F])


def test_ild1700_exact_values() -> None:
    dec = ILD1700Decoder(measuring_range_mm=50.0)
    # 16368 = 0b1111111_1110000: the end of the range, (1.02 - 0.01) * 50 mm.
    recs = dec.feed(bytes([0xFF, 0x70, 0x80, 0x00, 0xFF, 0x72, 0xFF, 0x7C]))
    assert [r.raw for r in recs] == [16368, 0, 16370, 16380]
    assert recs[0].distance_mm == pytest.approx(50.5, abs=1e-12)
    assert recs[1].distance_mm == pytest.approx(-0.5, abs=1e-12)
    assert (recs[2].distance_mm, recs[2].error) == (None, "no_object")
    assert (recs[3].distance_mm, recs[3].error) == (None, "trigger_too_fast")
    # The approximation for the 50 mm model.
    (r,) = dec.feed(ild_word(8000))
    assert r.distance_mm == pytest.approx(0.0031158 * 8000 - 0.5, abs=1e-3)
    names = {
        16370: "no_object",
        16372: "too_close",
        16374: "too_far",
        16376: "cannot_evaluate",
        16378: "laser_off",
        16380: "trigger_too_fast",
    }
    assert [r.error for r in dec.feed(b"".join(ild_word(c) for c in names))] == list(names.values())
    assert encode_ild1700(12345) == ild_word(12345)


def test_ild1700_resync_at_startup() -> None:
    dec = ILD1700Decoder()
    # Stale low byte, then a high byte whose partner was lost, then two good words.
    recs = dec.feed(bytes([0x15, 0x81]) + ild_word(300) + ild_word(301))
    assert [r.raw for r in recs] == [300, 301]
    assert dec.dropped_bytes == 2


@st.composite
def ild_stream(draw):
    n = draw(st.integers(1, 30))
    values = draw(st.lists(st.integers(0, 16383), min_size=n, max_size=n))
    data, expected, prev_lone_high = b"", [], False
    for v in values:
        lows = draw(st.binary(max_size=4)).translate(bytes(b & 0x7F for b in range(256)))
        highs = draw(st.binary(max_size=4)).translate(bytes(b | 0x80 for b in range(256)))
        fault = draw(st.sampled_from(["ok", "ok", "ok", "no_low", "no_high"]))
        # Noise is lows then highs, so noise alone never forms a word. Limits of the protocol (no
        # checksum): a lone high byte followed by noise lows, or noise highs followed by a lone low
        # byte, is indistinguishable from a reading, so those combinations are not generated.
        if prev_lone_high:
            lows = b""
        if fault == "no_high":
            highs = b""
        word = ild_word(v)
        frame = {"ok": word, "no_low": word[:1], "no_high": word[1:]}[fault]
        if fault == "no_high" and prev_lone_high:
            frame = b""
        data += lows + highs + frame
        if fault == "ok":
            expected.append(v)
        # A skipped frame with no noise leaves the earlier lone high byte pending.
        prev_lone_high = fault == "no_low" or (prev_lone_high and not (lows + highs + frame))
    cuts = draw(st.lists(st.integers(0, 10_000), max_size=12))
    return data, expected, cuts


@FAST
@given(ild_stream(), st.sampled_from([10.0, 50.0, 200.0]))
def test_ild1700_recovers_every_intact_word(case, mr: float) -> None:
    data, expected, cuts = case
    dec = ILD1700Decoder(measuring_range_mm=mr)
    recs = feed_all(dec, data, cuts)
    assert [r.raw for r in recs] == expected
    for r in recs:
        if r.raw <= 16368:
            assert r.error is None and r.distance_mm == (r.raw * 1.02 / 16368 - 0.01) * mr
        else:
            assert r.distance_mm is None and r.error is not None


# ----------------------------------------------------------------------------------------------
# NDI


def crc_bitwise(data: bytes) -> int:
    """CRC-16/ARC bit by bit (independent of the library's table)."""
    crc = 0
    for byte in data:
        for i in range(8):
            bit = ((byte >> i) & 1) ^ (crc & 1)
            crc >>= 1
            if bit:
                crc ^= 0xA001
    return crc


def test_crc16_known_values() -> None:
    assert crc16(b"OKAY") == 0xA896 == crc_bitwise(b"OKAY")
    assert crc16(b"RESET") == 0xBE6F
    assert crc16(b"123456789") == 0xBB3D  # the CRC-16/ARC check value


def text_reply(text: str) -> bytes:
    return text.encode() + f"{crc_bitwise(text.encode()):04X}\r".encode()


def test_ndi_short_replies_and_tx_exact() -> None:
    tx = (
        "02"
        "0A+05000-05000+05000-05000+012345-000010+100000+01234000000310000A0B1\n"
        "0BMISSING000000200000A0B1\n"
        "0000"
    )
    dec = NDIDecoder()
    recs = dec.feed(
        b"OKAYA896\r" + b"RESETBE6F\r" + text_reply("ERROR0D") + text_reply(tx) + text_reply("0A")
    )
    okay, reset, err, frame, text = recs
    assert (okay.kind, reset.kind, err.kind, err.code) == ("okay", "reset", "error", 0x0D)
    assert isinstance(frame, NDIFrame) and frame.frame == 0xA0B1 and frame.system_status == 0
    h = frame.handles[0x0A]
    assert h.status == "ok" and h.quaternion == (0.5, -0.5, 0.5, -0.5)
    assert h.translation == (123.45, -0.1, 1000.0) and h.rms == pytest.approx(0.1234, abs=1e-15)
    assert (h.port_status, h.frame) == (0x31, 0xA0B1)
    m = frame.handles[0x0B]
    assert (m.status, m.quaternion, m.port_status, m.frame) == ("missing", None, 0x20, 0xA0B1)
    assert (text.kind, text.text) == ("text", "0A")
    assert dec.crc_errors == 0 and dec.dropped_bytes == 0


# Independent encoders: handles are (id, status, ints) with the integers as transmitted.
def tx_text(handles) -> str:
    s = f"{len(handles):02X}"
    for hid, status, q, t, rms, port, frame in handles:
        s += f"{hid:02X}"
        if status == "disabled":
            s += "DISABLED"
        elif status == "missing":
            s += f"MISSING{port:08X}{frame:08X}"
        else:
            s += "".join(("+" if v >= 0 else "-") + f"{abs(v):05d}" for v in q)
            s += "".join(("+" if v >= 0 else "-") + f"{abs(v):06d}" for v in t)
            s += ("+" if rms >= 0 else "-") + f"{abs(rms):05d}" + f"{port:08X}{frame:08X}"
        s += "\n"
    return s + "0000"


def bx_bytes(handles) -> bytes:
    body = bytes([len(handles)])
    for hid, status, q, t, rms, port, frame in handles:
        body += bytes([hid, {"ok": 1, "missing": 2, "disabled": 4}[status]])
        if status == "ok":
            body += b"".join(struct.pack("<f", v) for v in (*q, *t, rms)) + struct.pack(
                "<II", port, frame
            )
        elif status == "missing":
            body += struct.pack("<II", port, frame)
    body += b"\x00\x00"
    head = b"\xc4\xa5" + struct.pack("<H", len(body))
    return head + struct.pack("<H", crc_bitwise(head)) + body + struct.pack("<H", crc_bitwise(body))


handle_st = st.tuples(
    st.integers(1, 255),
    st.sampled_from(["ok", "ok", "missing", "disabled"]),
    st.lists(st.integers(-99999, 99999), min_size=4, max_size=4),
    st.lists(st.integers(-999999, 999999), min_size=3, max_size=3),
    st.integers(0, 99999),
    st.integers(0, 2**32 - 1),
    st.integers(0, 2**32 - 1),
)


def unique_handles(hs):
    seen, out = set(), []
    for h in hs:
        if h[0] not in seen:
            seen.add(h[0])
            out.append(h)
    return out


@st.composite
def ndi_stream(draw):
    n = draw(st.integers(1, 8))
    data, expected = b"", []
    for _ in range(n):
        kind = draw(st.sampled_from(["okay", "error", "tx", "bx"]))
        hs = unique_handles(draw(st.lists(handle_st, max_size=3)))
        if kind == "okay":
            frame, want = b"OKAYA896\r", ("okay",)
        elif kind == "error":
            code = draw(st.integers(1, 255))
            frame, want = text_reply(f"ERROR{code:02X}"), ("error", code)
        elif kind == "tx":
            frame, want = text_reply(tx_text(hs)), ("tx", hs)
        else:
            hs = [
                (
                    h[0],
                    h[1],
                    [v * 1e-4 for v in h[2]],
                    [v * 1e-2 for v in h[3]],
                    h[4] * 1e-4,
                    h[5],
                    h[6],
                )
                for h in hs
            ]
            frame, want = bx_bytes(hs), ("bx", hs)
        corrupt = draw(st.integers(0, 4)) == 0
        if corrupt:
            # Flip bits of a CRC byte (not 0x20: that only changes the case of a hex digit).
            mask = draw(st.integers(1, 255).filter(lambda m: m != 0x20))
            i = (
                len(frame) - draw(st.integers(1, 2))
                if kind == "bx"
                else len(frame) - 1 - draw(st.integers(1, 4))
            )
            frame = frame[:i] + bytes([frame[i] ^ mask]) + frame[i + 1 :]
        data += draw(st.binary(max_size=6)) + frame
        if not corrupt:
            expected.append(want)
    cuts = draw(st.lists(st.integers(0, 100_000), max_size=15))
    return data, expected, cuts


def check_ndi(rec, want) -> None:
    if want[0] == "okay":
        assert isinstance(rec, NDIReply) and rec.kind == "okay"
    elif want[0] == "error":
        assert isinstance(rec, NDIReply) and (rec.kind, rec.code) == want
    else:
        assert isinstance(rec, NDIFrame) and rec.source == want[0]
        f32 = want[0] == "bx"
        assert list(rec.handles) == [h[0] for h in want[1]]
        for hid, status, q, t, rms, port, frame in want[1]:
            h = rec.handles[hid]
            assert h.status == status
            if status == "disabled":
                assert (h.quaternion, h.port_status, h.frame) == (None, None, None)
                continue
            assert (h.port_status, h.frame) == (port, frame)
            if status == "missing":
                assert h.quaternion is None and h.translation is None
                continue
            if f32:
                assert h.quaternion == tuple(float(np.float32(v)) for v in q)
                assert h.translation == tuple(float(np.float32(v)) for v in t)
                assert h.rms == float(np.float32(rms))
            else:
                assert h.quaternion == tuple(v * 1e-4 for v in q)
                assert h.translation == tuple(v * 1e-2 for v in t)
                assert h.rms == rms * 1e-4


@FAST
@given(ndi_stream())
def test_ndi_recovers_every_intact_reply(case) -> None:
    data, expected, cuts = case
    recs = feed_all(NDIDecoder(), data, cuts)
    assert len(recs) == len(expected)
    for rec, want in zip(recs, expected, strict=False):
        check_ndi(rec, want)


def test_ndi_library_encoders_match_the_protocol() -> None:
    from jaxcal.devices import NDIHandle

    hs = [
        (1, "ok", [5000, -5000, 5000, -5000], [12345, -10, 100000], 1234, 0x31, 7),
        (2, "missing", [0] * 4, [0] * 3, 0, 0x20, 7),
        (3, "disabled", [0] * 4, [0] * 3, 0, 0, 0),
    ]
    lib = {
        1: NDIHandle("ok", (0.5, -0.5, 0.5, -0.5), (123.45, -0.1, 1000.0), 0.1234, 0x31, 7),
        2: NDIHandle("missing", port_status=0x20, frame=7),
        3: NDIHandle("disabled"),
    }
    assert encode_tx(lib) == text_reply(tx_text(hs))
    hs_f = [(1, "ok", [0.5, -0.5, 0.5, -0.5], [123.45, -0.1, 1000.0], 0.1234, 0x31, 7)] + hs[1:]
    assert encode_bx(lib) == bx_bytes(hs_f)


# ----------------------------------------------------------------------------------------------
# Robot pose stream


def robot_line(payload: str, checksum: int | None = None) -> bytes:
    x = 0
    for b in payload.encode():
        x ^= b
    return b"$" + payload.encode() + f"*{x if checksum is None else checksum:02X}\r\n".encode()


def test_robot_exact_line_and_kuka_convention() -> None:
    line = robot_line("P,42,123456,100.5,-20.25,300.0,90.0,0.0,0.0")
    (p,) = RobotStreamDecoder().feed(line)
    assert (p.seq, p.time_ms, p.xyzabc) == (42, 123456, (100.5, -20.25, 300.0, 90.0, 0.0, 0.0))
    T = p.T
    np.testing.assert_allclose(T[:3, 3], [100.5, -20.25, 300.0])
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-15)  # Rz(90): x -> y
    # KUKA: R = Rz(a) Ry(b) Rx(c), checked against scipy's intrinsic ZYX.
    Rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    R = euler_to_matrix(30.0, -40.0, 120.0, "kuka")
    np.testing.assert_allclose(
        R, Rotation.from_euler("ZYX", [30, -40, 120], degrees=True).as_matrix(), atol=1e-14
    )
    R = euler_to_matrix(30.0, -40.0, 120.0, "staubli")
    np.testing.assert_allclose(
        R, Rotation.from_euler("XYZ", [30, -40, 120], degrees=True).as_matrix(), atol=1e-14
    )
    R = euler_to_matrix(30.0, -40.0, 120.0, "rotvec")
    np.testing.assert_allclose(
        R, Rotation.from_rotvec(np.deg2rad([30, -40, 120])).as_matrix(), atol=1e-14
    )
    assert encode_robot_pose(
        42, 123456, (100.5, -20.25, 300.0, 90.0, 0.0, 0.0), decimals=2
    ) == robot_line("P,42,123456,100.50,-20.25,300.00,90.00,0.00,0.00")


def padded_line(length: int) -> bytes:
    """A valid pose line of exactly ``length`` bytes ("$" to "\\n"), padded with leading zeros."""
    short = robot_line("P,1,2,1.5,2,3,4,5,6")
    return robot_line("P,1,2," + "0" * (length - len(short)) + "1.5,2,3,4,5,6")


@pytest.mark.parametrize("chunk", [1, 7, 10_000])
def test_robot_lines_over_512_bytes_are_dropped_however_they_arrive(chunk: int) -> None:
    ok, long = padded_line(512), padded_line(513)
    assert (len(ok), len(long)) == (512, 513)
    huge_seq = robot_line("P," + "1" * 5000 + ",2,1,2,3,4,5,6")  # past int()'s 4300-digit limit
    tail = robot_line("P,7,8,1,2,3,4,5,6")
    data = ok + long + huge_seq + tail
    dec = RobotStreamDecoder()
    got = feed_all(dec, data, list(range(chunk, len(data), chunk)))  # never raises
    assert [(r.seq, r.xyzabc) for r in got] == [
        (1, (1.5, 2.0, 3.0, 4.0, 5.0, 6.0)),
        (7, (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)),
    ]
    assert dec.dropped_bytes == len(long) + len(huge_seq) and dec.checksum_errors == 0


@FAST
@given(
    st.floats(-179, 179),
    st.floats(-89, 89),
    st.floats(-179, 179),
    st.sampled_from(["kuka", "staubli"]),
)
def test_euler_round_trip(a: float, b: float, c: float, conv: str) -> None:
    R = euler_to_matrix(a, b, c, conv)
    np.testing.assert_allclose(euler_to_matrix(*matrix_to_euler(R, conv), conv), R, atol=1e-12)


@pytest.mark.parametrize("conv", ["kuka", "staubli"])
@pytest.mark.parametrize("b", [90.0, -90.0])
def test_euler_gimbal_lock(conv: str, b: float) -> None:
    R = euler_to_matrix(30.0, b, 40.0, conv)
    e = matrix_to_euler(R, conv)
    assert e[1] == pytest.approx(b) and e[2] == 0.0  # only a +- c is defined: c = 0
    np.testing.assert_allclose(euler_to_matrix(*e, conv), R, atol=1e-12)


def decimal_text(i: int) -> str:
    return ("-" if i < 0 else "") + f"{abs(i) // 1000}.{abs(i) % 1000:03d}"


@st.composite
def robot_stream(draw):
    n = draw(st.integers(1, 12))
    data, expected = b"", []
    for _ in range(n):
        seq, ms = draw(st.integers(0, 10**9)), draw(st.integers(0, 10**12))
        vals = [decimal_text(draw(st.integers(-(10**7), 10**7))) for _ in range(6)]
        line = robot_line(f"P,{seq},{ms}," + ",".join(vals))
        corrupt = draw(st.integers(0, 4)) == 0
        if corrupt:
            mask = draw(st.integers(1, 255).filter(lambda m: m != 0x20))
            i = len(line) - 3 - draw(st.integers(0, 1))
            line = line[:i] + bytes([line[i] ^ mask]) + line[i + 1 :]
        data += draw(st.binary(max_size=8)) + line
        if not corrupt:
            expected.append((seq, ms, tuple(float(v) for v in vals)))
    cuts = draw(st.lists(st.integers(0, 100_000), max_size=15))
    return data, expected, cuts


@FAST
@given(robot_stream())
def test_robot_recovers_every_intact_line(case) -> None:
    data, expected, cuts = case
    recs = feed_all(RobotStreamDecoder(), data, cuts)
    assert [(r.seq, r.time_ms, r.xyzabc) for r in recs] == expected


@FAST
@given(st.binary(max_size=400), st.lists(st.integers(0, 1000), max_size=10))
def test_decoders_never_raise_on_noise(noise: bytes, cuts: list[int]) -> None:
    for dec in (ILD1700Decoder(), NDIDecoder(), RobotStreamDecoder()):
        feed_all(dec, noise, cuts)
    # Noise alone never makes a checksummed record.
    assert feed_all(RobotStreamDecoder(), noise.replace(b"$", b""), cuts) == []

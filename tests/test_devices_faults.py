"""Reproducible fault injection at the decoder level (fixed seeds): thousands of frames with 10 %
damaged checksums, 10 % preceded by noise, delivered in random chunks. Every intact frame must come
out exactly, nothing else. Run with ``-s`` to see the figures."""

from __future__ import annotations

import numpy as np

from jaxcal.devices import (
    ILD1700Decoder,
    NDIDecoder,
    NDIFrame,
    NDIHandle,
    RobotStreamDecoder,
    encode_bx,
    encode_ild1700,
    encode_robot_pose,
    encode_tx,
)

N = 2000
P_CORRUPT = P_NOISE = 0.1


def deliver(decoder, stream: bytes, rng: np.random.Generator) -> list:
    out, i = [], 0
    while i < len(stream):
        n = int(rng.integers(1, 65))  # USB-serial adapters hand over bytes in uneven chunks
        out += decoder.feed(stream[i : i + n])
        i += n
    return out


def figures(name: str, sent: int, corrupted: int, recovered: int, counter: int) -> None:
    print(
        f"\n[{name}] frames sent {sent}, damaged {corrupted}, intact {sent - corrupted}, "
        f"recovered {recovered}, dropped as corrupt {counter}"
    )


def test_robot_stream_fault_injection() -> None:
    rng = np.random.default_rng(1)
    stream, intact, damaged = b"", [], 0
    for seq in range(N):
        xyzabc = tuple(np.round(rng.uniform(-1000, 1000, 6), 4))
        line = encode_robot_pose(seq, 4 * seq, xyzabc)
        if rng.random() < P_NOISE:
            stream += rng.integers(0, 256, int(rng.integers(1, 16)), dtype=np.uint8).tobytes()
        if rng.random() < P_CORRUPT:
            i = len(line) - 3
            line = line[:i] + (b"0" if line[i : i + 1] != b"0" else b"1") + line[i + 1 :]
            damaged += 1
        else:
            intact.append((seq, 4 * seq, xyzabc))
        stream += line
    dec = RobotStreamDecoder()
    got = deliver(dec, stream, rng)
    assert [(r.seq, r.time_ms, r.xyzabc) for r in got] == intact
    assert dec.checksum_errors == damaged
    figures("robot", N, damaged, len(got), dec.checksum_errors)


def random_handles(rng: np.random.Generator, frame: int) -> dict[int, NDIHandle]:
    out = {}
    for hid in (0x0A, 0x0B):
        status = rng.choice(["ok", "ok", "ok", "missing", "disabled"])
        if status == "ok":
            q = rng.normal(size=4)
            q = q / np.linalg.norm(q) * (1 if q[0] >= 0 else -1)
            out[hid] = NDIHandle(
                "ok",
                tuple(np.round(q, 4)),
                tuple(np.round(rng.uniform(-2000, 2000, 3), 2)),
                float(np.round(rng.uniform(0, 1), 4)),
                0x31,
                frame,
            )
        elif status == "missing":
            out[hid] = NDIHandle("missing", port_status=0x31, frame=frame)
        else:
            out[hid] = NDIHandle("disabled")
    return out


def test_ndi_fault_injection() -> None:
    rng = np.random.default_rng(2)
    stream, intact, damaged = b"", [], 0
    for frame in range(N):
        handles = random_handles(rng, frame)
        bx = rng.random() < 0.5
        data = encode_bx(handles) if bx else encode_tx(handles)
        if rng.random() < P_NOISE:
            stream += rng.integers(0, 256, int(rng.integers(1, 16)), dtype=np.uint8).tobytes()
        if rng.random() < P_CORRUPT:
            i = len(data) - (1 if bx else 2)  # a CRC byte / a CRC hex digit
            data = data[:i] + bytes([data[i] ^ (0x5A if bx else 0x01)]) + data[i + 1 :]
            damaged += 1
        else:
            intact.append((frame, "bx" if bx else "tx", handles))
        stream += data
    dec = NDIDecoder()
    got = deliver(dec, stream, rng)
    assert len(got) == len(intact)
    for rec, (_frame, source, handles) in zip(got, intact, strict=False):
        assert (
            isinstance(rec, NDIFrame)
            and rec.source == source
            and list(rec.handles) == list(handles)
        )
        for hid, h in handles.items():
            r = rec.handles[hid]
            assert (r.status, r.port_status, r.frame) == (h.status, h.port_status, h.frame)
            if h.status == "ok":
                f = np.float32 if source == "bx" else float
                # TX carries 4 decimals (q) and 2 (mm) exactly as generated; BX carries float32.
                tol = 0 if source == "tx" else 1e-3
                np.testing.assert_allclose(
                    r.quaternion, [f(v) for v in h.quaternion], rtol=0, atol=tol or 1e-12
                )
                np.testing.assert_allclose(
                    r.translation, [f(v) for v in h.translation], rtol=0, atol=tol or 1e-9
                )
    assert dec.crc_errors >= damaged
    figures("ndi (tx+bx)", N, damaged, len(got), dec.crc_errors)


def test_ild1700_fault_injection() -> None:
    rng = np.random.default_rng(3)
    stream, intact, damaged, last_ok, noise = b"", [], 0, True, 0
    for _ in range(N):
        raw = int(rng.integers(0, 16384))
        word = encode_ild1700(raw)
        if (
            last_ok and rng.random() < P_NOISE
        ):  # noise of low bytes only, never after a lone high byte
            g = bytes(int(b) & 0x7F for b in rng.integers(0, 256, int(rng.integers(1, 8))))
            stream += g
            noise += len(g)
        last_ok = rng.random() >= P_CORRUPT
        if last_ok:
            intact.append(raw)
            stream += word
        else:
            stream += word[:1]  # the low byte is lost
            damaged += 1
    dec = ILD1700Decoder()
    got = deliver(dec, stream, rng)
    assert [r.raw for r in got] == intact
    assert dec.dropped_bytes == noise + damaged  # every noise byte and every orphaned high byte
    figures("ild1700", N, damaged, len(got), dec.dropped_bytes - noise)

"""NDI Combined API (Polaris, Aurora) replies: CRC-16, TX text and BX binary tracking frames.

References: NDI "Polaris Application Program Interface Guide" / "Combined API Guide" (reply format,
TX option 0x0001, BX option 0x0001, CRC-16 with polynomial 0xA001 reflected, initial value 0).
"""

from __future__ import annotations

import dataclasses
import re
import struct

__all__ = [
    "crc16",
    "NDIHandle",
    "NDIFrame",
    "NDIReply",
    "NDIRecord",
    "NDIDecoder",
    "NDI_ERRORS",
    "encode_ndi_reply",
    "encode_tx",
    "encode_bx",
]

# Common ERRORxx codes (abridged from the API guide).
NDI_ERRORS: dict[int, str] = {
    0x01: "invalid command",
    0x02: "command too long",
    0x03: "command too short",
    0x04: "invalid CRC calculated for command",
    0x05: "time-out on command execution",
    0x06: "unable to set up new communication parameters",
    0x07: "incorrect number of command parameters",
    0x08: "invalid port handle selected",
    0x09: "invalid mode selected",
    0x0C: "command invalid in the current operating mode",
    0x0D: "no tool assigned to the selected port handle",
    0x0E: "selected port handle not initialised",
    0x0F: "selected port handle not enabled",
    0x10: "system not initialised",
    0x11: "unable to stop tracking",
    0x12: "unable to start tracking",
}

_BX_START = b"\xc4\xa5"  # 0xA5C4 little-endian
_BX_MAX_BODY = 16384
_MAX_LINE = 65536
_STATUS_NAMES = {1: "ok", 2: "missing", 4: "disabled"}
_STATUS_CODES = {v: k for k, v in _STATUS_NAMES.items()}


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0xA001 if c & 1 else c >> 1
        table.append(c)
    return table


_TABLE = _crc_table()


def crc16(data: bytes, crc: int = 0) -> int:
    """CRC-16/ARC (reflected polynomial 0xA001, initial value 0) as used by the NDI API."""
    for b in data:
        crc = (crc >> 8) ^ _TABLE[(crc ^ b) & 0xFF]
    return crc


@dataclasses.dataclass(frozen=True)
class NDIHandle:
    """One port handle in a tracking frame.

    Attributes:
        status: ``"ok"``, ``"missing"`` or ``"disabled"``.
        quaternion: (w, x, y, z) rotation of the tool in the tracker (camera) frame, or None.
        translation: (x, y, z) tool origin in the tracker frame in mm, or None.
        rms: fiducial RMS error in mm, or None.
        port_status: the 32-bit port status word (None for a disabled handle).
        frame: the frame number this handle was measured in (None for a disabled handle).
    """

    status: str
    quaternion: tuple[float, float, float, float] | None = None
    translation: tuple[float, float, float] | None = None
    rms: float | None = None
    port_status: int | None = None
    frame: int | None = None


@dataclasses.dataclass(frozen=True)
class NDIFrame:
    """A TX or BX tracking reply. ``frame`` is the first frame number carried by a handle (None if
    all handles are disabled); ``handles`` maps the port handle id to its :class:`NDIHandle`."""

    frame: int | None
    handles: dict[int, NDIHandle]
    system_status: int
    source: str  # "tx" or "bx"

    kind = "frame"

    def to_json(self) -> dict:
        return {
            "frame": self.frame,
            "system_status": self.system_status,
            "handles": {f"{h:02X}": dataclasses.asdict(v) for h, v in self.handles.items()},
        }


@dataclasses.dataclass(frozen=True)
class NDIReply:
    """A short text reply. ``kind`` is ``okay``, ``error`` (``code`` the ERRORxx number),
    ``warning``, ``reset`` or ``text`` (any other reply, e.g. to PHRQ or PHSR; ``text`` holds it
    without the CRC)."""

    kind: str
    code: int | None = None
    text: str = ""

    def to_json(self) -> dict:
        return {"kind": self.kind, "code": self.code, "text": self.text}


NDIRecord = NDIFrame | NDIReply

# Where a reply can begin inside a damaged line: a short reply's word, or a TX reply's handle count
# and first handle id followed by its data (or an empty TX reply).
_REPLY_START = re.compile(
    rb"(?=OKAY|ERROR|RESET|WARNING|[0-9A-F]{4}(?:[+-]|MISSING|DISABLED)|00[0-9A-F]{8}\Z)"
)
_SIGNED = re.compile(rb"[+-][0-9]+\Z")
_HEX = re.compile(rb"[0-9A-Fa-f]+\Z")


def _signed(s: bytes, n: int, scale: float) -> float:
    if len(s) != n or not _SIGNED.match(s):
        raise ValueError
    return int(s) * scale


def _hex(s: bytes, n: int) -> int:
    if len(s) != n or not _HEX.match(s):
        raise ValueError
    return int(s, 16)


def _parse_tx(body: bytes) -> NDIFrame:
    """Parse the text of a TX 0001 reply (CRC removed); raise ValueError if it is not one."""
    count = _hex(body[:2], 2)
    pos = 2
    handles: dict[int, NDIHandle] = {}
    for _ in range(count):
        hid = _hex(body[pos : pos + 2], 2)
        pos += 2
        if body.startswith(b"DISABLED", pos):
            handles[hid] = NDIHandle("disabled")
            pos += 8
        elif body.startswith(b"MISSING", pos):
            pos += 7
            port, frame = _hex(body[pos : pos + 8], 8), _hex(body[pos + 8 : pos + 16], 8)
            handles[hid] = NDIHandle("missing", port_status=port, frame=frame)
            pos += 16
        else:
            q = tuple(_signed(body[pos + 6 * i : pos + 6 * i + 6], 6, 1e-4) for i in range(4))
            pos += 24
            t = tuple(_signed(body[pos + 7 * i : pos + 7 * i + 7], 7, 1e-2) for i in range(3))
            pos += 21
            rms = _signed(body[pos : pos + 6], 6, 1e-4)
            port, frame = _hex(body[pos + 6 : pos + 14], 8), _hex(body[pos + 14 : pos + 22], 8)
            pos += 22
            handles[hid] = NDIHandle("ok", q, t, rms, port, frame)  # type: ignore[arg-type]
        if body[pos : pos + 1] != b"\n":
            raise ValueError
        pos += 1
    system_status = _hex(body[pos:], 4)
    if len(handles) != count:  # a handle id repeated
        raise ValueError
    return NDIFrame(_first_frame(handles), handles, system_status, "tx")


def _parse_bx_body(body: bytes) -> NDIFrame:
    count = body[0]
    pos = 1
    handles: dict[int, NDIHandle] = {}
    for _ in range(count):
        hid, status = body[pos], body[pos + 1]
        pos += 2
        name = _STATUS_NAMES.get(status)
        if name is None:
            raise ValueError
        if name == "ok":
            q0, qx, qy, qz, tx, ty, tz, rms = struct.unpack_from("<8f", body, pos)
            port, frame = struct.unpack_from("<II", body, pos + 32)
            pos += 40
            handles[hid] = NDIHandle("ok", (q0, qx, qy, qz), (tx, ty, tz), rms, port, frame)
        elif name == "missing":
            port, frame = struct.unpack_from("<II", body, pos)
            pos += 8
            handles[hid] = NDIHandle("missing", port_status=port, frame=frame)
        else:
            handles[hid] = NDIHandle("disabled")
    (system_status,) = struct.unpack_from("<H", body, pos)
    if pos + 2 != len(body) or len(handles) != count:
        raise ValueError
    return NDIFrame(_first_frame(handles), handles, system_status, "bx")


def _first_frame(handles: dict[int, NDIHandle]) -> int | None:
    return next((h.frame for h in handles.values() if h.frame is not None), None)


def _classify(body: bytes, allow_text: bool) -> NDIRecord | None:
    if body == b"OKAY":
        return NDIReply("okay")
    if body.startswith(b"ERROR") and len(body) == 7 and _HEX.match(body[5:]):
        return NDIReply("error", int(body[5:], 16))
    if body.startswith(b"WARNING") and len(body) == 9 and _HEX.match(body[7:]):
        return NDIReply("warning", int(body[7:], 16))
    if body == b"RESET":
        return NDIReply("reset")
    try:
        return _parse_tx(body)
    except (ValueError, IndexError):
        pass
    if allow_text and all(32 <= b < 127 or b == 10 for b in body):
        return NDIReply("text", text=body.decode("ascii"))
    return None


def _check_text(line: bytes) -> bytes | None:
    """The reply text if ``line`` (without CR) ends in its correct 4-hex-digit CRC."""
    if len(line) < 4 or not _HEX.match(line[-4:]):
        return None
    body = line[:-4]
    return body if crc16(body) == int(line[-4:], 16) else None


class NDIDecoder:
    """Incremental decoder of NDI replies (text replies ending in CR and BX binary frames).

    ``feed`` never raises. Replies with a wrong CRC are dropped and counted in ``crc_errors``; bytes
    that belong to no reply are counted in ``dropped_bytes``. After a corrupt text line the decoder
    looks for a valid reply that starts later in the same line, so garbage glued in front of a reply
    (stale bytes at start-up) does not cost the reply.
    """

    def __init__(self) -> None:
        self.crc_errors = 0
        self.dropped_bytes = 0
        self._buf = bytearray()

    def reset(self) -> None:
        """Forget a half-received reply (after a reconnect); counters are kept."""
        self._buf.clear()

    def feed(self, data: bytes) -> list[NDIRecord]:
        self._buf += data
        out: list[NDIRecord] = []
        buf = self._buf
        while buf:
            cr = buf.find(b"\r")
            bx = self._find_bx(buf, cr)
            if bx == -2:
                break  # a possible BX header needs more bytes
            if bx >= 0:
                if bx:
                    self.dropped_bytes += bx
                    del buf[:bx]
                n = self._take_bx(buf, out)
                if n == 0:
                    break
                continue
            if cr < 0:
                if len(buf) > _MAX_LINE:
                    self.dropped_bytes += len(buf)
                    buf.clear()
                break
            line = bytes(buf[:cr])
            del buf[: cr + 1]
            self._take_line(line, out)
        return out

    def _find_bx(self, buf: bytearray, cr: int) -> int:
        """Index of the first BX start with a valid header before ``cr``; -1 none; -2 need more."""
        end = len(buf) if cr < 0 else cr
        i = buf.find(_BX_START, 0, end + 1)
        while 0 <= i < end:
            if len(buf) < i + 6:
                return -2
            (hcrc,) = struct.unpack_from("<H", buf, i + 4)
            (length,) = struct.unpack_from("<H", buf, i + 2)
            if crc16(bytes(buf[i : i + 4])) == hcrc and length <= _BX_MAX_BODY:
                return i
            i = buf.find(_BX_START, i + 1, end + 1)
        return -1

    def _take_bx(self, buf: bytearray, out: list[NDIRecord]) -> int:
        (length,) = struct.unpack_from("<H", buf, 2)
        total = 6 + length + 2
        if len(buf) < total:
            return 0
        body = bytes(buf[6 : 6 + length])
        (bcrc,) = struct.unpack_from("<H", buf, 6 + length)
        if crc16(body) == bcrc:
            try:
                out.append(_parse_bx_body(body))
                del buf[:total]
                return total
            except (ValueError, IndexError, struct.error):
                pass
        else:
            self.crc_errors += 1
        # Drop only the start bytes: a false header must not swallow the replies behind it.
        self.dropped_bytes += 2
        del buf[:2]
        return 2

    def _take_line(self, line: bytes, out: list[NDIRecord]) -> None:
        body = _check_text(line)
        if body is not None:
            rec = _classify(body, allow_text=True)
            if rec is not None:
                out.append(rec)
                return
        # Corrupt: find the longest valid suffix that is a recognisable reply (never free text).
        for m in _REPLY_START.finditer(line, 1):
            i = m.start()
            body = _check_text(line[i:])
            if body is not None:
                rec = _classify(body, allow_text=False)
                if rec is not None:
                    self.dropped_bytes += i
                    out.append(rec)
                    return
        if line:
            self.crc_errors += 1
            self.dropped_bytes += len(line) + 1


def encode_ndi_reply(text: bytes) -> bytes:
    """Append the CRC (4 uppercase hex digits) and CR to a reply text."""
    return text + b"%04X\r" % crc16(text)


def encode_tx(handles: dict[int, NDIHandle], system_status: int = 0) -> bytes:
    """Wire bytes of a TX 0001 reply (used by the simulator)."""
    parts = [b"%02X" % len(handles)]
    for hid, h in handles.items():
        parts.append(b"%02X" % hid)
        if h.status == "disabled":
            parts.append(b"DISABLED")
        elif h.status == "missing":
            parts.append(b"MISSING%08X%08X" % (h.port_status or 0, h.frame or 0))
        else:
            assert h.quaternion is not None and h.translation is not None
            parts += [b"%+06d" % round(v * 1e4) for v in h.quaternion]
            parts += [b"%+07d" % round(v * 1e2) for v in h.translation]
            parts.append(b"%+06d" % round((h.rms or 0.0) * 1e4))
            parts.append(b"%08X%08X" % (h.port_status or 0, h.frame or 0))
        parts.append(b"\n")
    parts.append(b"%04X" % system_status)
    return encode_ndi_reply(b"".join(parts))


def encode_bx(handles: dict[int, NDIHandle], system_status: int = 0) -> bytes:
    """Wire bytes of a BX 0001 reply (used by the simulator)."""
    body = bytearray([len(handles)])
    for hid, h in handles.items():
        body += bytes((hid, _STATUS_CODES[h.status]))
        if h.status == "ok":
            assert h.quaternion is not None and h.translation is not None
            body += struct.pack("<8f", *h.quaternion, *h.translation, h.rms or 0.0)
            body += struct.pack("<II", h.port_status or 0, h.frame or 0)
        elif h.status == "missing":
            body += struct.pack("<II", h.port_status or 0, h.frame or 0)
    body += struct.pack("<H", system_status)
    header = _BX_START + struct.pack("<H", len(body))
    return (
        header
        + struct.pack("<H", crc16(header))
        + bytes(body)
        + struct.pack("<H", crc16(bytes(body)))
    )

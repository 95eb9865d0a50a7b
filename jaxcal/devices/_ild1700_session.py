"""ILD1700 session: stop the stream, query the sensor, restart the stream, read readings."""

from __future__ import annotations

import struct
import time
import warnings

from ._ild1700 import DAT_OUT_OFF, DAT_OUT_ON, GET_INFO, ILD1700Decoder, ild1700_command
from ._session import Session
from ._transport import DeviceError, Sample

__all__ = ["ILD1700"]

_MIN_STREAMED = (
    3  # valid readings seen while a command went unanswered that prove the sensor streams
)


class _NoReply(DeviceError):
    """A command went unanswered; ``received`` holds the bytes read meanwhile."""

    def __init__(self, message: str, received: bytes) -> None:
        super().__init__(message)
        self.received = received


def find_ild1700_reply(buf: bytes, word: int) -> tuple[bool, bytes, int] | None:
    """Find the reply to command ``word`` in ``buf``: (ok, payload or error word, end index), or
    None while incomplete. Replies echo ``"ILD1"`` and the command with 0x8000 (error: 0xC000)
    set."""
    cmd = word >> 16
    for flag, ok in ((0x8000, True), (0xC000, False)):
        i = buf.find(b"ILD1" + struct.pack(">H", cmd | flag))
        if i >= 0 and len(buf) >= i + 8:
            (length,) = struct.unpack_from(">H", buf, i + 6)
            end = i + 4 * max(length, 2)
            if len(buf) >= end:
                return ok, bytes(buf[i + 8 : end]), end
    return None


class ILD1700(Session):
    """A Micro-Epsilon optoNCDT 1700 on a serial port (RS-422 adapter), 8N1.

    Start-up flushes stale input; with ``configure`` (default) it stops the output stream
    (DAT_OUT_OFF), reads GET_INFO into :attr:`info` and restarts the stream (DAT_OUT_ON). When the
    commands go unanswered but valid readings stream (a receive-only RS-422 cable: the sensor's RX
    is not wired), the session warns once and falls back to listening, with :attr:`info` ``None``
    (:attr:`listen_only` True; later reconnects listen straight away). The
    GET_INFO payload is parsed as the simulator sends it (serial number, article number, range in
    mm, 4-character version); check that layout against your sensor's manual before relying on
    :attr:`info`. Samples
    carry :class:`~jaxcal.devices.ILD1700Reading` records, ``frame`` a running count (the sensor
    has no counter) and ``t`` the host time the chunk containing the reading arrived.

    Args:
        port: a serial URL (device path, pty path, ``loop://``).
        measuring_range_mm: MR of the model (50 for an ILD1700-50); None: take it from GET_INFO.
        baudrate: the sensor's baud rate (factory default 115200).
        configure: send the commands above; False only listens.
        retries: how often a command is resent without a reply.
        sample_rate_hz: the sensor's output rate; when given, readings that arrive together are
            back-dated one sample period apart (the last one at the read time), which removes most
            of the host's scheduling and USB-latency jitter from the time stamps.
    """

    device = "ild1700"

    def __init__(
        self,
        port: str,
        measuring_range_mm: float | None = 50.0,
        *,
        baudrate: int = 115200,
        configure: bool = True,
        retries: int = 3,
        reply_timeout_s: float = 0.5,
        sample_rate_hz: float | None = None,
        **session_options,
    ) -> None:
        super().__init__(port, baudrate=baudrate, **session_options)
        self.sample_rate_hz = sample_rate_hz
        self._t_last = 0.0
        if measuring_range_mm is None and not configure:
            raise ValueError(
                "measuring_range_mm=None needs configure=True (it is read by GET_INFO)"
            )
        self._range_from_info = measuring_range_mm is None
        self._decoder = ILD1700Decoder(50.0 if measuring_range_mm is None else measuring_range_mm)
        self.configure = configure
        self.retries = retries
        self.reply_timeout_s = reply_timeout_s
        self.info: dict[str, object] | None = {}
        self.listen_only = False
        self._count = 0
        self._pending = b""  # stream bytes that arrived with the last command reply

    @property
    def decoder(self) -> ILD1700Decoder:
        return self._decoder

    def command(self, word: int) -> tuple[bytes, bytes]:
        """Send a command; return (payload, bytes that followed the reply). Raises DeviceError."""
        seen = b""
        for _ in range(self.retries + 1):
            if self._interrupted():  # stop(): give up at once
                break
            self.link.write(ild1700_command(word))
            buf = b""
            end = time.monotonic() + self.reply_timeout_s
            while time.monotonic() < end and not self._interrupted():
                buf += self.link.read()
                found = find_ild1700_reply(buf, word)
                if found is not None:
                    ok, payload, stop = found
                    if not ok:
                        (code,) = struct.unpack(">I", payload[:4].rjust(4, b"\0"))
                        raise DeviceError(
                            f"ILD1700 rejected command 0x{word:08X}: error 0x{code:X}"
                        )
                    return payload, buf[stop:]
            seen = (seen + buf)[-65536:]
        raise _NoReply(f"ILD1700: no reply to command 0x{word:08X}", seen)

    def _fall_back_to_listening(self, error: _NoReply) -> bool:
        """True (after a warning) when readings streamed while ``error``'s command went
        unanswered."""
        probe = ILD1700Decoder(self._decoder.measuring_range_mm)
        readings = probe.feed(error.received)
        if len(readings) < _MIN_STREAMED:
            return False
        if self._range_from_info:
            raise ValueError(
                "ILD1700: readings stream but commands go unanswered (receive-only "
                "cable?), so GET_INFO "
                "cannot give the measuring range: pass measuring_range_mm"
            )
        warnings.warn(
            f"ILD1700 on {self.link.url}: "
            f"no reply to commands but {len(readings)} readings streamed; listening only (is the "
            "sensor's RX line wired?). info is None; pass configure=False to skip the commands.",
            RuntimeWarning,
            stacklevel=4,
        )
        self.listen_only = True
        self.info = None
        return True

    def _startup(self) -> None:
        self.link.flush_input()
        self._decoder.reset()
        if not self.configure or self.listen_only:
            return
        try:
            self.command(DAT_OUT_OFF)
        except _NoReply as e:
            if not self._interrupted() and self._fall_back_to_listening(e):
                self.link.flush_input()  # restart decoding from fresh bytes
                self._decoder.reset()
                return
            raise
        self.link.flush_input(quiet_s=0.02, max_s=0.5)  # readings already in flight
        payload, _ = self.command(GET_INFO)
        if len(payload) >= 16:
            serial_no, article, mr, version = struct.unpack(">III4s", payload[:16])
            self.info = {
                "serial_number": serial_no,
                "article": article,
                "measuring_range_mm": mr,
                "version": version.decode("ascii", "replace"),
            }
            if self._range_from_info and mr > 0:
                self._decoder.measuring_range_mm = float(mr)
        elif self._range_from_info:
            raise DeviceError("ILD1700: GET_INFO gave no measuring range; pass measuring_range_mm")
        _, rest = self.command(DAT_OUT_ON)
        self._pending = rest  # the stream starts right after the reply

    def _shutdown(self) -> None:
        pass  # leave the sensor streaming: that is its power-up state

    def _poll(self) -> list[Sample]:
        data = self._pending + self.link.read()
        self._pending = b""
        t = time.time()
        recs = self._decoder.feed(data)
        dt = 0.0 if not self.sample_rate_hz else 1.0 / self.sample_rate_hz
        out = []
        for i, r in enumerate(recs):
            ti = max(
                t - (len(recs) - 1 - i) * dt, self._t_last
            )  # never before the previous reading
            out.append(Sample(ti, self.device, self._count, r))
            self._count += 1
        if out:
            self._t_last = out[-1].t
        return out

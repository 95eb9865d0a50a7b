"""NDI Polaris session: reset, baud change, tool loading, tracking by TX or BX polling, clean
stop."""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Sequence

from ._ndi import NDI_ERRORS, NDIDecoder, NDIFrame, NDIRecord, NDIReply
from ._session import Session
from ._transport import DeviceError, Sample

__all__ = ["PolarisTracker", "NDIError"]

# baud -> the digit COMM expects (Combined API guide, COMM).
_COMM_CODE = {
    9600: "0",
    14400: "1",
    19200: "2",
    38400: "3",
    57600: "4",
    115200: "5",
    921600: "6",
    1228739: "7",
    230400: "A",
}
_RESET_BAUDS = (9600, 115200, 921600, 230400, 57600, 38400, 19200, 14400)
_IDLE_POLL_S = 0.05  # between polls while no tool is enabled (20 Hz, about the camera's rate)


def _read_rom(tool: str | os.PathLike | bytes) -> tuple[bytes, str]:
    """(ROM bytes, display name) of a tool definition given as a path or as bytes."""
    if isinstance(tool, bytes):
        return tool, "rom"
    with open(tool, "rb") as f:
        return f.read(), os.path.basename(os.fspath(tool))


def _hex_field(text: str, at: int, command: str) -> int:
    """The 2-hex-digit field at ``at`` of a reply (a handle or a count)."""
    field = text[at : at + 2]
    try:
        if len(field) == 2:
            return int(field, 16)
    except ValueError:
        pass
    raise DeviceError(f"NDI: malformed {command} reply {text!r}")


class NDIError(DeviceError):
    """An ``ERRORxx`` reply; ``code`` the number."""

    def __init__(self, command: str, code: int) -> None:
        self.code = code
        super().__init__(
            f"NDI {command!r}: ERROR{code:02X} ({NDI_ERRORS.get(code, 'see the API guide')})"
        )


class PolarisTracker(Session):
    """An NDI Polaris (Combined API) on a serial port.

    Start-up: serial break and wait for ``RESET`` (a tracker at any baud rate returns to 9600); if
    no reply comes, ``RESET 0`` is tried at the usual baud rates. Then ``COMM`` to ``baudrate``,
    ``INIT``, per tool ``PHRQ`` and ``PVWR`` (the ROM file in 64-byte chunks), ``PINIT`` and
    ``PENA`` for the handles that ``PHSR`` reports, and ``TSTART``. Iterating polls ``BX 0001`` (or
    ``TX 0001``) and yields each new tracker frame once; :meth:`close` sends ``TSTOP``. A reply
    without any enabled tool (no ROM given and no wired tool, or all unplugged) carries no frame
    number and nothing to record: it is not yielded, the session warns once (``RuntimeWarning``),
    counts it as a live tracker (no stall) and polls 20 times a second until tools report again.

    Samples carry :class:`~jaxcal.devices.NDIFrame` records (poses of the tools in the tracker
    frame, mm), ``frame`` the tracker's frame number and ``t`` the host receive time. :attr:`tools`
    maps port handles to the tool ROM names.

    Args:
        port: serial URL. tools: ROM files (paths or bytes). mode: ``"bx"`` or ``"tx"``.
        baudrate: rate to switch to after reset. break_wait_s: how long to wait for ``RESET`` after
        the break. reply_timeout_s, retries: per command.
    """

    device = "polaris"

    def __init__(
        self,
        port: str,
        tools: Sequence[str | os.PathLike | bytes] = (),
        *,
        mode: str = "bx",
        baudrate: int = 115200,
        break_wait_s: float = 3.0,
        reply_timeout_s: float = 1.0,
        retries: int = 3,
        **session_options,
    ) -> None:
        if mode not in ("bx", "tx"):
            raise ValueError(f"mode must be 'bx' or 'tx', got {mode!r}")
        if baudrate not in _COMM_CODE:
            raise ValueError(f"baudrate must be one of {sorted(_COMM_CODE)}, got {baudrate}")
        super().__init__(port, baudrate=9600, **session_options)
        self.target_baudrate = baudrate
        self.mode = mode
        self.break_wait_s = break_wait_s
        self.reply_timeout_s = reply_timeout_s
        self.retries = retries
        self._roms = [_read_rom(t) for t in tools]
        self._decoder = NDIDecoder()
        self.tools: dict[int, str] = {}
        self._enabled: list[int] = []  # port handles enabled by the last start-up
        self._last_frame: int | None = None
        self._warned_no_tools = False

    @property
    def decoder(self) -> NDIDecoder:
        return self._decoder

    # -- command / reply
    # ----------------------------------------------------------------------------
    def _await(self, timeout_s: float) -> NDIRecord | None:
        end = time.monotonic() + timeout_s
        crc0 = self._decoder.crc_errors
        while time.monotonic() < end and not self._interrupted():
            recs = self._decoder.feed(self.link.read())
            if recs:
                return recs[-1]
            if self._decoder.crc_errors != crc0:
                return None  # a damaged reply: ask again at once
        return None

    def command(
        self, text: str, timeout_s: float | None = None, retries: int | None = None
    ) -> NDIRecord:
        """Send one command (no CRC form, ``NAME args``) and return its reply; ``ERRORxx`` raises
        :class:`NDIError`, silence or damaged replies are retried ``retries`` times."""
        for _ in range((self.retries if retries is None else retries) + 1):
            if self._interrupted():  # stop(): give up at once (close() still waits for TSTOP)
                break
            self.link.reset_input()  # a late reply to an earlier try must not answer this one
            self._decoder.reset()
            self.link.write(text.encode("ascii") + b"\r")
            rec = self._await(self.reply_timeout_s if timeout_s is None else timeout_s)
            if rec is None:
                continue
            if isinstance(rec, NDIReply) and rec.kind == "error":
                if rec.code in (0x04, 0x05):  # the command was garbled or timed out: resend
                    continue
                raise NDIError(text, rec.code or 0)
            return rec
        raise DeviceError(f"NDI: no valid reply to {text!r}")

    def _okay(self, text: str) -> None:
        rec = self.command(text)
        if not (isinstance(rec, NDIReply) and rec.kind == "okay"):
            raise DeviceError(f"NDI: {text!r} answered {rec!r}, expected OKAY")

    def _text(self, text: str) -> str:
        rec = self.command(text)
        if not isinstance(rec, NDIReply) or rec.kind != "text":
            raise DeviceError(f"NDI: {text!r} answered {rec!r}")
        return rec.text

    # -- start-up
    # -----------------------------------------------------------------------------------
    def _reset(self) -> None:
        last = self.link.baudrate  # where a tracker that lost only its host still listens
        self.link.set_baudrate(9600)
        self.link.flush_input()
        self._decoder.reset()
        if self.break_wait_s > 0:
            self.link.send_break(0.25)
            rec = self._await(self.break_wait_s)
            if isinstance(rec, NDIReply) and rec.kind == "reset":
                return
        bauds = (
            [9600] + [last] * (last != 9600) + [b for b in _RESET_BAUDS if b not in (9600, last)]
        )
        for baud in bauds:  # no break on this line (e.g. a pty): reset by command
            if self._interrupted():
                break
            self.link.set_baudrate(baud)
            self.link.flush_input()
            self.link.write(b"RESET 0\r")
            time.sleep(0.02)
            self.link.set_baudrate(9600)  # the tracker answers at 9600 after a reset
            self._decoder.reset()
            rec = self._await(0.25)
            if isinstance(rec, NDIReply) and rec.kind == "reset":
                return
            try:
                self.command(
                    "APIREV ", timeout_s=0.25, retries=0
                )  # the RESET reply may have been lost
                return
            except DeviceError:
                continue
        raise DeviceError("NDI: no reply to a reset at any baud rate")

    def _startup(self) -> None:
        self._reset()
        self._comm()
        self._okay("INIT ")
        self.tools = {}
        for rom, name in self._roms:
            hid = _hex_field(self._text("PHRQ *********1****"), 0, "PHRQ")
            for addr in range(0, len(rom), 64):
                chunk = rom[addr : addr + 64].ljust(64, b"\0")
                self._okay(f"PVWR {hid:02X}{addr:04X}{chunk.hex().upper()}")
            self.tools[hid] = name
        for hid in self._phsr("02"):
            try:
                self._okay(f"PINIT {hid:02X}")
            except NDIError as e:
                if e.code != 0x0D or hid in self.tools:
                    raise
                try:
                    self._okay(f"PHF {hid:02X}")  # leaked by a PHRQ whose reply was lost: free it
                except NDIError as e2:
                    if e2.code != 0x08:  # 08: already gone (the OKAY of an earlier try was lost)
                        raise
        self._enabled = self._phsr("03")
        for hid in self._enabled:
            self._okay(f"PENA {hid:02X}D")
        self._okay("TSTART ")
        self._last_frame = None

    def _comm(self) -> None:
        """Switch both ends to ``target_baudrate``. If the OKAY is lost the tracker may have
        switched already (a resent COMM at 9600 would go unheard), so probe at the new rate before
        retrying."""
        for _ in range(self.retries + 1):
            self.link.set_baudrate(9600)
            try:
                rec = self.command(f"COMM {_COMM_CODE[self.target_baudrate]}0000", retries=0)
                if isinstance(rec, NDIReply) and rec.kind == "okay":
                    time.sleep(0.05)  # let the tracker change its rate
                    self.link.set_baudrate(self.target_baudrate)
                    return
            except NDIError:
                raise
            except DeviceError:
                pass
            self.link.set_baudrate(self.target_baudrate)
            try:
                self.command("APIREV ", timeout_s=0.3, retries=1)
                return
            except DeviceError:
                continue
        raise DeviceError(f"NDI: could not change to {self.target_baudrate} baud")

    def _phsr(self, which: str) -> list[int]:
        text = self._text(f"PHSR {which}")
        n = _hex_field(text, 0, "PHSR")
        return [_hex_field(text, 2 + 5 * i, "PHSR") for i in range(n)]

    def _shutdown(self) -> None:
        self.command("TSTOP ")

    # -- tracking
    # -----------------------------------------------------------------------------------
    def _poll(self) -> list[Sample]:
        rec = self.command(f"{self.mode.upper()} 0001")
        t = time.time()
        if not isinstance(rec, NDIFrame):
            raise DeviceError(f"NDI: tracking reply expected, got {rec!r}")
        if rec.frame is None:  # no enabled tool: nothing to record, but the tracker is alive
            self._warn_no_tools()
            self._last_record = time.monotonic()  # not a stall: no reconnect
            self._stop.wait(_IDLE_POLL_S)
            return []
        if rec.frame == self._last_frame:
            time.sleep(0.002)  # polled faster than the camera's frame rate
            return []
        self._last_frame = rec.frame
        return [Sample(t, self.device, rec.frame, rec)]

    def _warn_no_tools(self) -> None:
        if self._warned_no_tools:
            return
        self._warned_no_tools = True
        what = (
            "every tool reports DISABLED (unplugged?)"
            if self._enabled
            else "no tool is enabled (give tool ROMs: --tool, tools=; or plug in a wired tool)"
        )
        warnings.warn(
            f"polaris on {self.link.url}: {what}; frames without tools are not recorded",
            RuntimeWarning,
            stacklevel=3,
        )

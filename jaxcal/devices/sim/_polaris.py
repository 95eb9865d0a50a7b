"""Simulated NDI Polaris: the Combined API command set from reset to tracking, TX and BX replies."""

from __future__ import annotations

import termios
import time

import numpy as np

from .._ndi import NDIHandle, crc16, encode_bx, encode_ndi_reply, encode_tx
from .._quat import quaternion_from_matrix
from ._pty import Faults, PtySimulator
from ._scene import Scene

__all__ = ["PolarisSimulator", "COMM_BAUD"]

# COMM baud-rate digit -> baud (Combined API guide, COMM).
COMM_BAUD = {
    "0": 9600,
    "1": 14400,
    "2": 19200,
    "3": 38400,
    "4": 57600,
    "5": 115200,
    "6": 921600,
    "7": 1228739,
    "A": 230400,
}

_SPEEDS = {
    getattr(termios, f"B{b}"): b for b in (9600, 19200, 38400, 57600, 115200, 230400, 921600)
}
_PORT_OK = 0x31  # occupied, initialised, enabled
_PORT_ANY = 0x01


class PolarisSimulator(PtySimulator):
    """A Polaris with tools loaded by PVWR: the first tool is the scene's marker, further tools sit
    at fixed poses. Frames advance at ``frame_rate_hz``; the marker is occluded (MISSING) for
    ``occlusion_s`` every ``occlusion_period_s``.

    The simulator checks the host's baud rate on the pty (pty ports share their settings): input at
    the wrong rate is ignored and replies turn to noise, as on a real line. A serial break cannot
    pass through a pty, so reset with the ``RESET`` command (the session falls back to it).
    Faults apply to replies: ``corrupt`` damages a reply's CRC.
    """

    name = "polaris"

    def __init__(
        self,
        faults: Faults | None = None,
        *,
        frame_rate_hz: float = 60.0,
        scene: Scene | None = None,
        occlusion_period_s: float = 10.0,
        occlusion_s: float = 0.3,
        check_baud: bool = True,
        path: str | None = None,
    ) -> None:
        self.frame_rate_hz = float(frame_rate_hz)
        self.scene = scene if scene is not None else Scene()
        self.occlusion_period_s = occlusion_period_s
        self.occlusion_s = occlusion_s
        self.check_baud = check_baud
        self.commands: list[str] = []  # every command understood, for tests and logs
        # Per TSTART: (Unix time of frame 0, {handle: (state, tool index)}), for checking
        # recordings.
        self.runs: list[tuple[float, dict[int, tuple[str, int]]]] = []
        super().__init__(faults, path)

    def on_connect(self) -> None:
        self._reset_state()

    def _reset_state(self) -> None:
        self.baud = 9600
        self.initialised = False
        self.tracking = False
        self.handles: dict[int, dict] = {}
        self.roms: dict[int, bytes] = {}  # tool index -> ROM bytes as loaded (this connection)
        self._inbuf = b""
        self._t_start = time.time()

    # -- wire -------------------------------------------------------------------------------------
    def _host_baud(self) -> int | None:
        try:
            return _SPEEDS.get(termios.tcgetattr(self._master)[4])
        except termios.error:
            return None

    def _baud_ok(self) -> bool:
        return not self.check_baud or self._host_baud() == self.baud

    def corrupt(self, frame: bytes) -> bytes:
        if frame.startswith(b"\xc4\xa5"):
            return frame[:-1] + bytes([frame[-1] ^ 0x5A])
        i = len(frame) - 2
        return frame[:i] + (b"0" if frame[i : i + 1] != b"0" else b"1") + frame[i + 1 :]

    def _reply(self, text: bytes) -> None:
        self._send(encode_ndi_reply(text))

    def _send(self, data: bytes) -> None:
        if self._baud_ok():
            self.send_frame(data)
        else:
            self._write(self.rng.integers(0, 256, len(data), dtype=np.uint8).tobytes())

    def on_input(self, data: bytes) -> None:
        if not self._baud_ok():
            self._inbuf = b""
            return  # a wrong baud rate garbles what the tracker receives
        self._inbuf += data
        while b"\r" in self._inbuf:
            line, _, self._inbuf = self._inbuf.partition(b"\r")
            self._command(line.decode("ascii", "replace"))

    # -- commands
    # -----------------------------------------------------------------------------------
    def _command(self, line: str) -> None:
        name, sep, args = line.partition(" ")
        if not sep and ":" in line:  # "NAME:args+CRC" form
            name, _, rest = line.partition(":")
            args, crc = rest[:-4], rest[-4:]
            if f"{crc16(f'{name}:{args}'.encode()):04X}" != crc.upper():
                return self._reply(b"ERROR04")
        name = name.strip().upper()
        self.commands.append(name)
        handler = getattr(self, f"_cmd_{name}", None)
        if handler is None:
            return self._reply(b"ERROR01")
        handler(args.strip())

    def _cmd_RESET(self, args: str) -> None:
        self._reset_state()
        self._reply(b"RESET")

    def _cmd_COMM(self, args: str) -> None:
        if len(args) != 5 or args[0] not in COMM_BAUD:
            return self._reply(b"ERROR06")
        self._reply(b"OKAY")
        self.baud = COMM_BAUD[args[0]]  # the new rate applies after the reply

    def _cmd_APIREV(self, args: str) -> None:
        self._reply(b"G.001.005")

    def _cmd_INIT(self, args: str) -> None:
        self.initialised = True
        self._reply(b"OKAY")

    def _cmd_BEEP(self, args: str) -> None:
        self._reply(b"1")

    def _cmd_PHRQ(self, args: str) -> None:
        if not self.initialised:
            return self._reply(b"ERROR10")
        hid = 0x0A + len(self.handles)
        self.handles[hid] = {"rom": bytearray(), "state": "requested", "index": -1}
        self._reply(b"%02X" % hid)

    def _handle(self, args: str) -> int | None:
        try:
            hid = int(args[:2], 16)
        except ValueError:
            return None
        return hid if hid in self.handles else None

    def _cmd_PVWR(self, args: str) -> None:
        hid = self._handle(args)
        if hid is None:
            return self._reply(b"ERROR08")
        try:
            addr, chunk = int(args[2:6], 16), bytes.fromhex(args[6:])
        except ValueError:
            return self._reply(b"ERROR07")
        if len(chunk) != 64:
            return self._reply(b"ERROR07")
        rom = self.handles[hid]["rom"]
        if not rom:  # tools are numbered in the order their ROMs arrive; tool 0 is the marker
            self.handles[hid]["index"] = sum(1 for h in self.handles.values() if h["rom"])
        rom.extend(b"\0" * max(0, addr + 64 - len(rom)))
        rom[addr : addr + 64] = chunk
        self.roms[self.handles[hid]["index"]] = bytes(rom)
        self._reply(b"OKAY")

    def _cmd_PHSR(self, args: str) -> None:
        want = {
            "": None,
            "00": None,
            "01": "free",
            "02": "requested",
            "03": "initialised",
            "04": "enabled",
        }
        kind = want.get(args, None)
        hs = [h for h, v in self.handles.items() if kind is None or v["state"] == kind]
        self._reply(b"%02X" % len(hs) + b"".join(b"%02X%03X" % (h, _PORT_ANY) for h in hs))

    def _cmd_PINIT(self, args: str) -> None:
        hid = self._handle(args)
        if hid is None:
            return self._reply(b"ERROR08")
        if not self.handles[hid]["rom"]:
            return self._reply(b"ERROR0D")
        self.handles[hid]["state"] = "initialised"
        self._reply(b"OKAY")

    def _cmd_PENA(self, args: str) -> None:
        hid = self._handle(args)
        if hid is None:
            return self._reply(b"ERROR08")
        if self.handles[hid]["state"] not in ("initialised", "enabled"):  # repeated PENA: fine
            return self._reply(b"ERROR0E")
        self.handles[hid]["state"] = "enabled"
        self._reply(b"OKAY")

    def _cmd_PHF(self, args: str) -> None:
        hid = self._handle(args)
        if hid is None:
            return self._reply(b"ERROR08")
        del self.handles[hid]
        self._reply(b"OKAY")

    def _cmd_TSTART(self, args: str) -> None:
        if not self.initialised:
            return self._reply(b"ERROR10")
        if self.tracking:  # a repeated TSTART (its OKAY was lost) keeps the running frame count
            return self._reply(b"OKAY")
        self.tracking = True
        self._t_start = time.time()
        self.runs.append(
            (self._t_start, {h: (v["state"], v["index"]) for h, v in self.handles.items()})
        )
        self._reply(b"OKAY")

    def _cmd_TSTOP(self, args: str) -> None:
        self.tracking = False
        self._reply(b"OKAY")

    def _cmd_TX(self, args: str) -> None:
        self._track(encode_tx)

    def _cmd_BX(self, args: str) -> None:
        self._track(encode_bx)

    # -- tracking
    # ------------------------------------------------------------------------------------
    def frame_handles(self, frame: int, run: int | None = None) -> dict[int, NDIHandle]:
        """What the tracker reports for ``frame`` (frames count from TSTART at ``frame_rate_hz``) of
        tracking run ``run`` (an index into :attr:`runs`; default the current state)."""
        if run is None:
            t0, handles = (
                self._t_start,
                {h: (v["state"], v["index"]) for h, v in self.handles.items()},
            )
        else:
            t0, handles = self.runs[run]
        t = t0 + frame / self.frame_rate_hz
        out: dict[int, NDIHandle] = {}
        for hid, (state, index) in handles.items():
            if state != "enabled":
                out[hid] = NDIHandle("disabled")
                continue
            if index == 0:
                if (t % self.occlusion_period_s) < self.occlusion_s:
                    out[hid] = NDIHandle("missing", port_status=_PORT_OK, frame=frame)
                    continue
                T = self.scene.T_cam_marker(t)
            else:
                T = np.eye(4)
                T[:3, 3] = (100.0 * index, -50.0, -1500.0)
            q = tuple(float(v) for v in quaternion_from_matrix(T[:3, :3]))
            p = tuple(float(v) for v in T[:3, 3])
            out[hid] = NDIHandle("ok", q, p, 0.12, _PORT_OK, frame)  # type: ignore[arg-type]
        return out

    def frame_time(self, frame: int, run: int | None = None) -> float:
        """Unix time at which ``frame`` of tracking run ``run`` (default the current) was
        measured."""
        return (self._t_start if run is None else self.runs[run][0]) + frame / self.frame_rate_hz

    def _track(self, encode) -> None:
        if not self.tracking:
            return self._reply(b"ERROR0C")
        frame = int((time.time() - self._t_start) * self.frame_rate_hz)
        self._send(encode(self.frame_handles(frame)))

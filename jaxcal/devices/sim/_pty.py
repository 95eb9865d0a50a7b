"""Pseudo-terminal device simulators: the common serving loop and fault injection."""

from __future__ import annotations

import dataclasses
import errno
import os
import select
import shutil
import tempfile
import threading
import time
import tty

import numpy as np

__all__ = ["Faults", "SimStats", "PtySimulator"]


@dataclasses.dataclass
class Faults:
    """What goes wrong, per frame, with these probabilities (reproducible from ``seed``).

    Attributes:
        split: a frame is written in two pieces with a short pause between (USB-serial latency).
        garbage: 1-8 noise bytes precede a frame (line noise, stale bytes).
        corrupt: a frame's checksum is damaged (ILD1700, which has none: its low byte is lost).
        stall: the device goes silent for ``stall_s`` seconds before a frame.
        disconnect_after_s: seconds after each connection starts when the "cable is pulled" (the pty
            closes; a new one appears at the same :attr:`PtySimulator.path` after
            ``reconnect_delay_s``), at most ``max_disconnects`` times; None never.
    """

    split: float = 0.0
    garbage: float = 0.0
    corrupt: float = 0.0
    stall: float = 0.0
    stall_s: float = 0.3
    disconnect_after_s: float | None = None
    max_disconnects: int = 1
    reconnect_delay_s: float = 0.3
    seed: int = 0


@dataclasses.dataclass
class SimStats:
    """What a simulator did: frames written whole (``frames_sent``, corrupted ones included),
    ``frames_corrupted``, frames it could not write because nobody read the pty (``frames_unsent``),
    and the injected faults."""

    frames_sent: int = 0
    frames_corrupted: int = 0
    frames_unsent: int = 0
    garbage_bytes: int = 0
    splits: int = 0
    stalls: int = 0
    disconnects: int = 0
    connections: int = 0


class PtySimulator:
    """Serve a simulated serial device on a pseudo-terminal.

    Clients open :attr:`path`, a symbolic link to the current pty slave (it survives simulated
    disconnects, like ``/dev/serial/by-id/...`` for a real USB adapter). Run it in a thread with
    :meth:`start`/:meth:`stop` (or as a context manager), or in the foreground with :meth:`serve`.
    Subclasses implement :meth:`on_connect`, :meth:`on_input` and :meth:`tick` and write with
    :meth:`send_frame`.
    """

    name = "device"
    tick_s = 0.005

    def __init__(self, faults: Faults | None = None, path: str | None = None) -> None:
        self.faults = faults or Faults()
        self.stats = SimStats()
        self.rng = np.random.default_rng(self.faults.seed)
        self._tmpdir = None
        if path is None:
            self._tmpdir = tempfile.mkdtemp(prefix=f"jaxcal-sim-{self.name}-")
            path = os.path.join(self._tmpdir, self.name)
        if os.path.exists(path) and not os.path.islink(path):
            raise FileExistsError(f"{path} exists and is not a link: not replacing it")
        self.path = path
        self._master = self._slave = -1
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._connected_at = 0.0
        # (connection, intact frame) when keep_log is set. A frame reaches the client the moment it
        # is written, so it is logged under a lock held across the write: a reader of `log` (which
        # takes the lock) sees every frame a client can have received.
        self._log: list[tuple[int, bytes]] = []
        self._log_lock = threading.Lock()
        self.keep_log = False
        self._open_pty()

    @property
    def log(self) -> list[tuple[int, bytes]]:
        """A snapshot of the logged ``(connection, intact frame)`` pairs, consistent with what has
        reached the pty: a frame already written is in it (the simulator thread may otherwise be
        between the write and the log entry when the client has already decoded the frame)."""
        with self._log_lock:
            return list(self._log)

    @log.setter
    def log(self, value: list[tuple[int, bytes]]) -> None:
        with self._log_lock:
            self._log = list(value)

    # -- pty management ----------------------------------------------------------------------
    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo or line editing before a client configures the port
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        tmp = self.path + ".new"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.path)  # atomic: clients never see a missing link while connected
        self._connected_at = time.monotonic()
        self.stats.connections += 1
        self.on_connect()

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1

    def _disconnect(self) -> None:
        self.stats.disconnects += 1
        self._close_pty()
        if os.path.lexists(self.path):
            os.unlink(self.path)  # the device node disappears while unplugged
        if not self._stop.wait(self.faults.reconnect_delay_s):
            self._open_pty()

    # -- subclass hooks -------------------------------------------------------------------------
    def on_connect(self) -> None:
        """A new connection (power-up): reset the device state."""

    def on_input(self, data: bytes) -> None:
        """Bytes from the host."""

    def tick(self, now: float) -> None:
        """Called every ``tick_s`` seconds; stream frames here."""

    # -- writing with faults --------------------------------------------------------------------
    def _chance(self, p: float) -> bool:
        return p > 0 and self.rng.random() < p

    def noise(self) -> bytes:
        """Noise bytes injected before a frame (subclasses may restrict them)."""
        return self.rng.integers(0, 256, int(self.rng.integers(1, 9)), dtype=np.uint8).tobytes()

    def corrupt(self, frame: bytes) -> bytes:
        """A damaged copy of ``frame`` (default: flip bits of its last non-terminator byte)."""
        return frame

    def send_frame(self, frame: bytes, *, faults: bool = True) -> bool:
        """Write one frame, applying the fault model; True if it was written whole."""
        f = self.faults
        if faults and self._chance(f.stall):
            self.stats.stalls += 1
            self._stop.wait(f.stall_s)
        damaged = faults and self._chance(f.corrupt)
        data = self.corrupt(frame) if damaged else frame
        if faults and self._chance(f.garbage):
            g = self.noise()
            if g and self._write(g):
                self.stats.garbage_bytes += len(g)
        with self._log_lock:  # the write and its log entry are one step for readers of `log`
            if faults and len(data) > 1 and self._chance(f.split):
                cut = int(self.rng.integers(1, len(data)))
                ok = self._write(data[:cut])
                if ok:
                    self.stats.splits += 1
                    time.sleep(float(self.rng.uniform(0.001, 0.01)))
                    ok = self._write(data[cut:], force=True)
            else:
                ok = self._write(data)
            if ok:
                self.stats.frames_sent += 1
                self.stats.frames_corrupted += damaged
                if self.keep_log and not damaged:
                    self._log.append((self.stats.connections, frame))
            else:
                self.stats.frames_unsent += 1
        return ok

    def _write(self, data: bytes, force: bool = False) -> bool:
        """Write all of ``data``; False (nothing written) if the pty buffer is full. ``force`` waits
        for room (up to 1 s) to finish a frame already begun."""
        if self._master < 0:
            return False
        deadline = time.monotonic() + (1.0 if force else 0.2)
        first = True
        while data:
            try:
                n = os.write(self._master, data)
            except BlockingIOError:
                n = 0
            except OSError as e:
                if e.errno in (errno.EIO, errno.EBADF):
                    return False
                raise
            if n == 0 and first and not force:
                return False
            first = False
            data = data[n:]
            if data:
                if time.monotonic() > deadline:
                    return False
                select.select([], [self._master], [], 0.01)
        return True

    # -- serving ---------------------------------------------------------------------------------
    def serve(self, duration_s: float | None = None) -> None:
        """Serve in this thread until :meth:`stop` or ``duration_s`` seconds pass."""
        end = None if duration_s is None else time.monotonic() + duration_s
        f = self.faults
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            if self._master < 0:
                break
            if (
                f.disconnect_after_s is not None
                and self.stats.disconnects < f.max_disconnects
                and time.monotonic() - self._connected_at > f.disconnect_after_s
            ):
                self._disconnect()
                continue
            r, _, _ = select.select([self._master], [], [], self.tick_s)
            if r:
                try:
                    data = os.read(self._master, 4096)
                except (BlockingIOError, InterruptedError):
                    data = b""
                except OSError:
                    data = b""  # EIO: no client has the slave open right now
                if data:
                    self.on_input(data)
            self.tick(time.monotonic())

    def start(self) -> PtySimulator:
        """Serve in a background thread."""
        self._thread = threading.Thread(
            target=self.serve, name=f"jaxcal-sim-{self.name}", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving, close the pty and remove the link (idempotent)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._close_pty()
        if os.path.lexists(self.path):
            os.unlink(self.path)
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None

    def __enter__(self) -> PtySimulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

"""The session loop shared by the devices: iterate samples, survive stalls and unplugged cables."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import serial

from ._transport import DeviceError, PortBusyError, Sample, SerialLink

__all__ = ["Session"]


class Session:
    """Base of the device sessions. Use as a context manager, then iterate :meth:`samples`.

    On a read error (cable pulled), or when no record arrives for ``stall_timeout_s``, the session
    closes the port, reopens it (waiting up to ``reconnect_timeout_s`` for the device to reappear),
    repeats the start-up and carries on; ``reconnects`` counts this. Samples already yielded are
    never affected. With ``reconnect=False`` such errors propagate instead. A port held by another
    program raises :class:`~jaxcal.devices.PortBusyError` at once. :meth:`stop` (from another
    thread or a signal handler) also ends a start-up or a wait for the port promptly.
    """

    device = "device"

    def __init__(
        self,
        port: str,
        *,
        baudrate: int,
        timeout_s: float = 0.05,
        reconnect: bool = True,
        reconnect_timeout_s: float = 10.0,
        stall_timeout_s: float = 2.0,
    ) -> None:
        self.link = SerialLink(port, baudrate, timeout_s)
        self.reconnect = reconnect
        self.reconnect_timeout_s = reconnect_timeout_s
        self.stall_timeout_s = stall_timeout_s
        self.reconnects = 0
        self.samples_out = 0
        self._stop = threading.Event()
        self._closed = False  # close() ran: a later open() starts afresh
        self._closing = False  # close() is running _shutdown: its commands wait for replies
        self._last_record = time.monotonic()

    # -- hooks ------------------------------------------------------------------------------------
    def _startup(self) -> None:
        """Handshake after (re)opening the port."""

    def _shutdown(self) -> None:
        """Leave the device in a clean state before closing."""

    def _poll(self) -> list[Sample]:
        """Read once (waiting at most the port timeout) and return the new samples."""
        raise NotImplementedError

    @property
    def decoder(self):  # pragma: no cover - overridden
        raise NotImplementedError

    def _interrupted(self) -> bool:
        """True once :meth:`stop` asks a start-up or a read to give up (command loops of the
        subclasses check it), but not while :meth:`close` shuts the device down."""
        return self._stop.is_set() and not self._closing

    # -- lifecycle
    # ----------------------------------------------------------------------------------
    def open(self) -> Session:
        """Open the port and run the start-up; with ``reconnect``, a port not there yet, or a device
        that drops out during start-up, is waited for (``reconnect_timeout_s``) like one lost later.
        :meth:`stop` before or during ``open()`` makes it return promptly with the port closed
        (:meth:`samples` then yields nothing); after :meth:`close` the session can be opened
        again."""
        if self._closed:
            self._stop.clear()
            self._closed = False
        if self._stop.is_set():
            return self
        try:
            self.link.open()
            self._startup()
        except PortBusyError:
            self.link.close()
            raise
        except (OSError, serial.SerialException, DeviceError) as e:
            if self._stop.is_set():  # stop() during the start-up
                self.link.close()
                return self
            if not self.reconnect:
                self.link.close()
                raise
            self._recover(e, count=False)
        except BaseException:
            self.link.close()
            raise
        self._last_record = time.monotonic()
        return self

    def close(self) -> None:
        """Stop the device cleanly (best effort) and close the port (idempotent)."""
        self._stop.set()
        self._closed = True
        if self.link.port is not None:
            self._closing = True
            try:
                self._shutdown()
            except (OSError, serial.SerialException, DeviceError):
                pass
            finally:
                self._closing = False
        self.link.close()

    def stop(self) -> None:
        """Make :meth:`samples` return soon (safe from another thread or a signal handler)."""
        self._stop.set()

    def __enter__(self) -> Session:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- samples -----------------------------------------------------------------------------------
    def samples(
        self, duration_s: float | None = None, max_samples: int | None = None
    ) -> Iterator[Sample]:
        """Yield samples until :meth:`stop`/:meth:`close`, ``duration_s`` seconds or
        ``max_samples``."""
        end = None if duration_s is None else time.monotonic() + duration_s
        n = 0
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            try:
                if self.link.port is None:
                    raise serial.SerialException("port closed")
                batch = self._poll()
                if batch:
                    self._last_record = time.monotonic()
                elif time.monotonic() - self._last_record > self.stall_timeout_s:
                    raise DeviceError(f"{self.device}: no data for {self.stall_timeout_s} s")
            except (OSError, serial.SerialException, DeviceError) as e:
                if self._stop.is_set():
                    return
                if not self.reconnect:
                    raise
                try:
                    self._recover(e)
                except DeviceError:
                    if self._stop.is_set():
                        return
                    raise
                continue
            for s in batch:
                yield s
                self.samples_out += 1
                n += 1
                if max_samples is not None and n >= max_samples:
                    return

    def __iter__(self) -> Iterator[Sample]:
        return self.samples()

    def _recover(self, error: BaseException, count: bool = True) -> None:
        """Reopen and start up again until ``reconnect_timeout_s`` passes (raises DeviceError) or
        :meth:`stop` (returns, the port closed). ``count``: a reconnect, not the first open."""
        deadline = time.monotonic() + self.reconnect_timeout_s
        while not self._stop.is_set():
            try:
                self.link.reopen(max(0.1, deadline - time.monotonic()), stop=self._stop)
                self.decoder.reset()
                self._startup()
                self.reconnects += count
                self._last_record = time.monotonic()
                return
            except PortBusyError:
                self.link.close()
                raise
            except (OSError, serial.SerialException, DeviceError) as e:
                if self._stop.is_set():
                    self.link.close()
                    return
                if time.monotonic() > deadline:
                    opened = self.link.port is not None
                    self.link.close()
                    within, url = f"within {self.reconnect_timeout_s} s", self.link.url
                    if count:
                        msg = f"{self.device}: lost and not back {within} ({error})"
                    elif not opened:  # never there (a wrong path, a device not plugged in)
                        msg = f"{self.device}: could not open {url} {within} ({e})"
                    else:
                        msg = f"{self.device}: {url} opened but did not start {within} ({e})"
                    raise DeviceError(msg) from e
                self._stop.wait(0.1)
        self.link.close()

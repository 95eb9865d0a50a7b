"""Serial transport shared by the sessions: ``serial.serial_for_url`` with reconnection."""

from __future__ import annotations

import errno
import functools
import threading
import time
from collections.abc import Callable
from typing import NamedTuple, TypeVar

import serial

try:  # termios errors (not OSError) come from tcflush/tcsetattr on a vanished port
    from termios import error as _termios_error
except ImportError:  # pragma: no cover - Windows

    class _termios_error(Exception):  # type: ignore[no-redef]
        pass


__all__ = ["DeviceError", "PortBusyError", "Sample", "SerialLink"]


class DeviceError(RuntimeError):
    """A device did not answer as its protocol requires (after the retries)."""


class PortBusyError(DeviceError):
    """The port is held by another program (a second recorder): it is locked, not waited for."""


class Sample(NamedTuple):
    """One record from a session.

    Attributes:
        t: host receive time, seconds since the Unix epoch (``time.time()`` when the bytes that
            completed the record were read).
        device: ``"ild1700"``, ``"polaris"`` or ``"robot"``.
        frame: the device's frame counter (tracker frame number, robot line counter), or the
            session's running count for a device without one (ILD1700).
        record: the decoded record.
    """

    t: float
    device: str
    frame: int | None
    record: object


F = TypeVar("F", bound=Callable)


def _port_errors(fn: F) -> F:
    """Report every way a vanished port fails as :class:`serial.SerialException`."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (_termios_error, OSError) as e:
            raise serial.SerialException(f"{fn.__name__}: {e}") from e

    return wrapper  # type: ignore[return-value]


class SerialLink:
    """A serial port opened by URL (``/dev/ttyUSB0``, a pty path, ``loop://``) that can be reopened.

    Reads return what is available (waiting at most ``timeout_s`` for the first byte); an unplugged
    device raises :class:`serial.SerialException` from :meth:`read`/:meth:`write`, and
    :meth:`reopen` waits for it to come back. The port is opened for exclusive use (pySerial's
    ``exclusive=True``: an ``flock`` on POSIX, released on :meth:`close`), so a second program
    opening it gets :class:`PortBusyError` instead of half of the bytes.
    """

    def __init__(self, url: str, baudrate: int, timeout_s: float = 0.05) -> None:
        self.url = url
        self.baudrate = baudrate
        self.timeout_s = timeout_s
        self.port: serial.SerialBase | None = None
        self.reconnects = 0

    @_port_errors
    def open(self) -> None:
        try:
            self.port = serial.serial_for_url(
                self.url,
                baudrate=self.baudrate,
                timeout=self.timeout_s,
                write_timeout=2.0,
                exclusive=True,
            )
        except serial.SerialException as e:
            if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK):  # the flock is held elsewhere
                raise PortBusyError(
                    f"{self.url} is in use by another program (a second jaxcal record?); "
                    "close that first"
                ) from None
            raise

    def close(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except (OSError, serial.SerialException):
                pass
            self.port = None

    def reopen(self, timeout_s: float, stop: threading.Event | None = None) -> None:
        """Close, then try to open again until ``timeout_s`` passes or ``stop`` is set (raises the
        last error)."""
        self.close()
        self.reconnects += 1
        deadline = time.monotonic() + timeout_s
        delay = 0.05
        while True:
            try:
                self.open()  # PortBusyError (another program has it) is not waited for
                return
            except (OSError, serial.SerialException):
                if time.monotonic() + delay > deadline or (stop is not None and stop.is_set()):
                    raise
                if stop is not None:
                    stop.wait(delay)
                else:
                    time.sleep(delay)
                delay = min(delay * 2, 0.5)

    @_port_errors
    def set_baudrate(self, baudrate: int) -> None:
        self.baudrate = baudrate
        if self.port is not None:
            self.port.baudrate = baudrate

    @_port_errors
    def read(self) -> bytes:
        assert self.port is not None
        data = self.port.read(1)
        if data:
            n = self.port.in_waiting
            if n:
                data += self.port.read(n)
        return data

    @_port_errors
    def write(self, data: bytes) -> None:
        assert self.port is not None
        self.port.write(data)
        self.port.flush()

    @_port_errors
    def send_break(self, duration_s: float = 0.25) -> None:
        assert self.port is not None
        self.port.send_break(duration_s)

    @_port_errors
    def reset_input(self) -> None:
        """Discard what the OS has buffered (no waiting)."""
        assert self.port is not None
        self.port.reset_input_buffer()

    @_port_errors
    def flush_input(self, quiet_s: float = 0.0, max_s: float = 1.0) -> int:
        """Discard stale input; with ``quiet_s``, until the line has been silent that long. Returns
        the number of bytes discarded (as far as they were read)."""
        assert self.port is not None
        self.port.reset_input_buffer()
        n = 0
        if quiet_s > 0:
            end = time.monotonic() + max_s
            last = time.monotonic()
            while time.monotonic() < end and time.monotonic() - last < quiet_s:
                chunk = self.read()
                if chunk:
                    n += len(chunk)
                    last = time.monotonic()
        return n

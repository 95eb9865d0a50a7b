"""Crash-safe, append-only recording of device samples as JSON lines."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from typing import Any

from ._transport import Sample

__all__ = ["Recorder", "read_recording"]


def _last_complete_line(path: str) -> tuple[int, bytes]:
    """(byte size up to and including the last newline, the last non-empty complete line)."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        pos, tail = size, b""
        while pos > 0:
            step = min(4096, pos)
            pos -= step
            f.seek(pos)
            tail = f.read(step) + tail
            end = tail.rfind(b"\n")
            if end >= 0 and b"\n" in tail[:end].rstrip(b"\n"):  # a whole line before blank ones
                break
    end = tail.rfind(b"\n")
    if end < 0:
        return 0, b""
    body = tail[:end].rstrip(b"\n")  # empty lines at the end (an editor, `echo >>`) are skipped
    return size - len(tail) + end + 1, body[body.rfind(b"\n") + 1 :]


def _fsync(fd: int) -> None:
    try:
        os.fsync(fd)
    except OSError as e:
        if e.errno != errno.EINVAL:  # EINVAL: a file that cannot be synced (a pipe, /dev/null)
            raise


class Recorder:
    """Append samples to ``path``, one JSON object per line, syncing to disk in batches.

    Each line is ``{"n": index, "t": host receive time (s, Unix epoch), "device": name,
    "frame": device frame counter or null, "data": record}``. :meth:`write` only queues a line; a
    background thread writes the queued lines and ``fsync``-s them every ``sync_interval_s / 2``
    seconds (so a slow disk never stalls the reader), and :meth:`close` the rest; a killed process
    loses at most the batch not yet synced. Reopening an existing file resumes it: a torn last line
    (a kill during a write) is cut off, empty lines at the end are skipped and numbering continues.

    Args:
        path: the ``.jsonl`` file, created if missing.
        sync_interval_s: longest time a written sample waits before it is on disk.
        on_sync: optional callback ``(n_synced)`` after every sync (used for progress displays).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        sync_interval_s: float = 0.5,
        on_sync: Callable[[int], None] | None = None,
    ) -> None:
        self.path = os.fspath(path)
        self.sync_interval_s = float(sync_interval_s)
        self._on_sync = on_sync
        self._lock = threading.Lock()  # the pending batch (short: write() never waits on the disk)
        # One sync at a time: two concurrent syncs (the background thread and a caller's sync())
        # could each take a batch and write the later one first, reordering the file.
        self._sync_lock = threading.Lock()
        self._pending: list[bytes] = []
        self._error: BaseException | None = None  # why writing failed; nothing is written after
        self._reported = False  # the failure was raised to the caller
        self._n = 0
        if os.path.exists(self.path):
            keep, last = _last_complete_line(self.path)
            if keep != os.path.getsize(self.path):
                os.truncate(self.path, keep)  # drop a torn tail so the next line starts clean
            try:
                self._n = int(json.loads(last)["n"]) + 1 if last else 0
            except (ValueError, KeyError, TypeError):
                self._n = sum(1 for _ in open(self.path, "rb"))
        self.n_synced = self._n
        created = not os.path.exists(self.path)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        if created:  # make the new directory entry durable too
            dfd = os.open(os.path.dirname(os.path.abspath(self.path)), os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._sync_loop, name="jaxcal-recorder", daemon=True)
        self._thread.start()

    @property
    def n_written(self) -> int:
        """Samples accepted so far (synced or pending), including those of a resumed file."""
        return self._n

    def write(
        self,
        sample: Any = None,
        *,
        data: Any = None,
        t: float | None = None,
        device: str | None = None,
        frame: int | None = None,
    ) -> None:
        """Queue one sample.

        ``sample`` is a session :class:`~jaxcal.devices.Sample` (its time, device, frame and record
        are used), a plain mapping such as ``{"x": 1}`` (recorded as the line's ``data``), or a
        record with ``to_json``; alternatively pass ``data`` by keyword. ``t`` (host time, s; now by
        default), ``device`` and ``frame`` fill the line's other fields.

        Raises:
            TypeError: ``sample`` is none of these, both ``sample`` and ``data`` are given, or the
                data cannot be written as JSON.
        """
        if self._error is not None:
            raise self._failure() from self._error
        if self._closed.is_set():
            raise ValueError("recorder is closed")
        if sample is not None:
            if data is not None:
                raise TypeError(
                    "Recorder.write: give the sample positionally or data=..., not both"
                )
            if isinstance(sample, Sample) or all(
                hasattr(sample, a) for a in ("t", "device", "frame", "record")
            ):
                t = sample.t if t is None else t
                device = sample.device if device is None else device
                frame = sample.frame if frame is None else frame
                data = sample.record
            elif isinstance(sample, Mapping) or hasattr(sample, "to_json"):
                data = sample
            else:
                raise TypeError(
                    f"Recorder.write: expected a Sample, a mapping (dict) or a record "
                    f"with to_json(), "
                    f"got {type(sample).__name__}"
                )
        if hasattr(data, "to_json"):
            data = data.to_json()
        if isinstance(data, Mapping) and not isinstance(data, dict):
            data = dict(data)
        try:
            payload = json.dumps(data, separators=(",", ":"))
        except (TypeError, ValueError) as exc:
            raise TypeError(f"Recorder.write: data cannot be written as JSON ({exc})") from None
        with self._lock:
            obj = {
                "n": self._n,
                "t": time.time() if t is None else t,
                "device": device,
                "frame": frame,
            }
            line = json.dumps(obj, separators=(",", ":"))[:-1] + ',"data":' + payload + "}\n"
            self._pending.append(line.encode())
            self._n += 1

    def _failure(self, report: bool = True) -> OSError:
        """What write(), sync() and close() raise once writing failed: the file and the cause."""
        e = self._error
        cause = (e.strerror if isinstance(e, OSError) else None) or str(e) or type(e).__name__
        self._reported |= report
        return OSError(f"recorder for {self.path} failed: {cause}")

    def sync(self) -> None:
        """Write the pending batch and fsync it now.

        Raises:
            OSError: writing failed (a full disk), now or before; the message names the cause.
                What reached the file is fsynced and stays readable; nothing is written after.
        """
        self._sync(report=True)

    def _sync(self, report: bool) -> None:
        with self._sync_lock:
            if self._error is not None:
                raise self._failure(report) from self._error
            with self._lock:
                batch, self._pending = self._pending, []
                n = self._n
            if batch:
                data = b"".join(batch)
                try:
                    while data:  # os.write may write less than asked
                        data = data[os.write(self._fd, data) :]
                    _fsync(self._fd)
                except OSError as e:
                    # No more writes: a later line would be glued to the torn one left behind.
                    self._error = e
                    with contextlib.suppress(OSError):
                        os.fsync(self._fd)  # keep what did reach the file
                    raise self._failure(report) from e
            self.n_synced = n
        if self._on_sync is not None and batch:
            self._on_sync(n)

    def _sync_loop(self) -> None:
        while not self._closed.wait(self.sync_interval_s / 2):
            try:
                self._sync(report=False)
            except BaseException as e:  # surfaced by the next write(), sync() or close()
                if self._error is None:
                    self._error = e
                return

    def close(self) -> None:
        """Sync everything and close the file (idempotent). Raises OSError like :meth:`sync` if
        writing failed and no earlier call reported it."""
        if self._closed.is_set():
            return
        self._closed.set()
        self._thread.join()
        try:
            if self._error is None:
                self.sync()
            elif not self._reported:
                raise self._failure() from self._error
        finally:
            os.close(self._fd)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_recording(path: str | os.PathLike, *, device: str | None = None) -> list[dict]:
    """All complete records of a recording, in order, optionally of one device.

    A torn last line (the process was killed while writing it) is skipped; a corrupt line elsewhere
    raises ``ValueError`` naming the file and line, since it means the file was damaged otherwise.
    """
    return list(_iter_recording(os.fspath(path), device))


def _iter_recording(path: str, device: str | None) -> Iterator[dict]:
    with open(path, "rb") as f:
        lines = f.read().split(b"\n")
    last = len(lines) - 1  # after the final newline: b"" or a torn line
    for i, line in enumerate(lines):
        if not line:
            continue
        try:
            obj = json.loads(line)
        except ValueError:
            if i == last:
                return
            raise ValueError(f"{path}:{i + 1}: not a JSON line") from None
        if device is None or obj.get("device") == device:
            yield obj

"""Run sessions into a recorder: one thread per device, stop on request or after a duration."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence

from ._recorder import Recorder
from ._session import Session

__all__ = ["record"]


def record(
    sessions: Sequence[Session],
    recorder: Recorder,
    *,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    on_progress: Callable[[dict[str, int]], None] | None = None,
    progress_interval_s: float = 0.5,
) -> dict[str, int]:
    """Record open sessions into ``recorder`` until ``duration_s`` passes or ``stop`` is set.

    Each session runs in its own thread, so a slow or reconnecting device never holds up another.
    ``on_progress`` gets the sample counts per device every ``progress_interval_s``. Returns the
    counts. A session that fails for good ends its thread; its error is re-raised at the end.
    """
    stop = stop or threading.Event()
    counts = {s.device: 0 for s in sessions}
    errors: list[BaseException] = []

    def run(sess: Session) -> None:
        try:
            for sample in sess.samples():
                recorder.write(sample)
                counts[sess.device] += 1
                if stop.is_set():
                    break
        except BaseException as e:  # surfaced below, after the other devices stop
            errors.append(e)
            stop.set()

    threads = [
        threading.Thread(target=run, args=(s,), name=f"record-{s.device}", daemon=True)
        for s in sessions
    ]
    for th in threads:
        th.start()
    end = None if duration_s is None else time.monotonic() + duration_s
    try:
        while not stop.is_set() and (end is None or time.monotonic() < end):
            stop.wait(
                min(progress_interval_s, max(0.0, end - time.monotonic()))
                if end
                else progress_interval_s
            )
            if on_progress is not None:
                on_progress(dict(counts))
    finally:
        stop.set()
        for s in sessions:
            s.stop()
        for th in threads:
            th.join(timeout=10.0)
    if errors:
        raise errors[0]
    return counts

"""Recorder: round trip, periodic sync, resume after a torn line, and SIGKILL of a live
recording."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from jaxcal.devices import ILD1700Reading, Recorder, read_recording


def test_round_trip_exact(tmp_path) -> None:
    path = tmp_path / "r.jsonl"
    with Recorder(path) as rec:
        rec.write(data=ILD1700Reading(100, 1.25, None), t=12.5, device="ild1700", frame=None)
        rec.write(data={"a": [1, 2]}, t=13.0, device="robot", frame=7)
    rows = read_recording(path)
    assert rows == [
        {
            "n": 0,
            "t": 12.5,
            "device": "ild1700",
            "frame": None,
            "data": {"raw": 100, "distance_mm": 1.25, "error": None},
        },
        {"n": 1, "t": 13.0, "device": "robot", "frame": 7, "data": {"a": [1, 2]}},
    ]
    assert read_recording(path, device="robot") == rows[1:]


def test_synced_within_interval_without_close(tmp_path) -> None:
    path = tmp_path / "r.jsonl"
    rec = Recorder(path, sync_interval_s=0.2)
    try:
        rec.write(data={"i": 1}, t=1.0)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and rec.n_synced < 1:
            time.sleep(0.02)
        assert rec.n_synced == 1  # without close() or more writes: the timer synced it
        assert json.loads(path.read_bytes())["data"] == {"i": 1}
    finally:
        rec.close()


def test_resume_cuts_torn_line(tmp_path) -> None:
    path = tmp_path / "r.jsonl"
    with Recorder(path) as rec:
        for i in range(3):
            rec.write(data={"i": i}, t=float(i))
    with open(path, "ab") as f:
        f.write(b'{"n":3,"t":3.0,"dev')  # a kill in the middle of a write
    assert [r["n"] for r in read_recording(path)] == [0, 1, 2]  # readers skip the torn line
    with Recorder(path) as rec:
        assert rec.n_written == 3
        rec.write(data={"i": 3}, t=3.0)
    assert [(r["n"], r["data"]["i"]) for r in read_recording(path)] == [(i, i) for i in range(4)]


@pytest.mark.parametrize("tail", [b"\n", b"\n\n\n", b"\n" * 5000 + b'{"n":3,"t'])
def test_resume_after_empty_lines_numbers_on(tmp_path, tail: bytes) -> None:
    path = tmp_path / "r.jsonl"
    with Recorder(path) as rec:
        for i in range(3):
            rec.write(data={"i": i}, t=float(i))
    with open(path, "ab") as f:
        f.write(tail)  # an editor or `echo >>` added newlines (and maybe a kill tore a line)
    with Recorder(path) as rec:
        assert rec.n_written == 3
        rec.write(data={"i": 3}, t=3.0)
    assert [r["n"] for r in read_recording(path)] == [0, 1, 2, 3]


def test_corrupt_middle_line_is_an_error(tmp_path) -> None:
    path = tmp_path / "r.jsonl"
    path.write_bytes(b'{"n":0}\nnot json\n{"n":2}\n')
    with pytest.raises(ValueError, match=r"r.jsonl:2"):
        read_recording(path)


WRITER = textwrap.dedent(
    """
    import sys, time
    from jaxcal.devices import Recorder
    def report(n):
        print(n, flush=True)
    rec = Recorder(sys.argv[1], sync_interval_s=0.1, on_sync=report)
    i = 0
    while True:
        rec.write(data={"i": i, "pad": "x" * (i % 50)}, t=float(i), device="sim", frame=i)
        i += 1
        if i % 50 == 0:
            time.sleep(0.002)
    """
)


def test_sigkill_loses_nothing_synced(tmp_path) -> None:
    path = tmp_path / "killed.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True
    )
    synced = 0
    try:
        deadline = time.monotonic() + 30.0
        reports = 0
        while time.monotonic() < deadline and reports < 5:
            line = proc.stdout.readline()
            if not line:
                break
            synced, reports = int(line), reports + 1
        assert reports == 5, "the recording subprocess did not report syncs"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=10)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    rows = read_recording(path)  # every complete line parses; a torn last one is skipped
    assert len(rows) >= synced > 0
    assert [r["n"] for r in rows] == list(range(len(rows)))
    assert all(
        r["data"] == {"i": r["n"], "pad": "x" * (r["n"] % 50)} and r["frame"] == r["n"]
        for r in rows
    )


def test_write_accepts_a_plain_mapping_and_rejects_other_types(tmp_path) -> None:
    from collections import OrderedDict

    from jaxcal.devices import Sample

    path = tmp_path / "m.jsonl"
    with Recorder(path) as rec:
        rec.write({"x": 1})
        rec.write(OrderedDict(y=[1.5, 2.5]), t=4.0, device="robot", frame=3)
        rec.write(Sample(5.0, "ild1700", 9, {"raw": 7}))
        rec.write(Sample(5.0, "ild1700", 9, {"raw": 8}), t=6.0)  # keyword overrides the sample's
        for bad in (3.5, "x=1", [1, 2], object()):
            with pytest.raises(TypeError, match="Recorder.write: expected a Sample, a mapping"):
                rec.write(bad)
        with pytest.raises(TypeError, match="not both"):
            rec.write({"x": 1}, data={"x": 2})
        with pytest.raises(TypeError, match="cannot be written as JSON"):
            rec.write({"x": object()})
        assert rec.n_written == 4
    got = read_recording(path)
    assert [g["data"] for g in got] == [{"x": 1}, {"y": [1.5, 2.5]}, {"raw": 7}, {"raw": 8}]
    assert [g["n"] for g in got] == [0, 1, 2, 3]
    assert got[1]["t"] == 4.0 and got[1]["device"] == "robot" and got[1]["frame"] == 3
    assert got[2]["t"] == 5.0 and got[2]["device"] == "ild1700" and got[2]["frame"] == 9
    assert got[3]["t"] == 6.0 and abs(got[0]["t"] - time.time()) < 60


def test_concurrent_syncs_keep_the_order(tmp_path, monkeypatch) -> None:
    """A caller's sync() beside the background one (slow disk writes): lines stay in order, none
    lost."""
    import random
    import threading

    from jaxcal.devices import _recorder

    class SlowOS:
        def __getattr__(self, name):
            return getattr(os, name)

        def write(self, fd, data):
            time.sleep(random.random() * 0.002)  # the disk is slow; other threads run meanwhile
            return os.write(fd, data)

    monkeypatch.setattr(_recorder, "os", SlowOS())
    for k in range(5):
        path = tmp_path / f"r{k}.jsonl"
        rec = Recorder(path, sync_interval_s=0.002)
        done = threading.Event()

        def writer(rec=rec, done=done):
            for i in range(2000):
                rec.write({"i": i})
                if i % 50 == 0:
                    time.sleep(0.0005)
            done.set()

        th = threading.Thread(target=writer)
        th.start()
        while not done.is_set():
            rec.sync()
        th.join()
        rec.close()
        assert [row["n"] for row in read_recording(path)] == list(range(2000))


class FullDisk:
    """``os`` for the recorder with room for ``room`` more bytes (then ENOSPC, like a full disk);
    counts fsyncs."""

    def __init__(self, room: int) -> None:
        self.room, self.fsyncs = room, 0

    def __getattr__(self, name):
        return getattr(os, name)

    def write(self, fd, data):
        if self.room <= 0:
            raise OSError(28, os.strerror(28))
        n = os.write(fd, bytes(data[: self.room]))
        self.room -= n
        return n

    def fsync(self, fd):
        self.fsyncs += 1
        return os.fsync(fd)


def test_full_disk_names_the_cause_and_keeps_what_was_written(tmp_path, monkeypatch) -> None:
    from jaxcal.devices import _recorder

    path = tmp_path / "full.jsonl"
    disk = FullDisk(room=10**9)
    monkeypatch.setattr(_recorder, "os", disk)
    rec = Recorder(path, sync_interval_s=3600.0)  # only the explicit syncs below
    for i in range(10):
        rec.write(data={"i": i}, t=float(i))
    rec.sync()
    for i in range(10, 20):
        rec.write(data={"i": i}, t=float(i))
    disk.room = sum(len(line) for line in rec._pending[:5]) + 7  # five more lines, a torn one
    fsyncs = disk.fsyncs
    with pytest.raises(OSError, match=r"recorder for .*full.jsonl failed: No space left on device"):
        rec.sync()
    assert disk.fsyncs > fsyncs  # what did reach the file was synced
    disk.room = 10**9  # room again: still nothing is written (no line glued to the torn one)
    with pytest.raises(OSError, match="No space left on device"):
        rec.write(data={"i": 20}, t=20.0)
    rec.close()  # the failure was reported already
    rows = read_recording(path)  # all received up to the full disk, the torn line skipped
    assert [r["data"]["i"] for r in rows] == list(range(15))
    with Recorder(path) as again:  # resuming cuts the torn line and numbers on
        assert again.n_written == 15


def test_failure_in_the_background_is_raised_by_close(tmp_path, monkeypatch) -> None:
    from jaxcal.devices import _recorder

    monkeypatch.setattr(_recorder, "os", FullDisk(room=0))
    rec = Recorder(tmp_path / "r.jsonl", sync_interval_s=0.02)
    rec.write(data={"i": 0})
    deadline = time.monotonic() + 5.0
    while rec._error is None and time.monotonic() < deadline:  # the background sync fails
        time.sleep(0.01)
    with pytest.raises(OSError, match="No space left on device"):
        rec.close()  # not silently: nothing else reported it


def test_out_to_a_file_that_cannot_be_synced(tmp_path) -> None:
    with Recorder(os.devnull) as rec:  # fsync gives EINVAL: nothing to sync, not a failure
        rec.write(data={"i": 0})
        rec.sync()

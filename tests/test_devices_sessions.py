"""End-to-end sessions over pseudo-terminals served by the simulators: stale bytes at start-up,
split frames, noise, damaged checksums, stalls, a pulled cable and the reconnect. Received records
are checked against the intact frames the simulator logged (nothing invented, nothing corrupted let
through, nothing lost while connected)."""

from __future__ import annotations

import os
import threading
import time
import tty

import numpy as np
import pytest

from jaxcal.devices import (
    ILD1700,
    DeviceError,
    NDIError,
    PolarisTracker,
    PortBusyError,
    RobotPoseStream,
    SerialLink,
    encode_robot_pose,
)
from jaxcal.devices.sim import Faults, ILD1700Simulator, PolarisSimulator, RobotSimulator

FAULTS = dict(split=0.1, garbage=0.1, corrupt=0.1, stall=0.005, stall_s=0.2)


def contiguous_runs(received: list, logged: list) -> bool:
    """True if ``received`` is one contiguous slice of ``logged``."""
    n = len(received)
    if n == 0:
        return True
    return any(
        logged[i : i + n] == received
        for i in range(len(logged) - n + 1)
        if logged[i] == received[0]
    )


def report(name: str, sim, received: int, dropped: int) -> None:
    s = sim.stats
    print(
        f"\n[{name}] frames sent {s.frames_sent}, corrupted by the simulator {s.frames_corrupted}, "
        f"received intact {received}, dropped as corrupt {dropped}, garbage bytes "
        f"{s.garbage_bytes}, "
        f"splits {s.splits}, stalls {s.stalls}, disconnects {s.disconnects}"
    )


def until_reconnected(sess, after: int, timeout_s: float = 10.0) -> list:
    """Samples until ``after`` of them arrived after the (first) reconnect, or the timeout."""
    got, n = [], 0
    for s in sess.samples(duration_s=timeout_s):
        got.append(s)
        n += sess.reconnects > 0
        if n >= after:
            break
    return got


def parse_robot_line(line: bytes) -> tuple[int, int, tuple[float, ...]]:
    fields = line[1:].split(b"*")[0].split(b",")
    return int(fields[1]), int(fields[2]), tuple(float(v) for v in fields[3:])


def test_robot_stream_faults_and_reconnect() -> None:
    faults = Faults(**FAULTS, disconnect_after_s=1.2, reconnect_delay_s=0.3, seed=1)
    with RobotSimulator(faults, rate_hz=200.0) as sim:
        sim.keep_log = True
        time.sleep(0.2)  # the controller streams before anyone listens: stale lines in the pty
        with RobotPoseStream(sim.path, stall_timeout_s=1.0, reconnect_timeout_s=5.0) as sess:
            got = until_reconnected(sess, after=100)
            dec = sess.decoder
        assert sess.reconnects == 1 and sim.stats.disconnects == 1
    by_seq = {parse_robot_line(f)[0]: (conn, parse_robot_line(f)) for conn, f in sim.log}
    for s in got:
        assert s.frame in by_seq, "a record that the simulator never sent intact"
        assert (s.record.seq, s.record.time_ms, s.record.xyzabc) == by_seq[s.frame][1]
    # While connected nothing is lost: per connection, the seqs form one run of the intact frames.
    for conn in (1, 2):
        seqs = [s.frame for s in got if by_seq[s.frame][0] == conn]
        logged = [parse_robot_line(f)[0] for c, f in sim.log if c == conn]
        assert len(seqs) > 50 and contiguous_runs(seqs, logged)
    assert 0 < dec.checksum_errors <= sim.stats.frames_corrupted
    report("robot", sim, len(got), dec.checksum_errors)


def test_ild1700_faults_and_reconnect() -> None:
    faults = Faults(**FAULTS, disconnect_after_s=1.5, reconnect_delay_s=0.3, seed=2)
    with ILD1700Simulator(faults, rate_hz=1000.0, measuring_range_mm=100.0) as sim:
        sim.keep_log = True
        time.sleep(0.2)  # stale readings waiting in the pty
        with ILD1700(
            sim.path, None, stall_timeout_s=1.0, reconnect_timeout_s=5.0
        ) as sess:  # range from GET_INFO
            assert sess.info["measuring_range_mm"] == 100 and sess.info["serial_number"] == 1700123
            got = until_reconnected(sess, after=600)
        assert sess.reconnects == 1
    for conn in (1, 2):
        raws = [s.record.raw for s in got if s.t > 0 and _conn_of(s, got, sim) == conn]
        logged = [((f[0] & 0x7F) << 7) | f[1] for c, f in sim.log if c == conn]
        assert len(raws) > 100 and contiguous_runs(raws, logged)
    for s in got:
        r = s.record
        assert r.error is None and r.distance_mm == pytest.approx(
            (r.raw * 1.02 / 16368 - 0.01) * 100.0, abs=1e-12
        )
    assert [s.frame for s in got] == list(range(len(got)))
    lone_highs = sim.stats.frames_corrupted
    report("ild1700", sim, len(got), lone_highs)


def _conn_of(sample, got, sim) -> int:
    # Readings carry no counter; the reconnect splits them: before it, connection 1.
    idx = next(i for i, g in enumerate(got) if g is sample)
    return 1 if idx < _first_after_reconnect(got) else 2


def _first_after_reconnect(got) -> int:
    gaps = np.diff([s.t for s in got])
    return int(np.argmax(gaps)) + 1  # the pulled cable is the longest silence


@pytest.mark.parametrize("mode", ["bx", "tx"])
def test_polaris_startup_tracking_reconnect(tmp_path, mode: str) -> None:
    rom_a, rom_b = bytes(range(256)) * 3 + b"tail", b"short rom"
    (tmp_path / "marker.rom").write_bytes(rom_a)
    faults = Faults(**FAULTS, disconnect_after_s=1.2, reconnect_delay_s=0.3, seed=3)
    with PolarisSimulator(faults, occlusion_period_s=0.7, occlusion_s=0.1) as sim:
        sess = PolarisTracker(
            sim.path,
            tools=[tmp_path / "marker.rom", rom_b],
            mode=mode,
            break_wait_s=0.1,
            reply_timeout_s=0.5,
            reconnect_timeout_s=5.0,
        )
        with sess:
            assert sorted(sess.tools.values()) == ["marker.rom", "rom"]
            got = until_reconnected(sess, after=40)
        assert sess.reconnects == 1 and sim.stats.disconnects == 1
        # Start-up order, and the ROMs as the tracker received them (64-byte chunks, zero padded).
        cmds = sim.commands
        first = [c for c in dict.fromkeys(cmds) if c not in ("APIREV", "PHF")]  # recovery steps
        assert first[:9] == [
            "RESET",
            "COMM",
            "INIT",
            "PHRQ",
            "PVWR",
            "PHSR",
            "PINIT",
            "PENA",
            "TSTART",
        ]
        assert cmds[-1] == "TSTOP"
        pad = lambda b: b + b"\0" * (-len(b) % 64)  # noqa: E731
        assert sim.roms == {0: pad(rom_a), 1: pad(rom_b)}
        runs = len(sim.runs)
    assert runs == 2
    # Each sample belongs to the tracking run (TSTART) that began last before it arrived.
    run_of = [max(r for r, (t0, _) in enumerate(sim.runs) if t0 <= s.t) for s in got]
    assert run_of[0] == 0 and run_of[-1] == 1
    missing = ok = 0
    for s, run in zip(got, run_of, strict=False):
        truth = sim.frame_handles(s.frame, run=run)
        assert list(s.record.handles) == list(truth)
        for hid, h in s.record.handles.items():
            want = truth[hid]
            assert h.status == want.status and h.frame == s.frame
            if h.status == "missing":
                missing += 1
                continue
            ok += 1
            tol_t, tol_q = (1e-3, 1e-6) if mode == "bx" else (5.1e-3, 5.1e-5)
            np.testing.assert_allclose(h.translation, want.translation, atol=tol_t)
            np.testing.assert_allclose(h.quaternion, want.quaternion, atol=tol_q)
    for run in (0, 1):  # each frame once, in order
        frames = [s.frame for s, r in zip(got, run_of, strict=False) if r == run]
        assert len(frames) > 20 and all(np.diff(frames) > 0)
    assert len(got) > 60 and ok > 60 and missing > 0
    report(f"polaris {mode}", sim, len(got), sess.decoder.crc_errors)


def test_polaris_left_at_high_baud_and_error_replies() -> None:
    with PolarisSimulator() as sim:
        with PolarisTracker(sim.path, tools=[b"rom"], break_wait_s=0.0) as sess:
            assert len(list(sess.samples(max_samples=3))) == 3
            with pytest.raises(NDIError) as e:
                sess.command("NOSUCH ")
            assert e.value.code == 0x01
        assert sim.baud == 115200  # a crashed host would leave the tracker like this
        # A new session at 9600 is not understood until it resets the tracker by command at 115200.
        with PolarisTracker(sim.path, tools=[b"rom"], break_wait_s=0.0) as sess:
            assert len(list(sess.samples(max_samples=3))) == 3
        assert sim.commands.count("RESET") == 2


def test_device_that_never_returns() -> None:
    faults = Faults(disconnect_after_s=0.3, reconnect_delay_s=30.0)
    with RobotSimulator(faults) as sim:
        with RobotPoseStream(sim.path, reconnect_timeout_s=0.5) as sess:
            t0 = time.monotonic()
            with pytest.raises(DeviceError, match="not back"):
                for _ in sess.samples(duration_s=10.0):
                    pass
            assert time.monotonic() - t0 < 3.0


def test_loop_url() -> None:
    with RobotPoseStream("loop://", stall_timeout_s=5.0) as sess:
        for i in range(3):
            sess.link.write(encode_robot_pose(i, 10 * i, (1.0, 2.0, 3.0, 0.0, 90.0, 0.0)))
        got = list(sess.samples(max_samples=3, duration_s=5.0))
    assert [s.frame for s in got] == [0, 1, 2]
    np.testing.assert_allclose(
        got[0].record.T[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-12
    )  # Ry(90): z -> x


def test_ild1700_receive_only_cable_falls_back_to_listening() -> None:
    """A sensor whose RX is not wired streams but never answers: the session warns, listens
    (info None) and delivers the simulator's readings; without a measuring range it says why."""
    with ILD1700Simulator(rate_hz=1000.0, measuring_range_mm=50.0, ignore_commands=True) as sim:
        sim.keep_log = True
        sess = ILD1700(sim.path, 50.0, reply_timeout_s=0.2, retries=1, reconnect_timeout_s=2.0)
        t0 = time.monotonic()
        with pytest.warns(RuntimeWarning, match="listening only"):
            sess.open()
        try:
            assert time.monotonic() - t0 < 2.0  # one command's retries, not the reconnect timeout
            assert sess.info is None and sess.listen_only and sess.reconnects == 0
            got = list(sess.samples(max_samples=200, duration_s=5.0))
        finally:
            sess.close()
        assert len(got) == 200
        raws = [s.record.raw for s in got]
        logged = [((f[0] & 0x7F) << 7) | f[1] for _, f in sim.log]
        assert contiguous_runs(raws, logged)
        with pytest.raises(ValueError, match="pass measuring_range_mm"):
            ILD1700(sim.path, None, reply_timeout_s=0.2, retries=1).open()
    with ILD1700Simulator(rate_hz=1000.0) as sim:  # a wired sensor still answers: no fallback
        with ILD1700(sim.path, 50.0) as sess:
            assert sess.info["serial_number"] == 1700123 and not sess.listen_only


def test_port_is_locked_while_open_and_after_a_reconnect() -> None:
    """A second program on the same port is refused at once (not waited for like a missing port);
    the lock is released on close and taken again by a reconnect."""
    faults = Faults(disconnect_after_s=0.5, reconnect_delay_s=0.2)
    with RobotSimulator(faults) as sim:
        with RobotPoseStream(sim.path, reconnect_timeout_s=5.0) as sess:
            t0 = time.monotonic()
            with pytest.raises(PortBusyError, match="in use by another program"):
                RobotPoseStream(sim.path, reconnect_timeout_s=5.0).open()
            assert time.monotonic() - t0 < 1.0
            until_reconnected(sess, after=5)
            assert sess.reconnects == 1
            with pytest.raises(PortBusyError):
                SerialLink(sim.path, 115200).open()
        link = SerialLink(sim.path, 115200)
        link.open()  # closed: free again
        link.close()


def test_stop_ends_the_wait_for_a_missing_port(tmp_path) -> None:
    """stop() from another thread ends open()'s wait for a port that is not there promptly (not
    after reconnect_timeout_s); a port that never appears is 'could not open', not 'lost'."""
    sess = RobotPoseStream(str(tmp_path / "nothere"), reconnect_timeout_s=30.0)
    timer = threading.Timer(0.2, sess.stop)
    t0 = time.monotonic()
    timer.start()
    try:
        sess.open()
    finally:
        timer.cancel()
    assert time.monotonic() - t0 < 2.0
    assert sess.link.port is None and list(sess.samples()) == []
    sess.close()
    with pytest.raises(DeviceError, match="could not open .*nothere within 0.3 s") as e:
        RobotPoseStream(str(tmp_path / "nothere"), reconnect_timeout_s=0.3).open()
    assert "lost" not in str(e.value)


def test_stop_ends_a_start_up_handshake() -> None:
    """A tracker that never answers: stop() during the reset/handshake returns from open() at once
    instead of after the break wait, the reset at every baud rate and the reconnect timeout."""
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        sess = PolarisTracker(os.ttyname(slave), break_wait_s=3.0, reconnect_timeout_s=30.0)
        timer = threading.Timer(0.3, sess.stop)
        t0 = time.monotonic()
        timer.start()
        try:
            with sess:
                assert sess.link.port is None
        finally:
            timer.cancel()
        assert time.monotonic() - t0 < 2.0
    finally:
        os.close(master)
        os.close(slave)


def test_stop_before_open_and_reopen_after_close() -> None:
    with RobotSimulator(rate_hz=200.0) as sim:
        sess = RobotPoseStream(sim.path)
        sess.stop()  # e.g. Ctrl-C before the recorder got to open the port
        assert sess.open().link.port is None
        sess.close()
        with sess:  # closed sessions open afresh
            assert len(list(sess.samples(max_samples=3, duration_s=5.0))) == 3


def test_polaris_without_tools_yields_no_empty_frames() -> None:
    """No tool enabled: the replies carry no frame number and nothing to record. The session warns
    once, yields nothing, polls at about the camera's rate and does not take the silence for a
    stall (no reconnects)."""
    with PolarisSimulator() as sim:
        with PolarisTracker(sim.path, break_wait_s=0.0, stall_timeout_s=0.3) as sess:
            with pytest.warns(RuntimeWarning, match="no tool is enabled") as w:
                got = list(sess.samples(duration_s=1.0))
            assert got == [] and sess.reconnects == 0
            assert len([x for x in w if "no tool" in str(x.message)]) == 1
        polls = sim.commands.count("BX")
    assert 0 < polls < 40  # ~20 a second, not thousands

"""``jaxcal simulate`` / ``jaxcal record`` as functions and as ``python -m jaxcal.devices``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from jaxcal.devices import read_recording
from jaxcal.devices._cli import record_command, simulate_command


def test_help_and_usage_errors(capsys) -> None:
    assert simulate_command(["--help"]) == 0
    assert "jaxcal simulate" in capsys.readouterr().out
    assert record_command(["--help"]) == 0
    assert "jaxcal record" in capsys.readouterr().out
    assert record_command(["--device", "laser"]) == 2
    assert simulate_command(["toaster"]) == 2


def test_bad_option_values_are_one_line_usage_errors(tmp_path, capsys) -> None:
    where = ["--port", str(tmp_path / "nothere"), "--out", str(tmp_path / "o.jsonl")]
    for bad, message in [
        (["--device", "polaris", "--baud", "12345"], "baudrate must be one of"),
        (["--device", "robot", "--convention", "zyx"], "unknown convention 'zyx'"),
    ]:
        assert record_command([*bad, *where]) == 2
        err = capsys.readouterr().err
        assert err.startswith("jaxcal record: error: ") and message in err
        assert err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "o.jsonl").exists()


def start_simulator(device: str, *extra: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "jaxcal.devices", "simulate", device, "--duration", "20", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    path = proc.stdout.readline().strip()
    assert path, proc.stderr.read()
    return proc, path


def stop_simulator(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGTERM)
    try:
        assert proc.wait(timeout=10) == 0
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()
        proc.stderr.close()


def test_simulate_then_record(tmp_path, capsys) -> None:
    proc, path = start_simulator("robot", "--garbage", "0.05", "--corrupt", "0.05", "--rate", "200")
    try:
        assert os.path.islink(path)
        out = tmp_path / "robot.jsonl"
        assert (
            record_command(
                ["--device", "robot", "--port", path, "--out", str(out), "--duration", "1.2"]
            )
            == 0
        )
        err = capsys.readouterr().err
        assert "samples" in err and "/s" in err and "bad checksums" in err
        rows = read_recording(out)
        assert len(rows) > 100 and all(r["device"] == "robot" for r in rows)
        seqs = [r["frame"] for r in rows]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    finally:
        stop_simulator(proc)
    assert not os.path.lexists(path)  # the simulator cleaned up on SIGTERM


def test_record_polaris_by_module(tmp_path) -> None:
    proc, path = start_simulator("polaris")
    try:
        rom = tmp_path / "tool.rom"
        rom.write_bytes(b"\x01" * 100)
        out = tmp_path / "cam.jsonl"
        rc = subprocess.run(
            [
                sys.executable,
                "-m",
                "jaxcal.devices",
                "record",
                "--device",
                "polaris",
                "--port",
                path,
                "--out",
                str(out),
                "--duration",
                "1.0",
                "--tool",
                str(rom),
                "--no-break",
                "--quiet",
            ],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert rc.returncode == 0, rc.stderr
        rows = read_recording(out)
        assert len(rows) > 20 and all(
            r["data"]["handles"]["0A"]["status"] in ("ok", "missing") for r in rows
        )
    finally:
        stop_simulator(proc)


def test_record_reports_unreachable_port(tmp_path, capsys) -> None:
    t0 = time.monotonic()
    rc = record_command(
        [
            "--device",
            "ild1700",
            "--port",
            str(tmp_path / "nope"),
            "--out",
            str(tmp_path / "x.jsonl"),
            "--duration",
            "1",
            "--quiet",
            "--reconnect-timeout",
            "0.5",
        ]
    )
    assert rc == 1 and "jaxcal record" in capsys.readouterr().err
    assert time.monotonic() - t0 < 5


def test_record_stops_cleanly_on_sigterm(tmp_path) -> None:
    proc, path = start_simulator("ild1700", "--rate", "500")
    out = tmp_path / "laser.jsonl"
    rec = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "jaxcal.devices",
            "record",
            "--device",
            "ild1700",
            "--port",
            path,
            "--out",
            str(out),
            "--sample-rate",
            "500",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 2000):
            time.sleep(0.05)
        rec.send_signal(signal.SIGTERM)
        assert rec.wait(timeout=10) == 0
        err = rec.stderr.read()
        assert "recorded" in err
    finally:
        rec.kill()
        rec.wait()
        rec.stdout.close()
        rec.stderr.close()
        stop_simulator(proc)
    rows = read_recording(out)
    n = int(err.split("recorded ")[1].split()[0])
    assert len(rows) == n > 20  # everything counted was synced on the way out
    assert all(r["data"]["error"] is None and 0 <= r["data"]["distance_mm"] <= 50.5 for r in rows)


def test_collect_command(tmp_path, capsys) -> None:
    from jaxcal.devices import Recorder
    from jaxcal.devices._cli import collect_command

    assert collect_command(["--help"]) == 0
    rec_path = tmp_path / "cell.jsonl"
    # A robot standing still, then moving, and a tracker seeing a marker 100 mm in front of it.
    with Recorder(rec_path) as rec:
        for i in range(100):
            x = 500.0 if i < 50 else 500.0 + (i - 50)
            rec.write(
                data={"seq": i, "time_ms": 10 * i, "xyzabc": [x, 0.0, 300.0, 0.0, 0.0, 180.0]},
                t=100.0 + 0.01 * i,
                device="robot",
                frame=i,
            )
        for k in range(30):
            h = {
                "status": "ok",
                "quaternion": [1.0, 0.0, 0.0, 0.0],
                "translation": [0.0, 0.0, -1000.0 - k],
                "rms": 0.1,
                "port_status": 0x31,
                "frame": k,
            }
            rec.write(
                data={"frame": k, "system_status": 0, "handles": {"0A": h}},
                t=100.0 + 0.033 * k,
                device="polaris",
                frame=k,
            )
    robot, cam = tmp_path / "robot.csv", tmp_path / "cam.json"
    assert (
        collect_command(
            [
                "hand-eye",
                str(rec_path),
                "--robot",
                str(robot),
                "--tracker",
                str(cam),
                "--stations",
                "--min-station",
                "0.2",
            ]
        )
        == 0
    )
    assert "wrote 1 pose pairs" in capsys.readouterr().err
    rows = np.loadtxt(robot, delimiter=",", skiprows=1, ndmin=2)
    np.testing.assert_allclose(rows[0, 1:4], [500.0, 0.0, 300.0])
    obj = json.loads(cam.read_text())
    # The robot stands still from t=100.00 to 100.50 (samples 0..50), less 0.05 s settling at each
    # end.
    inside = [k for k in range(30) if 100.05 <= 100.0 + 0.033 * k <= 100.45]
    expected_z = np.mean([-1000.0 - k for k in inside])
    assert len(inside) == 12 and obj["unit"] == "mm"
    np.testing.assert_allclose(obj["poses"][0][2][3], expected_z)
    assert (
        collect_command(
            ["hand-eye", str(tmp_path / "missing.jsonl"), "--robot", "a.csv", "--tracker", "b.csv"]
        )
        == 1
    )


def test_record_refuses_a_port_in_use(tmp_path, capsys) -> None:
    from jaxcal.devices import SerialLink

    proc, path = start_simulator("robot")
    try:
        other = SerialLink(path, 115200)
        other.open()  # another recorder has the port
        try:
            t0 = time.monotonic()
            out = tmp_path / "b.jsonl"
            rc = record_command(["--device", "robot", "--port", path, "--out", str(out), "--quiet"])
            assert rc == 1 and time.monotonic() - t0 < 5
            err = capsys.readouterr().err
            assert "in use by another program" in err and "Traceback" not in err
            assert not out.exists()
        finally:
            other.close()
    finally:
        stop_simulator(proc)


def wait_for_stop_handlers(pid: int, timeout_s: float = 20.0) -> None:
    """Until the process catches SIGTERM (``record`` installs its SIGINT/SIGTERM handlers together),
    read from /proc so that no sleep races the start-up."""
    status = f"/proc/{pid}/status"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with open(status) as f:
            caught = next(int(line.split()[1], 16) for line in f if line.startswith("SigCgt:"))
        if caught & (1 << (signal.SIGTERM - 1)):
            return
        time.sleep(0.01)
    raise AssertionError("record did not install its signal handlers")


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs /proc")
def test_record_stops_on_sigint_while_waiting_for_the_port(tmp_path) -> None:
    out = tmp_path / "rec.jsonl"
    args = ["--device", "robot", "--port", str(tmp_path / "nothere"), "--out", str(out)]
    rec = subprocess.Popen(
        [sys.executable, "-m", "jaxcal.devices", "record", *args, "--reconnect-timeout", "60"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for_stop_handlers(rec.pid)
        t0 = time.monotonic()
        rec.send_signal(signal.SIGINT)
        assert rec.wait(timeout=10) == 1
        assert time.monotonic() - t0 < 3.0
        err = rec.stderr.read()
    finally:
        rec.kill()
        rec.wait()
        rec.stdout.close()
        rec.stderr.close()
    assert "stopped before robot" in err and "nothing recorded" in err
    assert "lost" not in err and "Traceback" not in err and not out.exists()


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_record_names_why_writing_failed(capsys) -> None:
    proc, path = start_simulator("robot", "--rate", "200")
    try:
        rc = record_command(
            ["--device", "robot", "--port", path, "--out", "/dev/full", "--duration", "5"]
        )
    finally:
        stop_simulator(proc)
    err = capsys.readouterr().err
    assert rc == 1 and "recorder for /dev/full failed: No space left on device" in err


def test_record_polaris_without_tools_warns_in_one_line(tmp_path, capsys) -> None:
    proc, path = start_simulator("polaris")
    try:
        out = tmp_path / "cam.jsonl"
        args = ["--device", "polaris", "--port", path, "--out", str(out), "--no-break", "--quiet"]
        assert record_command([*args, "--duration", "1.0"]) == 0
    finally:
        stop_simulator(proc)
    err = capsys.readouterr().err
    assert f"warning: polaris on {path}: no tool is enabled" in err and "Warning" not in err
    assert "recorded 0 polaris samples" in err and read_recording(out) == []


def test_stall_timeout_option(tmp_path, capsys) -> None:
    """--stall-timeout reaches the session (a robot streaming every 2.5 s would otherwise be
    reconnected before each sample); it must be a positive number of seconds."""
    from jaxcal.devices._cli import _open_session, record_parser

    where = ["--port", str(tmp_path / "x"), "--out", str(tmp_path / "o.jsonl")]
    for device in ("robot", "ild1700", "polaris"):
        args = record_parser().parse_args(["--device", device, *where, "--stall-timeout", "7.5"])
        assert _open_session(args).stall_timeout_s == 7.5
    args = record_parser().parse_args(["--device", "robot", *where])
    assert _open_session(args).stall_timeout_s == 2.0
    for bad in ("0", "-1", "nan", "soon"):
        assert record_command(["--device", "robot", *where, "--stall-timeout", bad]) == 2
        assert "--stall-timeout" in capsys.readouterr().err


def test_record_checks_out_before_opening_the_device(tmp_path, capsys, monkeypatch) -> None:
    # A bad --out is a usage error found before the device is opened (it was found only after the
    # device had started, a start-up that can take --reconnect-timeout), and no file is created.
    from jaxcal.devices import _cli

    opened = []
    monkeypatch.setattr(_cli, "_open_session", lambda args: opened.append(args))
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro" / "old.jsonl").write_text("")
    os.chmod(tmp_path / "ro" / "old.jsonl", 0o444)
    cases = {
        str(tmp_path): "is a directory",
        str(tmp_path / "missing" / "o.jsonl"): "does not exist",
    }
    if os.geteuid() != 0:  # root writes through permissions
        cases[str(tmp_path / "ro" / "old.jsonl")] = "is not writable"
    for out, why in cases.items():
        rc = record_command(["--device", "robot", "--port", str(tmp_path / "p"), "--out", out])
        err = capsys.readouterr().err
        assert rc == 2 and f"jaxcal record: error: --out {out}" in err and why in err, err
    assert opened == [] and not (tmp_path / "missing").exists()

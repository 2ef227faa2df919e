"""Recording by a running ``robotd --sim``: clean stop, SIGKILL, and replay reproducing the live poses."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from daemon.robotd_harness import Robotd, drive
from polling import wait_until

from robotd.logfile import LogReader

pytestmark = pytest.mark.daemon


def _only_log(directory: Path) -> Path:
    logs = sorted(directory.glob("robotd-*.log"))
    assert len(logs) == 1, logs
    return logs[0]


def _poses(path: Path) -> list[tuple[float | None, dict]]:
    with LogReader(path) as reader:
        return [(record.t_sensor_s, record.body) for record in reader.records(["pose"])]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except FileNotFoundError:
        return False
    return state != "Z"


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    """A run that drove with vision for a few seconds, stopped by SIGTERM: (exit status, log dir, daemon)."""
    directory = tmp_path_factory.mktemp("recorded")
    logs = directory / "logs"
    daemon = Robotd(directory, "--log-dir", str(logs)).start()
    try:
        wait_until(lambda: daemon.client.ok("status")["counters"]["vision_accepted"] > 5, 60)
        drive(daemon.client, 0.3, 2.0, angular_radps=0.2)
        # set_pose mid-run: the filter restarts there, live and (from the recorded event) in replay
        daemon.client.ok("set_pose", x_m=5.0, y_m=0.1, yaw_rad=0.05)
        since = time.monotonic()
        moved = daemon.sub.wait_for("pose", lambda p: abs(p["x_m"] - 5.0) < 0.2, since)
        assert abs(moved["y_m"] - 0.1) < 0.2
        drive(daemon.client, 0.3, 2.0, angular_radps=-0.2)
        daemon.client.ok("stop")
        status = daemon.client.ok("status")
    finally:
        code = daemon.stop(signal.SIGTERM)
    return code, logs, daemon, status


def test_sigterm_stops_cleanly_with_the_log_closed(recorded_run):
    code, logs, daemon, status = recorded_run
    assert code == 0, daemon.stderr()[-2000:]
    assert status["recording"]["recording"] and status["vision"]["odometry_only"] is False
    path = _only_log(logs)
    with LogReader(path) as reader:
        everything = list(reader.records())
        assert not reader.damage, reader.damage
    assert {"encoder", "pose", "odom", "vision", "frame", "command", "event"} <= {r.topic for r in everything}
    # the wheels were commanded to zero at shutdown, and that stop was recorded with its cause
    commands = [r.body for r in everything if r.topic == "command"]
    assert (commands[-1]["left_mps"], commands[-1]["right_mps"]) == (0.0, 0.0)
    stops = [r.body for r in everything if r.topic == "event" and r.body["kind"] == "safety_stop"]
    assert stops[-1]["cause"] == "shutdown"
    info = subprocess.run([sys.executable, "-m", "robotd.tools.dump_cli", str(path), "info"],
                          capture_output=True, text=True)
    assert info.returncode == 0, info.stderr
    assert "event" in info.stdout


def test_replay_with_logged_vision_reproduces_live_poses_bit_for_bit(recorded_run, tmp_path):
    _, logs, _, _ = recorded_run
    path = _only_log(logs)
    out = logs.parent / "replayed.log"
    replay = subprocess.run([sys.executable, "-m", "robotd.tools.replay_cli", str(path), "--logged-vision",
                             "-o", str(out)], capture_output=True, text=True)
    assert replay.returncode == 0, replay.stderr
    live, replayed = _poses(path), _poses(out)
    assert len(live) > 500
    first = next((i for i, (a, b) in enumerate(zip(live, replayed)) if a != b), None)
    assert first is None and len(live) == len(replayed), (
        f"{len(live)} live and {len(replayed)} replayed poses, first difference at {first}: "
        f"{live[first] if first is not None else None} != {replayed[first] if first is not None else None}")


def test_sigkill_while_recording_loses_at_most_the_last_second_and_no_orphan(tmp_path):
    logs = tmp_path / "logs"
    daemon = Robotd(tmp_path, "--log-dir", str(logs)).start()
    try:
        sim_pid = daemon.sim_pid()
        assert sim_pid is not None and _alive(sim_pid)
        drive(daemon.client, 0.2, 1.5)
        last_pose = daemon.sub.of("pose")[-1]
    finally:
        daemon.stop(signal.SIGKILL)
    assert wait_until(lambda: not _alive(sim_pid), 30), "robotd-sim outlived the daemon"
    path = _only_log(logs)
    with LogReader(path) as reader:
        records = list(reader.records(["pose"]))
    assert records, "nothing recorded"
    # every pose published up to a second before the kill is in the log, intact
    flush_s = 1.0
    assert records[-1].t_sensor_s >= last_pose["t_s"] - flush_s - 0.5
    info = subprocess.run([sys.executable, "-m", "robotd.tools.dump_cli", str(path), "info"],
                          capture_output=True, text=True)
    assert info.returncode == 0, info.stderr

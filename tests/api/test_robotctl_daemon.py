"""robotctl against a real ``robotd --sim``: status, a velocity command, stop, watch, and teleop on a pty
driving the simulated robot (its motion measured on the simulator's truth stream)."""

import json
import subprocess
import sys
import time

import pytest
from api.teleop_pty import Pty
from daemon.robotd_harness import Robotd, travelled_m
from polling import wait_until

pytestmark = pytest.mark.daemon


@pytest.fixture(scope="module")
def robotd(tmp_path_factory):
    daemon = Robotd(tmp_path_factory.mktemp("robotd")).start()
    yield daemon
    daemon.stop()


def robotctl(robotd, *args):
    endpoints = ["--endpoint", robotd.lines["api.cmd"], "--pub-endpoint", robotd.lines["api.pub"]]
    return subprocess.run([sys.executable, "-m", "robotd.tools.robotctl", *endpoints, *args], capture_output=True,
                          text=True, timeout=120)


def moved_m(robotd, since_s):
    return travelled_m(robotd.truth.of("truth", since_s))


def standing_still(robotd):
    now_s = time.monotonic()
    return len(robotd.truth.of("truth", now_s - 0.5)) > 2 and moved_m(robotd, now_s - 0.5) < 1e-4


def test_status_velocity_stop_and_watch(robotd):
    done = robotctl(robotd, "status", "--json")
    assert done.returncode == 0, done.stderr
    status = json.loads(done.stdout)
    assert status["ready"] and status["link"]["state"] == "up"
    since_s = time.monotonic()
    done = robotctl(robotd, "velocity", "0.3", "0", "--ttl-s", "1")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["linear_mps"] > 0
    assert wait_until(lambda: moved_m(robotd, since_s) > 0.05)
    done = robotctl(robotd, "stop")
    assert (done.returncode, json.loads(done.stdout)) == (0, {"stopped": True})
    assert wait_until(lambda: standing_still(robotd))
    done = robotctl(robotd, "watch", "--for-s", "2.5")
    assert done.returncode == 0, done.stderr
    assert any(line.startswith("pose ") and "link up" in line for line in done.stdout.splitlines()), done.stdout


def test_teleop_drives_the_simulated_robot_and_stops_on_release(robotd):
    assert wait_until(lambda: standing_still(robotd))
    session = Pty(robotd.lines["api.cmd"], "--linear-mps", "0.3")
    try:
        assert wait_until(lambda: session.raw() and b"daemon: link up" in session.output), bytes(session.output)
        since_s = time.monotonic()
        session.type(b"w", times=50)  # a key held for 1.5 s
        assert moved_m(robotd, since_s) > 0.1
        assert wait_until(lambda: standing_still(robotd))  # released: stopped by robotctl, not only by the TTL
        session.type(b"q")
        assert wait_until(session.exited) and session.status == 0
    finally:
        session.kill()

"""The API of a real ``robotd --sim``: robotctl status, a velocity command, stop, watch, and teleop on a
pty driving the simulated robot (its motion measured on the simulator's truth stream); malformed,
out-of-range, oversized and flooding requests; a subscriber that never reads."""

import json
import math
import subprocess
import sys
import time

import pytest
import zmq
from api.teleop_pty import Pty
from api_client import ApiClient
from daemon.robotd_harness import Robotd, latest, travelled_m
from polling import wait_until

from robotd import wire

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
    session = Pty.teleop(robotd.lines["api.cmd"], "--linear-mps", "0.3")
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


def test_malformed_out_of_range_and_oversized_requests_change_nothing(robotd):
    before = robotd.client.ok("status")
    with ApiClient(robotd.lines["api.cmd"]) as client:
        bad = [b"\xc1\xc1", wire.pack([1, 2]), wire.pack({"v": 2, "id": 1, "cmd": "status", "args": {}}),
               wire.pack(wire.request_body(2, "velocity", {"linear_mps": math.nan, "angular_radps": 0.0, "ttl_s": 0.5})),
               wire.pack(wire.request_body(3, "velocity", {"linear_mps": 0.2, "angular_radps": 0.0, "ttl_s": 5})),
               wire.pack(wire.request_body(4, "teleport", {}))]
        for frame in bad:
            client.send_raw(frame)
            reply = client.receive()
            assert reply is not None and reply["ok"] is False and reply["error"], reply
        client.send_raw(b"\x00" * 70_000)  # over api.max_message_bytes: dropped with the connection
        assert client.receive(timeout_s=1.0) is None
    after = robotd.client.ok("status")
    assert after["safety"]["wheels_mps"] == [0.0, 0.0]
    for key in ("velocity_accepted", "velocity_refused"):  # no request reached the safety layer
        assert after["safety"]["counters"][key] == before["safety"]["counters"][key]
    grew = {key: after["api"][key] - before["api"][key] for key in after["api"]}
    assert grew["errors"] == len(bad) and grew["error.args"] == 2 and grew["error.garbage"] == 1
    assert grew["error.version"] == 1 and grew["error.unknown_command"] == 1 and grew["error.envelope"] == 1
    assert wait_until(lambda: robotd.client.ok("status")["api"]["disconnects"] > before["api"]["disconnects"])


def test_request_flood_and_a_subscriber_that_never_reads(robotd):
    """3000 requests as fast as a client can send them, while another subscriber reads nothing: poses
    keep coming to the reading subscriber, and every request is answered."""
    context = zmq.Context()
    stuck = context.socket(zmq.SUB)
    stuck.subscribe(b"")
    stuck.connect(robotd.lines["api.pub"])
    try:
        with ApiClient(robotd.lines["api.cmd"], context=context) as flood:
            started_s = time.monotonic()
            body = wire.pack(wire.request_body(0, "status"))
            n = 3000
            for _ in range(n):
                flood.send_raw(body)
            replies = 0
            while replies < n and flood.receive() is not None:
                replies += 1
            ended_s = time.monotonic()
        assert replies == n
        poses = [pose["t_s"] for pose in robotd.sub.of("pose", started_s)]
        assert poses and max(b - a for a, b in zip([started_s, *poses], [*poses, ended_s])) < 5.0
        # the link may go stale for a moment on a loaded machine (the flood takes CPU): it must come back
        assert wait_until(lambda: robotd.client.ok("status")["link"]["state"] == "up")
    finally:
        stuck.close(linger=0)
        context.term()


def test_goal_follow_drives_to_the_target_and_exits_0(robotd):
    """robotctl goal follow (a short distance) on the simulated robot: progress lines, reached, status 0."""
    assert wait_until(lambda: standing_still(robotd))
    target_m = latest(robotd)["x_m"] + 0.4
    since_s = time.monotonic()
    deadline_s = since_s + 60
    while True:  # a loaded machine can hold the daemon off the CPU past odometry_stale_s: that refusal is retried
        done = robotctl(robotd, "goal", "follow", "--lateral-m", "0", "--to-x-m", f"{target_m:.3f}")
        if not (done.returncode == 2 and "odometry stale" in done.stderr and time.monotonic() < deadline_s):
            break
    assert done.returncode == 0, (done.stdout, done.stderr)
    lines = done.stdout.splitlines()
    assert lines[0].endswith("accepted: 1 task") and "reached; final pose x" in lines[-1], lines
    assert 0.3 < moved_m(robotd, since_s) < 0.6

"""Faults against one running ``robotd --sim`` (shared by this module), through the API and the real drivers.

The daemon runs under a NOTIFY_SOCKET with a watchdog, and with an unwritable log directory, so
the same run also shows that recording failures leave localisation alone. Tests leave the robot
stopped with the link up, for the next one.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest
from daemon.robotd_harness import Client, Collector, Robotd, travelled_m, truth_still, velocity
from notify_listener import NotifyListener
from polling import wait_until

pytestmark = pytest.mark.daemon

WATCHDOG_USEC = 1_000_000       # pings every 0.5 s while healthy


@pytest.fixture(scope="module")
def listener(tmp_path_factory):
    listener = NotifyListener(tmp_path_factory.mktemp("notify"))
    yield listener
    listener.close()


@pytest.fixture(scope="module")
def robotd(tmp_path_factory, listener):
    directory = tmp_path_factory.mktemp("robotd")
    blocker = directory / "a-file"
    blocker.write_text("not a directory")
    env = listener.environ(watchdog_usec=WATCHDOG_USEC)
    daemon = Robotd(directory, "--log-dir", str(blocker / "logs"), env=env).start()
    yield daemon
    daemon.stop()


def _link_up(robotd: Robotd) -> bool:
    return robotd.client.ok("status")["link"]["state"] == "up"


def test_ready_status_and_poses(robotd, listener):
    ready = listener.wait_for("READY", "1")
    extended = listener.wait_for("EXTEND_TIMEOUT_USEC")       # kept the start timeout ahead of the warm-up
    assert extended.t_s <= ready.t_s and extended.pid == robotd.process.pid
    status = robotd.client.ok("status")
    assert status["ready"] and status["link"]["state"] == "up"
    pose = robotd.sub.wait_for("pose")
    assert {"t_s", "x_m", "y_m", "yaw_rad", "cov", "k_r", "k_l", "k_b", "seq", "v"} <= set(pose)
    assert len(pose["cov"]) == 3 and all(len(row) == 3 for row in pose["cov"])
    robotd.sub.wait_for("odom")
    robotd.sub.wait_for("status")
    assert robotd.client.ok("config")["safety"]["max_linear_mps"] > 0


def test_unwritable_log_directory_stops_recording_not_localising(robotd):
    status = robotd.client.ok("status")
    assert status["recording"]["recording"] is False
    assert "log.directory" in status["recording"]["error"]
    assert "recording stopped" in status["summary"]
    since = time.monotonic()
    robotd.sub.wait_for("pose", since_s=since)         # still localising


def test_limits_clip_commands(robotd):
    limit = robotd.client.ok("config")["safety"]["max_linear_mps"]
    result = velocity(robotd.client, linear_mps=limit * 10, angular_radps=0.0, ttl_s=0.3)
    assert result["linear_mps"] == pytest.approx(limit) and result["clipped"]
    robotd.client.ok("stop")


def test_teleop_ownership_first_holder_keeps_control(robotd):
    other = Client(robotd.lines["api.cmd"])
    try:
        velocity(robotd.client, linear_mps=0.1, angular_radps=0.0, ttl_s=1.0)
        reply = other.request("velocity", linear_mps=-0.1, angular_radps=0.0, ttl_s=1.0)
        assert not reply["ok"] and "held by another client" in reply["error"]
        robotd.client.ok("stop")            # the holder releases
        velocity(other, linear_mps=0.1, angular_radps=0.0, ttl_s=0.5)
        other.ok("stop")
    finally:
        other.close()


def test_estop_refuses_motion_until_released(robotd):
    since = time.monotonic()
    robotd.client.ok("estop", engage=True)
    reply = robotd.client.request("velocity", linear_mps=0.1, angular_radps=0.0, ttl_s=0.5)
    assert not reply["ok"] and "e-stop" in reply["error"]
    robotd.sub.wait_for("event", lambda e: e["kind"] == "safety_stop" and e["cause"] == "estop", since)
    assert robotd.client.ok("status")["safety"]["estop"]
    robotd.client.ok("estop", engage=False)
    velocity(robotd.client, linear_mps=0.05, angular_radps=0.0, ttl_s=0.3)
    robotd.client.ok("stop")


_TELEOP_CLIENT = textwrap.dedent("""
    import sys, time, msgpack, zmq
    socket = zmq.Context.instance().socket(zmq.DEALER)
    socket.connect(sys.argv[1])
    for i in range(100000):
        socket.send(msgpack.packb({"v": 1, "id": i, "cmd": "velocity",
                                   "args": {"linear_mps": 0.3, "angular_radps": 0.0, "ttl_s": 0.5}}))
        if socket.poll(2000):
            socket.recv()
            if i == 5:
                print("driving", flush=True)
        time.sleep(0.05)
""")


def test_teleop_client_killed_wheels_stop(robotd):
    client = subprocess.Popen([sys.executable, "-c", _TELEOP_CLIENT, robotd.lines["api.cmd"]],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert client.stdout.readline().strip() == "driving"
        assert wait_until(lambda: travelled_m(robotd.truth.of("truth", time.monotonic() - 0.3)) > 0.01, 30)
        since = time.monotonic()
        client.send_signal(signal.SIGKILL)
    finally:
        client.kill()
        client.wait()
    robotd.sub.wait_for("event", lambda e: e["kind"] == "safety_stop" and e["cause"] == "teleop_ttl_lapsed", since)
    assert wait_until(lambda: truth_still(robotd), 30), "the simulated robot kept moving"
    assert robotd.client.ok("status")["safety"]["doing"] == "stopped"


def _distance(a: dict, b: dict) -> float:
    return math.hypot(b["x_m"] - a["x_m"], b["y_m"] - a["y_m"])


def test_mcu_unplug_replug_while_driving(robotd):
    mover = _Driver(robotd)
    try:
        assert wait_until(lambda: travelled_m(robotd.truth.of("truth", time.monotonic() - 0.3)) > 0.01, 30)
        since = time.monotonic()
        last_before = robotd.sub.of("pose")[-1]
        truth_from = time.monotonic()
        robotd.inject("unplug:1.0")
        robotd.sub.wait_for("event", lambda e: e["kind"] == "safety_stop" and e["cause"] == "link_down", since)
        reply = robotd.client.request("velocity", linear_mps=0.2, angular_radps=0.0, ttl_s=0.5)
        assert not reply["ok"] or _link_up(robotd), "motion accepted while the link is down"
        robotd.sub.wait_for("event", lambda e: e["kind"] == "link_up", since)
        first_after = robotd.sub.wait_for("pose", lambda p: p["t_s"] > last_before["t_s"] + 0.5, since)
    finally:
        mover.stop()
    travelled = travelled_m(robotd.truth.of("truth", truth_from - 0.1))
    assert _distance(last_before, first_after) <= travelled + 0.05, "the fused pose jumped across the unplug"
    # the replug is not a reboot: the travel over the gap was integrated, not dropped
    assert robotd.client.ok("status")["estimator"].get("encoder_gap_bridged", 0) >= 1
    robotd.client.ok("stop")
    assert wait_until(lambda: truth_still(robotd), 30)


def test_mcu_reset_reanchors(robotd):
    assert wait_until(lambda: _link_up(robotd), 30)
    since = time.monotonic()
    # odometry, not the fused pose: vision may correct the fused one by centimetres meanwhile
    before = robotd.sub.wait_for("odom", since_s=since)
    robotd.inject("mcu-reset")
    robotd.sub.wait_for("event", lambda e: e["kind"] == "mcu_reset", since)
    after = robotd.sub.wait_for("odom", lambda p: p["t_s"] > before["t_s"] + 1.0, since)
    assert _distance(before, after) < 0.005, f"odometry jumped at the MCU reset (robot at rest): {before} -> {after}"
    counters = robotd.client.ok("status")["estimator"]
    assert counters.get("encoder_reanchored", 0) >= 1          # re-anchored on the link's report,
    assert not any(key.startswith("encoder_rejected") for key in counters), counters   # not after rejections
    assert wait_until(lambda: _link_up(robotd), 30)


def test_camera_stall_and_resume_odometry_only(robotd):
    since = time.monotonic()
    robotd.inject("no-frames:6")
    robotd.sub.wait_for("event", lambda e: e["kind"] == "camera_stalled", since)
    assert wait_until(lambda: robotd.client.ok("status")["vision"]["odometry_only"], 30)
    robotd.sub.wait_for("pose", since_s=time.monotonic())           # odometry goes on
    robotd.sub.wait_for("event", lambda e: e["kind"] == "camera_up", since, timeout_s=60)
    assert wait_until(lambda: not robotd.client.ok("status")["vision"]["odometry_only"], 60)


def test_event_loop_stall_stops_watchdog_pings(robotd, listener):
    listener.wait_for("WATCHDOG", "1")
    since = time.monotonic()
    robotd.inject("stall:3")
    # pings stop while the loop is blocked, and resume after it
    assert wait_until(lambda: listener.poll() is not None and listener.longest_gap_s("WATCHDOG", since) > 2.5, 60)
    resumed_after = time.monotonic()
    assert wait_until(lambda: listener.poll() is not None and any(
        m.t_s > resumed_after for m in listener.messages("WATCHDOG")), 30)
    assert all(m.pid == robotd.process.pid for m in listener.messages("WATCHDOG"))


OUTLIER_BURST_S = 4.0
BURST_MARGIN_S = 0.5               # the event is stamped just after the camera starts lying
LATERAL_BOUND_M = 0.03             # the fused pose stays with the truth, the robot at rest ...
YAW_BOUND_RAD = math.radians(1.0)   # ... and does not turn with the lying camera (10 deg)


def _truth_near(truth: list[dict], t_s: float) -> dict:
    """The truth sample nearest in time to ``t_s`` (the robot is at rest: no interpolation needed)."""
    return min(truth, key=lambda sample: abs(sample["t_s"] - t_s))


def _start_outlier_burst(robotd: Robotd) -> tuple[float, float]:
    """Inject ``vision-outliers`` once vision is accepted; (when the camera started lying, when the test did)."""
    events = Collector(robotd.lines["truth"], (b"event", b"truth"))
    try:
        events.wait_for("truth")           # subscribed: the fault's event will not be missed
        robotd.sub.wait_for("vision", lambda v: v["accepted"], time.monotonic(), timeout_s=60)
        since = time.monotonic()
        robotd.inject(f"vision-outliers:{OUTLIER_BURST_S:g}")
        return events.wait_for("event", lambda e: e["kind"] == "vision-outliers", since)["t_s"], since
    finally:
        events.close()


def test_vision_outlier_burst_rejected_pose_holds(robotd):
    """A camera that renders from a pose 10 deg off in yaw for a while: the Bayesian test rejects
    what vision measures from it (published with the reason), the fused pose stays with the truth,
    and vision is accepted again once the camera tells the truth."""
    robotd.client.ok("stop")
    assert wait_until(lambda: truth_still(robotd), 30)
    accept_probability = robotd.client.ok("config")["fusion"]["vision_accept_probability"]
    begin_s, since = _start_outlier_burst(robotd)
    end_s = begin_s + OUTLIER_BURST_S
    after = robotd.sub.wait_for("vision", lambda v: v["accepted"] and v["t_capture_s"] > end_s, since, timeout_s=60)
    during = [v for v in robotd.sub.of("vision", since) if begin_s < v["t_capture_s"] < end_s - BURST_MARGIN_S]
    outliers = [v for v in during if v["reason"] == "outlier"]
    assert during and not any(v["accepted"] for v in during), [(v["accepted"], v["reason"]) for v in during]
    assert all(v["reason"] for v in during)
    assert len(outliers) >= 3, f"{len(outliers)} of {len(during)} rejected by the test: {[v['reason'] for v in during]}"
    assert all(v["ok"] and v["probability"] is not None and v["probability"] < accept_probability for v in outliers)
    truth = robotd.truth.of("truth", since - 1.0)
    poses = [p for p in robotd.sub.of("pose", since) if begin_s <= p["t_s"] <= after["t_capture_s"]]
    assert poses, "no fused pose during the burst"
    lateral_m = max(abs(p["y_m"] - _truth_near(truth, p["t_s"])["y_m"]) for p in poses)
    yaw_rad = max(abs(math.remainder(p["yaw_rad"] - _truth_near(truth, p["t_s"])["yaw_rad"], math.tau))
                  for p in poses)
    print(f"vision outlier burst: {len(outliers)} of {len(during)} rejected as outliers, "
          f"fused pose off the truth by at most {lateral_m * 100:.2f} cm, {math.degrees(yaw_rad):.2f} deg")
    assert lateral_m < LATERAL_BOUND_M and yaw_rad < YAW_BOUND_RAD


class _Driver:
    """Teleop from a thread, renewing every 0.1 s, ignoring refusals (the link may be down)."""

    def __init__(self, robotd: Robotd) -> None:
        self._client = Client(robotd.lines["api.cmd"])
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._client.request("velocity", linear_mps=0.3, angular_radps=0.0, ttl_s=0.5)
            time.sleep(0.1)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self._client.request("stop")
        self._client.close()


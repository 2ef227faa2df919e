"""Faults during goals, against running ``robotd --sim`` daemons (real drivers, pty, ZeroMQ).

One daemon (with a small ``safety.max_blind_distance_m``) takes the MCU unplug, the camera stall
and a burst of vision outliers in the middle of a goal; a robot started far from its configured pose and a robot with vision off
get a daemon each. Motion is judged on the simulator's truth, never on timing. Every goal here
drives on along +x (no turn-around: a turn's settle phase needs an accepted image, which is not
what these tests are about).
"""

from __future__ import annotations

import math
import time

import pytest
import yaml
from daemon.robotd_harness import FINAL_KINDS, Robotd, goal_event, latest, reach, start_goal, travelled_m, truth_moving, truth_still
from polling import wait_until

from robotd.simchild import default_config

pytestmark = pytest.mark.daemon

SPEED_MPS = 0.25
MAX_BLIND_M = 0.4
STALE_S = 1.0
FINAL = FINAL_KINDS


def _daemon(directory, *extra: str, safety: dict | None = None, **sections) -> Robotd:
    """A daemon whose odometry counts as stale after 1 s (test_goals.py says why)."""
    config = directory / "robot.yaml"
    safety = {"odometry_stale_s": STALE_S, **(safety or {})}
    config.write_text(yaml.safe_dump({**default_config(640, 480), "safety": safety, **sections}))
    return Robotd(directory, "--config", str(config), *extra).start()


@pytest.fixture(scope="module")
def robotd(tmp_path_factory):
    daemon = _daemon(tmp_path_factory.mktemp("robotd-goal-faults"), safety={"max_blind_distance_m": MAX_BLIND_M})
    daemon.sub.wait_for("vision", lambda v: v["accepted"], timeout_s=120)
    yield daemon
    daemon.stop()


def _stays_still(robotd: Robotd, window_s: float = 1.0) -> None:
    """The robot comes to rest and no wheel is commanded over a further ``window_s``."""
    assert wait_until(lambda: truth_still(robotd), 30), "the simulated robot kept moving"
    since = time.monotonic()
    assert wait_until(lambda: time.monotonic() - since > window_s and len(robotd.truth.of("truth", since)) >= 10, 30)
    truth = robotd.truth.of("truth", since)
    assert all(t["left_cmd_mps"] == 0.0 and t["right_cmd_mps"] == 0.0 for t in truth), "a wheel was commanded"
    assert travelled_m(truth) < 1e-4


def test_mcu_unplug_mid_goal_fails_it_and_nothing_moves_after_replug(robotd):
    start = latest(robotd, "truth")
    since = time.monotonic()
    goal_id = start_goal(robotd, task="follow", lateral_m=0.0, to_x_m=start["x_m"] + 3.0, speed_mps=SPEED_MPS)
    assert wait_until(lambda: truth_moving(robotd), 30)
    robotd.inject("unplug:1.0")
    failed = goal_event(robotd, goal_id, FINAL, since)
    assert failed["kind"] == "goal_failed" and failed["cause"] == "link_down", failed
    assert {"x_m", "y_m", "yaw_rad"} <= set(failed)
    robotd.sub.wait_for("event", lambda e: e["kind"] == "link_up", since)
    _stays_still(robotd)                           # the link is back; the goal does not resume
    status = robotd.client.ok("status")
    assert status["goal"]["state"] == "idle" and status["goal"]["last"]["cause"] == "link_down"
    on = reach(robotd, task="follow", lateral_m=0.0, to_x_m=latest(robotd, "truth")["x_m"] + 0.5, speed_mps=SPEED_MPS)
    assert on["kind"] == "goal_reached", on     # a new goal drives


def test_camera_stall_mid_goal_drives_blind_to_the_limit_then_fails(robotd):
    robotd.sub.wait_for("vision", lambda v: v["accepted"], time.monotonic(), timeout_s=60)
    assert wait_until(lambda: truth_still(robotd), 30)       # the last goal's roll-out is over
    start = latest(robotd, "truth")
    since = time.monotonic()
    goal_id = start_goal(robotd, task="follow", lateral_m=0.0, to_x_m=start["x_m"] + 3.0, speed_mps=SPEED_MPS)
    # driving along, not turning to face +x first: a turn's settle phase would fail it for want of an image
    assert wait_until(lambda: truth_moving(robotd, at_least_rad=math.inf), 60)
    stalled_s = time.monotonic()
    robotd.inject("no-frames:15")
    failed = goal_event(robotd, goal_id, FINAL, since)
    assert failed["kind"] == "goal_failed" and failed["cause"] == "vision_absent", failed
    assert "max_blind_distance_m" in failed["detail"]
    stop = robotd.sub.wait_for("event", lambda e: e["kind"] == "safety_stop" and e["cause"] == "vision_absent", since)
    _stays_still(robotd)
    blind = travelled_m([t for t in robotd.truth.of("truth", stalled_s) if t["t_s"] <= stop["t_s"]])
    # it went on on odometry after the camera stalled (some of the limit may have been used up by
    # the images already missing), and stopped at the limit, not further than the braking distance
    print(f"camera stall mid-goal: drove {blind:.3f} m on odometry after the stall, then stopped "
          f"(max_blind_distance_m {MAX_BLIND_M}): {failed['detail']}")
    assert 0.1 < blind < MAX_BLIND_M + 0.15, f"drove {blind:.2f} m after the camera stalled"
    refused = robotd.client.request("goal", task="turn_around")            # still blind: refused
    assert not refused["ok"] and "not localised" in refused["error"]
    robotd.sub.wait_for("event", lambda e: e["kind"] == "camera_up", since, timeout_s=60)
    robotd.sub.wait_for("vision", lambda v: v["accepted"], time.monotonic(), timeout_s=60)
    on = reach(robotd, task="follow", lateral_m=0.0, to_x_m=latest(robotd, "truth")["x_m"] + 0.5, speed_mps=SPEED_MPS)
    assert on["kind"] == "goal_reached", on


def test_vision_outliers_mid_goal_stop_the_robot_as_not_localised(robotd):
    """The camera renders from a pose 10 deg off for a while: the filter's gate rejects what vision
    measures, and after ``navigation.max_vision_rejections`` in a row the goal stops (the pose and
    the camera disagree: driving on could be driving into a wall)."""
    robotd.sub.wait_for("vision", lambda v: v["accepted"], time.monotonic(), timeout_s=60)
    assert wait_until(lambda: truth_still(robotd), 30)
    start = latest(robotd, "truth")
    since = time.monotonic()
    goal_id = start_goal(robotd, task="follow", lateral_m=0.0, to_x_m=start["x_m"] + 3.0, speed_mps=SPEED_MPS)
    assert wait_until(lambda: truth_moving(robotd, at_least_rad=math.inf), 60)
    robotd.inject("vision-outliers:4")
    failed = goal_event(robotd, goal_id, FINAL, since)
    assert failed["kind"] == "goal_failed" and failed["cause"] == "not_localised", failed
    assert "rejected by the filter's gate" in failed["detail"]
    _stays_still(robotd)
    robotd.sub.wait_for("vision", lambda v: v["accepted"], time.monotonic(), timeout_s=60)
    on = reach(robotd, task="follow", lateral_m=0.0, to_x_m=latest(robotd, "truth")["x_m"] + 0.5, speed_mps=SPEED_MPS)
    assert on["kind"] == "goal_reached", on


def test_robot_started_far_from_its_configured_pose_refuses_to_drive(tmp_path):
    """Configured at y = 0, started at y = 0.6 m: vision's results disagree with the filter's prior
    (no trusted fix, or an outlier), none is accepted, and a goal is refused as not localised
    (rather than driving on a pose 0.6 m off, towards a wall). A set_pose to where the robot is
    lets it drive."""
    robotd = _daemon(tmp_path, "--sim-args", "--start-pose 0,0.6,0")
    try:
        since = time.monotonic()
        assert abs(latest(robotd, "truth")["y_m"] - 0.6) < 1e-3
        assert wait_until(lambda: len(robotd.sub.of("vision", since)) >= 20, 120)
        reply = robotd.client.request("goal", task="follow", lateral_m=0.0, to_x_m=2.0)
        assert not reply["ok"] and "not localised" in reply["error"], reply
        results = robotd.sub.of("vision", since)
        assert not [v for v in results if v["accepted"]]
        reasons = sorted({v["reason"].split(":")[0] for v in results})
        print(f"started 0.6 m off its configured pose: 0 of {len(results)} vision results accepted "
              f"(reasons: {', '.join(reasons)}); goal refused: {reply['error']}")
        assert wait_until(lambda: truth_still(robotd), 30)
        assert all(t["left_cmd_mps"] == 0.0 for t in robotd.truth.of("truth", since))
        robotd.client.ok("set_pose", x_m=0.0, y_m=0.6, yaw_rad=0.0)
        robotd.sub.wait_for("vision", lambda v: v["accepted"], time.monotonic(), timeout_s=60)
        assert reach(robotd, task="wait", duration_s=0.2)["kind"] == "goal_reached"
    finally:
        robotd.stop()


def test_vision_off_opens_no_camera_and_drives_on_odometry(tmp_path):
    robotd = _daemon(tmp_path, vision={"enabled": False})
    try:
        status = robotd.client.ok("status")
        assert status["camera"]["state"] is None and "vision.enabled" in status["camera"]["reason"]
        assert status["camera"]["counters"] == {} and status["vision"]["enabled"] is False
        assert "vision off" in status["summary"]
        start = latest(robotd, "truth")
        reached = reach(robotd, task="follow", lateral_m=0.0, to_x_m=start["x_m"] + 0.5, speed_mps=SPEED_MPS)
        assert reached["kind"] == "goal_reached", reached
        assert wait_until(lambda: truth_still(robotd), 30)
        assert abs(latest(robotd, "truth")["x_m"] - start["x_m"] - 0.5) < 0.1
        status = robotd.client.ok("status")
        assert status["counters"]["frames_taken"] == 0 and status["counters"]["vision_results"] == 0
        assert not robotd.sub.of("vision")
    finally:
        robotd.stop()

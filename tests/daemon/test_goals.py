"""Goals through the API of one running ``robotd --sim`` (shared by this module): reached, refused,
preempted, cancelled, and what the recording holds of them.

Real parts only: the daemon process, its simulator child, the pty MCU link, the rendered camera,
ZeroMQ. Motion is judged on the simulator's truth (what the robot really did), never on timing.
Tests leave the robot stopped with no goal running, for the next one.
"""

from __future__ import annotations

import math
import time

import msgpack
import pytest
import yaml
from daemon.robotd_harness import FINAL_KINDS, Robotd, goal_event, latest, reach, stale_failure, start_goal, truth_moving, truth_still, velocity
from polling import wait_until

from robotd.logfile import LogReader
from robotd.simchild import default_config

pytestmark = pytest.mark.daemon

SPEED_MPS = 0.25
STALE_S = 1.0
FINAL = FINAL_KINDS


@pytest.fixture(scope="module")
def robotd(tmp_path_factory):
    directory = tmp_path_factory.mktemp("robotd-goals")
    config = directory / "robot.yaml"
    # odometry counts as stale after 1 s, not 0.25: on a loaded two-core machine the daemon is held off
    # the CPU that long now and then, and such a stop would end the goals these tests are about
    config.write_text(yaml.safe_dump({**default_config(640, 480), "safety": {"odometry_stale_s": STALE_S}}))
    daemon = Robotd(directory, "--config", str(config), "--log-dir", str(directory / "logs")).start()
    # the first image accepted by the filter makes the robot localised: goals are refused before
    daemon.sub.wait_for("vision", lambda v: v["accepted"], timeout_s=120)
    yield daemon
    daemon.stop()


def _stopped(robotd: Robotd) -> None:
    """No goal runs and the robot is at rest."""
    assert wait_until(lambda: robotd.client.ok("status")["goal"]["state"] == "idle", 30)
    assert wait_until(lambda: truth_still(robotd), 30), "the simulated robot kept moving"


def test_follow_goal_is_accepted_shown_in_status_and_reached(robotd):
    start = latest(robotd, "truth")
    to_x_m = start["x_m"] + 0.6
    since = time.monotonic()
    reply = robotd.client.ok("goal", task="follow", lateral_m=0.0, to_x_m=to_x_m, speed_mps=SPEED_MPS)
    goal_id = reply["goal_id"]
    assert isinstance(goal_id, str) and reply["tasks"] == 1
    accepted = goal_event(robotd, goal_id, ("goal_accepted",), since)
    assert accepted["task"] == {"task": "follow", "lateral_m": 0.0, "to_x_m": to_x_m, "speed_mps": SPEED_MPS}
    progress = goal_event(robotd, goal_id, ("goal_progress", *FINAL), since)
    if progress["kind"] == "goal_progress":          # (a goal failed on stale odometry at once has none)
        assert {"distance_to_go_m", "lateral_error_m", "elapsed_s", "task_index", "tasks"} <= set(progress)
    status = robotd.client.ok("status")
    if status["goal"]["state"] == "running":         # not yet reached (it may be, on a fast machine)
        assert status["goal"]["goal_id"] == goal_id and status["safety"]["doing"] == "goal"
        assert f"driving goal {goal_id} (task 1/1: follow)" in status["summary"]
    reached = goal_event(robotd, goal_id, FINAL, since)
    if stale_failure(reached):
        reached = reach(robotd, task="follow", lateral_m=0.0, to_x_m=to_x_m, speed_mps=SPEED_MPS)
    assert reached["kind"] == "goal_reached", reached
    assert {"x_m", "y_m", "yaw_rad"} <= set(reached) and len(reached["cov"]) == 3
    assert abs(reached["x_m"] - to_x_m) <= 0.05          # the fused pose at the end (tolerance 2 cm, plus the stop)
    _stopped(robotd)
    end = latest(robotd, "truth")
    assert abs(end["x_m"] - to_x_m) < 0.1, f"the robot stopped at x = {end['x_m']:.3f} m, not near {to_x_m:.3f}"
    status = robotd.client.ok("status")
    assert status["goal"]["last"] == {"goal_id": reached["goal_id"], "outcome": "reached", "cause": None}
    assert status["safety"]["doing"] == "stopped"


def test_a_mission_runs_its_tasks_in_turn(robotd):
    start = latest(robotd, "truth")
    reached = reach(robotd, mission=[{"task": "turn_to", "yaw_rad": math.pi}, {"task": "wait", "duration_s": 0.2},
                                     {"task": "turn_to", "yaw_rad": 0.0}])
    assert reached["kind"] == "goal_reached" and reached["tasks"] == 3, reached
    assert [end["task_index"] for end in reached["task_ends"]] == [0, 1, 2]
    assert abs(math.remainder(reached["task_ends"][0]["yaw_rad"] - math.pi, math.tau)) < 0.1
    _stopped(robotd)
    end = latest(robotd, "truth")            # facing along +x again, where it started
    assert abs(math.remainder(end["yaw_rad"], math.tau)) < 0.15
    assert math.hypot(end["x_m"] - start["x_m"], end["y_m"] - start["y_m"]) < 0.05
    # the views back down the corridor took vision paths the forward views had not: the warm-up
    # must have compiled them (the daemon checks after each status and logs any it missed)
    robotd.sub.wait_for("status", since_s=time.monotonic())
    assert "after the warm-up" not in robotd.stderr(), robotd.stderr()[-3000:]


def _no_goal_and_no_motion(robotd: Robotd, since: float) -> None:
    """Since ``since``: no goal was accepted, the wheels were never commanded, the robot stayed put."""
    assert not [e for e in robotd.sub.of("event", since) if e["kind"] == "goal_accepted"]
    assert wait_until(lambda: len(robotd.truth.of("truth", since)) >= 20, 30)
    truth = robotd.truth.of("truth", since)
    assert all(t["left_cmd_mps"] == 0.0 and t["right_cmd_mps"] == 0.0 for t in truth), "a wheel was commanded"
    assert max(abs(t["x_m"] - truth[0]["x_m"]) + abs(t["y_m"] - truth[0]["y_m"]) for t in truth) < 1e-4
    assert robotd.client.ok("status")["safety"]["wheels_mps"] == [0.0, 0.0]


@pytest.mark.parametrize("args, words", [
    ({"task": "follow", "lateral_m": 0.9, "to_x_m": 1.0}, "outside the drivable corridor"),
    ({"task": "go_to", "x_m": 1.0, "y_m": -5.0}, "y_m"),
    ({"task": "follow", "lateral_m": 0.0, "to_x_m": math.nan}, "must be a finite number"),
    ({"task": "fly"}, "unknown task 'fly'"),
    ({"mission": [{"task": "wait", "duration_s": 1.0}, {"task": "turn_to"}]}, "mission[1]"),
    ({"mission": []}, "mission is empty"),
    ({"tsak": "wait"}, "task"),
])
def test_rejected_goals_say_why_and_move_nothing(robotd, args, words):
    since = time.monotonic()
    reply = robotd.client.request("goal", **args)
    assert not reply["ok"] and words in reply["error"], reply
    rejected = robotd.sub.wait_for("event", lambda e: e["kind"] == "command_rejected" and e["cmd"] == "goal", since)
    assert rejected["detail"] == reply["error"]
    _no_goal_and_no_motion(robotd, since)


def test_goal_refused_while_e_stopped_and_accepted_after_release(robotd):
    robotd.client.ok("estop", engage=True)
    try:
        since = time.monotonic()
        reply = robotd.client.request("goal", task="turn_around")
        assert not reply["ok"] and "e-stop engaged" in reply["error"]
        _no_goal_and_no_motion(robotd, since)
    finally:
        robotd.client.ok("estop", engage=False)
    assert reach(robotd, task="wait", duration_s=0.3)["kind"] == "goal_reached"


def test_goal_refused_while_a_client_holds_teleop(robotd):
    velocity(robotd.client, linear_mps=0.0, angular_radps=0.0, ttl_s=1.0)
    reply = robotd.client.request("goal", task="wait", duration_s=1.0)
    assert not reply["ok"] and "teleop is held by client" in reply["error"]
    robotd.client.ok("stop")


def test_a_new_goal_preempts_the_old_and_teleop_preempts_a_goal(robotd):
    start = latest(robotd, "truth")
    since = time.monotonic()
    first = start_goal(robotd, task="follow", lateral_m=0.0, to_x_m=start["x_m"] + 3.0, speed_mps=SPEED_MPS)
    goal_event(robotd, first, ("goal_progress",), since)
    assert wait_until(lambda: truth_moving(robotd), 30)
    second = start_goal(robotd, task="follow", lateral_m=0.0, to_x_m=start["x_m"] + 4.0, speed_mps=SPEED_MPS)
    preempted = goal_event(robotd, first, FINAL, since)
    assert preempted["kind"] == "goal_preempted" and preempted["by"] == f"goal {second}"
    assert {"x_m", "y_m", "yaw_rad"} <= set(preempted)
    goal_event(robotd, second, ("goal_accepted",), since)
    assert wait_until(lambda: truth_moving(robotd), 30), "the new goal does not drive"
    assert robotd.client.ok("status")["goal"]["goal_id"] == second
    velocity(robotd.client, linear_mps=0.0, angular_radps=0.0, ttl_s=0.5)      # teleop wins
    by_teleop = goal_event(robotd, second, FINAL, since)
    assert by_teleop["kind"] == "goal_preempted" and by_teleop["by"].startswith("teleop client ")
    robotd.client.ok("stop")
    _stopped(robotd)
    assert robotd.client.ok("status")["goal"]["last"]["outcome"] == "preempted"


def test_cancel_mid_goal_stops_the_robot(robotd):
    start = latest(robotd, "truth")
    since = time.monotonic()
    goal_id = start_goal(robotd, task="follow", lateral_m=0.0, to_x_m=start["x_m"] + 3.0, speed_mps=SPEED_MPS)
    assert wait_until(lambda: truth_moving(robotd), 30)
    wrong = robotd.client.request("cancel", goal_id="not-it")
    assert not wrong["ok"] and goal_id in wrong["error"], wrong         # names the running goal
    assert robotd.client.ok("status")["goal"]["goal_id"] == goal_id     # ... and left it running
    assert robotd.client.ok("cancel", goal_id=goal_id) == {"goal_id": goal_id, "cancelled": True}
    cancelled = goal_event(robotd, goal_id, FINAL, since)
    assert cancelled["kind"] == "goal_cancelled" and {"x_m", "y_m", "yaw_rad"} <= set(cancelled)
    _stopped(robotd)
    again = robotd.client.request("cancel")
    assert not again["ok"] and "no goal is running" in again["error"] and goal_id in again["error"]


def test_stop_fails_a_running_goal_with_cause_stop(robotd):
    start = latest(robotd, "truth")
    since = time.monotonic()
    goal_id = start_goal(robotd, task="follow", lateral_m=0.0, to_x_m=start["x_m"] + 3.0, speed_mps=SPEED_MPS)
    assert wait_until(lambda: truth_moving(robotd), 30)
    robotd.client.ok("stop")
    failed = goal_event(robotd, goal_id, FINAL, since)
    assert failed["kind"] == "goal_failed" and failed["cause"] == "stop"
    _stopped(robotd)


def test_a_wall_contact_under_teleop_is_published_as_sim_collision(robotd):
    """Teleop is not held off the walls (a person drives): the simulator stops the robot at the wall
    (a side wall: the robot turns a quarter left from wherever it faces) and the daemon publishes its
    collision event (and records it)."""
    since = time.monotonic()
    start_yaw = latest(robotd, "truth")["yaw_rad"]
    assert wait_until(lambda: _turn_left(robotd, start_yaw), 60)
    robotd.client.ok("stop")
    deadline = time.monotonic() + 60
    while not [e for e in robotd.sub.of("event", since) if e["kind"] == "sim_collision"]:
        assert time.monotonic() < deadline, "no sim_collision event"
        velocity(robotd.client, linear_mps=0.3, angular_radps=0.0, ttl_s=0.5)
        time.sleep(0.1)
    robotd.client.ok("stop")
    collision = next(e for e in robotd.sub.of("event", since) if e["kind"] == "sim_collision")
    assert collision["detail"] and collision["collisions"] >= 1 and abs(collision["y_m"]) > 0.5
    _stopped(robotd)


def _turn_left(robotd: Robotd, start_yaw_rad: float) -> bool:
    """One teleop step of a quarter turn to the left; True once it is done."""
    turned = math.remainder(latest(robotd, "truth")["yaw_rad"] - start_yaw_rad, math.tau)
    if turned >= math.pi / 2 - 0.1:
        return True
    velocity(robotd.client, linear_mps=0.0, angular_radps=0.8, ttl_s=0.5)
    time.sleep(0.05)
    return False


def test_the_recording_holds_goal_events_truth_and_truth_params(robotd):
    """Last in this module: it stops the daemon to read its complete recording."""
    assert robotd.stop() == 0
    (path,) = sorted((robotd.directory / "logs").glob("robotd-*.log"))
    with LogReader(path) as reader:
        header = reader.header
        kinds, truth = [], 0
        for record in reader:
            if record.topic == "event":
                kinds.append(record.body["kind"])
            truth += record.topic == "truth"
    assert set(header.get("truth_params", {})) == {"k_r", "k_l", "k_b"}
    assert truth > 100
    assert {"goal_accepted", "goal_progress", "goal_reached", "goal_preempted", "goal_cancelled", "goal_failed",
            "command_rejected", "sim_collision"} <= set(kinds)
    msgpack.packb(header)      # the header stays plain msgpack

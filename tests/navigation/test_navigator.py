"""The navigator closed around a simulated differential drive (wheels off nominal) on a noisy
"fused" pose: tasks reach their targets within the tolerances, never overshoot, stay within the
limits, and every goal ends with one event carrying the final pose (and the cause)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from navigation.closed_loop import COV, PARAMS, PERIOD_S, EstimatorLoop, Loop, Run

from robotd.angles import wrap_angle
from robotd.navigation.navigator import EVENT_KINDS, Navigator
from robotd.navigation.tasks import Follow, GoTo, TurnAround, TurnTo, Wait, task_to_wire

TOL_M = PARAMS.position_tolerance_m
YAW_TOL_RAD = PARAMS.yaw_tolerance_rad
DEMO = (Follow(0.0, 8.0), TurnAround(), Follow(0.4, 1.0), TurnAround())


def truth(run: Run) -> np.ndarray:
    return np.array(run.truth)


def yaw_error(a_rad: float, b_rad: float) -> float:
    return abs(float(wrap_angle(a_rad - b_rad)))


def test_follow_reaches_to_x_within_the_tolerance_without_overshoot_and_holds_the_line():
    loop = Loop(start=(0.0, 0.05, math.radians(3.0)), seed=1)
    loop.start("g1", [Follow(0.0, 6.0)])
    run = loop.until_done()
    assert run.kinds()[0] == "goal_accepted" and run.kinds()[-1] == "goal_reached"
    xy = truth(run)
    assert abs(xy[-1, 0] - 6.0) <= TOL_M
    assert xy[:, 0].max() <= 6.0 + TOL_M                  # never beyond the tolerance, at any moment
    settled = xy[xy[:, 0] > 1.5]                          # after joining the line from 5 cm off
    lateral_rms_m = float(np.sqrt(np.mean(settled[:, 1] ** 2)))
    assert lateral_rms_m < 0.01                           # the target is 3 cm
    assert np.abs(xy[:, 1]).max() < 0.06
    final = run.final()
    assert final.fields["x_m"] == pytest.approx(6.0, abs=TOL_M)     # the fused pose it stopped on
    assert np.array(final.fields["cov"]).shape == (3, 3)


def test_follow_to_a_point_behind_turns_around_first_and_changes_lane_without_overshoot():
    loop = Loop(start=(5.0, 0.0, 0.0), seed=2)
    loop.start("g1", [Follow(-0.4, 1.0, speed_mps=0.3)])
    run = loop.until_done()
    xy = truth(run)
    assert run.kinds()[-1] == "goal_reached"
    assert abs(xy[-1, 0] - 1.0) <= TOL_M and xy[:, 0].min() >= 1.0 - TOL_M
    assert yaw_error(xy[-1, 2], math.pi) < math.radians(3.0)     # it drove facing its way
    assert xy[:, 1].min() > -0.4 - 0.025                          # joined the lane, little overshoot (bias unlearnt)
    assert abs(xy[-1, 1] + 0.4) < 0.01
    commands = np.array([c for c in run.commands if c is not None])
    assert commands[:, 0].min() >= 0.0                            # never drives backwards
    assert commands[:, 0].max() <= 0.3 + 1e-12                    # the task's speed


def test_turn_around_snaps_to_the_axis_and_the_settle_corrects_the_odometry_heading():
    # the fused yaw drifts 3 % of each turn (a wheel-base error) until an image after the turn
    loop = Loop(start=(2.0, 0.0, math.radians(10.0)), seed=3, odometry_yaw_error=0.03)
    loop.start("g1", [TurnAround()])
    run = loop.until_done()
    assert run.kinds()[-1] == "goal_reached"
    assert yaw_error(loop.plant.pose[2], math.pi) <= YAW_TOL_RAD      # the axis, not 10 deg + 180
    # without the settle phase the same robot ends on the odometry's error (3 % of 170 deg)
    blind = Loop(start=(2.0, 0.0, math.radians(10.0)), seed=3, odometry_yaw_error=0.03, vision=False,
                 params=dataclasses.replace(PARAMS, vision_enabled=False))
    blind.start("g1", [TurnAround()])
    blind.until_done()
    assert yaw_error(blind.plant.pose[2], math.pi) > math.radians(4.0)
    back = Loop(start=(2.0, 0.1, math.radians(-170.0)), seed=4)
    back.start("g2", [TurnAround()])
    back.until_done()
    assert yaw_error(back.plant.pose[2], 0.0) <= YAW_TOL_RAD


def test_settle_waits_for_an_image_then_gives_up_after_its_timeout():
    seen = Loop(seed=5)
    seen.start("g", [TurnTo(1.0)])
    seen_s = seen.until_done().t_s[-1]
    unseen = Loop(seed=5, vision=False)          # the camera stopped: no image after the turn
    unseen.start("g", [TurnTo(1.0)])
    unseen_run = unseen.until_done()
    assert unseen_run.kinds()[-1] == "goal_reached"
    assert unseen_run.t_s[-1] - seen_s >= PARAMS.settle_timeout_s - 0.5      # simulated seconds
    assert yaw_error(unseen.plant.pose[2], 1.0) <= YAW_TOL_RAD


def test_go_to_with_a_final_heading():
    loop = Loop(start=(0.0, 0.0, 0.0), seed=6)
    loop.start("g1", [GoTo(2.5, -0.5, yaw_rad=math.pi / 2)])
    run = loop.until_done()
    x, y, yaw = loop.plant.pose
    assert run.kinds()[-1] == "goal_reached"
    assert math.hypot(x - 2.5, y + 0.5) <= TOL_M + 0.005     # the pose noise is 2 mm
    assert yaw_error(yaw, math.pi / 2) <= YAW_TOL_RAD
    loop.start("g2", [GoTo(0.5, 0.3)])                       # behind: turns towards it first
    loop.until_done()
    x, y, _ = loop.plant.pose
    assert math.hypot(x - 0.5, y - 0.3) <= TOL_M + 0.005


def test_the_demo_mission_reaches_every_task_within_the_targets():
    loop = Loop(start=(0.0, 0.0, 0.0), seed=7, odometry_yaw_error=0.03)
    loop.start("demo", DEMO)
    run = loop.until_done()
    final = run.final()
    assert final.kind == "goal_reached"
    ends = final.fields["task_ends"]
    assert [end["task"] for end in ends] == [task_to_wire(task) for task in DEMO]
    assert [end["task_index"] for end in ends] == [0, 1, 2, 3]
    xy = truth(run)
    t = np.array(run.t_s)
    for index, (task, end) in enumerate(zip(DEMO, ends, strict=True)):
        x, y, yaw = xy[int(np.searchsorted(t, end["t_s"]))]
        if isinstance(task, Follow):
            assert abs(x - task.to_x_m) <= TOL_M + 0.005, index
            assert abs(y - task.lateral_m) <= 0.03, index
        else:
            assert yaw_error(yaw, 0.0 if index == 3 else math.pi) <= math.radians(2.0), index
    back = (t > ends[1]["t_s"]) & (t < ends[2]["t_s"]) & (xy[:, 0] < 6.0)   # the offset lane, joined
    assert np.sqrt(np.mean((xy[back, 1] - 0.4) ** 2)) < 0.015
    assert np.abs(xy[:, 1]).max() < 0.72                       # inside the drivable corridor throughout


def test_commands_stay_within_the_speed_and_acceleration_limits():
    loop = Loop(start=(0.0, 0.3, math.radians(-20.0)), seed=8)
    loop.start("g", (*DEMO, GoTo(3.0, -0.3, 1.0), Wait(1.0)))
    run = loop.until_done()
    assert run.kinds()[-1] == "goal_reached"
    commands = np.array([(0.0, 0.0) if c is None else c for c in run.commands])
    assert np.abs(commands[:, 0]).max() <= PARAMS.cruise_mps + 1e-12
    assert np.abs(commands[:, 1]).max() <= min(PARAMS.turn_radps, PARAMS.max_angular_radps) + 1e-12
    rates = np.abs(np.diff(commands, axis=0)) / PERIOD_S
    assert rates[:, 0].max() <= PARAMS.max_accel_mps2 * (1 + 1e-9)
    assert rates[:, 1].max() <= PARAMS.angular_accel_radps2 * (1 + 1e-9)
    # and each wheel within the ramp the daemon's Safety applies, so the wheels get what is commanded
    half = PARAMS.wheel_base_m / 2.0
    wheels = np.stack([commands[:, 0] - commands[:, 1] * half, commands[:, 0] + commands[:, 1] * half], axis=1)
    assert np.abs(np.diff(wheels, axis=0)).max() / PERIOD_S <= PARAMS.max_accel_mps2 * (1 + 1e-9)
    assert commands[-1].tolist() == [0.0, 0.0]


def test_progress_at_the_configured_rate_with_distance_to_go_and_lateral_error():
    loop = Loop(start=(0.0, 0.1, 0.0), seed=9)
    loop.start("g", [Follow(0.0, 4.0)])
    run = loop.until_done()
    progress = [e for e in run.events if e.kind == "goal_progress"]
    times = np.array([e.t_s for e in progress])
    assert len(progress) >= 10
    period_s = 1.0 / PARAMS.progress_rate_hz      # simulated seconds, on a fixed schedule
    assert np.abs(np.diff(times) - period_s).max() <= PERIOD_S + 1e-9
    first, last = progress[0].fields, progress[-1].fields
    assert first["distance_to_go_m"] > last["distance_to_go_m"] >= 0.0
    assert first["lateral_error_m"] == pytest.approx(0.1, abs=0.02)      # fused y - lateral_m, left positive
    assert {"task_index", "tasks", "task", "elapsed_s"} <= first.keys()
    assert first["task"] == {"task": "follow", "lateral_m": 0.0, "to_x_m": 4.0}
    assert all(e.goal_id == "g" and e.kind in EVENT_KINDS for e in run.events)


def test_cancel_preempt_and_fail_end_the_goal_with_the_final_pose():
    loop = Loop(seed=10)
    navigator = loop.navigator
    assert not navigator.cancel(0.0) and not navigator.preempt(0.0, "teleop client ab") and not navigator.fail(0.0, "x", "y")
    assert navigator.status()["state"] == "idle" and navigator.status()["last"] is None
    loop.start("g1", [Follow(0.0, 8.0)])
    loop.for_seconds(3.0)
    status = navigator.status()
    assert status["state"] == "running" and status["goal_id"] == "g1" and status["task_index"] == 0
    assert 0.0 < status["distance_to_go_m"] < 8.0 and status["elapsed_s"] == pytest.approx(3.0, abs=0.01)
    loop.start("g2", [Follow(0.0, 8.0)])                    # a new goal preempts the running one
    loop.for_seconds(1.0)
    assert navigator.preempt(loop.t_s, "teleop client 0a1b")
    assert navigator.update(loop.t_s, loop.plant.pose, COV, 0.0) is None       # nothing commanded any more
    loop.start("g3", [Wait(10.0)])
    loop.for_seconds(1.0)
    assert navigator.cancel(loop.t_s, "cancelled by client 0c")
    loop.start("g4", [Follow(0.0, 8.0)])
    loop.for_seconds(1.0)
    assert navigator.fail(loop.t_s, "link_down", "MCU link lost")
    loop.run.events += navigator.take_events()
    ends = [e for e in loop.run.events if e.kind not in ("goal_accepted", "goal_progress")]
    assert [(e.goal_id, e.kind) for e in ends] == [("g1", "goal_preempted"), ("g2", "goal_preempted"),
                                                   ("g3", "goal_cancelled"), ("g4", "goal_failed")]
    assert ends[0].fields["by"] == "goal g2" and ends[1].fields["by"] == "teleop client 0a1b"
    assert ends[3].fields["cause"] == "link_down" and ends[3].detail == "MCU link lost"
    for event in ends:
        assert {"x_m", "y_m", "yaw_rad", "cov", "task_index", "tasks", "task"} <= event.fields.keys()
        assert math.isfinite(event.fields["x_m"])
    assert navigator.status()["last"] == {"goal_id": "g4", "outcome": "failed", "cause": "link_down"}
    assert not navigator.active


def test_a_robot_that_does_not_move_fails_as_stalled():
    navigator = Navigator(PARAMS)
    navigator.start("g", (Follow(0.0, 3.0),), 0.0)
    t_s, command = 0.0, None
    while navigator.active and t_s < 30.0:
        t_s += PERIOD_S
        command = navigator.update(t_s, (0.0, 0.0, 0.0), COV, t_s - 0.1)    # pushing against a wall
    final = navigator.take_events()[-1]
    assert final.kind == "goal_failed" and final.fields["cause"] == "stalled"
    assert command == (0.0, 0.0)
    assert t_s == pytest.approx(PARAMS.stall_s, abs=1.0)


def test_a_follow_already_at_its_x_and_a_zero_wait_are_reached_at_once():
    navigator = Navigator(PARAMS)
    navigator.start("g", (Follow(0.0, 1.0), Wait(0.0)), 0.0)
    assert navigator.update(0.01, (1.01, 0.0, 0.0), COV, None) == (0.0, 0.0)
    kinds = [e.kind for e in navigator.take_events()]
    assert kinds == ["goal_accepted", "goal_reached"]
    with pytest.raises(ValueError):
        navigator.start("g", (), 0.0)


def test_a_goal_started_at_speed_too_close_to_stop_backs_up_to_its_point_within_the_limits():
    loop = Loop(seed=11)
    loop.start("g1", [Follow(0.0, 8.0)])
    while loop.plant.pose[0] < 4.9:
        loop.step()
    loop.start("g2", [Follow(0.0, 5.0)])         # 0.1 m ahead at 0.4 m/s: braking needs 0.16 m
    run = loop.until_done()
    assert run.kinds()[-1] == "goal_reached" and run.final().goal_id == "g2"
    xy = truth(run)
    assert xy[:, 0].max() > 5.0 + TOL_M           # it did pass the point ...
    assert abs(xy[-1, 0] - 5.0) <= TOL_M + 0.005  # ... and came back to it
    commands = np.array([(0.0, 0.0) if c is None else c for c in run.commands])
    rates = np.abs(np.diff(commands, axis=0)) / PERIOD_S
    assert rates[:, 0].max() <= PARAMS.max_accel_mps2 * (1 + 1e-9)   # across the preemption too


def test_the_demo_mission_on_the_estimators_fused_pose():
    # x is odometry's here (vision gives y and yaw only): the along error is the filter's common
    # scale error times the distance, not the navigator's; lateral and heading are vision's
    loop = EstimatorLoop(seed=12)
    loop.start("demo", DEMO)
    run = loop.until_done()
    final = run.final()
    assert final.kind == "goal_reached"
    xy, t = truth(run), np.array(run.t_s)
    for index, (task, end) in enumerate(zip(DEMO, final.fields["task_ends"], strict=True)):
        x, y, yaw = xy[int(np.searchsorted(t, end["t_s"]))]
        if isinstance(task, Follow):
            assert abs(y - task.lateral_m) <= 0.03, index
            assert abs(x - task.to_x_m) <= 0.03 * 8.0, index
            assert abs(end["x_m"] - task.to_x_m) <= TOL_M, index       # the goal is met on the fused x
        else:
            assert yaw_error(yaw, 0.0 if index == 3 else math.pi) <= math.radians(2.0), index
    assert np.abs(xy[:, 1]).max() < 0.72


def test_a_turn_along_the_corridor_that_no_image_confirms_fails_not_localised():
    # facing along the corridor the camera must see the vanishing point: no accepted image after
    # the turn means the heading is not what the filter believes (odometry lost part of the turn)
    loop = Loop(seed=13, vision=False)
    loop.start("g", [TurnAround(), Follow(0.0, -3.0)])
    run = loop.until_done()
    final = run.final()
    assert final.kind == "goal_failed" and final.fields["cause"] == "not_localised"
    assert "not confirmed" in final.detail and final.fields["task_index"] == 0
    assert abs(loop.plant.pose[0]) < 0.01             # the follow never started
    assert run.commands[-1] in ((0.0, 0.0), None)

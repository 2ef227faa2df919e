"""The demo's parts: the mission summary against the truth on a synthetic log with known errors,
the plot's goal marks, and one short mission through a real ``robotd --sim``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robotd import records
from robotd.logfile import LogWriter
from robotd.mission_report import format_summary, stop_goal
from robotd.mission_summary import Target, goal_targets, summarise, target_checks
from robotd.simchild import default_config
from robotd.tools import dump_cli

FOLLOW = {"task": "follow", "lateral_m": 0.0, "to_x_m": 4.0}
TURN = {"task": "turn_around"}
END_X_M, TRUE_Y_M, TRUE_YAW_RAD = 4.02, 0.01, 0.002      # where the follow truly ends
TURN_END_YAW_RAD = math.pi - 0.01                        # where the turn truly ends
FUSED_DY_M, FUSED_DYAW_RAD = 0.005, 0.001                # fused minus truth, always
ODOM_DY_M, ODOM_DYAW_RAD = 0.1, 0.05                     # odometry minus truth, always
POSE_AGE_S = 0.002
TRUE_PARAMS = {"k_r": 0.98, "k_l": 1.02, "k_b": 1.03}
ESTIMATED = (0.99, 1.01, 1.02)


def truth_at(t_s: float) -> tuple[float, float, float]:
    """The scripted run: follow at y = 1 cm to x = 4.02 m over 8 s, then a turn in place over 3 s."""
    if t_s <= 8.0:
        return END_X_M * t_s / 8.0, TRUE_Y_M, TRUE_YAW_RAD
    share = min(t_s - 8.0, 3.0) / 3.0
    return END_X_M, TRUE_Y_M, TRUE_YAW_RAD + share * (TURN_END_YAW_RAD - TRUE_YAW_RAD)


def goal_event(log: LogWriter, t_s: float, kind: str, goal_id: str, task: dict, index: int,
               pose: tuple[float, float, float] | None = None) -> None:
    fields = {"goal_id": goal_id, "task_index": index, "tasks": 1, "task": task}
    if pose is not None:
        fields.update(x_m=pose[0], y_m=pose[1], yaw_rad=pose[2], cov=np.eye(3).tolist())
    log.write("event", t_s, records.event_body(kind, "", **fields))


def write_mission_log(path) -> None:
    """Truth at 100 Hz, fused and odometry poses at 50 Hz with constant offsets, vision results
    (20 of 30 accepted in the mission, one more before it), two goals and a collision."""
    log = LogWriter(path, default_config(160, 120), metadata={"truth_params": TRUE_PARAMS}, flush_each_record=False)
    for k in range(-50, 1151):                # truth from t = -0.5 s to 11.5 s
        t_s = k * 0.01
        log.write("truth", t_s, records.planar_pose_body(*truth_at(t_s)), t_sensor_s=t_s)
        if k % 2 == 0 and 0 <= k <= 1100:
            x_m, y_m, yaw_rad = truth_at(t_s)
            state = [x_m, y_m + FUSED_DY_M, yaw_rad + FUSED_DYAW_RAD, *ESTIMATED]
            log.write("pose", t_s + POSE_AGE_S, records.state_pose_body(state, (np.eye(6) * 1e-4).tolist()), t_sensor_s=t_s)
            log.write("odom", t_s + POSE_AGE_S, records.planar_pose_body(x_m, y_m + ODOM_DY_M, yaw_rad + ODOM_DYAW_RAD),
                      t_sensor_s=t_s)
    for k in range(-1, 30):
        body = {"ok": True, "decision": {"accepted": k >= 0 and k % 3 != 2}}
        log.write("vision", k * 0.1 + 0.05, body, t_sensor_s=k * 0.1)
    goal_event(log, 0.0, "goal_accepted", "a1", FOLLOW, 0)
    goal_event(log, 4.0, "goal_progress", "a1", FOLLOW, 0)
    log.write("event", 5.0, records.event_body("sim_collision", "right wall: robot stopped at x=2.5"))
    goal_event(log, 8.0, "goal_reached", "a1", FOLLOW, 1, (4.0, 0.0, 0.0))   # task_index = tasks at the end
    goal_event(log, 8.0, "goal_accepted", "b2", TURN, 0)
    goal_event(log, 11.0, "goal_reached", "b2", TURN, 1, (4.0, 0.0, math.pi))
    log.close()


@pytest.fixture(scope="module")
def mission_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("mission") / "mission.log"
    write_mission_log(path)
    return path


def test_targets_chain_a_turn_onto_the_previous_goal():
    targets = goal_targets([FOLLOW, TURN, {"task": "follow", "lateral_m": 0.4, "to_x_m": 1.0}, TURN], (0.0, 0.0, 0.0))
    assert targets == [Target(4.0, 0.0, 0.0), Target(4.0, 0.0, -math.pi), Target(1.0, 0.4, math.pi),
                       Target(1.0, 0.4, 0.0)]


def test_each_goal_is_judged_against_the_truth_at_its_end(mission_log):
    follow, turn = summarise(mission_log).goals
    assert (follow.number, follow.goal_id, follow.task, follow.outcome) == (1, "a1", FOLLOW, "reached")
    assert follow.along_m == pytest.approx(END_X_M - 4.0, abs=1e-12)
    assert follow.lateral_m == pytest.approx(TRUE_Y_M, abs=1e-12)
    assert follow.heading_deg == pytest.approx(math.degrees(TRUE_YAW_RAD), abs=1e-9)
    assert follow.fused_lateral_m == pytest.approx(-TRUE_Y_M, abs=1e-12)   # the event's fused pose minus truth
    assert follow.driven_m == pytest.approx(END_X_M, abs=1e-9)
    assert follow.tracking_rms_m == pytest.approx(TRUE_Y_M, abs=1e-12)
    # the turn should have kept the follow's target position and faced the other way
    assert (turn.task, turn.target) == (TURN, Target(4.0, 0.0, -math.pi))
    assert turn.along_m == pytest.approx(END_X_M - 4.0, abs=1e-12)
    assert turn.heading_deg == pytest.approx(-math.degrees(0.01), abs=1e-9)
    assert turn.tracking_rms_m is None and turn.driven_m == pytest.approx(END_X_M, abs=1e-9)
    assert follow.truth_gap_s == turn.truth_gap_s == 0.0      # the truth goes on past both ends


def test_mission_figures_over_the_time_it_ran(mission_log):
    s = summarise(mission_log)
    assert (s.t_start_s, s.t_end_s) == (0.0, 11.0)
    assert s.fused["rms_lateral_m"] == pytest.approx(FUSED_DY_M, rel=1e-9)
    assert s.fused["rms_yaw_deg"] == pytest.approx(math.degrees(FUSED_DYAW_RAD), rel=1e-6)
    assert s.fused["rms_x_m"] == pytest.approx(0.0, abs=1e-12)
    assert s.odometry["rms_lateral_m"] == pytest.approx(ODOM_DY_M, rel=1e-9)
    assert s.odometry["rms_yaw_deg"] == pytest.approx(math.degrees(ODOM_DYAW_RAD), rel=1e-6)
    assert s.wheel_params == dict(zip(("k_r", "k_l", "k_b"), ESTIMATED))
    assert s.true_wheel_params == TRUE_PARAMS
    assert (s.vision_results, s.vision_accepted) == (30, 20)            # the one before the mission left out
    assert s.pose_age_p50_ms == pytest.approx(POSE_AGE_S * 1e3, rel=1e-6)
    assert s.pose_age_p99_ms == pytest.approx(POSE_AGE_S * 1e3, rel=1e-6)
    assert s.collisions == ("right wall: robot stopped at x=2.5",)
    assert s.driven_m == pytest.approx(END_X_M, abs=1e-9)


def test_targets_hold_except_the_collision(mission_log):
    s = summarise(mission_log)
    checks = {c.name: c for c in target_checks(s)}
    assert [name for name, c in checks.items() if not c.ok] == ["collisions"]
    assert checks["final lateral error, worst"].measured == "1.0 cm"
    assert checks["final heading error, worst"].measured == "0.57 deg"
    assert checks["final along error / distance driven, worst"].measured == f"{100 * 0.02 / END_X_M:.2f} %"
    text = format_summary(s, target_checks(s))
    assert "20 of 30 results accepted" in text and "k_r 0.9900 (true 0.9800)" in text
    assert stop_goal(s).number == 2       # all reached: the last goal


def test_plot_marks_the_goals_and_the_collision(mission_log, tmp_path):
    out = tmp_path / "mission.png"
    assert dump_cli.main([str(mission_log), "plot", "-o", str(out)]) == 0
    import cv2

    image = cv2.imread(str(out))
    assert image is not None and image.shape[0] > 500


@pytest.mark.daemon
def test_a_short_follow_through_a_real_robotd_sim(tmp_path):
    from robotd.mission_trial import Trial, run_mission, trial_config

    config = trial_config(True)
    # this checks the plumbing, not the localisation guard: a starved daemon on a loaded machine
    # (few vision results for seconds) must not fail the goal as localisation_uncertain here
    config["safety"].update(max_yaw_std_deg=30.0, max_lateral_std_m=0.5)
    trial = Trial("vision on", config, tmp_path)
    trial.start()
    try:
        trial.wait_ready()
        runs = run_mission(trial, [{"task": "follow", "lateral_m": 0.0, "to_x_m": 2.0}])
    finally:
        assert trial.stop() == 0
    assert [run.final["kind"] for run in runs] == ["goal_reached"]
    (log,) = trial.log_files()
    (goal,) = summarise(log).goals
    assert goal.reached and goal.goal_id == runs[0].goal_id
    # the truth in the log says the robot drove the 2 m (a loose bound: this checks the plumbing,
    # tests/navigation the accuracy)
    assert goal.driven_m == pytest.approx(2.0, abs=0.1) and abs(goal.lateral_m) < 0.05

"""Goal parsing: the wire form of every task, and every refusal naming the field (and the index)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from robotd.config import config_from_dict
from robotd.navigation.tasks import (
    MAX_TASKS,
    Follow,
    GoalLimits,
    GoalRejected,
    GoTo,
    TurnAround,
    TurnTo,
    Wait,
    parse_goal,
    task_to_wire,
)

REPO_ROOT = Path(__file__).resolve().parents[2]
CAMERA_INFO = {
    "image_width": 640, "image_height": 480, "camera_name": "test",
    "camera_matrix": {"rows": 3, "cols": 3, "data": [500.0, 0, 319.5, 0, 500.0, 239.5, 0, 0, 1]},
    "distortion_model": "plumb_bob",
    "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.0, 0.0, 0, 0, 0]},
}
# corridor 2.0 m wide, robot 0.36 m, margin 0.10: |y| <= 0.72; end walls at -1 and 10: x in [-0.72, 9.72]
LIMITS = GoalLimits(max_abs_y_m=0.72, x_range_m=(-0.72, 9.72), max_speed_mps=0.5, corridor_half_width_m=1.0,
                    robot_half_width_m=0.18, wall_margin_m=0.10, end_walls_m=(-1.0, 10.0))


def rejected(args, limits: GoalLimits = LIMITS) -> str:
    with pytest.raises(GoalRejected) as caught:
        parse_goal(args, limits)
    return str(caught.value)


def test_limits_from_the_config_shrink_the_corridor_and_its_ends_by_half_the_robot_and_the_margin():
    data = yaml.safe_load((REPO_ROOT / "robotd.example.yaml").read_text())
    data["camera"]["calibration"] = CAMERA_INFO
    data["corridor"].update(width_m=2.0, start_x_m=-1.0, end_x_m=10.0)
    data["robot"]["width_m"] = 0.36
    data.setdefault("navigation", {})["wall_margin_m"] = 0.10
    data.setdefault("safety", {})["max_linear_mps"] = 0.45
    limits = GoalLimits.from_config(config_from_dict(data, "test.yaml"))
    assert limits.max_abs_y_m == pytest.approx(0.72)
    assert limits.x_range_m == pytest.approx((-0.72, 9.72))
    assert limits.max_speed_mps == 0.45
    del data["corridor"]["start_x_m"], data["corridor"]["end_x_m"]
    assert GoalLimits.from_config(config_from_dict(data, "test.yaml")).x_range_m is None


def test_every_task_parses_and_goes_back_to_the_same_wire_form():
    wires = [{"task": "follow", "lateral_m": 0.3, "to_x_m": 8}, {"task": "follow", "lateral_m": -0.2, "to_x_m": 1.0,
                                                                 "speed_mps": 0.25},
             {"task": "go_to", "x_m": 2.0, "y_m": -0.5}, {"task": "go_to", "x_m": 2.0, "y_m": 0.5, "yaw_rad": 1.5},
             {"task": "turn_to", "yaw_rad": -3.0}, {"task": "turn_around"}, {"task": "wait", "duration_s": 2}]
    tasks = parse_goal({"mission": wires}, LIMITS)
    assert tasks == (Follow(0.3, 8.0), Follow(-0.2, 1.0, 0.25), GoTo(2.0, -0.5), GoTo(2.0, 0.5, 1.5), TurnTo(-3.0),
                     TurnAround(), Wait(2.0))
    assert [task_to_wire(task) for task in tasks] == wires
    assert parse_goal(wires[0], LIMITS) == (Follow(0.3, 8.0),)
    assert all(isinstance(value, float) for value in vars(tasks[0]).values() if value is not None)


def test_a_target_outside_the_corridor_names_the_field_the_index_and_the_arithmetic():
    message = rejected({"mission": [{"task": "wait", "duration_s": 1}, {"task": "follow", "lateral_m": 0.9, "to_x_m": 5}]})
    assert message == ("mission[1].lateral_m = 0.9 is outside the drivable corridor |y| <= 0.72 m (half width 1.00 "
                       "less the robot's half width 0.18 and the margin 0.10)")
    assert rejected({"task": "go_to", "x_m": 1.0, "y_m": -0.73}).startswith("go_to.y_m = -0.73 is outside")
    parse_goal({"task": "go_to", "x_m": 1.0, "y_m": -0.72}, LIMITS)      # the edge itself is drivable


def test_a_target_beyond_the_end_walls_is_refused_and_none_without_end_walls():
    assert rejected({"task": "follow", "lateral_m": 0.0, "to_x_m": 9.8}) == (
        "follow.to_x_m = 9.8 is beyond the end wall: x <= 9.72 m (wall at 10.00 less the robot's half width "
        "0.18 and the margin 0.10)")
    assert rejected({"mission": [{"task": "go_to", "x_m": -0.8, "y_m": 0}]}).startswith(
        "mission[0].x_m = -0.8 is beyond the start wall: x >= -0.72 m (wall at -1.00")
    open_ends = GoalLimits(0.72, None, 0.5)
    assert parse_goal({"task": "follow", "lateral_m": 0.0, "to_x_m": 1e4}, open_ends) == (Follow(0.0, 1e4),)


@pytest.mark.parametrize(("value", "shown"), [(math.nan, "nan"), (math.inf, "inf"), (-math.inf, "-inf")])
def test_non_finite_numbers_are_refused_naming_the_field(value, shown):
    assert rejected({"task": "follow", "lateral_m": 0.0, "to_x_m": value}) == f"follow.to_x_m must be a finite number, got {shown}"
    assert rejected({"mission": [{"task": "turn_around"}, {"task": "turn_to", "yaw_rad": value}]}) == (
        f"mission[1].yaw_rad must be a finite number, got {shown}")


@pytest.mark.parametrize("value", [True, False, "0.3", None, [0.3], {"m": 0.3}])
def test_a_bool_string_or_container_is_not_a_number(value):
    args = {"task": "go_to", "x_m": 1.0, "y_m": value}
    if value is None:   # an absent optional may be sent as null; a required one may not
        assert rejected(args) == "go_to.y_m is missing (go_to needs x_m, y_m)"
        return
    assert rejected(args) == f"go_to.y_m must be a finite number, got {type(value).__name__} {value!r}"


def test_unknown_task_lists_the_tasks_and_suggests_the_close_one():
    assert rejected({"task": "fly"}) == "unknown task 'fly' (tasks: follow, go_to, turn_to, turn_around, wait)"
    assert rejected({"mission": [{"task": "turn_around"}, {"task": "goto", "x_m": 1, "y_m": 0}]}) == (
        "mission[1]: unknown task 'goto' (tasks: follow, go_to, turn_to, turn_around, wait, did you mean 'go_to'?)")
    assert "has no 'task'" in rejected({"mission": [{"lateral_m": 0.0}]})
    assert rejected({"mission": [{"task": "wait", "duration_s": 1}, 3]}) == "mission[1] must be a map with 'task', got int"


def test_unknown_and_missing_keys_are_refused_with_a_suggestion():
    assert rejected({"task": "follow", "lateral_m": 0.0, "to_x": 5}) == (
        "follow: unknown key 'to_x' (allowed: task, lateral_m, to_x_m, speed_mps, did you mean 'to_x_m'?)")
    assert rejected({"mission": [{"task": "follow", "lateral_m": 0.0}]}) == (
        "mission[0].to_x_m is missing (follow needs lateral_m, to_x_m)")
    assert rejected({"task": "turn_around", "yaw_rad": 1.0}).startswith("turn_around: unknown key 'yaw_rad'")
    assert rejected({"misson": []}) == "a goal needs 'task' or 'mission', got keys ['misson'] (did you mean 'mission'?)"
    assert rejected({"mission": [{"task": "turn_around"}], "task": "wait"}).startswith("goal: unknown key 'task'")
    assert rejected(["follow"]) == "a goal must be a map with 'task' or 'mission', got list"  # type: ignore[arg-type]


def test_empty_oversized_or_mistyped_missions_are_refused():
    assert rejected({"mission": []}) == "mission is empty"
    assert rejected({"mission": [{"task": "turn_around"}] * (MAX_TASKS + 1)}) == (
        f"mission has {MAX_TASKS + 1} tasks, at most {MAX_TASKS} are allowed")
    assert len(parse_goal({"mission": [{"task": "turn_around"}] * MAX_TASKS}, LIMITS)) == MAX_TASKS
    assert rejected({"mission": {"task": "turn_around"}}) == "mission must be a list of tasks, got dict"


def test_speeds_waits_and_headings_beyond_their_limits():
    assert rejected({"task": "follow", "lateral_m": 0, "to_x_m": 3, "speed_mps": 0.6}) == (
        "follow.speed_mps = 0.6 must be > 0 and <= 0.5 (safety.max_linear_mps)")
    assert rejected({"mission": [{"task": "follow", "lateral_m": 0, "to_x_m": 3, "speed_mps": 0}]}).startswith(
        "mission[0].speed_mps = 0 must be > 0")
    assert rejected({"task": "follow", "lateral_m": 0, "to_x_m": 3, "speed_mps": -0.1}).startswith("follow.speed_mps = -0.1")
    assert rejected({"task": "wait", "duration_s": 3601}) == "wait.duration_s = 3601 must be within [0, 3600] s"
    assert rejected({"task": "wait", "duration_s": -1}).startswith("wait.duration_s = -1 must be within")
    assert rejected({"task": "turn_to", "yaw_rad": 180}) == "turn_to.yaw_rad = 180 is beyond +-2 pi: headings are radians on the wire"
    assert rejected({"task": "go_to", "x_m": 0, "y_m": 0, "yaw_rad": -90}).startswith("go_to.yaw_rad = -90 is beyond")


_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20), st.floats(allow_nan=True), st.text(max_size=12))
_KEYS = st.sampled_from(["task", "mission", "lateral_m", "to_x_m", "speed_mps", "x_m", "y_m", "yaw_rad",
                         "duration_s", "follow", ""]) | st.text(max_size=8) | st.integers(-3, 3)
_VALUES = st.recursive(_SCALARS | st.sampled_from(["follow", "go_to", "turn_to", "turn_around", "wait"]),
                       lambda inner: st.lists(inner, max_size=4) | st.dictionaries(_KEYS, inner, max_size=5),
                       max_leaves=20)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(_KEYS, _VALUES, max_size=5))
def test_any_wire_data_is_parsed_or_refused_with_goal_rejected_never_another_error(args):
    try:
        tasks = parse_goal(args, LIMITS)
    except GoalRejected as exc:
        assert str(exc)
        return
    assert 1 <= len(tasks) <= MAX_TASKS
    for task in tasks:   # what is accepted is finite and goes back to the wire unchanged
        assert parse_goal(task_to_wire(task), LIMITS) == (task,)

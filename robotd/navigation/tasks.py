"""Navigation tasks and missions: the goal's wire form parsed, validated and written back.

A goal is one task or a mission (a list of tasks), in the corridor frame: x along the corridor, y
to the LEFT from the centreline, yaw counter-clockwise from +x, metres, radians and seconds
(docs/navigation.md). The wire form is the API's (docs/api.md)::

    {"task": "follow", "lateral_m": L, "to_x_m": X}          optional "speed_mps"
    {"task": "go_to", "x_m": X, "y_m": Y}                     optional "yaw_rad"
    {"task": "turn_to", "yaw_rad": A}
    {"task": "turn_around"}
    {"task": "wait", "duration_s": T}
    {"mission": [TASK, ...]}

:func:`parse_goal` refuses anything it cannot drive, before anything moves, with one
:class:`GoalRejected` whose message names the field (and the task's index in a mission).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from robotd.errors import RobotdError, close_match

if TYPE_CHECKING:
    from robotd.config import RobotConfig

MAX_TASKS = 100
"""Most tasks in one mission (a mission is one request: it must fit the API's message bound)."""
MAX_WAIT_S = 3600.0
"""Longest ``wait``, seconds (a longer pause is a mistake of units: milliseconds as seconds)."""
MAX_ABS_YAW_RAD = 2.0 * math.pi
"""Largest |yaw_rad| accepted: a larger value is most likely degrees sent as radians."""


@dataclass(frozen=True)
class Follow:
    """Hold the line y = ``lateral_m`` (corridor frame, left positive) while driving along x to
    ``to_x_m`` (in whichever direction it lies), then stop there; ``speed_mps`` None: the cruise speed."""

    lateral_m: float
    to_x_m: float
    speed_mps: float | None = None


@dataclass(frozen=True)
class GoTo:
    """Turn towards (``x_m``, ``y_m``), drive there on the straight line, stop; then turn to
    ``yaw_rad`` if given (None: keep the heading of arrival)."""

    x_m: float
    y_m: float
    yaw_rad: float | None = None


@dataclass(frozen=True)
class TurnTo:
    """Turn in place to the heading ``yaw_rad`` (the short way round)."""

    yaw_rad: float


@dataclass(frozen=True)
class TurnAround:
    """Turn in place to face the other way along the corridor axis (yaw 0 <-> pi, snapped to the axis)."""


@dataclass(frozen=True)
class Wait:
    """Stand still for ``duration_s`` seconds."""

    duration_s: float


def follow_heading_rad(x_m: float, to_x_m: float) -> float:
    """The heading a follow from ``x_m`` to ``to_x_m`` drives: 0 towards +x, pi towards -x."""
    return 0.0 if to_x_m > x_m else math.pi


def turn_around_heading_rad(yaw_rad: float) -> float:
    """The heading a turn_around from ``yaw_rad`` ends on: the other way along the corridor axis."""
    return math.pi if abs(math.remainder(yaw_rad, 2.0 * math.pi)) < math.pi / 2 else 0.0


Task = Follow | GoTo | TurnTo | TurnAround | Wait

TASK_NAMES: dict[type, str] = {Follow: "follow", GoTo: "go_to", TurnTo: "turn_to", TurnAround: "turn_around", Wait: "wait"}


class GoalRejected(RobotdError, ValueError):
    """A goal that cannot be driven; ``str(exc)`` is the reason, naming the field at fault."""


@dataclass(frozen=True)
class GoalLimits:
    """Where and how fast a goal may take the robot.

    Attributes
    ----------
    max_abs_y_m : float
        Largest |y| of a target: the corridor's half width less the robot's half width and the
        wall margin, metres.
    x_range_m : tuple of float or None
        (lowest, highest) target x: the end walls moved inwards by the robot's half width and the
        margin, metres; None when the corridor has no end walls.
    max_speed_mps : float
        Largest ``follow.speed_mps`` (``safety.max_linear_mps``).
    corridor_half_width_m, robot_half_width_m, wall_margin_m : float
        What ``max_abs_y_m`` was made of, for the messages.
    end_walls_m : tuple of float or None
        The end walls themselves (``corridor.start_x_m``, ``end_x_m``), for the messages.
    """

    max_abs_y_m: float
    x_range_m: tuple[float, float] | None
    max_speed_mps: float
    corridor_half_width_m: float = math.inf
    robot_half_width_m: float = 0.0
    wall_margin_m: float = 0.0
    end_walls_m: tuple[float, float] | None = None

    @classmethod
    def from_config(cls, config: RobotConfig) -> GoalLimits:
        """The limits of a validated configuration."""
        half_m = config.corridor.width_m / 2.0
        robot_half_m = config.robot.width_m / 2.0
        margin_m = config.navigation.wall_margin_m
        inset_m = robot_half_m + margin_m
        ends = config.navigation.x_range_m
        x_range = None if ends is None else (ends[0] + inset_m, ends[1] - inset_m)
        return cls(max_abs_y_m=max(0.0, half_m - inset_m), x_range_m=x_range,
                   max_speed_mps=config.safety.max_linear_mps, corridor_half_width_m=half_m,
                   robot_half_width_m=robot_half_m, wall_margin_m=margin_m, end_walls_m=ends)


# ---------------------------------------------------------------------------- parsing
def parse_goal(args: Mapping[str, Any], limits: GoalLimits) -> tuple[Task, ...]:
    """The tasks of a goal in its wire form, validated against ``limits``.

    Parameters
    ----------
    args : mapping
        ``{"task": NAME, ...fields}`` or ``{"mission": [TASK, ...]}`` (module docstring).
    limits : GoalLimits
        Where targets may lie and how fast the robot may be asked to drive.

    Returns
    -------
    tuple of Task
        One task, or the mission's tasks in order (1 to :data:`MAX_TASKS`).

    Raises
    ------
    GoalRejected
        Naming the field and, in a mission, the task's index: ``mission[1].lateral_m = 0.9 is
        outside the drivable corridor ...``.
    """
    if not isinstance(args, Mapping):
        raise GoalRejected(f"a goal must be a map with 'task' or 'mission', got {type(args).__name__}")
    if "mission" in args:
        _refuse_unknown(args, ("mission",), "goal")
        mission = args["mission"]
        if not isinstance(mission, list | tuple):
            raise GoalRejected(f"mission must be a list of tasks, got {type(mission).__name__}")
        if not mission:
            raise GoalRejected("mission is empty")
        if len(mission) > MAX_TASKS:
            raise GoalRejected(f"mission has {len(mission)} tasks, at most {MAX_TASKS} are allowed")
        return tuple(_parse_task(task, f"mission[{index}]", limits) for index, task in enumerate(mission))
    if "task" in args:
        return (_parse_task(args, "", limits),)
    hint = close_match(next(iter(args), ""), ("task", "mission"))
    said = f" (did you mean '{hint}'?)" if hint else ""
    raise GoalRejected(f"a goal needs 'task' or 'mission', got keys {sorted(map(str, args))}{said}")


def _parse_task(item: Any, where: str, limits: GoalLimits) -> Task:
    """One task; ``where`` is "" for a lone task and ``mission[i]`` inside a mission."""
    if not isinstance(item, Mapping):
        raise GoalRejected(f"{where or 'task'} must be a map with 'task', got {type(item).__name__}")
    if "task" not in item:
        raise GoalRejected(f"{where or 'goal'} has no 'task' (tasks: {', '.join(_PARSERS)})")
    name = item["task"]
    if not isinstance(name, str) or name not in _PARSERS:
        hint = close_match(name, _PARSERS)
        said = f", did you mean '{hint}'?" if hint else ""
        at = f"{where}: " if where else ""
        raise GoalRejected(f"{at}unknown task {name!r} (tasks: {', '.join(_PARSERS)}{said})")
    prefix = where or name
    required, optional, build = _PARSERS[name]
    _refuse_unknown(item, ("task", *required, *optional), prefix)
    for key in required:
        if item.get(key) is None:      # null is "not given": fine for an optional key only
            raise GoalRejected(f"{prefix}.{key} is missing ({name} needs {', '.join(required)})")
    values = {key: _number(item[key], f"{prefix}.{key}") for key in (*required, *optional)
              if key in item and item[key] is not None}
    return build(values, prefix, limits)


def _refuse_unknown(item: Mapping[str, Any], allowed: tuple[str, ...], prefix: str) -> None:
    for key in item:
        if key not in allowed:
            hint = close_match(key, allowed)
            said = f", did you mean '{hint}'?" if hint else ""
            raise GoalRejected(f"{prefix}: unknown key {key!r} (allowed: {', '.join(allowed)}{said})")


def _number(value: Any, field: str) -> float:
    # bool is an int in Python: true/false is never a distance
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise GoalRejected(f"{field} must be a finite number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise GoalRejected(f"{field} must be a finite number, got {value!r}")
    return float(value)


def _check_y(value: float, field: str, limits: GoalLimits) -> None:
    if abs(value) > limits.max_abs_y_m:
        raise GoalRejected(
            f"{field} = {value:g} is outside the drivable corridor |y| <= {limits.max_abs_y_m:.2f} m "
            f"(half width {limits.corridor_half_width_m:.2f} less the robot's half width "
            f"{limits.robot_half_width_m:.2f} and the margin {limits.wall_margin_m:.2f})")


def _check_x(value: float, field: str, limits: GoalLimits) -> None:
    if limits.x_range_m is None:
        return
    low, high = limits.x_range_m
    walls = limits.end_walls_m if limits.end_walls_m is not None else (low, high)
    why = (f"the robot's half width {limits.robot_half_width_m:.2f} and the margin {limits.wall_margin_m:.2f}")
    if value < low:
        raise GoalRejected(f"{field} = {value:g} is beyond the start wall: x >= {low:.2f} m "
                           f"(wall at {walls[0]:.2f} plus {why})")
    if value > high:
        raise GoalRejected(f"{field} = {value:g} is beyond the end wall: x <= {high:.2f} m "
                           f"(wall at {walls[1]:.2f} less {why})")


def _check_yaw(value: float, field: str) -> None:
    if abs(value) > MAX_ABS_YAW_RAD:
        raise GoalRejected(f"{field} = {value:g} is beyond +-2 pi: headings are radians on the wire")


def _follow(values: dict[str, float], prefix: str, limits: GoalLimits) -> Task:
    _check_y(values["lateral_m"], f"{prefix}.lateral_m", limits)
    _check_x(values["to_x_m"], f"{prefix}.to_x_m", limits)
    speed = values.get("speed_mps")
    if speed is not None and not 0.0 < speed <= limits.max_speed_mps:
        # an infinite limit: the caller checks structure only (robotctl), the daemon knows the limit
        bound = "" if math.isinf(limits.max_speed_mps) else f" and <= {limits.max_speed_mps:g} (safety.max_linear_mps)"
        raise GoalRejected(f"{prefix}.speed_mps = {speed:g} must be > 0{bound}")
    return Follow(values["lateral_m"], values["to_x_m"], speed)


def _go_to(values: dict[str, float], prefix: str, limits: GoalLimits) -> Task:
    _check_x(values["x_m"], f"{prefix}.x_m", limits)
    _check_y(values["y_m"], f"{prefix}.y_m", limits)
    yaw = values.get("yaw_rad")
    if yaw is not None:
        _check_yaw(yaw, f"{prefix}.yaw_rad")
    return GoTo(values["x_m"], values["y_m"], yaw)


def _turn_to(values: dict[str, float], prefix: str, limits: GoalLimits) -> Task:
    _check_yaw(values["yaw_rad"], f"{prefix}.yaw_rad")
    return TurnTo(values["yaw_rad"])


def _turn_around(values: dict[str, float], prefix: str, limits: GoalLimits) -> Task:
    return TurnAround()


def _wait(values: dict[str, float], prefix: str, limits: GoalLimits) -> Task:
    duration = values["duration_s"]
    if not 0.0 <= duration <= MAX_WAIT_S:
        raise GoalRejected(f"{prefix}.duration_s = {duration:g} must be within [0, {MAX_WAIT_S:g}] s")
    return Wait(duration)


_Builder = Callable[[dict[str, float], str, GoalLimits], Task]
# task name -> (required keys, optional keys, builder); the order is the one messages list
_PARSERS: dict[str, tuple[tuple[str, ...], tuple[str, ...], _Builder]] = {
    "follow": (("lateral_m", "to_x_m"), ("speed_mps",), _follow),
    "go_to": (("x_m", "y_m"), ("yaw_rad",), _go_to),
    "turn_to": (("yaw_rad",), (), _turn_to),
    "turn_around": ((), (), _turn_around),
    "wait": (("duration_s",), (), _wait),
}


# ---------------------------------------------------------------------------- back to the wire
def task_to_wire(task: Task) -> dict:
    """The wire form of one task (for status, events, robotctl and logs); optional fields only when set."""
    if isinstance(task, Follow):
        wire: dict = {"task": "follow", "lateral_m": task.lateral_m, "to_x_m": task.to_x_m}
        if task.speed_mps is not None:
            wire["speed_mps"] = task.speed_mps
        return wire
    if isinstance(task, GoTo):
        wire = {"task": "go_to", "x_m": task.x_m, "y_m": task.y_m}
        if task.yaw_rad is not None:
            wire["yaw_rad"] = task.yaw_rad
        return wire
    if isinstance(task, TurnTo):
        return {"task": "turn_to", "yaw_rad": task.yaw_rad}
    if isinstance(task, TurnAround):
        return {"task": "turn_around"}
    return {"task": "wait", "duration_s": task.duration_s}


def task_name(task: Task) -> str:
    """The wire name of a task (``follow``, ``go_to``, ...)."""
    return TASK_NAMES[type(task)]

"""The navigator: a goal's tasks in turn, the command for each fused pose, and the goal's events.

Pure and clock-free: the daemon calls :meth:`Navigator.update` once per batch of encoder samples
with the newest fused pose and the time, and publishes what :meth:`Navigator.take_events` returns.
Each task becomes motions (:mod:`robotd.navigation.motions`) when it starts, from the pose it
starts at:

* ``follow``: turn in place to face along the corridor towards ``to_x_m`` if the robot faces more
  than 45 deg away from that direction, then drive on the line y = ``lateral_m`` to ``to_x_m``;
* ``go_to``: turn towards the point if more than 20 deg off, drive on the straight line from the
  start to it, then turn to ``yaw_rad`` if given;
* ``turn_to`` / ``turn_around``: one turn (turn_around: to pi when |yaw| < pi/2, else to 0);
* ``wait``: hold still.

Every command goes through one rate limiter (the safety section's linear acceleration, per axis
and per wheel, and the navigation section's angular acceleration), and the daemon's Safety still clips what reaches the
wheels. The daemon's guard (:mod:`robotd.navigation.guard`) and Safety stops end a goal through
:meth:`Navigator.fail`; teleop through :meth:`Navigator.preempt`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from robotd.angles import wrap_angle
from robotd.navigation.follower import FollowerGains, Line, LineFollower
from robotd.navigation.motions import Drive, Hold, Inputs, Motion, Pose, Turn
from robotd.navigation.profile import Profile, RateLimiter
from robotd.navigation.tasks import (
    Follow,
    GoTo,
    Task,
    TurnAround,
    TurnTo,
    Wait,
    follow_heading_rad,
    task_name,
    task_to_wire,
    turn_around_heading_rad,
)

if TYPE_CHECKING:
    from robotd.config import RobotConfig

EVENT_KINDS = ("goal_accepted", "goal_progress", "goal_reached", "goal_failed", "goal_cancelled", "goal_preempted")


@dataclass(frozen=True)
class NavParams:
    """How goals are driven.

    Attributes
    ----------
    cruise_mps, turn_radps : float
        Default forward speed of a drive, top turn rate in place.
    max_linear_mps, max_angular_radps, max_accel_mps2 : float
        The safety section's limits (no command exceeds them).
    angular_accel_radps2 : float
        Largest rate of change of the turn rate command.
    position_tolerance_m, yaw_tolerance_rad : float
        A drive ends within the first of its stop point, a turn within the second of its heading.
    progress_rate_hz : float
        ``goal_progress`` events per second while a goal runs.
    vision_enabled : bool
        False: odometry only; the settle phase after a turn only waits ``settle_still_s``.
    gains : FollowerGains
        The path follower's gains.
    plan_accel_fraction : float
        The profiles plan with this fraction of the acceleration limits, so braking never needs
        more than the limiter allows and steering corrections keep some headroom.
    settle_still_s, settle_timeout_s : float
        The settle phase (:class:`robotd.navigation.motions.Turn`).
    max_turn_corrections : int
        Most re-turns after a settle.
    stall_s : float
        A goal fails with cause ``stalled`` when a drive or turn has made no progress (1 cm, 1 deg)
        for this long (the robot pushes against something).
    """

    cruise_mps: float
    turn_radps: float
    max_linear_mps: float
    max_angular_radps: float
    max_accel_mps2: float
    angular_accel_radps2: float
    position_tolerance_m: float
    yaw_tolerance_rad: float
    progress_rate_hz: float
    vision_enabled: bool = True
    wheel_base_m: float | None = None
    gains: FollowerGains = FollowerGains()
    plan_accel_fraction: float = 0.6
    settle_still_s: float = 0.15
    settle_timeout_s: float = 3.0
    max_turn_corrections: int = 3
    stall_s: float = 5.0

    @classmethod
    def from_config(cls, config: RobotConfig) -> NavParams:
        """The parameters of a validated configuration (navigation and safety sections, vision.enabled)."""
        nav, safety = config.navigation, config.safety
        return cls(cruise_mps=nav.cruise_mps, turn_radps=nav.turn_radps, max_linear_mps=safety.max_linear_mps,
                   max_angular_radps=safety.max_angular_radps, max_accel_mps2=safety.max_accel_mps2,
                   angular_accel_radps2=nav.angular_accel_radps2, position_tolerance_m=nav.position_tolerance_m,
                   yaw_tolerance_rad=math.radians(nav.yaw_tolerance_deg), progress_rate_hz=nav.progress_rate_hz,
                   vision_enabled=config.vision.enabled, wheel_base_m=config.robot.wheel_base_m)


@dataclass(frozen=True)
class GoalEvent:
    """One goal event, published on the ``event`` topic as ``{"t_s", "kind", "detail", "goal_id", **fields}``.

    ``fields`` holds plain floats, ints, strings and lists only (msgpack-able): see docs/navigation.md.
    """

    kind: str
    goal_id: str
    t_s: float
    detail: str
    fields: dict


@dataclass
class _Goal:
    goal_id: str
    tasks: tuple[Task, ...]
    start_t_s: float
    index: int = 0
    motions: list[Motion] | None = None     # the current task's motions, built when it starts
    next_progress_t_s: float = 0.0
    best_to_go: float = math.inf
    progress_t_s: float = 0.0
    task_ends: list | None = None


class Navigator:
    """Drives one goal at a time on the fused pose (module docstring).

    Parameters
    ----------
    params : NavParams
        Speeds, limits, tolerances, gains.
    """

    def __init__(self, params: NavParams) -> None:
        self.params = params
        p = params
        fraction = p.plan_accel_fraction
        self._follower = LineFollower(p.gains, min(p.turn_radps, p.max_angular_radps))
        self._turn_profile = Profile(cruise=min(p.turn_radps, p.max_angular_radps),
                                     accel=fraction * p.angular_accel_radps2,
                                     stop=0.3 * p.yaw_tolerance_rad, creep=0.05)
        self._limiter = RateLimiter(p.max_accel_mps2, p.angular_accel_radps2, p.wheel_base_m)
        self._goal: _Goal | None = None
        self._events: list[GoalEvent] = []
        self._pose: Pose | None = None
        self._cov = np.full((3, 3), math.nan)
        self._last: dict | None = None
        self._t_s = 0.0                     # time of the last update (for status)

    # ---- requests ---------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        """A goal runs."""
        return self._goal is not None

    def start(self, goal_id: str, tasks: tuple[Task, ...], t_s: float) -> None:
        """Run ``tasks`` (from :func:`robotd.navigation.tasks.parse_goal`) as goal ``goal_id``; a running
        goal is preempted first (its ``goal_preempted`` event says ``by: goal GOAL_ID``)."""
        if not tasks:
            raise ValueError("a goal needs at least one task")
        if self._goal is not None:
            self._end("goal_preempted", t_s, f"preempted by goal {goal_id}", {"by": f"goal {goal_id}"},
                      keep_limiter=True)
        else:
            self._limiter.reset(t_s)
        self._goal = _Goal(goal_id, tuple(tasks), t_s, next_progress_t_s=t_s + 1.0 / self.params.progress_rate_hz,
                           progress_t_s=t_s, task_ends=[])
        names = ", ".join(task_name(task) for task in tasks)
        self._emit("goal_accepted", t_s, f"{len(tasks)} task(s): {names}", {"task_list": [task_to_wire(t) for t in tasks]})

    def cancel(self, t_s: float, detail: str = "cancelled by a client") -> bool:
        """End the running goal (``goal_cancelled``); False when none runs."""
        return self._finish_if_running("goal_cancelled", t_s, detail, {})

    def preempt(self, t_s: float, by: str) -> bool:
        """End the running goal because ``by`` took over (``goal_preempted``); False when none runs."""
        return self._finish_if_running("goal_preempted", t_s, f"preempted by {by}", {"by": by})

    def fail(self, t_s: float, cause: str, detail: str) -> bool:
        """End the running goal as failed with ``cause`` (``goal_failed``); False when none runs."""
        return self._finish_if_running("goal_failed", t_s, detail, {"cause": cause})

    def take_events(self) -> list[GoalEvent]:
        """The events since the last call, oldest first."""
        events, self._events = self._events, []
        return events

    # ---- the loop -----------------------------------------------------------------------------
    def update(self, t_s: float, pose: Pose, cov3: np.ndarray, last_vision_t_s: float | None) -> tuple[float, float] | None:
        """The command (linear_mps, angular_radps) for the newest fused pose; None when no goal runs.

        Parameters
        ----------
        t_s : float
            Now, host monotonic seconds.
        pose : tuple of float
            Fused (x_m, y_m, yaw_rad).
        cov3 : ndarray, shape (3, 3)
            Its covariance (x, y, yaw), for the events.
        last_vision_t_s : float or None
            Exposure time of the newest image the filter accepted (None: none yet).
        """
        self._t_s = t_s
        self._pose = (float(pose[0]), float(pose[1]), float(pose[2]))
        self._cov = np.asarray(cov3, dtype=float)
        goal = self._goal
        if goal is None:
            return None
        at_rest = self._limiter.linear_mps == 0.0 and self._limiter.angular_radps == 0.0
        inputs = Inputs(t_s, self._pose, -math.inf if last_vision_t_s is None else last_vision_t_s, at_rest)
        target = self._advance(goal, inputs)
        if target is None:
            return (0.0, 0.0)
        command = self._limiter.step(t_s, *target)
        self._check_stall(goal, t_s, target != (0.0, 0.0))
        if self._goal is goal and t_s >= goal.next_progress_t_s:
            goal.next_progress_t_s = max(goal.next_progress_t_s + 1.0 / self.params.progress_rate_hz, t_s)
            self._emit("goal_progress", t_s, "", self._progress_fields(goal, t_s))
        return command if self._goal is goal else (0.0, 0.0)

    def _advance(self, goal: _Goal, inputs: Inputs) -> tuple[float, float] | None:
        """The target command of the current motion, moving on through finished motions and tasks;
        None when the goal ended with this update (reached, or failed by a motion)."""
        while True:
            if goal.motions is None:
                goal.motions = self._plan(goal.tasks[goal.index], inputs.pose)
                goal.best_to_go, goal.progress_t_s = math.inf, inputs.t_s
            if goal.motions:
                step = goal.motions[0].step(inputs)
                if step.failure is not None:
                    self.fail(inputs.t_s, "not_localised", step.failure)
                    return None
                if not step.done:
                    return step.linear_mps, step.angular_radps
                goal.motions.pop(0)
                goal.best_to_go, goal.progress_t_s = math.inf, inputs.t_s
                continue
            assert goal.task_ends is not None
            goal.task_ends.append({"task_index": goal.index, "task": task_to_wire(goal.tasks[goal.index]),
                                   "t_s": inputs.t_s, "x_m": inputs.pose[0], "y_m": inputs.pose[1],
                                   "yaw_rad": inputs.pose[2]})
            goal.index += 1
            goal.motions = None
            if goal.index == len(goal.tasks):
                self._end("goal_reached", inputs.t_s, f"{len(goal.tasks)} task(s) done in "
                          f"{inputs.t_s - goal.start_t_s:.1f} s (x from odometry with the estimated wheel "
                          "parameters: vision gives no along-corridor position)", {"task_ends": goal.task_ends})
                return None

    # ---- planning ------------------------------------------------------------------------------
    def _plan(self, task: Task, pose: Pose) -> list[Motion]:
        """The motions of ``task`` started at ``pose``."""
        x_m, y_m, yaw_rad = pose
        tol = self.params.position_tolerance_m
        if isinstance(task, Follow):
            if abs(task.to_x_m - x_m) <= tol:
                return []
            heading = follow_heading_rad(x_m, task.to_x_m)
            line = Line(0.0, task.lateral_m, heading)
            return [*self._face(heading, yaw_rad, math.radians(45.0)),
                    Drive(line, line.errors(task.to_x_m, task.lateral_m, heading)[0], self._follower,
                          self._linear_profile(task.speed_mps))]
        if isinstance(task, GoTo):
            motions: list[Motion] = []
            distance_m = math.hypot(task.x_m - x_m, task.y_m - y_m)
            if distance_m > tol:
                heading = math.atan2(task.y_m - y_m, task.x_m - x_m)
                motions += self._face(heading, yaw_rad, math.radians(20.0))
                motions.append(Drive(Line(x_m, y_m, heading), distance_m, self._follower, self._linear_profile(None)))
            if task.yaw_rad is not None:
                motions.append(self._turn(task.yaw_rad))
            return motions
        if isinstance(task, TurnTo):
            return [self._turn(task.yaw_rad)]
        if isinstance(task, TurnAround):
            return [self._turn(turn_around_heading_rad(yaw_rad))]
        assert isinstance(task, Wait)
        return [Hold(task.duration_s)]

    def _face(self, heading_rad: float, yaw_rad: float, max_off_rad: float) -> list[Motion]:
        """A turn in place to ``heading_rad`` first when the robot faces more than ``max_off_rad`` away."""
        return [self._turn(heading_rad)] if abs(float(wrap_angle(heading_rad - yaw_rad))) > max_off_rad else []

    def _turn(self, target_rad: float) -> Turn:
        p = self.params
        return Turn(target_rad, self._turn_profile, p.yaw_tolerance_rad, p.vision_enabled, p.settle_still_s,
                    p.settle_timeout_s, p.max_turn_corrections)

    def _linear_profile(self, speed_mps: float | None) -> Profile:
        p = self.params
        cruise = min(p.cruise_mps if speed_mps is None else speed_mps, p.max_linear_mps)
        return Profile(cruise=cruise, accel=p.plan_accel_fraction * p.max_accel_mps2,
                       stop=0.25 * p.position_tolerance_m, creep=min(0.02, cruise))

    # ---- progress, stall, events ---------------------------------------------------------------
    def _check_stall(self, goal: _Goal, t_s: float, driving: bool) -> None:
        motion = goal.motions[0] if goal.motions else None
        if motion is None or not motion.moving or not driving:
            goal.progress_t_s = t_s         # standing still on purpose (settling, braking) is no stall
            return
        epsilon = 0.01 if isinstance(motion, Drive) else math.radians(1.0)
        if motion.to_go < goal.best_to_go - epsilon:
            goal.best_to_go, goal.progress_t_s = motion.to_go, t_s
        elif t_s - goal.progress_t_s > self.params.stall_s:
            self.fail(t_s, "stalled", f"no progress for {self.params.stall_s:g} s "
                      f"({task_name(goal.tasks[goal.index])}: {motion.to_go:.3f} to go)")

    def _task_errors(self, goal: _Goal) -> tuple[float, float]:
        """(distance_to_go_m, lateral_error_m) of the current task on the last pose."""
        task = goal.tasks[min(goal.index, len(goal.tasks) - 1)]
        if self._pose is None:
            return 0.0, 0.0
        x_m, y_m, _ = self._pose
        if isinstance(task, Follow):
            return abs(task.to_x_m - x_m), y_m - task.lateral_m
        if isinstance(task, GoTo):
            drive = next((m for m in goal.motions or () if isinstance(m, Drive)), None)
            return math.hypot(task.x_m - x_m, task.y_m - y_m), 0.0 if drive is None else drive.cross_m
        return 0.0, 0.0

    def _progress_fields(self, goal: _Goal, t_s: float) -> dict:
        to_go_m, lateral_m = self._task_errors(goal)
        motion = goal.motions[0] if goal.motions else None
        fields = {"task_index": goal.index, "tasks": len(goal.tasks),
                  "task": task_to_wire(goal.tasks[min(goal.index, len(goal.tasks) - 1)]),
                  "distance_to_go_m": to_go_m, "lateral_error_m": lateral_m, "elapsed_s": t_s - goal.start_t_s}
        if isinstance(motion, Turn):
            fields["yaw_to_go_rad"] = motion.to_go
        return fields

    def _pose_fields(self) -> dict:
        pose = self._pose if self._pose is not None else (math.nan, math.nan, math.nan)
        return {"x_m": pose[0], "y_m": pose[1], "yaw_rad": pose[2], "cov": self._cov.tolist()}

    def _finish_if_running(self, kind: str, t_s: float, detail: str, fields: dict) -> bool:
        if self._goal is None:
            return False
        self._end(kind, t_s, detail, fields)
        return True

    def _end(self, kind: str, t_s: float, detail: str, fields: dict, keep_limiter: bool = False) -> None:
        goal = self._goal
        assert goal is not None
        self._emit(kind, t_s, detail, {**self._progress_fields(goal, t_s), **self._pose_fields(), **fields})
        self._last = {"goal_id": goal.goal_id, "outcome": kind.removeprefix("goal_"), "cause": fields.get("cause")}
        self._goal = None
        if not keep_limiter:
            self._limiter.reset()

    def _emit(self, kind: str, t_s: float, detail: str, fields: dict) -> None:
        goal_id = self._goal.goal_id if self._goal is not None else ""
        if kind == "goal_accepted":
            assert self._goal is not None
            fields = {"task_index": 0, "tasks": len(self._goal.tasks), "task": task_to_wire(self._goal.tasks[0]), **fields}
        self._events.append(GoalEvent(kind, goal_id, t_s, detail, fields))

    def status(self) -> dict:
        """The goal's state for the daemon's ``status`` (docs/navigation.md)."""
        goal = self._goal
        if goal is None:
            return {"state": "idle", "goal_id": None, "task_index": None, "tasks": None, "task": None,
                    "distance_to_go_m": None, "lateral_error_m": None, "elapsed_s": None, "last": self._last}
        fields = self._progress_fields(goal, max(self._t_s, goal.start_t_s))
        return {"state": "running", "goal_id": goal.goal_id, **fields, "last": self._last}

"""A mission's results against the simulator's truth, from the log ``robotd --sim`` recorded.

The log holds the goal events (each goal's task and the fused pose it ended at), the simulator's
truth, the fused and odometry-only poses and the vision decisions (:mod:`robotd.mission_log`).
:func:`summarise` measures, for each goal, where the robot truly ended against where its task
asked it to stop, and, over the mission, how the fused pose and odometry alone compare with the
truth. :func:`target_checks` sets the figures beside the targets of the navigation issue.

Where a goal should end (:func:`goal_targets`): a ``follow`` at ``(to_x_m, lateral_m)`` facing
along its direction of travel, a ``go_to`` at its ``x_m, y_m`` (and ``yaw_rad`` if given), a turn
where the previous goal should have ended (a turn in place must not move the robot), facing its
heading (``turn_around``: the previous target heading plus 180 deg). The errors are truth minus
target: *along* the corridor (x), *lateral* (y, left positive) and *heading*. x comes from odometry
corrected by the estimated wheel parameters (vision measures no along-corridor position and yaw
only modulo 180 deg), so the along error grows with the distance driven; the target allows 1 % of it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robotd.angles import wrap_angle
from robotd.logfile import LogReader
from robotd.mission_log import COLLISION_KIND, GOAL_EVENT_KINDS, Trajectories, event_pose, goal_ends, read_trajectories
from robotd.navigation.tasks import follow_heading_rad, turn_around_heading_rad
from robotd.truth import pose_errors, truth_params

# The navigation issue's targets (issue 10, "Targets")
MAX_FINAL_LATERAL_M = 0.03
MAX_FINAL_HEADING_DEG = 2.0
MAX_ALONG_SHARE = 0.01
"""Final along-corridor error as a share of the distance driven since the mission started."""
MAX_TRACKING_RMS_M = 0.03
ON_LINE_M = 0.03
MAX_TRUTH_GAP_S = 0.1
"""A goal whose end lies further past the log's last truth sample than this is not judged on it:
the truth stream's tail did not reach the recording before the daemon stopped."""
"""A follow's tracking RMS counts from the first truth sample this close to its line on: the
approach to a new offset (a lane change) is not tracking."""


@dataclass(frozen=True)
class Target:
    """Where a goal should end; None: the task does not say (a go_to without heading)."""

    x_m: float | None
    y_m: float | None
    yaw_rad: float | None


def goal_targets(tasks: Sequence[dict[str, Any]], start: tuple[float, float, float]) -> list[Target]:
    """The end target of each task of a mission (wire form), chained from the ``start`` pose
    (x_m, y_m, yaw_rad): a turn or a wait keeps the previous target's position."""
    x_m: float | None
    y_m: float | None
    yaw_rad: float | None
    x_m, y_m, yaw_rad = start
    targets = []
    for task in tasks:
        kind = task.get("task")
        if kind == "follow":
            to_x_m = float(task["to_x_m"])
            yaw_rad = 0.0 if x_m is None or to_x_m == x_m else follow_heading_rad(x_m, to_x_m)
            x_m, y_m = to_x_m, float(task["lateral_m"])
        elif kind == "go_to":
            x_m, y_m = float(task["x_m"]), float(task["y_m"])
            yaw_rad = None if task.get("yaw_rad") is None else float(task["yaw_rad"])
        elif kind == "turn_to":
            yaw_rad = float(task["yaw_rad"])
        elif kind == "turn_around":
            yaw_rad = None if yaw_rad is None else float(wrap_angle(turn_around_heading_rad(yaw_rad)))
        targets.append(Target(x_m, y_m, yaw_rad))
    return targets


@dataclass(frozen=True)
class GoalResult:
    """One goal of the mission, judged against the truth.

    ``along_m``, ``lateral_m``, ``heading_deg``: truth minus target at the goal's end (None where
    the target does not say); ``fused_*``: the fused pose minus the truth there (the localisation
    error the navigator could not see); ``driven_m``: true path length from the mission's start to
    this goal's end; ``tracking_rms_m``: a follow's lateral RMS (truth vs its line) once on it.
    """

    number: int
    goal_id: str
    task: dict[str, Any]
    outcome: str                 # reached, failed, cancelled, preempted
    cause: str | None
    t_start_s: float
    t_end_s: float
    target: Target
    true_pose: tuple[float, float, float]
    along_m: float | None
    lateral_m: float | None
    heading_deg: float | None
    fused_lateral_m: float | None
    fused_heading_deg: float | None
    driven_m: float
    tracking_rms_m: float | None
    truth_gap_s: float = 0.0     # how far the goal's end lies past the last truth sample (0: truth covers it)

    @property
    def reached(self) -> bool:
        return self.outcome == "reached"


@dataclass(frozen=True)
class MissionSummary:
    """The whole mission: its goals and the figures over the time it ran (first goal accepted to last goal's end)."""

    goals: tuple[GoalResult, ...]
    t_start_s: float
    t_end_s: float
    driven_m: float
    fused: dict[str, float]       # rms_lateral_m, rms_yaw_deg, ... (robotd.truth.PoseErrors.summary)
    odometry: dict[str, float]
    wheel_params: dict[str, float]         # the last fused estimate of k_r, k_l, k_b
    true_wheel_params: dict[str, float]    # the header's truth_params ({} when absent)
    vision_results: int
    vision_accepted: int
    pose_age_p50_ms: float
    pose_age_p99_ms: float
    collisions: tuple[str, ...]            # each collision event's detail


def _path_length_m(truth: np.ndarray) -> float:
    return float(np.sum(np.hypot(np.diff(truth[:, 0]), np.diff(truth[:, 1])))) if len(truth) > 1 else 0.0


def _truth_at(traj: Trajectories, t_s: float) -> tuple[float, float, float]:
    t = traj.t_truth_s
    yaw = np.interp(t_s, t, np.unwrap(traj.truth[:, 2]))
    return float(np.interp(t_s, t, traj.truth[:, 0])), float(np.interp(t_s, t, traj.truth[:, 1])), float(wrap_angle(yaw))


def _tracking_rms_m(traj: Trajectories, task: dict[str, Any], t_start_s: float, t_end_s: float) -> float | None:
    """Lateral RMS of the truth against a follow's line, from the first sample on the line (:data:`ON_LINE_M`)."""
    if task.get("task") != "follow":
        return None
    inside = (traj.t_truth_s >= t_start_s) & (traj.t_truth_s <= t_end_s)
    errors = traj.truth[inside, 1] - float(task["lateral_m"])
    on_line = np.flatnonzero(np.abs(errors) <= ON_LINE_M)
    if not on_line.size:
        return None
    return float(np.sqrt(np.mean(errors[on_line[0]:] ** 2)))


def _goal_spans(traj: Trajectories) -> list[tuple[int, str, list[dict[str, Any]], float, Any]]:
    """(number, goal_id, its tasks by index, start time, final event) of each goal that ended."""
    tasks: dict[str, dict[int, dict[str, Any]]] = {}
    starts: dict[str, float] = {}
    for event in traj.events:
        if event.kind not in GOAL_EVENT_KINDS:
            continue
        goal_id = str(event.body.get("goal_id"))
        starts.setdefault(goal_id, event.t_s)
        task, index, count = event.body.get("task"), event.body.get("task_index", 0), event.body.get("tasks", 1)
        if isinstance(task, dict) and isinstance(index, int) and isinstance(count, int):
            # a goal's end says task_index = tasks (all done) beside its last task
            tasks.setdefault(goal_id, {})[min(index, count - 1)] = task
    spans = []
    for number, end in goal_ends(traj.events):
        goal_id = str(end.body.get("goal_id"))
        by_index = tasks.get(goal_id, {})
        spans.append((number, goal_id, [by_index[k] for k in sorted(by_index)], starts[goal_id], end))
    return spans


def _judge_goals(traj: Trajectories) -> list[GoalResult]:
    """Each ended goal against its chained target (:func:`goal_targets`) and the truth."""
    spans = _goal_spans(traj)
    if not spans or not traj.t_truth_s.size:
        return []
    mission_start_s = spans[0][3]
    previous = _truth_at(traj, mission_start_s)
    previous_target: tuple[Any, Any, Any] = previous
    results = []
    for number, goal_id, tasks, t_start_s, end in spans:
        if not tasks:
            continue
        target = goal_targets(tasks, previous_target)[-1]
        true = _truth_at(traj, end.t_s)
        fused = event_pose(end.body)
        driven = (traj.t_truth_s >= mission_start_s) & (traj.t_truth_s <= end.t_s)
        results.append(GoalResult(
            number, goal_id, tasks[-1], end.kind.removeprefix("goal_"), end.body.get("cause"), t_start_s, end.t_s,
            target, true,
            None if target.x_m is None else true[0] - target.x_m,
            None if target.y_m is None else true[1] - target.y_m,
            None if target.yaw_rad is None else math.degrees(float(wrap_angle(true[2] - target.yaw_rad))),
            None if fused is None else fused[1] - true[1],
            None if fused is None else math.degrees(float(wrap_angle(fused[2] - true[2]))),
            _path_length_m(traj.truth[driven]),
            _tracking_rms_m(traj, tasks[-1], t_start_s, end.t_s) if len(tasks) == 1 else None,
            max(0.0, end.t_s - float(traj.t_truth_s[-1]))))
        previous_target = (target.x_m, target.y_m, target.yaw_rad)
    return results


def _errors(traj: Trajectories, t_s: np.ndarray, poses: np.ndarray, span: tuple[float, float]) -> dict[str, float]:
    inside = (t_s >= span[0]) & (t_s <= span[1])
    return pose_errors(t_s[inside], poses[inside, :3], traj.t_truth_s, traj.truth).summary()


def summarise_trajectories(traj: Trajectories, header: dict | None) -> MissionSummary:
    """The summary of a run already read (:func:`robotd.mission_log.read_trajectories`)."""
    goals = _judge_goals(traj)
    if goals:
        span = (goals[0].t_start_s, goals[-1].t_end_s)
    else:
        span = (float(traj.t_truth_s[0]), float(traj.t_truth_s[-1])) if traj.t_truth_s.size else (0.0, 0.0)
    in_truth = (traj.t_truth_s >= span[0]) & (traj.t_truth_s <= span[1])
    in_vision = (traj.t_vision_s >= span[0]) & (traj.t_vision_s <= span[1])
    in_pose = (traj.t_pose_s >= span[0]) & (traj.t_pose_s <= span[1])
    ages_ms = traj.pose_age_s[in_pose] * 1000.0
    p50, p99 = np.percentile(ages_ms, [50, 99]) if ages_ms.size else (math.nan, math.nan)
    last = traj.pose[-1] if len(traj.pose) else np.full(6, math.nan)
    return MissionSummary(
        tuple(goals), span[0], span[1], _path_length_m(traj.truth[in_truth]),
        _errors(traj, traj.t_pose_s, traj.pose, span), _errors(traj, traj.t_odom_s, traj.odom, span),
        {name: float(last[3 + i]) for i, name in enumerate(("k_r", "k_l", "k_b"))},
        {str(k): float(v) for k, v in (truth_params(header) or {}).items()},
        int(np.sum(in_vision)), int(np.sum(traj.vision_accepted[in_vision])), float(p50), float(p99),
        tuple(str(e.body.get("message", e.body.get("detail", ""))) for e in traj.events if e.kind == COLLISION_KIND))


def summarise(path: str | Path) -> MissionSummary:
    """The summary of the mission recorded in the log at ``path``."""
    with LogReader(path) as log:
        return summarise_trajectories(read_trajectories(log), log.header)


@dataclass(frozen=True)
class Check:
    """One target of the issue: the measured figure as text, the target as text, and whether it holds."""

    name: str
    measured: str
    target: str
    ok: bool


def _worst(values: Sequence[float | None]) -> float | None:
    """The largest magnitude, or None when no value is given; NaN when a goal did not say (not reached)."""
    known = [abs(v) for v in values if v is not None]
    return max(known) if known else None


def target_checks(summary: MissionSummary) -> list[Check]:
    """The navigation targets (issue 10) for one mission: every goal reached, final lateral and
    heading errors, along error against the distance driven, follow tracking RMS, no collision."""
    goals = summary.goals
    reached = sum(g.reached for g in goals)
    lateral = _worst([g.lateral_m for g in goals])
    heading = _worst([g.heading_deg for g in goals])
    along_share = _worst([g.along_m / g.driven_m for g in goals if g.along_m is not None and g.driven_m > 0])
    tracking = _worst([g.tracking_rms_m for g in goals])

    def fig(value: float | None, scale: float, unit: str, digits: int = 1) -> str:
        return "-" if value is None else f"{value * scale:.{digits}f} {unit}"

    return [
        Check("goals reached", f"{reached} of {len(goals)}", "all", bool(goals) and reached == len(goals)),
        Check("final lateral error, worst", fig(lateral, 100.0, "cm"), f"<= {MAX_FINAL_LATERAL_M * 100:g} cm",
              lateral is not None and lateral <= MAX_FINAL_LATERAL_M),
        Check("final heading error, worst", fig(heading, 1.0, "deg", 2), f"<= {MAX_FINAL_HEADING_DEG:g} deg",
              heading is not None and heading <= MAX_FINAL_HEADING_DEG),
        Check("final along error / distance driven, worst", fig(along_share, 100.0, "%", 2),
              f"<= {MAX_ALONG_SHARE * 100:g} %", along_share is not None and along_share <= MAX_ALONG_SHARE),
        Check("lateral tracking RMS while following, worst", fig(tracking, 100.0, "cm", 2),
              f"<= {MAX_TRACKING_RMS_M * 100:g} cm", tracking is not None and tracking <= MAX_TRACKING_RMS_M),
        Check("collisions", str(len(summary.collisions)), "0", not summary.collisions),
        Check("truth recorded past each goal's end", f"{max((g.truth_gap_s for g in goals), default=0.0):.2f} s short",
              f"<= {MAX_TRUTH_GAP_S:g} s", all(g.truth_gap_s <= MAX_TRUTH_GAP_S for g in goals)),
    ]

"""A :class:`robotd.mission_summary.MissionSummary` as text: the demo's summary and its lines for a
run with vision off (where that robot stopped)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from robotd.mission_summary import Check, GoalResult, MissionSummary


def task_label(task: dict[str, Any]) -> str:
    """A task (wire form) in a few words, e.g. ``follow y=+0.40 to x=1.00``."""
    kind = str(task.get("task"))
    try:
        if kind == "follow":
            return f"follow y={float(task['lateral_m']):+.2f} to x={float(task['to_x_m']):.2f}"
        if kind == "go_to":
            return f"go_to ({float(task['x_m']):.2f}, {float(task['y_m']):+.2f})"
        if kind == "turn_to":
            return f"turn_to {math.degrees(float(task['yaw_rad'])):.0f} deg"
        if kind == "wait":
            return f"wait {float(task['duration_s']):g} s"
    except (KeyError, TypeError, ValueError):
        pass
    return kind


def _signed(value: float | None, scale: float, unit: str, digits: int) -> str:
    return "-" if value is None else f"{value * scale:+.{digits}f} {unit}"


def goal_rows(goals: Sequence[GoalResult]) -> list[str]:
    """One line per goal: outcome, truth-minus-target errors, fused-minus-truth errors, tracking RMS."""
    lines = [f"  {'#':>2} {'task':<28} {'outcome':<10} {'along':>9} {'lateral':>9} {'heading':>10}   "
             f"{'fused-truth lat':>15} {'yaw':>9}   tracking RMS"]
    for g in goals:
        outcome = g.outcome if g.cause is None else f"{g.outcome} ({g.cause})"
        tracking = "" if g.tracking_rms_m is None else f"{g.tracking_rms_m * 100:.2f} cm"
        lines.append(f"  {g.number:>2} {task_label(g.task):<28} {outcome:<10} {_signed(g.along_m, 100, 'cm', 1):>9} "
                     f"{_signed(g.lateral_m, 100, 'cm', 1):>9} {_signed(g.heading_deg, 1, 'deg', 2):>10}   "
                     f"{_signed(g.fused_lateral_m, 100, 'cm', 1):>15} {_signed(g.fused_heading_deg, 1, 'deg', 2):>9}   "
                     f"{tracking}")
    return lines


def format_checks(checks: Sequence[Check]) -> list[str]:
    """The targets as aligned lines: name, measured, target, ok/MISSED."""
    width = max(len(c.name) for c in checks)
    return [f"  {c.name:<{width}}  {c.measured:>12}  [{c.target}]  {'ok' if c.ok else 'MISSED'}" for c in checks]


def format_summary(summary: MissionSummary, checks: Sequence[Check]) -> str:
    """The whole summary against the truth, as printed at the end of ``./run demo``."""
    s = summary
    true = s.true_wheel_params
    params = ", ".join(f"{name} {value:.4f}" + (f" (true {true[name]:.4f})" if name in true else "")
                       for name, value in s.wheel_params.items())
    rate = f"{100.0 * s.vision_accepted / s.vision_results:.0f} %" if s.vision_results else "-"
    lines = [f"mission: {len(s.goals)} goals, {s.driven_m:.2f} m driven in {s.t_end_s - s.t_start_s:.1f} s "
             "(errors: truth minus the goal's target; along = x, lateral = y, left +)",
             *goal_rows(s.goals),
             f"fused pose vs truth:    lateral RMS {s.fused['rms_lateral_m'] * 100:6.2f} cm, "
             f"yaw RMS {s.fused['rms_yaw_deg']:6.2f} deg, x RMS {s.fused['rms_x_m'] * 100:6.2f} cm",
             f"odometry alone vs truth: lateral RMS {s.odometry['rms_lateral_m'] * 100:6.2f} cm, "
             f"yaw RMS {s.odometry['rms_yaw_deg']:6.2f} deg, x RMS {s.odometry['rms_x_m'] * 100:6.2f} cm",
             f"wheel parameters (estimated at the end): {params}",
             f"vision: {s.vision_accepted} of {s.vision_results} results accepted by the filter ({rate})",
             f"pose latency (encoder sample to fused pose, recorded): p50 {s.pose_age_p50_ms:.2f} ms, "
             f"p99 {s.pose_age_p99_ms:.2f} ms",
             f"collisions: {'; '.join(s.collisions) if s.collisions else 'none'}",
             "x comes from odometry corrected by the estimated wheel parameters: vision measures the "
             "lateral position and yaw (modulo 180 deg), no position along the corridor.",
             "targets:", *format_checks(checks)]
    return "\n".join(lines)


def stop_goal(summary: MissionSummary) -> GoalResult | None:
    """Where a run ended: its first goal not reached, else its last goal (None: no goal ended)."""
    return next((g for g in summary.goals if not g.reached), summary.goals[-1] if summary.goals else None)


def describe_goal(goal: GoalResult) -> str:
    """A goal's end in one line: outcome, the true pose, the target and the errors."""
    x_m, y_m, yaw_rad = goal.true_pose
    target = goal.target
    wanted = ", ".join(f"{name} {value}" for name, value in (
        ("x", None if target.x_m is None else f"{target.x_m:.2f} m"),
        ("y", None if target.y_m is None else f"{target.y_m:+.2f} m"),
        ("yaw", None if target.yaw_rad is None else f"{math.degrees(target.yaw_rad):.0f} deg")) if value)
    outcome = goal.outcome if goal.cause is None else f"{goal.outcome} ({goal.cause})"
    return (f"goal {goal.number} ({task_label(goal.task)}) {outcome}: truly at x {x_m:.2f} m, y {y_m:+.2f} m, "
            f"yaw {math.degrees(yaw_rad):.1f} deg; wanted {wanted}: along {_signed(goal.along_m, 100, 'cm', 1)}, "
            f"lateral {_signed(goal.lateral_m, 100, 'cm', 1)}, heading {_signed(goal.heading_deg, 1, 'deg', 1)}")

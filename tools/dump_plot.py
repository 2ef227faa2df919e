"""Figures of a run: trajectory of truth vs fused vs odometry-only (with the goals marked when the
log holds goal events), lateral and yaw error over time, and the odometry parameter estimates
(errors against the truth from :mod:`robotd.truth`).

matplotlib is an optional extra (``pip install 'robotd[plot]'``); only :func:`plot_log` needs it.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from robotd.angles import wrap_angle
from robotd.logfile import LogReader, Record
from robotd.mission_log import COLLISION_KIND, Trajectories, event_pose, goal_ends, read_trajectories, task_position
from robotd.tools.cli import EXIT_MISSING_EXTRA, CliError
from robotd.truth import pose_errors, truth_params

T_LABEL = "t [s] from the first pose"
"""Time axes start at the log's first pose (else odometry, else truth) record: a daemon's log is
stamped with the host's monotonic clock."""
MERGE_LABELS_M = 0.15
"""Goals that ended this close to each other share one label ("1, 2")."""


class MissingExtra(CliError):
    """An optional package is not installed; the message says how to install it (exit status 3)."""

    def __init__(self, message: str) -> None:
        super().__init__(message, status=EXIT_MISSING_EXTRA)


def _legend(ax, **options) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", **options)


def _error_panels(axes, traj: Trajectories, t0_s: float) -> None:
    """Lateral and yaw error over time since ``t0_s`` (the values, without truth), with the fused 2-sigma band."""
    have_truth = traj.t_truth_s.size > 0
    for ax, column, scale, unit, name in ((axes[0, 1], 1, 1.0, "m", "lateral"),
                                          (axes[1, 0], 2, math.degrees(1.0), "deg", "yaw")):
        for t, poses, style, label in ((traj.t_pose_s, traj.pose[:, :3], "C0-", "fused"),
                                       (traj.t_odom_s, traj.odom, "C3--", "odometry only")):
            if not t.size:
                continue
            if have_truth:
                errors = pose_errors(t, poses, traj.t_truth_s, traj.truth)
                values = errors.y_m if column == 1 else errors.yaw_rad
                ax.plot(errors.t_s - t0_s, values * scale, style, lw=1, label=f"{label} error")
            else:
                values = poses[:, column] if column == 1 else wrap_angle(poses[:, 2])
                ax.plot(t - t0_s, values * scale, style, lw=1, label=label)
        if traj.t_pose_s.size and have_truth:
            band = 2.0 * traj.pose_std[:, column] * scale
            ax.fill_between(traj.t_pose_s - t0_s, -band, band, color="C0", alpha=0.15, label="fused 2 sigma")
        ax.set(xlabel=T_LABEL, ylabel=f"{name} {'error ' if have_truth else ''}[{unit}]",
               title=f"{name} {'error vs truth' if have_truth else ''}".strip())
        _legend(ax)
        ax.grid(True, alpha=0.3)


def _mark_goals(axes, traj: Trajectories, t0_s: float) -> None:
    """The goals on the trajectory panel (each goal's target position where its task names one,
    its end at the fused pose it reported, numbered, green when reached) and their end times and
    the simulator's collisions as vertical lines on the error panels."""
    ax = axes[0, 0]
    labels = set()
    numbers: list[tuple[tuple[float, float], list[str]]] = []   # where goals ended, and their numbers

    def once(label: str) -> str | None:
        if label in labels:
            return None
        labels.add(label)
        return label

    for number, event in goal_ends(traj.events):
        target = task_position(event.body.get("task"))
        if target is not None:
            ax.plot(*target, "x", color="C2", ms=10, mew=2, label=once("goal target"))
        pose = event_pose(event.body)
        reached = event.kind == "goal_reached"
        if pose is not None:
            ax.plot(pose[0], pose[1], "o", mfc="none", mew=1.5, ms=9, color="C2" if reached else "C3",
                    label=once("goal reached (fused)" if reached else "goal not reached (fused)"))
            near = next((n for n in numbers if math.dist(n[0], pose[:2]) < MERGE_LABELS_M), None)
            if near is None:
                numbers.append((pose[:2], [str(number)]))
            else:
                near[1].append(str(number))
        for panel in (axes[0, 1], axes[1, 0]):
            panel.axvline(event.t_s - t0_s, color="0.5", ls=":", lw=1)
    for where, names in numbers:
        ax.annotate(", ".join(names), where, textcoords="offset points", xytext=(6, 6), fontsize="small")
    for event in traj.events:
        if event.kind == COLLISION_KIND and traj.t_truth_s.size:
            x_m, y_m = (np.interp(event.t_s, traj.t_truth_s, traj.truth[:, k]) for k in (0, 1))
            ax.plot(x_m, y_m, "*", color="C3", ms=14, label=once("collision"))
            for panel in (axes[0, 1], axes[1, 0]):
                panel.axvline(event.t_s - t0_s, color="C3", ls="-", lw=1)


def plot_log(log: LogReader, output: Path, records: Iterable[Record] | None = None) -> Trajectories:
    """Draw a 2x2 figure of the log's run into a PNG file; returns what was plotted
    (``skipped`` lists the malformed records left out).

    Panels: x-y trajectory (truth, fused, odometry-only; goals and collisions marked); lateral
    error over time (or lateral position without truth) with the fused 2-sigma band; yaw error over time (or yaw); the
    parameter estimates k_r, k_l, k_b (and their true values when the header's ``truth_params``
    has them).

    Raises
    ------
    MissingExtra
        If matplotlib is not installed.
    ValueError
        If the log holds no poses, odometry or truth to plot.
    """
    try:
        import matplotlib
    except ImportError:
        raise MissingExtra("plotting needs matplotlib: pip install 'robotd[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traj = read_trajectories(log, records)
    if not (traj.t_pose_s.size or traj.t_odom_s.size or traj.t_truth_s.size):
        raise ValueError(f"{log.path}: no pose, odom or truth records to plot")
    have_truth = traj.t_truth_s.size > 0
    fig, axes = plt.subplots(2, 2, figsize=(13, 8.5))
    ax = axes[0, 0]
    if have_truth:
        ax.plot(traj.truth[:, 0], traj.truth[:, 1], "k-", lw=2, label="truth")
    if traj.t_pose_s.size:
        ax.plot(traj.pose[:, 0], traj.pose[:, 1], "C0-", lw=1, label="fused")
    if traj.t_odom_s.size:
        ax.plot(traj.odom[:, 0], traj.odom[:, 1], "C3--", lw=1, label="odometry only")
    # the first pose's time (a --sim recording holds the truth from before the vision warm-up on)
    t0_s = next(float(t[0]) for t in (traj.t_pose_s, traj.t_odom_s, traj.t_truth_s) if t.size)
    _error_panels(axes, traj, t0_s)
    _mark_goals(axes, traj, t0_s)
    ax.set(xlabel="x [m]", ylabel="y [m] (left +)", title="trajectory")
    _legend(ax, fontsize="small")
    ax.grid(True, alpha=0.3)

    ax = axes[1, 1]
    true = truth_params(log.header) or {}
    for i, name in enumerate(("k_r", "k_l", "k_b")):
        if traj.t_pose_s.size:
            ax.plot(traj.t_pose_s - t0_s, traj.pose[:, 3 + i], f"C{i}-", lw=1, label=f"{name} estimate")
        if name in true:
            ax.axhline(float(true[name]), color=f"C{i}", ls=":", lw=1.5, label=f"{name} true")
    ax.set(xlabel=T_LABEL, ylabel="scale factor", title="odometry parameters")
    _legend(ax, fontsize="small")
    ax.grid(True, alpha=0.3)
    fig.suptitle(Path(log.path).name)
    fig.tight_layout()
    image = io.BytesIO()
    try:
        # the format follows the suffix (PNG, PDF, SVG, ...); rendered to memory and written here,
        # because the image writer does not report a failed write (a full disk) itself
        fig.savefig(image, dpi=100, format=Path(output).suffix.lstrip(".").lower() or "png")
    finally:
        plt.close(fig)
    with open(output, "wb") as out:
        out.write(image.getbuffer())
    return traj

"""Figures of a run: trajectory of truth vs fused vs odometry-only, lateral and yaw error over time,
and the odometry parameter estimates (errors against the truth from :mod:`robotd.truth`).

matplotlib is an optional extra (``pip install 'robotd[plot]'``); only :func:`plot_log` needs it.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robotd.angles import wrap_angle
from robotd.logfile import LogReader, Record
from robotd.records import RecordError, parse_planar_pose, parse_pose
from robotd.tools.cli import EXIT_MISSING_EXTRA, CliError
from robotd.truth import pose_errors, truth_params


class MissingExtra(CliError):
    """An optional package is not installed; the message says how to install it (exit status 3)."""

    def __init__(self, message: str) -> None:
        super().__init__(message, status=EXIT_MISSING_EXTRA)


@dataclass(frozen=True)
class Trajectories:
    """What a log holds for plotting: each array has one row per record of its topic."""

    t_truth_s: np.ndarray          # (M,)
    truth: np.ndarray              # (M, 3) x_m, y_m, yaw_rad
    t_pose_s: np.ndarray           # (N,)
    pose: np.ndarray               # (N, 6) x_m, y_m, yaw_rad, k_r, k_l, k_b
    pose_std: np.ndarray           # (N, 3) standard deviations of x, y, yaw
    t_odom_s: np.ndarray           # (K,)
    odom: np.ndarray               # (K, 3)
    skipped: tuple[str, ...] = ()  # why each malformed record was left out ("record seq 7 at offset 123: ...")


def _time(record) -> float:
    return record.t_host_s if record.t_sensor_s is None else record.t_sensor_s


def read_trajectories(log: LogReader, records: Iterable[Record] | None = None) -> Trajectories:
    """Collect truth, fused and odometry-only poses from a log (``records``: the log's, e.g. with a
    progress bar); damaged records are skipped by the reader, malformed bodies here (and listed)."""
    rows: dict[str, list] = {"truth": [], "pose": [], "odom": []}
    times: dict[str, list] = {"truth": [], "pose": [], "odom": []}
    stds = []
    skipped = []
    for record in log.records(topics=rows.keys()) if records is None else records:
        if record.topic not in rows:
            continue
        try:
            if record.topic == "pose":
                state, cov = parse_pose(record.body)
                std = np.sqrt(np.maximum(np.diag(cov)[:3], 0.0))
                rows["pose"].append(state)
                stds.append(std)
            else:
                rows[record.topic].append(parse_planar_pose(record.body, record.topic))
        except RecordError as exc:
            skipped.append(f"record seq {record.seq} at offset {record.offset}: {exc}")
            continue
        times[record.topic].append(_time(record))

    def array(topic: str, width: int) -> np.ndarray:
        return np.asarray(rows[topic], float).reshape(-1, width)

    return Trajectories(np.asarray(times["truth"]), array("truth", 3), np.asarray(times["pose"]),
                        array("pose", 6), np.asarray(stds, float).reshape(-1, 3),
                        np.asarray(times["odom"]), array("odom", 3), tuple(skipped))


def _legend(ax, **options) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", **options)


def _error_panels(axes, traj: Trajectories) -> None:
    """Lateral and yaw error over time (the values, without truth), with the fused 2-sigma band."""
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
                ax.plot(errors.t_s, values * scale, style, lw=1, label=f"{label} error")
            else:
                values = poses[:, column] if column == 1 else wrap_angle(poses[:, 2])
                ax.plot(t, values * scale, style, lw=1, label=label)
        if traj.t_pose_s.size and have_truth:
            band = 2.0 * traj.pose_std[:, column] * scale
            ax.fill_between(traj.t_pose_s, -band, band, color="C0", alpha=0.15, label="fused 2 sigma")
        ax.set(xlabel="t [s]", ylabel=f"{name} {'error ' if have_truth else ''}[{unit}]",
               title=f"{name} {'error vs truth' if have_truth else ''}".strip())
        _legend(ax)
        ax.grid(True, alpha=0.3)


def plot_log(log: LogReader, output: Path, records: Iterable[Record] | None = None) -> Trajectories:
    """Draw a 2x2 figure of the log's run into a PNG file; returns what was plotted
    (``skipped`` lists the malformed records left out).

    Panels: x-y trajectory (truth, fused, odometry-only); lateral error over time (or lateral
    position without truth) with the fused 2-sigma band; yaw error over time (or yaw); the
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
    ax.set(xlabel="x [m]", ylabel="y [m] (left +)", title="trajectory")
    _legend(ax)
    ax.grid(True, alpha=0.3)

    _error_panels(axes, traj)

    ax = axes[1, 1]
    true = truth_params(log.header) or {}
    for i, name in enumerate(("k_r", "k_l", "k_b")):
        if traj.t_pose_s.size:
            ax.plot(traj.t_pose_s, traj.pose[:, 3 + i], f"C{i}-", lw=1, label=f"{name} estimate")
        if name in true:
            ax.axhline(float(true[name]), color=f"C{i}", ls=":", lw=1.5, label=f"{name} true")
    ax.set(xlabel="t [s]", ylabel="scale factor", title="odometry parameters")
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

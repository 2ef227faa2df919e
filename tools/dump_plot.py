"""Figures of a run: trajectory of truth vs fused vs odometry-only, lateral and yaw error over time,
and the odometry parameter estimates; plus the error statistics that robotd-replay prints.

matplotlib is an optional extra (``pip install 'robotd[plot]'``); only :func:`plot_log` needs it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robotd.errors import RobotdError
from robotd.logfile import LogReader
from robotd.records import parse_planar_pose, parse_pose


class MissingExtra(RobotdError, RuntimeError):
    """An optional package is not installed; the message says how to install it."""


@dataclass(frozen=True)
class PoseErrors:
    """Estimate minus truth at each truth time inside the estimate's time span.

    Attributes
    ----------
    t_s : ndarray, shape (M,)
        Truth times, seconds.
    x_m, y_m : ndarray, shape (M,)
        Position errors; ``y_m`` is the lateral error.
    yaw_rad : ndarray, shape (M,)
        Heading error wrapped to [-pi, pi).
    """

    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray

    def summary(self) -> dict[str, float]:
        """RMS and maximum absolute errors: lateral_m, yaw_deg, x_m, xy_m (position distance)."""
        xy = np.hypot(self.x_m, self.y_m)
        stats = {}
        for name, values in (("lateral_m", self.y_m), ("yaw_deg", np.degrees(self.yaw_rad)),
                             ("x_m", self.x_m), ("xy_m", xy)):
            empty = values.size == 0
            stats[f"rms_{name}"] = math.nan if empty else float(np.sqrt(np.mean(values ** 2)))
            stats[f"max_{name}"] = math.nan if empty else float(np.max(np.abs(values)))
        return stats


def wrap_angle(angle_rad: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


def pose_errors(t_est_s: np.ndarray, est_pose: np.ndarray, t_truth_s: np.ndarray,
                truth_pose: np.ndarray) -> PoseErrors:
    """Compare an estimated trajectory with the truth, interpolating the estimate at truth times.

    Parameters
    ----------
    t_est_s : ndarray, shape (N,)
        Estimate times, non-decreasing, seconds.
    est_pose, truth_pose : ndarray, shape (N, 3) and (M, 3)
        x_m, y_m, yaw_rad rows.
    t_truth_s : ndarray, shape (M,)
        Truth times, seconds; those outside the estimate's span are left out.
    """
    t_est_s, t_truth_s = np.asarray(t_est_s, float), np.asarray(t_truth_s, float)
    est_pose, truth_pose = np.asarray(est_pose, float).reshape(-1, 3), np.asarray(truth_pose, float).reshape(-1, 3)
    if t_est_s.size == 0:
        empty = np.zeros(0)
        return PoseErrors(empty, empty, empty, empty)
    inside = (t_truth_s >= t_est_s[0]) & (t_truth_s <= t_est_s[-1])
    t = t_truth_s[inside]
    truth = truth_pose[inside]
    x = np.interp(t, t_est_s, est_pose[:, 0])
    y = np.interp(t, t_est_s, est_pose[:, 1])
    # interpolate the heading continuously, or a wrap between two samples would average to zero
    yaw = np.interp(t, t_est_s, np.unwrap(est_pose[:, 2]))
    return PoseErrors(t, x - truth[:, 0], y - truth[:, 1], wrap_angle(yaw - truth[:, 2]))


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


def _time(record) -> float:
    return record.t_host_s if record.t_sensor_s is None else record.t_sensor_s


def read_trajectories(log: LogReader) -> Trajectories:
    """Collect truth, fused and odometry-only poses from a log (damaged records are skipped)."""
    rows: dict[str, list] = {"truth": [], "pose": [], "odom": []}
    times: dict[str, list] = {"truth": [], "pose": [], "odom": []}
    stds = []
    for record in log.records(topics=rows.keys()):
        if record.topic == "pose":
            state, cov = parse_pose(record.body)
            rows["pose"].append(state)
            stds.append(np.sqrt(np.maximum(np.diag(cov)[:3], 0.0)))
        else:
            rows[record.topic].append(parse_planar_pose(record.body, record.topic))
        times[record.topic].append(_time(record))

    def array(topic: str, width: int) -> np.ndarray:
        return np.asarray(rows[topic], float).reshape(-1, width)

    return Trajectories(np.asarray(times["truth"]), array("truth", 3), np.asarray(times["pose"]),
                        array("pose", 6), np.asarray(stds, float).reshape(-1, 3),
                        np.asarray(times["odom"]), array("odom", 3))


def _legend(ax, **options) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", **options)


def plot_log(log: LogReader, output: Path) -> None:
    """Draw a 2x2 figure of the log's run into a PNG file.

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

    traj = read_trajectories(log)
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

    ax = axes[1, 1]
    truth_params = (log.header or {}).get("truth_params") or {}
    for i, name in enumerate(("k_r", "k_l", "k_b")):
        if traj.t_pose_s.size:
            ax.plot(traj.t_pose_s, traj.pose[:, 3 + i], f"C{i}-", lw=1, label=f"{name} estimate")
        if name in truth_params:
            ax.axhline(float(truth_params[name]), color=f"C{i}", ls=":", lw=1.5, label=f"{name} true")
    ax.set(xlabel="t [s]", ylabel="scale factor", title="odometry parameters")
    _legend(ax, fontsize="small")
    ax.grid(True, alpha=0.3)
    fig.suptitle(Path(log.path).name)
    fig.tight_layout()
    fig.savefig(output, dpi=100)
    plt.close(fig)

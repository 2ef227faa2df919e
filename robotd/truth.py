"""Comparing an estimated trajectory with the ground truth (simulated runs, logs with ``truth``).

What ``robotd-replay`` prints as errors against the truth and ``robotd-dump plot`` draws: the
estimate interpolated at each truth time, minus the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robotd.angles import wrap_angle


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


def truth_params(header: dict | None) -> dict | None:
    """A log header's ``truth_params`` (the true odometry scales k_r, k_l, k_b of a simulated run)
    if it is a map of finite numbers, else None: a crafted or damaged entry is not trusted."""
    params = (header or {}).get("truth_params")
    if not isinstance(params, dict) or not params:
        return None
    for value in params.values():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return None
    return params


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

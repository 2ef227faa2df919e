"""Does a reported uncertainty cover the real error? Figures shared by the vision evaluations.

* ``z = error / reported standard deviation``: for an honest Gaussian uncertainty the median
  |z| is 0.67, 0.27 % of measurements lie beyond 3 sigma and none (1 in 1.7 million) beyond 5.
* NEES (normalised estimation error squared) of a k-dimensional error: mean k when honest.
* Confidently wrong: an accepted measurement whose yaw is off by more than
  :data:`WRONG_YAW_RAD` (2 deg) while it reports a yaw standard deviation below
  :data:`CONFIDENT_YAW_STD_RAD` (0.5 deg). A filter trusts such a measurement and then rejects the
  right ones that follow, so the count must be zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import CameraMount, Corridor
from robotd.vision.pipeline import VisionPipeline
from robotd.vision.uncertainty import EXACT_CALIBRATION

WRONG_YAW_RAD = math.radians(2.0)
CONFIDENT_YAW_STD_RAD = math.radians(0.5)


@dataclass(frozen=True)
class ZStats:
    """|z| statistics of a set of normalised errors (all nan when empty)."""

    count: int
    median_abs: float
    beyond_3: float          # share with |z| > 3
    beyond_5: float          # share with |z| > 5
    max_abs: float

    def row(self) -> str:
        """`n N  median |z| M  >3s P%  >5s P%  max X`, one line of a table."""
        if not self.count:
            return "n 0"
        return (f"n {self.count:3d}  median |z| {self.median_abs:4.2f}  >3s {100 * self.beyond_3:4.1f}%  "
                f">5s {100 * self.beyond_5:4.1f}%  max {self.max_abs:5.2f}")


def z_stats(z: np.ndarray | list[float]) -> ZStats:
    """Statistics of the normalised errors ``z`` (non-finite entries ignored)."""
    values = np.abs(np.asarray(z, dtype=np.float64))
    values = values[np.isfinite(values)]
    if not len(values):
        return ZStats(0, math.nan, math.nan, math.nan, math.nan)
    return ZStats(len(values), float(np.median(values)), float(np.mean(values > 3.0)),
                  float(np.mean(values > 5.0)), float(values.max()))


def confidently_wrong(yaw_error_rad: np.ndarray | list[float], yaw_std_rad: np.ndarray | list[float]) -> np.ndarray:
    """Mask of the accepted measurements that are off by > 2 deg while claiming a std < 0.5 deg.

    Parameters
    ----------
    yaw_error_rad, yaw_std_rad : array_like, shape (N,)
        Each accepted measurement's yaw error and reported yaw standard deviation, radians.

    Returns
    -------
    ndarray of bool, shape (N,)
    """
    error = np.abs(np.asarray(yaw_error_rad, dtype=np.float64))
    std = np.asarray(yaw_std_rad, dtype=np.float64)
    return (error > WRONG_YAW_RAD) & (std < CONFIDENT_YAW_STD_RAD)


def rendered_pipeline(camera: CameraModel, mount: CameraMount, corridor: Corridor) -> VisionPipeline:
    """The pipeline for frames rendered through ``camera``: told that the calibration is exact (the
    renderer uses this very one), so the VP covariance holds only the image's own error terms
    (:mod:`vision.uncertainty`). The corner fit's per-line model error stays: without it the
    [yaw, lateral] covariance of some rendered frames is nearly singular (correlation -0.975) while
    their errors are not along it (NEES 214 on one frame of ``vision_synthetic --quick``)."""
    return VisionPipeline(camera, mount, corridor, uncertainty=EXACT_CALIBRATION, expected_pitch_rad=mount.pitch_rad)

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
from dataclasses import dataclass, replace

import numpy as np

from robotd.vision.camera_model import CameraModel
from robotd.vision.corridor import MatchParams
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


#: the corner fit's per-line model error for renders, metres: the image's part of
#: ``MatchParams.lateral_model_std_m`` (see :func:`rendered_pipeline`)
RENDER_LINE_MODEL_STD_M = 0.003

#: what the render covariance leaves out and why, for the evaluations to print with their figures
RENDER_COVARIANCE_NOTE = (
    "covariance on renders: calibration exact (no principal-point or focal-length term) and the corridor exactly the "
    f"nominal one (per-line model error {1000 * RENDER_LINE_MODEL_STD_M:g} mm, the image's part, not the real "
    f"default {1000 * MatchParams().lateral_model_std_m:g} mm): tools/eval/consistency.py rendered_pipeline")


def rendered_pipeline(camera: CameraModel, mount: CameraMount, corridor: Corridor) -> VisionPipeline:
    """The pipeline for frames rendered through ``camera``, told the truth about the error sources a
    render does not have, so that its covariance holds only the image's own terms:

    * the calibration is exact (:data:`vision.uncertainty.EXACT_CALIBRATION`: the renderer projects
      through this very camera model);
    * the corridor is exactly the nominal one: the rendered walls are planes at the nominal width
      and their corner lines straight, so the corner fit's per-line model error
      (``MatchParams.lateral_model_std_m``, 1.5 cm for a real building) keeps only the part a
      render does have, :data:`RENDER_LINE_MODEL_STD_M`. That part is fitted on renders, not
      derived. With none at all the lines' pixel noise alone leaves the [yaw, lateral] covariance
      of some frames nearly singular while their errors are not along it: clean barrel NEES 3.3
      over ``vision_synthetic --seeds 1-6`` (1a5d7c4 + a6723c9), from frames such as seed 4's
      result 474, a fit on the left wall's floor and ceiling corners 1.2 cm off that reported
      0.28 cm at correlation -0.99 (probably the lens-bow residual of its long corner lines, which
      moves each line and not only the VP). Of 0, 2, 3 and 5 mm, 3 mm keeps every lens x condition
      group of seeds 1-3 and of seeds 4-6 within NEES [0.5, 2.0] with a margin (0.60-1.27; 2 mm
      gives 1.80 on seeds 4-6's clean barrel frames, 0 mm is in band on 1-3 only). Checked on
      what it was not chosen on, ``lens_models``' three lenses: NEES 1.32 / 0.17 / 0.58, was
      0.95 / 0.09 / 0.41 with 1.5 cm. Since the corner fit tests its rows' scatter against this
      same per-row model (68e963e), the floor-seam impostors behind 474 are covered by that test
      rather than by this constant; with 0 or 1 mm that test then scales often (small dof) and the
      lateral is more conservative than with 3 mm (clean barrel NEES 0.30-0.54 / 0.32-0.61 per seed
      against 0.32-0.67, at 68e963e before the VP-term changes), so 3 mm stays.

    What stays is what a render does have: edge localisation noise on the segments (per pixel from
    their residuals, with the floor and pixel correlation of :class:`vision.corridor.MatchParams`),
    few or short lines, the scatter of the lines about the VP, the lens bow left after the segments'
    bow correction, and those 3 mm per line."""
    match = replace(MatchParams(), lateral_model_std_m=RENDER_LINE_MODEL_STD_M)
    return VisionPipeline(camera, mount, corridor, match=match, uncertainty=EXACT_CALIBRATION,
                          expected_pitch_rad=mount.pitch_rad)

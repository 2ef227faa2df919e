"""What makes a vanishing point wrong: the covariance terms of the VP used for the pose.

The measured yaw (and, through the VP, the lateral position) inherits the VP's covariance, which
is the sum of these terms, pixels^2:

* **lines**: the scatter of the segments through the VP (:func:`vp_covariance_px2`: edge noise
  per supporting pixel, few or short lines, scaled up by chi^2 / dof when lines that almost pass
  the VP scatter more than that), or the search's own covariance when larger
  (:mod:`vision.vanishing`);
* **lens bow**: a straight scene line is a curve in a distorted image, and its segment's end points
  are moved onto the ideal line by :meth:`vision.camera_model.CameraModel.undistort_segments`
  (2/3 of the bow, exact for a parabolic bow over uniform support). The rest of the bow's effect
  moves every line of a frame the same way, so it does not average out over lines: the VP shift
  the correction made (:func:`bow_vp_shift_px`, linearised) times ``bow_correction_rel_std``. On
  the rendered lens models the yaw error left after the correction was +33 % (plumb_bob), -24 %
  (equidistant) and -2 % (rational_polynomial) of the yaw shift the correction made, hence 1/3;
  zero for a lens without distortion;
* **principal point** (``calibration_std_px``, isotropic): the calibration's principal point and
  residual distortion move the VP relative to the camera's axes like a VP error;
* **focal length** (``focal_length_rel_std``): a relative error e of f reads every pixel's angle e
  times too large, i.e. moves the VP radially by e times its distance from the principal point:
  e^2 (vp - c)(vp - c)^T, a yaw error of e sin(yaw) cos(yaw) (0.43 deg at 45 deg for e = 1.5 %).
  Measured, not assumed: on the York Urban photographs (one camera, f = 674.9 px from its
  calibration) the yaw error grows with sin(yaw) cos(yaw) as a focal error does, the least-squares
  slope being 1.34 % on the images at even positions of the list and 1.51 % on the odd ones
  (`python -m robotd.tools.eval.vp_real`; each value keeps the other half within the targets); a
  cheap camera's calibration is rarely better. The lines' rays in the corner fit scale with f
  too; that effect on the lateral position (e times the distance to the wall, about 1.5 cm) is
  inside the corner fit's per-line model error (:class:`vision.corridor.MatchParams`
  ``lateral_model_std_m``) and not added again.

The last two describe how well the calibration is known, not the image: a simulated camera's
calibration is exact (:data:`EXACT_CALIBRATION`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera_model import CameraModel
from .geometry import yaw_pitch_from_vanishing_point


@dataclass(frozen=True)
class UncertaintyParams:
    """The error terms the lines of one frame cannot reveal (1 sigma each).

    Attributes
    ----------
    calibration_std_px : float
        Principal point and residual lens distortion, as a VP shift, pixels.
    focal_length_rel_std : float
        Relative error of the focal length, e.g. 0.015 for 1.5 %.
    bow_correction_rel_std : float
        Relative error of the lens-bow correction of the segments' end points.
    """

    calibration_std_px: float = 0.4
    focal_length_rel_std: float = 0.015
    bow_correction_rel_std: float = 1.0 / 3.0


#: the defaults: a real camera with a typical calibration
DEFAULT_UNCERTAINTY = UncertaintyParams()
#: a simulated camera: principal point and focal length exactly known (the lens bow still applies)
EXACT_CALIBRATION = UncertaintyParams(calibration_std_px=0.0, focal_length_rel_std=0.0)


def _through_lines(lines_px: np.ndarray, support: np.ndarray, residual_px: np.ndarray, vp_px: np.ndarray,
                   noise_floor_px: float, support_correlation: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit normals (M, 2), midpoints (M, 2) and variances (M,) of how far each line passes the VP."""
    direction = lines_px[:, 2:] - lines_px[:, :2]
    length = np.maximum(np.linalg.norm(direction, axis=1), 1e-9)
    normal = np.column_stack([-direction[:, 1], direction[:, 0]]) / length[:, None]
    mid = (lines_px[:, :2] + lines_px[:, 2:]) / 2
    distance = np.linalg.norm(mid - vp_px, axis=1)
    noise = np.maximum(residual_px, noise_floor_px)
    samples = np.maximum(support / support_correlation, 2.0)
    return normal, mid, noise**2 / samples * (1.0 + 12.0 * distance**2 / length**2)


def vp_covariance_px2(lines_px: np.ndarray, support: np.ndarray, residual_px: np.ndarray, vp_px: np.ndarray,
                      noise_floor_px: float, support_correlation: float) -> np.ndarray:
    """Covariance of a VP from the segments that run through it, pixels^2, shape (2, 2).

    Each segment's own line passes the VP at a distance with variance
    sigma^2 / n + D^2 * 12 sigma^2 / (n L^2) (offset and angle of its fit; n effective samples,
    D distance from its midpoint to the VP, L its length); the information matrix sums
    n_i n_i^T over those variances, and the result is scaled by chi^2 / dof when the lines scatter
    more than that. Lines all from one direction leave it large along that direction, which a
    search's own covariance has been seen to miss. Returns inf entries when fewer than 3 lines or a
    singular geometry.
    """
    if len(lines_px) < 3:
        return np.full((2, 2), np.inf)
    normal, mid, variance = _through_lines(lines_px, support, residual_px, vp_px, noise_floor_px, support_correlation)
    information = (normal / variance[:, None]).T @ normal
    if np.linalg.cond(information) > 1e12:
        return np.full((2, 2), np.inf)
    miss = np.sum(normal * (vp_px - mid), axis=1)
    chi2 = float(np.sum(miss**2 / variance))
    dof = len(lines_px) - 2
    return np.linalg.inv(information) * max(1.0, chi2 / dof)


def bow_vp_shift_px(lines_px: np.ndarray, support: np.ndarray, residual_px: np.ndarray, vp_px: np.ndarray,
                    bow_px: np.ndarray, noise_floor_px: float, support_correlation: float) -> np.ndarray:
    """How far the lens-bow correction moved the VP of these lines, pixels, shape (2,) (linearised).

    Each line was moved by 2/3 of its bow along its normal (``bow_px`` as returned by
    :meth:`vision.camera_model.CameraModel.undistort_segments`); the VP of a weighted
    least-squares intersection moves by (sum w n n^T)^-1 sum w n (offset). Zeros when the
    geometry is singular or there is no bow.
    """
    if len(lines_px) < 2 or not np.any(bow_px):
        return np.zeros(2)
    normal, _, variance = _through_lines(lines_px, support, residual_px, vp_px, noise_floor_px, support_correlation)
    information = (normal / variance[:, None]).T @ normal
    if np.linalg.cond(information) > 1e12:
        return np.zeros(2)
    offset = (2.0 / 3.0) * bow_px
    return np.linalg.solve(information, (normal * (offset / variance)[:, None]).sum(axis=0))


def vp_cov_terms(camera: CameraModel, vp_px: np.ndarray, lines_cov_px2: np.ndarray, bow_shift_px: np.ndarray,
                 params: UncertaintyParams) -> dict[str, np.ndarray]:
    """The VP covariance terms for the pose, pixels^2, each (2, 2): "lines", "lens bow",
    "principal point", "focal length" (their sum is the VP covariance the pose uses)."""
    radial = np.asarray(vp_px, dtype=np.float64) - (camera.cx, camera.cy)
    bow = params.bow_correction_rel_std * np.asarray(bow_shift_px, dtype=np.float64)
    return {"lines": lines_cov_px2, "lens bow": np.outer(bow, bow),
            "principal point": np.eye(2) * params.calibration_std_px**2,
            "focal length": params.focal_length_rel_std**2 * np.outer(radial, radial)}


def yaw_var_from_vp(camera: CameraModel, vp_px: np.ndarray, vp_cov_px2: np.ndarray) -> float:
    """Variance of the yaw computed from a VP with covariance ``vp_cov_px2``, rad^2."""
    step_px = 0.5
    gradient = np.empty(2)
    for axis in range(2):
        delta = np.zeros(2)
        delta[axis] = step_px
        plus = yaw_pitch_from_vanishing_point(camera, *(vp_px + delta))[0]
        minus = yaw_pitch_from_vanishing_point(camera, *(vp_px - delta))[0]
        gradient[axis] = (plus - minus) / (2 * step_px)
    return float(gradient @ vp_cov_px2 @ gradient)

"""Classify image line segments by the corridor direction they run along.

Once the corridor's vanishing point gives the camera's yaw and pitch, the three corridor axes have
known vanishing points (homogeneous, possibly at infinity): x (along the corridor: floor/ceiling
corners, baseboard tops, door tops, lights, tile seams), z (vertical: door frames, wall edges) and
y (transverse: tile seams across the floor, the end wall). A segment belongs to a direction when the
line through its midpoint and that vanishing point passes through its end points within a tolerance.

Class codes (``int8``, as in :attr:`vision.pipeline.VisionMeasurement.line_classes`):
``OTHER`` 0, ``THROUGH_VP`` 1, ``VERTICAL`` 2, ``TRANSVERSE`` 3, and, once matched to a corner,
``CORNER_CODES[name]`` (4 + the corner's index in :data:`vision.geometry.CORNERS`), and
``BASEBOARD`` 8 for a line used as the top of a baseboard.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera_model import CameraModel
from .geometry import CORNERS, rotation_corridor_from_camera

OTHER = 0
THROUGH_VP = 1
VERTICAL = 2
TRANSVERSE = 3
CORNER_CODES: dict[str, int] = {name: 4 + index for index, name in enumerate(CORNERS)}
BASEBOARD = 8
CLASS_NAMES: dict[int, str] = {OTHER: "other", THROUGH_VP: "through_vp", VERTICAL: "vertical",
                               TRANSVERSE: "transverse", **{code: name for name, code in CORNER_CODES.items()},
                               BASEBOARD: "baseboard"}


@dataclass(frozen=True)
class ClassifyParams:
    """Tolerances of :func:`classify_lines`.

    Attributes
    ----------
    tolerance_px : float
        End-point distance from the line through the midpoint and a vanishing point that still
        counts as running along that direction, pixels (covers edge quantisation).
    tolerance_sigmas : float
        Extra tolerance in units of the end point's standard deviation from the segment fit and
        the vanishing point's uncertainty.
    """

    tolerance_px: float = 1.5
    tolerance_sigmas: float = 3.0


def direction_vanishing_points(camera: CameraModel, yaw_rad: float, pitch_rad: float) -> np.ndarray:
    """Homogeneous vanishing points of the corridor x, z and y axes, shape (3, 3), one per row.

    Rows are scaled to unit norm; a row with a zero third entry is a point at infinity.
    """
    R = rotation_corridor_from_camera(yaw_rad, pitch_rad)
    axes = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    points = (camera.K @ R.T @ axes.T).T
    return points / np.linalg.norm(points, axis=1, keepdims=True)


def endpoint_deviation_px(lines_px: np.ndarray, point_h: np.ndarray) -> np.ndarray:
    """Distance of each segment's end points from the line joining its midpoint and ``point_h``.

    Parameters
    ----------
    lines_px : ndarray, shape (N, 4)
        Undistorted segments x1, y1, x2, y2, pixels.
    point_h : ndarray, shape (3,)
        Homogeneous image point (may be at infinity).

    Returns
    -------
    ndarray, shape (N,)
        Pixels; both end points are equally far by symmetry.
    """
    mid_x, mid_y = (lines_px[:, 0] + lines_px[:, 2]) / 2, (lines_px[:, 1] + lines_px[:, 3]) / 2
    px, py, pw = point_h
    # the joining line (midpoint x point_h) written out: np.cross costs more than the rest together
    a, b = mid_y * pw - py, px - mid_x * pw
    c = mid_x * py - mid_y * px
    norm = np.hypot(a, b)
    with np.errstate(invalid="ignore", divide="ignore"):
        distance = np.abs(a * lines_px[:, 0] + b * lines_px[:, 1] + c) / norm
    # a midpoint on the vanishing point itself runs along any line: deviation 0 is right
    return np.where(norm > 1e-12, distance, 0.0)


def classify_lines(lines_px: np.ndarray, residual_px: np.ndarray, camera: CameraModel, yaw_rad: float,
                   pitch_rad: float, vp_cov_px2: np.ndarray | None = None,
                   params: ClassifyParams = ClassifyParams()) -> np.ndarray:
    """Class code of each undistorted segment: ``THROUGH_VP``, ``VERTICAL``, ``TRANSVERSE`` or ``OTHER``.

    Parameters
    ----------
    lines_px : ndarray, shape (N, 4)
        Undistorted segment end points, pixels of K.
    residual_px : ndarray, shape (N,)
        RMS residual of each segment's supporting pixels, pixels.
    camera : CameraModel
    yaw_rad, pitch_rad : float
        Camera orientation relative to the corridor (from its vanishing point).
    vp_cov_px2 : ndarray, shape (2, 2), optional
        Covariance of the corridor vanishing point; widens the through-VP tolerance of segments
        far from it.

    Returns
    -------
    ndarray, shape (N,), int8
    """
    lines_px = np.asarray(lines_px, dtype=np.float64).reshape(-1, 4)
    classes = np.full(len(lines_px), OTHER, dtype=np.int8)
    if len(lines_px) == 0:
        return classes
    half_length = np.hypot(lines_px[:, 2] - lines_px[:, 0], lines_px[:, 3] - lines_px[:, 1]) / 2
    points = direction_vanishing_points(camera, yaw_rad, pitch_rad)
    base_var = np.asarray(residual_px, dtype=np.float64) ** 2
    best_ratio = np.full(len(lines_px), np.inf)
    for code, point_h in zip((THROUGH_VP, VERTICAL, TRANSVERSE), points):
        var = base_var.copy()
        if code == THROUGH_VP and vp_cov_px2 is not None and abs(point_h[2]) > 1e-12:
            # a VP error of s px moves an end point by s * (L/2) / (distance to the VP)
            vp = point_h[:2] / point_h[2]
            mid = np.column_stack([(lines_px[:, 0] + lines_px[:, 2]) / 2, (lines_px[:, 1] + lines_px[:, 3]) / 2])
            distance = np.maximum(np.linalg.norm(mid - vp, axis=1), 1.0)
            vp_std = np.sqrt(max(float(np.max(np.linalg.eigvalsh(vp_cov_px2))), 0.0))
            var = var + (vp_std * half_length / distance) ** 2
        tolerance = params.tolerance_px + params.tolerance_sigmas * np.sqrt(var)
        ratio = endpoint_deviation_px(lines_px, point_h) / tolerance
        better = (ratio <= 1.0) & (ratio < best_ratio)
        classes[better] = code
        best_ratio[better] = ratio[better]
    return classes

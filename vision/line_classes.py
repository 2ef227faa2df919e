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
from .line_class_kernels import classify_kernel, direction_points

OTHER = 0
THROUGH_VP = 1
VERTICAL = 2
TRANSVERSE = 3
CORNER_CODES: dict[str, int] = {name: 4 + index for index, name in enumerate(CORNERS)}
BASEBOARD = 8
_DIRECTION_CODES = np.array([THROUGH_VP, VERTICAL, TRANSVERSE], dtype=np.int8)  # rows of direction_vanishing_points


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
    return direction_points(camera.K, rotation_corridor_from_camera(yaw_rad, pitch_rad))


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
    if len(lines_px) == 0:
        return np.full(0, OTHER, dtype=np.int8)
    cov = np.full((2, 2), np.nan) if vp_cov_px2 is None else np.asarray(vp_cov_px2, dtype=np.float64)
    return classify_kernel(np.ascontiguousarray(lines_px), np.asarray(residual_px, dtype=np.float64), camera.K,
                           rotation_corridor_from_camera(yaw_rad, pitch_rad), cov, _DIRECTION_CODES, OTHER,
                           params.tolerance_px, params.tolerance_sigmas)

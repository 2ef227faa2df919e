"""Pinhole camera with plumb_bob distortion, read from a ROS ``camera_info`` YAML file.

Only line end points are undistorted, never whole images: that is all the vision pipeline needs,
and it costs microseconds instead of milliseconds per frame.

Pixel convention (OpenCV): pixel (0, 0) is the centre of the top-left pixel; u grows right, v down.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from robotd.errors import RobotdError


class CalibrationError(RobotdError, ValueError):
    """A camera_info file or dictionary that cannot be used; the message names the file and key."""


# cv2.undistortPoints stops after 5 fixed-point iterations by default, which leaves tenths of a
# pixel of error near the corners of a wide-angle lens; iterate to convergence instead.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics and distortion of one camera at one resolution.

    Attributes
    ----------
    width_px, height_px : int
        Image size the calibration belongs to.
    K : ndarray, shape (3, 3)
        Camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels.
    dist : ndarray, shape (5,)
        plumb_bob coefficients (k1, k2, p1, p2, k3); all zero for an ideal lens.
    name : str
        Where the calibration came from (file path or a label), used in error messages.
    """

    width_px: int
    height_px: int
    K: np.ndarray
    dist: np.ndarray
    name: str = "camera"

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    @classmethod
    def from_camera_info(cls, path: str | Path) -> CameraModel:
        """Read a ROS camera_info YAML file.

        Raises
        ------
        CalibrationError
            If the file is missing, is not YAML, or lacks or mangles a required key; the message
            names the file and the key.
        """
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise CalibrationError(f"{path}: cannot read camera calibration: {exc.strerror or exc}") from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            where = getattr(exc, "problem_mark", None)
            line = f" (line {where.line + 1})" if where is not None else ""
            raise CalibrationError(f"{path}: not valid YAML{line}") from None
        return cls.from_dict(data, source=str(path))

    @classmethod
    def from_dict(cls, data: object, source: str = "camera_info") -> CameraModel:
        """Build from the mapping a camera_info YAML file holds (see :meth:`from_camera_info`)."""
        if not isinstance(data, dict):
            raise CalibrationError(f"{source}: expected a camera_info mapping, got {type(data).__name__}")

        def number(key: str) -> int:
            value = data.get(key)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise CalibrationError(f"{source}: key '{key}' must be a positive integer, got {value!r}")
            return value

        def matrix(key: str, count: int, required: bool = True) -> np.ndarray | None:
            entry = data.get(key)
            if entry is None and not required:
                return None
            values = entry.get("data") if isinstance(entry, dict) else None
            try:
                array = np.asarray(values, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise CalibrationError(f"{source}: key '{key}.data' must be a list of numbers") from None
            if values is None or array.size != count or not np.all(np.isfinite(array)):
                raise CalibrationError(
                    f"{source}: key '{key}.data' must hold {count} finite numbers, got {values!r}")
            return array

        width, height = number("image_width"), number("image_height")
        K = matrix("camera_matrix", 9).reshape(3, 3)
        if K[0, 0] <= 0 or K[1, 1] <= 0 or K[0, 1] != 0 or np.any(K[2] != (0.0, 0.0, 1.0)):
            raise CalibrationError(f"{source}: key 'camera_matrix' is not a pinhole matrix: {K.tolist()}")
        model = data.get("distortion_model", "plumb_bob")
        if model not in ("plumb_bob", "rational_polynomial") and model is not None:
            raise CalibrationError(
                f"{source}: key 'distortion_model' is '{model}'; only plumb_bob is supported")
        entry = data.get("distortion_coefficients")
        coeffs = entry.get("data") if isinstance(entry, dict) else []
        try:
            dist = np.asarray(coeffs if coeffs is not None else [], dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise CalibrationError(
                f"{source}: key 'distortion_coefficients.data' must be a list of numbers") from None
        if dist.size > 5 and np.any(dist[5:] != 0):
            raise CalibrationError(
                f"{source}: key 'distortion_coefficients.data' has {dist.size} terms; plumb_bob takes 5")
        dist = np.concatenate([dist[:5], np.zeros(max(0, 5 - dist.size))])
        if not np.all(np.isfinite(dist)):
            raise CalibrationError(f"{source}: key 'distortion_coefficients.data' is not finite")
        return cls(width, height, K, dist, name=source)

    def scaled(self, width_px: int, height_px: int) -> CameraModel:
        """The same lens at another resolution (e.g. a 640x480 calibration used at 320x240)."""
        sx, sy = width_px / self.width_px, height_px / self.height_px
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 1] *= sy
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return CameraModel(width_px, height_px, K, self.dist.copy(), self.name)

    def undistort_points(self, points_px: np.ndarray) -> np.ndarray:
        """Map distorted image points to ideal pinhole points of the same K.

        Parameters
        ----------
        points_px : array_like, shape (N, 2)
            Points in the input image, pixels.

        Returns
        -------
        ndarray, shape (N, 2)
            Undistorted points, pixels of K (so K^-1 [u, v, 1] is the ray direction).
        """
        points = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion or points.size == 0:
            return points.copy()
        out = cv2.undistortPoints(points.reshape(-1, 1, 2), self.K, self.dist, P=self.K,
                                  criteria=_UNDISTORT_CRITERIA)
        return out.reshape(-1, 2)

    def normalized_rays(self, points_px: np.ndarray) -> np.ndarray:
        """Unit-less normalised coordinates (x/z, y/z) of distorted image points, shape (N, 2)."""
        ideal = self.undistort_points(points_px)
        return np.column_stack([(ideal[:, 0] - self.cx) / self.fx, (ideal[:, 1] - self.cy) / self.fy])

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project 3-D points in the optical frame (x right, y down, z forward) to distorted pixels.

        Parameters
        ----------
        points_cam : array_like, shape (N, 3)
            Points with z > 0, metres (any unit: only ratios matter).

        Returns
        -------
        ndarray, shape (N, 2)
            Pixels in the (distorted) image.
        """
        points = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        out, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), self.K, self.dist)
        return out.reshape(-1, 2)

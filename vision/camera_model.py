"""A camera read from a ROS ``camera_info`` YAML file: K (a small skew allowed) and one of ROS's
three distortion models.

- ``plumb_bob``: OpenCV's 5-term radial-tangential model (k1, k2, p1, p2, k3);
- ``rational_polynomial``: the 8-term rational model (k1, k2, p1, p2, k3, k4, k5, k6) that ROS's
  camera_calibration writes for wide lenses;
- ``equidistant``: the fisheye model (k1, k2, k3, k4) of ``cv2.fisheye``.

Only line end points are undistorted, never whole images: that is all the vision pipeline needs,
and it costs microseconds instead of milliseconds per frame. Points are undistorted to the *ideal
image*: the pinhole image of :attr:`CameraModel.K`, which is the camera_info matrix with its skew
entry K[0, 1] removed (the skew is kept in :attr:`CameraModel.skew_px` and applied between
distortion and pixels, as ROS's K does), so ``K^-1 [u, v, 1]`` is the ray of an ideal point and the
rest of the pipeline never sees the skew.

Images must be raw (as the camera delivers them, not rectified); ``rectification_matrix`` and
``projection_matrix`` are ignored (they belong to stereo rectification).

Pixel convention (OpenCV): pixel (0, 0) is the centre of the top-left pixel; u grows right, v down.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from robotd.errors import RobotdError, close_match
from robotd.yamlfile import YamlFileError, load_yaml


class CalibrationError(RobotdError, ValueError):
    """A camera_info file or dictionary that cannot be used; the message names the file and key."""


# Coefficient counts of the distortion models ROS defines (sensor_msgs/distortion_models.h).
DISTORTION_TERMS = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}
# The keys ROS's camera_calibration_parsers read; others (calibration_date, ...) are ignored, but
# one that is a near-miss of these (distortion_coefficents) is refused as a typo.
CAMERA_INFO_KEYS = ("image_width", "image_height", "camera_name", "camera_matrix", "distortion_model",
                    "distortion_coefficients", "rectification_matrix", "projection_matrix")

# Bounds, each with its reason:
# image sides: 16 px is less than one Hough tile; 8192 px exceeds every USB/CSI camera (a frame of
# 8192 x 8192 is 64 MiB of grey), and larger sizes are mistyped.
MIN_IMAGE_SIDE_PX, MAX_IMAGE_SIDE_PX = 16, 8192
# focal lengths: 0.05 to 100 image widths is a field of view from 169 deg (pinhole) down to
# 0.6 deg; outside it a K entry is mistyped (fx = 1e300 overflows the geometry).
MIN_FOCAL_PER_SIDE, MAX_FOCAL_PER_SIDE = 0.05, 100.0
# pixel aspect fy / fx: real sensors are within a few % of 1.
MAX_PIXEL_ASPECT = 2.0
# skew K[0, 1] / fx: a shear of the pixel grid of at most 2.9 deg. Sensors have none; fisheye
# calibrations that fit it (cv2.fisheye's alpha) find a few tenths of a pixel.
MAX_SKEW_PER_FOCAL = 0.05
# distortion coefficients: real ones are below ~50 (rational_polynomial's k4..k6 included).
MAX_DISTORTION_COEFFICIENT = 1.0e4
# Every pixel's ray must be within this angle of the optical axis: the pipeline's ideal image is a
# pinhole image, which cannot hold rays at 90 deg or more (a fisheye wider than 170 deg).
MAX_RAY_ANGLE_DEG = 85.0
# A calibration whose distortion does not map back onto the image within this (px) is refused.
_ROUND_TRIP_PX = 0.05

# cv2.undistortPoints stops after 5 fixed-point iterations by default, which leaves tenths of a
# pixel of error near the corners of a wide-angle lens; iterate to convergence instead (most
# points converge within 20; near the edge of a strong barrel lens, fx = 300 px and k1 = -0.3,
# the iteration oscillates and needs up to ~150).
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-10)
_IDENTITY = np.eye(3)


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics and distortion of one camera at one resolution.

    Attributes
    ----------
    width_px, height_px : int
        Image size the calibration belongs to.
    K : ndarray, shape (3, 3)
        Ideal pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels. A matrix given with a
        skew K[0, 1] keeps it in ``skew_px`` and is stored without it.
    dist : ndarray, shape (5,), (8,) or (4,)
        Coefficients of ``distortion_model``; all zero for an ideal lens.
    name : str
        Where the calibration came from (file path or a label), used in error messages.
    distortion_model : str
        ``"plumb_bob"``, ``"rational_polynomial"`` or ``"equidistant"``.
    skew_px : float
        K[0, 1] of the camera_info matrix: a distorted point (x, y) is at pixel
        u = fx x + skew_px y + cx, v = fy y + cy.

    Raises
    ------
    CalibrationError
        If a value is out of range (see the bounds above), or the distortion does not map the
        whole image one-to-one onto rays within :data:`MAX_RAY_ANGLE_DEG` of the axis.
    """

    width_px: int
    height_px: int
    K: np.ndarray
    dist: np.ndarray
    name: str = "camera"
    distortion_model: str = "plumb_bob"
    skew_px: float = 0.0

    def __post_init__(self) -> None:
        K = np.array(self.K, dtype=np.float64).reshape(3, 3)
        if K[0, 1] != 0.0 and self.skew_px != 0.0:
            raise CalibrationError(f"{self.name}: the skew is given twice (K[0,1] = {K[0, 1]:g} and "
                                   f"skew_px = {self.skew_px:g})")
        skew = float(self.skew_px) + float(K[0, 1])
        K[0, 1] = 0.0
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "skew_px", skew)
        object.__setattr__(self, "dist", np.array(self.dist, dtype=np.float64).reshape(-1))
        _check_intrinsics(self)
        _check_lens(self)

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

    @functools.cached_property
    def K_inv(self) -> np.ndarray:
        """K^-1, shape (3, 3): an ideal pixel [u, v, 1] to its ray; computed once per camera."""
        return np.linalg.inv(self.K)

    @property
    def camera_matrix(self) -> np.ndarray:
        """The camera_info matrix: ``K`` with the skew, shape (3, 3)."""
        K = self.K.copy()
        K[0, 1] = self.skew_px
        return K

    @functools.cached_property
    def has_distortion(self) -> bool:
        """Whether the lens differs from an ideal pinhole (an equidistant lens always does); computed once."""
        return self.distortion_model == "equidistant" or bool(np.any(self.dist != 0.0))

    @classmethod
    def from_camera_info(cls, path: str | Path) -> CameraModel:
        """Read a ROS camera_info YAML file.

        Raises
        ------
        CalibrationError
            If the file is missing, is not UTF-8 YAML within the bounds of :mod:`robotd.yamlfile`,
            or lacks or mangles a key; the message names the file and the key.
        """
        return cls.from_dict(read_camera_info(path), source=str(path))

    @classmethod
    def from_dict(cls, data: object, source: str = "camera_info") -> CameraModel:
        """Build from the mapping a camera_info YAML file holds (see :meth:`from_camera_info`)."""
        if not isinstance(data, dict):
            what = "an empty file" if data is None else type(data).__name__
            raise CalibrationError(f"{source}: expected a camera_info mapping, got {what}")
        _reject_near_misses(source, data)
        if "image_width" not in data and any(isinstance(v, dict) and "intrinsics" in v for v in (data, *data.values())):
            raise CalibrationError(f"{source}: a Kalibr camchain file (intrinsics, distortion_coeffs), not a ROS "
                                   f"camera_info; write image_width, image_height, camera_matrix, distortion_model "
                                   f"and distortion_coefficients")
        width, height = _image_side(source, data, "image_width"), _image_side(source, data, "image_height")
        K = _matrix(source, data, "camera_matrix", 3, 3).reshape(3, 3)
        if np.any(K[1:, 0] != 0.0) or K[2, 1] != 0.0 or K[2, 2] != 1.0:
            raise CalibrationError(f"{source}: key 'camera_matrix' must be [fx, s, cx, 0, fy, cy, 0, 0, 1], "
                                   f"got {_short(K.tolist())}")
        model = data.get("distortion_model")
        model = "plumb_bob" if model is None else model     # ROS's default for files without it
        if not isinstance(model, str) or model not in DISTORTION_TERMS:
            close = close_match(model, DISTORTION_TERMS)
            hint = f" (did you mean {close}?)" if close else ""
            raise CalibrationError(f"{source}: key 'distortion_model' is {_short(model)}{hint}; supported: "
                                   f"{', '.join(DISTORTION_TERMS)}")
        dist = _coefficients(source, data, model)
        return cls(width, height, K, dist, name=source, distortion_model=model)

    def scaled(self, width_px: int, height_px: int) -> CameraModel:
        """The same lens at another resolution (e.g. a 640x480 calibration used at 320x240)."""
        sx, sy = width_px / self.width_px, height_px / self.height_px
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 1] *= sy
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return CameraModel(width_px, height_px, K, self.dist.copy(), self.name, self.distortion_model,
                           self.skew_px * sx)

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
        if (not self.has_distortion and self.skew_px == 0.0) or points.size == 0:
            return points.copy()
        # Without skew OpenCV takes K directly (bit for bit what robotd always computed); with it,
        # the pixels are normalised here (OpenCV's undistortion ignores K[0, 1]) and K applied after.
        K = self.K if self.skew_px == 0.0 else _IDENTITY
        source = points if self.skew_px == 0.0 else self._normalised(points)
        if self.distortion_model == "equidistant":
            out = cv2.fisheye.undistortPoints(source.reshape(-1, 1, 2), K, self.dist, P=K,
                                              criteria=_UNDISTORT_CRITERIA)
        else:
            out = cv2.undistortPoints(source.reshape(-1, 1, 2), K, self.dist, P=K,
                                      criteria=_UNDISTORT_CRITERIA)
        out = out.reshape(-1, 2)
        return out if self.skew_px == 0.0 else out * (self.fx, self.fy) + (self.cx, self.cy)

    def undistort_segments(self, endpoints_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Undistort straight segments fitted in the distorted image, removing the fit's bow bias.

        A straight scene line is a curve in a distorted image; a segment fitted to it is the total
        least-squares chord of that curve, which lies 2/3 of the curve's sagitta away from the
        curve's ends (the mean of a parabola over its span). Undistorting the chord's end points
        therefore leaves them off the ideal line, both to the same side, by 2/3 of the bow that the
        undistorted chord shows at its midpoint. This measures that bow (the undistorted midpoint's
        offset from the chord through the undistorted ends) and moves the ends by 2/3 of it.

        Parameters
        ----------
        endpoints_px : array_like, shape (N, 4)
            x1, y1, x2, y2 of each segment in the input image, pixels.

        Returns
        -------
        ideal_px : ndarray, shape (N, 4)
            End points on the ideal (pinhole, K) image, bow removed.
        bow_px : ndarray, shape (N,)
            Signed sagitta of each segment's curve, ideal pixels (0 without distortion); the
            segment's own fit residual holds 0.30 |bow| of it (the RMS of a parabola about its
            least-squares line is sqrt(4/45) of its sagitta).
        """
        ends = np.asarray(endpoints_px, dtype=np.float64).reshape(-1, 4)
        if not self.has_distortion and self.skew_px == 0.0:
            return ends.copy(), np.zeros(len(ends))
        middle = (ends[:, :2] + ends[:, 2:]) / 2
        points = self.undistort_points(np.concatenate([ends.reshape(-1, 2), middle]))
        ideal = points[: 2 * len(ends)].reshape(-1, 4)
        chord = ideal[:, 2:] - ideal[:, :2]
        normal = np.column_stack([-chord[:, 1], chord[:, 0]]) / np.maximum(np.hypot(chord[:, 0], chord[:, 1]),
                                                                           1e-12)[:, None]
        bow = np.sum((points[2 * len(ends):] - (ideal[:, :2] + ideal[:, 2:]) / 2) * normal, axis=1)
        shift = (2.0 / 3.0) * bow[:, None] * normal
        return ideal + np.hstack([shift, shift]), bow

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
        if len(points) == 0:
            return np.zeros((0, 2))
        zero = np.zeros(3)
        if self.distortion_model == "equidistant":
            # cv2.fisheye's alpha is exactly the skew: u = fx (x + alpha y) + cx
            out, _ = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), zero, zero, self.K, self.dist,
                                               alpha=self.skew_px / self.fx)
        elif self.skew_px == 0.0:
            out, _ = cv2.projectPoints(points, zero, zero, self.K, self.dist)
        else:   # cv2.projectPoints ignores K[0, 1]: distort normalised points, then apply K here
            out, _ = cv2.projectPoints(points, zero, zero, _IDENTITY, self.dist)
            out = out.reshape(-1, 2)
            out = np.column_stack([self.fx * out[:, 0] + self.skew_px * out[:, 1] + self.cx,
                                   self.fy * out[:, 1] + self.cy])
        return out.reshape(-1, 2)

    def _normalised(self, points_px: np.ndarray) -> np.ndarray:
        """Distorted normalised coordinates (K with skew inverted) of pixels, shape (N, 2)."""
        y = (points_px[:, 1] - self.cy) / self.fy
        x = (points_px[:, 0] - self.cx - self.skew_px * y) / self.fx
        return np.column_stack([x, y])


def read_camera_info(path: str | Path) -> dict:
    """The plain mapping a camera_info YAML file holds (read by :mod:`robotd.yamlfile`).

    Raises
    ------
    CalibrationError
        Naming the file (and the key or line) if it cannot be read, is not UTF-8 YAML within
        the loader's bounds, or is not a mapping.
    """
    try:
        data = load_yaml(path, "camera calibration")
    except YamlFileError as exc:
        raise CalibrationError(str(exc)) from None
    if not isinstance(data, dict):
        what = "an empty file" if data is None else f"a {type(data).__name__}"
        raise CalibrationError(f"{path}: expected a camera_info mapping, got {what}")
    return data


# ---------------------------------------------------------------------------- reading the mapping
def _short(value: object, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _reject_near_misses(source: str, data: dict) -> None:
    """A key that is not ROS's but close to one is a typo (ROS would not find the real key)."""
    for key in data:
        if key in CAMERA_INFO_KEYS:
            continue
        close = close_match(key, CAMERA_INFO_KEYS, cutoff=0.8)
        if close and close not in data:
            raise CalibrationError(f"{source}: unknown key '{_short(key, 40)[1:-1]}' (did you mean "
                                   f"'{close}'?)")


def _image_side(source: str, data: dict, key: str) -> int:
    value = data.get(key)
    if isinstance(value, float) and value.is_integer() and abs(value) < 2**31:
        value = int(value)          # 640.0, as some writers put it
    if isinstance(value, bool) or not isinstance(value, int):
        what = "is missing" if key not in data else f"must be an integer, got {_short(value)}"
        raise CalibrationError(f"{source}: key '{key}' {what}")
    if not MIN_IMAGE_SIDE_PX <= value <= MAX_IMAGE_SIDE_PX:
        raise CalibrationError(f"{source}: key '{key}' must be {MIN_IMAGE_SIDE_PX}..{MAX_IMAGE_SIDE_PX} px, "
                               f"got {value}")
    return value


def _numbers(source: str, key: str, values: object) -> np.ndarray:
    if not isinstance(values, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise CalibrationError(f"{source}: key '{key}.data' must be a list of numbers, got {_short(values)}")
    array = np.array(values, dtype=np.float64)
    if not np.all(np.isfinite(array)):
        raise CalibrationError(f"{source}: key '{key}.data' must hold finite numbers, got {_short(values)}")
    return array


def _matrix(source: str, data: dict, key: str, rows: int, cols: int) -> np.ndarray:
    entry = data.get(key)
    if not isinstance(entry, dict) or "data" not in entry:
        what = "is missing" if key not in data else "must be a mapping with rows, cols and data"
        raise CalibrationError(f"{source}: key '{key}' {what}")
    array = _numbers(source, key, entry["data"])
    if array.size != rows * cols:
        raise CalibrationError(f"{source}: key '{key}.data' must hold {rows * cols} numbers, got "
                               f"{array.size}: {_short(entry['data'])}")
    _check_shape(source, key, entry, array.size)
    return array


def _check_shape(source: str, key: str, entry: dict, size: int) -> None:
    """rows x cols, where given, must match the data (a wrong one means a wrongly edited file)."""
    rows, cols = entry.get("rows"), entry.get("cols")
    if isinstance(rows, int) and isinstance(cols, int) and rows * cols != size:
        raise CalibrationError(f"{source}: key '{key}' says rows x cols = {rows}x{cols} but its data "
                               f"holds {size} numbers")


def _coefficients(source: str, data: dict, model: str) -> np.ndarray:
    """The model's coefficients; plumb_bob pads missing trailing terms with zeros (as OpenCV does)."""
    key = "distortion_coefficients"
    entry = data.get(key)
    if not isinstance(entry, dict) or "data" not in entry:
        what = "is missing" if key not in data else "must be a mapping with rows, cols and data"
        raise CalibrationError(f"{source}: key '{key}' {what} (ROS refuses such a file too; write "
                               f"data: [0, 0, 0, 0, 0] for an ideal lens)")
    dist = _numbers(source, key, entry["data"])
    _check_shape(source, key, entry, dist.size)
    terms = DISTORTION_TERMS[model]
    if model == "plumb_bob" and dist.size < terms:
        dist = np.concatenate([dist, np.zeros(terms - dist.size)])
    elif model == "plumb_bob" and not np.any(dist[terms:] != 0.0):
        dist = dist[:terms]
    if dist.size != terms:
        hint = " (is it rational_polynomial?)" if model == "plumb_bob" and dist.size == 8 else ""
        raise CalibrationError(f"{source}: key '{key}.data' has {dist.size} terms; {model} takes "
                               f"{terms}{hint}")
    return dist


# ---------------------------------------------------------------------------- validation
def _check_intrinsics(camera: CameraModel) -> None:
    """Image size, K and coefficient ranges (see the bounds at the top of the module)."""
    name = camera.name
    for key, side in (("image_width", camera.width_px), ("image_height", camera.height_px)):
        if isinstance(side, bool) or not isinstance(side, (int, np.integer)) or not (
                MIN_IMAGE_SIDE_PX <= side <= MAX_IMAGE_SIDE_PX):
            raise CalibrationError(f"{name}: {key} must be an integer {MIN_IMAGE_SIDE_PX}..{MAX_IMAGE_SIDE_PX} px, "
                                   f"got {side!r}")
    if camera.distortion_model not in DISTORTION_TERMS:
        raise CalibrationError(f"{name}: distortion model {camera.distortion_model!r} is not one of "
                               f"{', '.join(DISTORTION_TERMS)}")
    terms = DISTORTION_TERMS[camera.distortion_model]
    if camera.dist.size != terms:
        raise CalibrationError(f"{name}: {camera.distortion_model} takes {terms} coefficients, got {camera.dist.size}")
    if not np.all(np.isfinite(camera.K)) or not np.all(np.isfinite(camera.dist)) or not math.isfinite(camera.skew_px):
        raise CalibrationError(f"{name}: camera_matrix and distortion_coefficients must be finite")
    side = max(camera.width_px, camera.height_px)
    for key, focal in (("fx", camera.fx), ("fy", camera.fy)):
        if not MIN_FOCAL_PER_SIDE * side <= focal <= MAX_FOCAL_PER_SIDE * side:
            raise CalibrationError(
                f"{name}: camera_matrix {key} = {focal:g} px is outside {MIN_FOCAL_PER_SIDE:g}..{MAX_FOCAL_PER_SIDE:g} "
                f"x the image's longer side {side} px (a field of view of 169 to 0.6 deg)")
    if not 1.0 / MAX_PIXEL_ASPECT <= camera.fy / camera.fx <= MAX_PIXEL_ASPECT:
        raise CalibrationError(f"{name}: camera_matrix fy / fx = {camera.fy / camera.fx:g} is outside "
                               f"1/{MAX_PIXEL_ASPECT:g}..{MAX_PIXEL_ASPECT:g} (a mistyped entry?)")
    if abs(camera.skew_px) > MAX_SKEW_PER_FOCAL * camera.fx:
        raise CalibrationError(f"{name}: camera_matrix skew K[0,1] = {camera.skew_px:g} px is more than "
                               f"{MAX_SKEW_PER_FOCAL:g} x fx; only a small skew is a camera")
    for key, centre, size in (("cx", camera.cx, camera.width_px), ("cy", camera.cy, camera.height_px)):
        if not -0.5 <= centre <= size - 0.5:
            raise CalibrationError(f"{name}: camera_matrix principal point {key} = {centre:g} px is outside "
                                   f"the image (-0.5..{size - 0.5:g})")
    if np.any(np.abs(camera.dist) > MAX_DISTORTION_COEFFICIENT):
        raise CalibrationError(f"{name}: a distortion coefficient exceeds {MAX_DISTORTION_COEFFICIENT:g} "
                               f"in magnitude: {_short(camera.dist.tolist())}")


def _boundary_px(camera: CameraModel, per_side: int = 16) -> np.ndarray:
    """Points along the image's border (corners included), shape (4 per_side, 2)."""
    w, h = camera.width_px - 0.5, camera.height_px - 0.5
    t = np.linspace(0.0, 1.0, per_side, endpoint=False)
    return np.concatenate([np.column_stack([-0.5 + t * (w + 0.5), np.full_like(t, -0.5)]),
                           np.column_stack([np.full_like(t, w), -0.5 + t * (h + 0.5)]),
                           np.column_stack([w - t * (w + 0.5), np.full_like(t, h)]),
                           np.column_stack([np.full_like(t, -0.5), h - t * (h + 0.5)])])


def _check_lens(camera: CameraModel) -> None:
    """The distortion must map the whole image one-to-one onto rays within MAX_RAY_ANGLE_DEG.

    Checked on the image border: every border point's ray is within the angle, projects back
    onto the point, and the rays from the axis out to it project to points ever farther from the
    principal point (a lens whose mapping folds back makes two rays meet in one pixel, and the
    undistortion converges to either).
    """
    if not camera.has_distortion and camera.skew_px == 0.0:
        return
    model = camera.distortion_model
    hint = (" (a fisheye calibration labelled plumb_bob? then distortion_model: equidistant)"
            if model == "plumb_bob" and camera.dist[4] == 0.0 else "")
    border = _boundary_px(camera)
    if model == "equidistant":
        _check_fisheye_angle(camera, border)
    rays = camera.normalized_rays(border)
    angle_deg = np.degrees(np.arctan(np.hypot(rays[:, 0], rays[:, 1])))
    if not np.all(np.isfinite(rays)) or np.any(angle_deg >= MAX_RAY_ANGLE_DEG):
        worst = int(np.argmax(np.where(np.isfinite(angle_deg), angle_deg, np.inf)))
        raise CalibrationError(
            f"{camera.name}: with its {model} distortion, pixel ({border[worst, 0]:g}, {border[worst, 1]:g}) "
            f"looks {angle_deg[worst]:.1f} deg off the optical axis; robotd handles at most "
            f"{MAX_RAY_ANGLE_DEG:g} deg (crop the image, or check the coefficients){hint}")
    fractions = np.linspace(0.05, 1.0, 40)
    along = (fractions[None, :, None] * rays[:, None, :]).reshape(-1, 2)
    projected = camera.project(np.column_stack([along, np.ones(len(along))])).reshape(len(rays), len(fractions), 2)
    radius = np.hypot(projected[..., 0] - camera.cx, projected[..., 1] - camera.cy)
    back_px = np.hypot(*(projected[:, -1, :] - border).T)
    folds = ~np.all(np.diff(radius, axis=1) >= 0.0, axis=1)
    if np.any(folds):
        worst = int(np.argmax(folds))
        raise CalibrationError(
            f"{camera.name}: the {model} distortion {_short(camera.dist.tolist(), 80)} folds back inside the "
            f"image (near pixel ({border[worst, 0]:g}, {border[worst, 1]:g}) two rays meet): not a real lens{hint}")
    if not np.all(back_px <= _ROUND_TRIP_PX):
        worst = int(np.argmax(np.where(np.isfinite(back_px), back_px, np.inf)))
        raise CalibrationError(
            f"{camera.name}: the {model} distortion {_short(camera.dist.tolist(), 80)} cannot be undone near "
            f"pixel ({border[worst, 0]:g}, {border[worst, 1]:g}) (off by {back_px[worst]:.3g} px after "
            f"{_UNDISTORT_CRITERIA[1]} iterations): not a real lens{hint}")


def _check_fisheye_angle(camera: CameraModel, border: np.ndarray) -> None:
    """An equidistant image point's distance from the axis is theta_d(theta); past 90 deg the
    undistortion to a pinhole ray has no answer (OpenCV returns a mirrored one), so the border is
    checked against theta_d at MAX_RAY_ANGLE_DEG (or where theta_d stops growing) directly."""
    theta = np.radians(np.linspace(0.0, MAX_RAY_ANGLE_DEG, 512))
    k1, k2, k3, k4 = camera.dist
    theta_d = theta * (1 + k1 * theta**2 + k2 * theta**4 + k3 * theta**6 + k4 * theta**8)
    growing = np.diff(theta_d) > 0
    last = len(theta_d) - 1 if np.all(growing) else int(np.argmin(growing))
    radius = np.hypot(*camera._normalised(border).T)
    worst = int(np.argmax(radius))
    if radius[worst] >= theta_d[last]:
        raise CalibrationError(
            f"{camera.name}: with its equidistant distortion, pixel ({border[worst, 0]:g}, {border[worst, 1]:g}) "
            f"looks more than {math.degrees(theta[last]):.1f} deg off the optical axis; robotd handles at most "
            f"{MAX_RAY_ANGLE_DEG:g} deg (crop the image, or check the coefficients)")

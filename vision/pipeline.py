"""One grey frame in, one :class:`VisionMeasurement` out: segments, vanishing point, yaw, lateral.

Stages (each timed): edges and segments (:mod:`vision.hough`), end points undistorted
(:meth:`vision.camera_model.CameraModel.undistort_points`), the corridor vanishing point
(:mod:`vision.vanishing`, gated by the prior when there is one), yaw and pitch from it
(:func:`vision.geometry.yaw_pitch_from_vanishing_point`), line classes
(:mod:`vision.line_classes`) and the corner lines with the lateral position (:mod:`vision.corridor`).

A frame is reported ``ok`` only when it passes every internal consistency check (enough segments,
a VP, a plausible yaw, a pitch that agrees with the mount, agreeing corners, small covariance);
anything else is ``ok=False`` with the reason in ``error``. :meth:`VisionPipeline.measure` never
raises for a bad image.
"""

from __future__ import annotations

import functools
import math
import operator
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from robotd.angles import wrap_angle_exact

from .camera_model import CameraModel
from .corridor import CORNER_NAMES, MatchParams, NoCornerFit, fit_corners
from .geometry import CameraMount, Corridor, rotation_corridor_from_camera, vanishing_point, yaw_pitch_from_vanishing_point
from .hough import HoughParams, detect_segments
from .line_classes import BASEBOARD, CORNER_CODES, THROUGH_VP, ClassifyParams, classify_lines
from .pipeline_kernels import segment_terms
from .uncertainty import (
    DEFAULT_UNCERTAINTY,
    UncertaintyParams,
    bow_residual_px,
    through_lines,
    vp_cov_terms,
    vp_lines_terms,
    yaw_var_from_vp,
)
from .vanishing import NoVanishingPoint, VanishingParams, VanishingPoint, VanishingPrior, find_vanishing_point, horizon_pairs

#: RMS of a parabola's points about its least-squares line, per unit of sagitta: sqrt(4/45)
BOW_RMS = math.sqrt(4.0 / 45.0)


@dataclass(frozen=True)
class Prior:
    """The filter's prediction for this image, relative to the +x corridor axis.

    Attributes
    ----------
    yaw_rad : float
        Predicted camera yaw relative to the corridor axis.
    lateral_m : float
        Predicted robot y, left positive, metres.
    cov : ndarray, shape (2, 2)
        Covariance of [yaw_rad, lateral_m], rad^2 / m^2.
    """

    yaw_rad: float
    lateral_m: float
    cov: np.ndarray


@dataclass(frozen=True)
class VisionMeasurement:
    """What one frame says about the robot's pose.

    Attributes
    ----------
    t_capture_s : float
        Exposure time of the frame, seconds.
    ok : bool
        True when the measurement passed every consistency check and may be fused.
    yaw_rad, pitch_rad : float
        Camera yaw relative to the corridor axis and its pitch (positive looks down); nan without a VP.
    lateral_m : float or None
        Robot (wheel-axle midpoint) y, left positive, metres; None without corridor and mount, or
        when the corner lines gave no trustworthy estimate.
    cov : ndarray, shape (2, 2), or None
        Covariance of [yaw_rad, lateral_m]; the lateral variance is inf when only yaw is measured;
        None when not ok.
    vp_px : ndarray, shape (2,), or None
        Corridor vanishing point, undistorted pixels of K.
    corners : tuple of str
        Corner lines used (names from :data:`vision.geometry.CORNERS`).
    lines_px : ndarray, shape (N, 4)
        Detected segments x1, y1, x2, y2, input-image pixels.
    line_classes : ndarray, shape (N,), int8
        Class code per segment (:mod:`vision.line_classes`).
    error : str or None
        Why the frame is not ok.
    timings_s : dict of str to float
        Stage times, seconds: "edges", "lines", "vp", "matching", "total".
    yaw_var_terms : dict of str to float
        When ok: the yaw variance (rad^2) each term of the VP covariance gives ("lines", "lens bow",
        "principal point", "focal length"; :mod:`vision.uncertainty`). They sum to ``cov[0, 0]``
        unless the corner fit scaled its covariance up by its chi^2 / dof.
    """

    t_capture_s: float
    ok: bool
    yaw_rad: float
    pitch_rad: float
    lateral_m: float | None
    cov: np.ndarray | None
    vp_px: np.ndarray | None
    corners: tuple[str, ...]
    lines_px: np.ndarray
    line_classes: np.ndarray
    error: str | None
    timings_s: dict[str, float] = field(default_factory=dict)
    yaw_var_terms: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class AcceptanceLimits:
    """Internal consistency a frame must show to be reported ``ok``.

    Attributes
    ----------
    min_intensity_std : float
        Below this grey-level standard deviation an image is blank.
    min_segments : int
        Fewer segments than this is a featureless image.
    max_abs_yaw_rad : float
        A VP implying a larger yaw is not the corridor's (the corridor VP is the scene direction
        nearest the optical axis).
    pitch_tolerance_rad : float
        Largest difference between the VP's pitch and the mount's pitch.
    max_yaw_std_rad, max_lateral_std_m : float
        Largest standard deviations of an accepted measurement; with errors beyond 3 deg or 15 cm
        needing to be rejected, these keep such errors far outside the reported uncertainty.
    prior_pitch_std_rad : float
        Pitch uncertainty used to predict the VP from a prior (mount flex, bumps).
    unknown_pitch_std_rad : float
        Pitch uncertainty used for that prediction when the mount's pitch is not known.
    unknown_yaw_std_rad : float
        Yaw uncertainty of that prediction without a prior (only the pitch is then known).
    """

    min_intensity_std: float = 2.0
    min_segments: int = 4
    max_abs_yaw_rad: float = math.radians(60.0)
    pitch_tolerance_rad: float = math.radians(3.0)
    max_yaw_std_rad: float = math.radians(0.7)
    max_lateral_std_m: float = 0.04
    prior_pitch_std_rad: float = math.radians(2.0)
    unknown_pitch_std_rad: float = math.radians(15.0)
    unknown_yaw_std_rad: float = math.radians(30.0)


def to_grey(image: np.ndarray) -> np.ndarray | str:
    """A 2-D uint8 grey view of ``image`` (colour converted), or a message saying why it cannot be."""
    if not isinstance(image, np.ndarray):
        return f"image is a {type(image).__name__}, not a numpy array"
    if image.dtype != np.uint8:
        return f"image has dtype {image.dtype}; expected 8-bit (uint8) pixels"
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        return np.ascontiguousarray(image)
    if image.ndim == 3 and image.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        return cv2.cvtColor(np.ascontiguousarray(image), code)
    return f"image has shape {image.shape}; expected height x width (grey) or height x width x 3/4 (colour)"


def _all_finite(matrix: np.ndarray) -> bool:
    """Whether every entry of a small float array is finite (``np.all(np.isfinite(...))`` without
    numpy's ufunc machinery, which costs tens of microseconds per frame once other work has
    pushed it out of the CPU caches)."""
    return all(map(math.isfinite, matrix.ravel().tolist()))


def _vp_cov_from_yaw_pitch(camera: CameraModel, yaw_rad: float, pitch_rad: float, var_yaw: float,
                           var_pitch: float) -> np.ndarray:
    """Covariance of the VP predicted by :func:`vision.geometry.vanishing_point`, pixels^2."""
    cos_yaw, cos_pitch = math.cos(yaw_rad), math.cos(pitch_rad)
    jacobian = np.array([
        [camera.fx / (cos_yaw**2 * cos_pitch), camera.fx * math.tan(yaw_rad) * math.tan(pitch_rad) / cos_pitch],
        [0.0, -camera.fy / cos_pitch**2],
    ])
    return jacobian @ np.diag([var_yaw, var_pitch]) @ jacobian.T


class VisionPipeline:
    """Frame -> :class:`VisionMeasurement` for one calibrated camera.

    Parameters
    ----------
    camera : CameraModel
        Calibration; input images must have its size.
    mount : CameraMount or None
        Camera placement on the robot; needed (with ``corridor``) for the lateral position.
    corridor : Corridor or None
        Corridor cross-section; needed (with ``mount``) for the lateral position.
    hough, vanishing, classify, match, limits
        Parameters of each stage.
    uncertainty : UncertaintyParams
        The VP error terms the lines cannot show (calibration, lens bow; :mod:`vision.uncertainty`),
        added to the VP covariance used for the pose.
    expected_pitch_rad : float or None
        The camera's calibrated pitch (usually ``mount.pitch_rad``): the VP's pitch must agree with
        it, and it predicts the VP from a prior. None when unknown: the VP alone gives the pitch.
    """

    def __init__(self, camera: CameraModel, mount: CameraMount | None, corridor: Corridor | None,
                 hough: HoughParams = HoughParams(), vanishing: VanishingParams = VanishingParams(),
                 classify: ClassifyParams = ClassifyParams(), match: MatchParams = MatchParams(),
                 limits: AcceptanceLimits = AcceptanceLimits(), expected_pitch_rad: float | None = None,
                 uncertainty: UncertaintyParams = DEFAULT_UNCERTAINTY) -> None:
        self.camera = camera
        self.mount = mount
        self.corridor = corridor
        self.hough = hough
        self.vanishing = vanishing
        self.classify = classify
        self.match = match
        self.limits = limits
        self.expected_pitch_rad = expected_pitch_rad
        self.uncertainty = uncertainty

    def measure(self, image: np.ndarray, prior: Prior | None = None,
                t_capture_s: float = float("nan")) -> VisionMeasurement:
        """Measure yaw, pitch and (with corridor and mount) lateral position in one image.

        Parameters
        ----------
        image : ndarray, shape (height_px, width_px) uint8 grey, or a colour (..., 3/4) uint8 image
        prior : Prior, optional
            The filter's prediction; gates the VP search and chooses between corner hypotheses.
        t_capture_s : float
            Exposure time, copied into the result.

        Returns
        -------
        VisionMeasurement
            Never raises for a bad image: the problem is in ``error`` with ``ok=False``.
        """
        start = time.perf_counter()
        timings = {"edges": 0.0, "lines": 0.0, "vp": 0.0, "matching": 0.0, "total": 0.0}

        def failure(reason: str, lines: np.ndarray | None = None, classes: np.ndarray | None = None, yaw=math.nan,
                    pitch=math.nan, vp=None) -> VisionMeasurement:
            timings["total"] = time.perf_counter() - start
            if lines is None or classes is None:
                lines, classes = np.zeros((0, 4)), np.zeros(0, dtype=np.int8)
            return VisionMeasurement(t_capture_s, False, yaw, pitch, None, None, vp, (), lines, classes,
                                     reason, timings)

        grey = to_grey(image)
        if isinstance(grey, str):
            return failure(grey)
        height, width = grey.shape
        if (width, height) != (self.camera.width_px, self.camera.height_px):
            return failure(f"image is {width}x{height} but the calibration {self.camera.name} is "
                           f"{self.camera.width_px}x{self.camera.height_px}")
        intensity_std = float(cv2.meanStdDev(grey)[1][0, 0])   # a tenth of np.std's time
        if intensity_std < self.limits.min_intensity_std:
            return failure(f"blank image: grey levels vary by only {intensity_std:.2f} (std)")

        segments = detect_segments(grey, self.hough)
        timings["edges"], timings["lines"] = segments.edges_s, segments.lines_s
        lines_px = segments.endpoints_px   # (N, 4) float64
        if len(lines_px) < self.limits.min_segments:
            return failure(f"featureless image: {len(lines_px)} line segment(s) found, "
                           f"need {self.limits.min_segments}", lines_px, np.zeros(len(lines_px), dtype=np.int8))
        ideal, bow = self.camera.undistort_segments(lines_px)
        support, residual, weights = segment_terms(ideal, segments.support, segments.residual_px, bow, BOW_RMS,
                                                   self.match.pixel_noise_floor_px)

        stage = time.perf_counter()
        found, orientation_error, from_pair = self._vanishing_step(ideal, support, residual, weights, prior)
        timings["vp"] = time.perf_counter() - stage
        if isinstance(found, NoVanishingPoint):
            return failure(f"no vanishing point: {found.reason}", lines_px, np.zeros(len(lines_px), dtype=np.int8))
        vp = np.asarray(found.point_px, dtype=np.float64)
        yaw, pitch = yaw_pitch_from_vanishing_point(self.camera, float(vp[0]), float(vp[1]))

        stage = time.perf_counter()
        classes, vp_terms = self._classify_step(ideal, support, residual, vp, np.asarray(found.cov_px2, dtype=np.float64),
                                                found.ambiguity_px2, yaw, pitch, from_pair)
        result = orientation_error
        if result is None and not _all_finite(vp_terms["lines"]):
            result = "vanishing point not pinned down: fewer than 3 corridor lines, or all along one direction"
        lateral: float | None = None
        corners: tuple[str, ...] = ()
        cov: np.ndarray | None = None
        if result is None:
            result, lateral, corners, cov = self._pose_step(ideal, support, residual, classes, vp, vp_terms, yaw, prior)
        timings["matching"] = time.perf_counter() - stage
        if result is not None:
            return failure(result, lines_px, classes, yaw, pitch, vp)
        yaw_variances = np.asarray(yaw_var_from_vp(self.camera, vp, np.array(list(vp_terms.values()))))
        yaw_terms = dict(zip(vp_terms, map(float, yaw_variances)))
        timings["total"] = time.perf_counter() - start
        return VisionMeasurement(t_capture_s, True, yaw, pitch, lateral, cov, vp, corners, lines_px, classes,
                                 None, timings, yaw_terms)

    def _vanishing_step(self, ideal: np.ndarray, support: np.ndarray, residual: np.ndarray, weights: np.ndarray,
                        prior: Prior | None) -> tuple[VanishingPoint | NoVanishingPoint, str | None, bool]:
        """The corridor VP of the undistorted segments, why it fails the orientation checks (or None),
        and whether it rests on two lines and the calibrated horizon (:meth:`_horizon_pair_step`).

        The whole-image search first: gating by a prior that is a few degrees off has been seen
        to lock onto a wrong cluster of lines. The prior (or the calibrated pitch) is only used
        to retry when the search's answer fails the orientation checks; when that retry finds no
        VP that passes the checks, two lines meeting on the calibrated horizon are the last resort.
        """
        found = find_vanishing_point(ideal, weights, self.camera, None, self.vanishing)
        orientation_error = self._orientation_error(found)
        if orientation_error is not None:
            vp_prior = self._vanishing_prior(prior)
            if vp_prior is not None:
                retry = find_vanishing_point(ideal, weights, self.camera, vp_prior, self.vanishing)
                if self._orientation_error(retry) is None:
                    return retry, None, False
                if self.expected_pitch_rad is not None:
                    pair = self._horizon_pair_step(ideal, support, residual, weights, self.expected_pitch_rad)
                    if isinstance(pair, VanishingPoint) and self._orientation_error(pair) is None:
                        return pair, None, True
                    orientation_error += f"; {pair.reason}" if isinstance(pair, NoVanishingPoint) else ""
        return found, orientation_error, False

    def _horizon_pair_step(self, ideal: np.ndarray, support: np.ndarray, residual: np.ndarray, weights: np.ndarray,
                           pitch_rad: float) -> VanishingPoint | NoVanishingPoint:
        """The VP of the only pair of segments meeting on the calibrated horizon (:func:`vision.vanishing.horizon_pairs`).

        Three constraints for two unknowns: the two lines (each with the variance of how far it
        passes the VP, :func:`vision.uncertainty.vp_lines_terms`'s) and the horizon
        v = cy - fy tan(pitch), with the calibrated pitch's std (``prior_pitch_std_rad``) as its
        v uncertainty. The weighted least-squares point is the VP; its covariance is the inverse
        information scaled by chi^2 (one degree of freedom) when the three disagree by more than
        their variances. More than one such pair is ambiguous: no VP.
        """
        limits, params = self.limits, self.vanishing
        pairs = horizon_pairs(ideal, weights, self.camera, pitch_rad, limits.pitch_tolerance_rad, limits.max_abs_yaw_rad,
                              params.search_min_length_px, 2.0 * params.search_inlier_px)
        if len(pairs) != 1:
            return NoVanishingPoint(f"{len(pairs)} pairs of lines meet on the calibrated horizon (need exactly 1)")
        index = pairs[0, :2].astype(np.int64)
        # the horizon's v and its variance: the VP's v at yaw 0 and the calibrated pitch's std
        horizon_v = float(vanishing_point(self.camera, 0.0, pitch_rad)[1])
        horizon_var = float(_vp_cov_from_yaw_pitch(self.camera, 0.0, pitch_rad, 0.0, limits.prior_pitch_std_rad**2)[1, 1])
        normal, mid, variance = through_lines(ideal[index], support[index], residual[index], pairs[0, 2:],
                                              self.match.pixel_noise_floor_px, self.match.support_correlation)
        information = (normal / variance[:, None]).T @ normal + np.diag([0.0, 1.0 / horizon_var])
        moment = (normal * (np.sum(normal * mid, axis=1) / variance)[:, None]).sum(axis=0) + (0.0, horizon_v / horizon_var)
        point = np.linalg.solve(information, moment)
        chi2 = float(np.sum(np.sum(normal * (point - mid), axis=1)**2 / variance) + (point[1] - horizon_v)**2 / horizon_var)
        return VanishingPoint(point_px=point, cov_px2=np.linalg.inv(information) * max(1.0, chi2), inliers=index)

    def _classify_step(self, ideal: np.ndarray, support: np.ndarray, residual: np.ndarray, vp: np.ndarray,
                       vp_cov: np.ndarray, ambiguity: np.ndarray, yaw: float, pitch: float, from_pair: bool = False
                       ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Line classes (N,) int8, and the VP covariance terms for the pose (:func:`vision.uncertainty.vp_cov_terms`).

        The lines' term is the covariance of the lines through the VP
        (:func:`vision.uncertainty.vp_lines_terms`); the search's only when those give none and the
        VP is a horizon pair's (``from_pair``: two lines and the horizon give it, and the lines
        through the VP alone are too few for one). Either way plus the search's ``ambiguity``
        (:attr:`vision.vanishing.VanishingPoint.ambiguity_px2`: how far the VP moves without its lines
        that pass the frame's vertical too, which the lines' scatter about the VP cannot show). The
        line classes use the search's covariance alone.
        """
        classes = classify_lines(ideal, residual, self.camera, yaw, pitch, vp_cov, self.classify)
        through = (classes == THROUGH_VP).nonzero()[0]
        lines, line_support, line_residual = ideal[through], support[through], residual[through]
        floor_px, correlation = self.match.pixel_noise_floor_px, self.match.support_correlation
        own_cov, shift = vp_lines_terms(lines, line_support, line_residual, vp, bow_residual_px(self.camera, lines, vp),
                                        floor_px, correlation)
        # not the search's covariance when larger (as until 988517e): its scatter holds the two
        # edges of floor seams and door frames, whose opposite errors cancel in the VP and which
        # vp_lines_terms counts as one line
        if not from_pair or _all_finite(own_cov):
            vp_cov = own_cov
        vp_cov = vp_cov + ambiguity
        return classes, vp_cov_terms(self.camera, vp, vp_cov, shift, self.uncertainty)

    def _pose_step(self, ideal: np.ndarray, support: np.ndarray, residual: np.ndarray, classes: np.ndarray,
                   vp: np.ndarray, vp_terms: dict[str, np.ndarray], yaw: float, prior: Prior | None
                   ) -> tuple[str | None, float | None, tuple[str, ...], np.ndarray | None]:
        """(error or None, lateral_m, corners, [yaw, lateral] covariance) from a VP that passed its checks.

        With corridor and mount, the corner lines give the lateral position (``classes`` is
        updated in place with the corners and baseboards matched); without, yaw alone.
        """
        pose_vp_cov = functools.reduce(operator.add, vp_terms.values())
        if self.mount is None or self.corridor is None:
            cov = np.diag([yaw_var_from_vp(self.camera, vp, pose_vp_cov), math.inf])
            return self._check_covariance(cov), None, (), cov
        prior_lateral = None if prior is None else (prior.lateral_m, math.sqrt(max(prior.cov[1, 1], 0.0)))
        fit = fit_corners(ideal, support, residual, classes, vp, pose_vp_cov, self.camera, self.mount,
                          self.corridor, prior_lateral, self.match)
        if isinstance(fit, NoCornerFit):
            return f"no lateral estimate: {fit.reason}", None, (), None
        matched = fit.line_corner >= 0
        classes[matched] = [CORNER_CODES[CORNER_NAMES[k]] for k in fit.line_corner[matched]]
        classes[fit.baseboard_lines] = BASEBOARD
        result = self._check_covariance(fit.cov)
        if result is None and fit.relies_on_prior and prior is not None:   # (it relies on one only when given one)
            result = self._prior_yaw_error(prior, yaw, fit.cov[0, 0])
        return result, fit.lateral_m, fit.corners, fit.cov

    def _vanishing_prior(self, prior: Prior | None) -> VanishingPrior | None:
        """Where the VP should be: from the prior's yaw and the calibrated pitch (None if neither is known)."""
        if prior is None and self.expected_pitch_rad is None:
            return None
        if self.expected_pitch_rad is not None:
            pitch, pitch_std = self.expected_pitch_rad, self.limits.prior_pitch_std_rad
        else:
            pitch, pitch_std = 0.0, self.limits.unknown_pitch_std_rad
        yaw, yaw_var = (0.0, self.limits.unknown_yaw_std_rad**2) if prior is None else (prior.yaw_rad, prior.cov[0, 0])
        point = vanishing_point(self.camera, yaw, pitch)
        cov = _vp_cov_from_yaw_pitch(self.camera, yaw, pitch, max(yaw_var, 0.0), pitch_std**2)
        if self.expected_pitch_rad is None:
            return VanishingPrior(point_px=point, cov_px2=cov)
        # with the pitch calibrated the vertical is known (no roll): the gated fit leaves out the
        # vertical edges near the predicted VP, which would pin its u (the yaw); the same up vector
        # and tolerance as horizon_pairs
        return VanishingPrior(point_px=point, cov_px2=cov, vertical=rotation_corridor_from_camera(0.0, pitch)[2],
                              vertical_tolerance_rad=self.limits.pitch_tolerance_rad)

    def _orientation_error(self, found) -> str | None:
        """Why a VP search result cannot be the corridor's, or None when it passes."""
        if isinstance(found, NoVanishingPoint):
            return f"no vanishing point: {found.reason}"
        vp, vp_cov = np.asarray(found.point_px, dtype=np.float64), np.asarray(found.cov_px2, dtype=np.float64)
        yaw, pitch = yaw_pitch_from_vanishing_point(self.camera, float(vp[0]), float(vp[1]))
        if not _all_finite(vp_cov):
            return "vanishing point has no finite covariance"
        if abs(yaw) > self.limits.max_abs_yaw_rad:
            return (f"vanishing point ({vp[0]:.1f}, {vp[1]:.1f}) implies a yaw of {math.degrees(yaw):.1f} deg, "
                    f"beyond +-{math.degrees(self.limits.max_abs_yaw_rad):.0f} deg")
        expected = self.expected_pitch_rad
        if expected is not None and abs(pitch - expected) > self.limits.pitch_tolerance_rad:
            return (f"vanishing point implies a camera pitch of {math.degrees(pitch):.2f} deg, but the "
                    f"calibrated pitch is {math.degrees(expected):.2f} deg")
        return None

    def _prior_yaw_error(self, prior: Prior, yaw_rad: float, yaw_var: float) -> str | None:
        """Why a lateral resting on the prior is refused: the VP's yaw disagrees with the prior's."""
        gate = self.match.prior_gate_sigmas * math.sqrt(max(prior.cov[0, 0], 0.0) + yaw_var)
        miss = wrap_angle_exact(yaw_rad - prior.yaw_rad)
        if gate > self.match.max_unchecked_yaw_error_rad or abs(miss) > gate:
            return (f"lines from one wall only, and the yaw {math.degrees(yaw_rad):.2f} deg does not confirm "
                    f"them: the prior says {math.degrees(prior.yaw_rad):.2f} deg (gate {math.degrees(gate):.2f} deg)")
        return None

    def _check_covariance(self, cov: np.ndarray) -> str | None:
        yaw_std = math.sqrt(max(cov[0, 0], 0.0))
        if not math.isfinite(yaw_std) or yaw_std > self.limits.max_yaw_std_rad:
            return f"yaw too uncertain: std {math.degrees(yaw_std):.2f} deg"
        if math.isfinite(cov[1, 1]) and math.sqrt(max(cov[1, 1], 0.0)) > self.limits.max_lateral_std_m:
            return f"lateral position too uncertain: std {math.sqrt(cov[1, 1]) * 100:.1f} cm"
        return None

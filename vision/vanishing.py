"""Vanishing point of the corridor direction from undistorted line segments.

Everything is done on the Gaussian sphere, so a vanishing point far outside the image (or at
infinity) is as well conditioned as one inside it. A segment with undistorted end points p1, p2
back-projects to the plane through the camera centre with unit normal n = (K^-1 p1) x (K^-1 p2);
a scene direction d (unit) is its vanishing direction when n . d = 0.

With a prior (the filter's predicted VP and its covariance): lines are gated by how closely their
extension passes the predicted point (the angle between the segment and the ray from its midpoint to
the VP, widened by the prior's uncertainty as seen from that midpoint); the best-supported
intersection of two gated lines inside the prior's gate picks the cluster to start from; then a
weighted least-squares
intersection, minimising sum w_i (n_i . d)^2 / s_i (s_i ~ sin^2 of the angle between the segment's
midpoint ray and d, which turns n . d into the segment's angular error), drops the worst line and
refits until every line passes the VP within ``max_residual_px`` at its end points. Fewer than
``min_lines`` lines left gives :class:`NoVanishingPoint`, never a guess.

Without a prior: a RANSAC-like search over Manhattan frames (two segments give a direction, a third
gives a second direction orthogonal to it, their cross product the third), scored by the segment
length consistent with one of the three (a compiled kernel); each direction of the best frame is
then refined as above, and the one nearest the optical axis (largest |z|) is returned: the corridor's
direction for a camera looking along a corridor. It must still be orthogonal (within
``frame_skew_rad``) to every refined direction with more supporting length; otherwise the search is repeated with the next
seed, and after ``search_retries`` repeats the answer is :class:`NoVanishingPoint`. Its
``ambiguity_px2`` holds the shift of the VP when its lines that pass the frame's vertical as well
(vertical edges straight ahead, which pin the VP's u near it) are left out.

With a calibrated pitch, :func:`horizon_pairs` lists the pairs of segments meeting on the horizon
(the pipeline's last resort when too few lines agree for either search).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .camera_model import CameraModel
from .geometry import rotation_corridor_from_camera, yaw_pitch_from_vanishing_point
from .vanishing_kernels import (
    AT_INFINITY,
    FEW_INLIERS,
    FEW_SEEDS,
    FOUND,
    NOT_ORTHOGONAL,
    PARALLEL,
    geometry_kernel,
    prepare_lines,
    prior_kernel,
    search_kernel,
)


@dataclass(frozen=True)
class VanishingParams:
    """Settings of :func:`find_vanishing_point`.

    Attributes
    ----------
    gate_rad : float
        A line is a candidate when the angle between it and the ray from its midpoint to the
        predicted VP is within this, plus the prior's uncertainty (``prior_gate_sigmas`` standard
        deviations) as seen from the midpoint.
    prior_gate_sigmas : float
        Width of the prior's contribution to the gate, in standard deviations.
    max_residual_px : float
        After the fit every line must pass the VP within this at its end points (the distance of
        its end points from the line through its midpoint and the VP); the worst is dropped and
        the fit repeated until this holds.
    min_lines : int
        Fewest lines that make a vanishing point.
    angle_noise_floor_rad : float
        The best line's angle is never trusted beyond this (a floor for the covariance when the
        residuals happen to be tiny).
    search_hypotheses : int
        Most Manhattan-frame hypotheses tried by the search without a prior.
    search_expected_hits : float
        Adaptive stopping: the search ends once this many hypotheses drawn from two segments of
        one direction of the best frame so far and a third of another are expected to have been
        tried (from the shares of seed length consistent with each of its directions), so a
        scene with a clear consensus needs far fewer than ``search_hypotheses``.
    search_inlier_rad, search_inlier_px : float
        During the search a line supports a direction when its angle to it is within
        ``search_inlier_rad`` and its end points pass within ``search_inlier_px``.
    search_min_length_px : float
        Only segments at least this long form hypotheses.
    search_max_votes : int
        Only the longest this many segments score the hypotheses (all are used in the refinement).
    seed : int
        Seed of the search's random sampling (the result is deterministic for a given input).
    frame_skew_rad : float
        After each direction of the best frame is refitted to its own lines, the one returned must
        be within this of orthogonal to each refitted direction with more supporting length: a
        building's directions are orthogonal, so a better-supported direction that is not shows a
        frame drawn partly from clutter. On the YUD shared half the correct answers deviate by at
        most 3.2 deg from orthogonal (calibration error and the buildings' own angles; 3.0 deg on
        the even half, 3.2 on the odd), the wrong one caught by 15 deg.
    search_retries : int
        Searches repeated (with the next seeds) when the returned direction fails that test.
    """

    gate_rad: float = math.radians(2.0)
    prior_gate_sigmas: float = 3.0
    max_residual_px: float = 1.5
    min_lines: int = 3
    angle_noise_floor_rad: float = math.radians(0.03)
    search_hypotheses: int = 1500
    search_expected_hits: float = 150.0
    search_inlier_rad: float = math.radians(2.0)
    search_inlier_px: float = 2.0
    search_min_length_px: float = 25.0
    search_max_votes: int = 150
    seed: int = 0
    frame_skew_rad: float = math.radians(6.0)
    search_retries: int = 2

    def __post_init__(self) -> None:
        if self.min_lines < 2:
            raise ValueError(f"VanishingParams.min_lines must be >= 2, got {self.min_lines}")
        if not self.max_residual_px > 0:
            raise ValueError(f"VanishingParams.max_residual_px must be > 0, got {self.max_residual_px}")


@dataclass(frozen=True)
class VanishingPrior:
    """The predicted vanishing point.

    Attributes
    ----------
    point_px : ndarray, shape (2,)
        Predicted VP, undistorted pixels of K.
    cov_px2 : ndarray, shape (2, 2)
        Its covariance, pixels^2.
    vertical : ndarray, shape (3,), optional
        The scene's vertical as a unit direction of the camera frame, when it is known (a
        calibrated pitch and no roll). Segments lying along it within ``vertical_tolerance_rad``
        (their plane holds it) are vertical edges, not lines of a horizontal direction: they are
        left out of the gated fit. Near the predicted VP such an edge (a door frame at the
        corridor's end) passes it within the gate and pins its u, the yaw (``vision_synthetic``
        seed 13 result 399: a 56 px door edge 15 px from the true VP made a 3-line VP 2.7 deg off
        at 0.2 deg). One standing straight ahead of the camera does pass the VP, but then its
        direction cannot be told apart, so it is not counted on either way.
    vertical_tolerance_rad : float
        How close to the vertical a segment's plane must be to be left out (the pipeline uses its
        pitch tolerance, as :func:`horizon_pairs` does for the same test).
    """

    point_px: np.ndarray
    cov_px2: np.ndarray
    vertical: np.ndarray | None = None
    vertical_tolerance_rad: float = math.radians(3.0)


@dataclass(frozen=True)
class VanishingPoint:
    """A vanishing point found.

    Attributes
    ----------
    point_px : ndarray, shape (2,)
        Undistorted pixels of K (K^-1 [u, v, 1] is the scene direction).
    cov_px2 : ndarray, shape (2, 2)
        Covariance, pixels^2, from the scatter of the inlier lines about it.
    inliers : ndarray, shape (M,), int
        Indices into the lines given of those that define it.
    ambiguity_px2 : ndarray, shape (2, 2)
        s s^T, s the VP's shift (pixels) when its inliers that also pass the frame's vertical (a
        vertical edge straight ahead passes both VPs) are left out: what those lines, which the
        scatter in ``cov_px2`` counts as sure, may have decided alone. Zeros when no inlier is
        such a line, and for the prior-gated path (no frame).
    """

    point_px: np.ndarray
    cov_px2: np.ndarray
    inliers: np.ndarray
    ambiguity_px2: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))


@dataclass(frozen=True)
class NoVanishingPoint:
    """No vanishing point could be established; ``reason`` says why."""

    reason: str


# Pair hypotheses with a prior: from this many of the longest gated lines (C(40, 2) = 780 pairs).
_PAIR_LINES = 40
# A hypothesis may lie this much beyond the prior's gate (pixels), for priors with tiny covariance.
_PRIOR_SLACK_PX = 2.0


def _outcome(status: int, count: int, point: np.ndarray, cov: np.ndarray, inliers: np.ndarray, ambiguity: np.ndarray,
             searched: bool, params: VanishingParams) -> VanishingPoint | NoVanishingPoint:
    """The kernels' (status, count, point, covariance, inliers, ambiguity) as a result with its reason."""
    if status == FOUND:
        return VanishingPoint(point_px=point, cov_px2=cov, inliers=inliers, ambiguity_px2=ambiguity)
    if status == FEW_SEEDS:
        return NoVanishingPoint(f"only {count} segments of at least {params.search_min_length_px:g} px to search with")
    if status == AT_INFINITY:
        return NoVanishingPoint("vanishing point at infinity")
    if status == NOT_ORTHOGONAL:
        return NoVanishingPoint(f"the most forward direction found is more than {math.degrees(params.frame_skew_rad):g} deg "
                                f"from orthogonal to a better-supported one, in {1 + params.search_retries} searches: "
                                f"not one Manhattan frame")
    reason = {FEW_INLIERS: f"only {count} lines agree on a vanishing point (need {params.min_lines})",
              PARALLEL: "the lines are parallel in the image: vanishing point at infinity"}.get(status)
    if not searched:
        return NoVanishingPoint(str(reason))
    return NoVanishingPoint("no direction is supported by enough lines" + (f": {reason}" if reason else ""))


def find_vanishing_point(lines_px: np.ndarray, weights: np.ndarray, camera: CameraModel,
                         prior: VanishingPrior | None = None,
                         params: VanishingParams = VanishingParams()
                         ) -> VanishingPoint | NoVanishingPoint:
    """The corridor vanishing point of a set of segments.

    Parameters
    ----------
    lines_px : ndarray, shape (N, 4)
        Segment end points x1, y1, x2, y2, UNDISTORTED pixels of K.
    weights : ndarray, shape (N,)
        Relative inverse angle variances of the segments (e.g. support * length^2 / residual^2);
        zero excludes a line.
    camera : CameraModel
        Gives K.
    prior : VanishingPrior, optional
        Predicted VP and covariance; without one the whole image is searched and the scene
        direction nearest the optical axis is returned.
    params : VanishingParams

    Returns
    -------
    VanishingPoint or NoVanishingPoint
    """
    lines_arr = np.asarray(lines_px, dtype=np.float64).reshape(-1, 4)
    weights = np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(weights) != len(lines_arr):
        raise ValueError(f"find_vanishing_point: {len(lines_arr)} lines but {len(weights)} weights")
    usable, usable_count, weights, ends, midpoints, lengths, normals, mid_rays = prepare_lines(
        np.ascontiguousarray(lines_arr), np.ascontiguousarray(weights), camera.K_inv)
    if usable_count < params.min_lines:
        return NoVanishingPoint(f"only {usable_count} usable lines (need {params.min_lines})")
    lines = (usable, weights, ends, midpoints, lengths, normals, mid_rays, camera.K)
    fit = (params.max_residual_px, params.min_lines, 1.0 / (12.0 * camera.fx * camera.fy), camera.fx, camera.fy,
           params.angle_noise_floor_rad)
    sin_inlier = math.sin(params.search_inlier_rad)
    gate_sin = math.sin(min(params.search_inlier_rad, 0.5 * math.pi))
    if prior is None:
        # a frame whose refitted directions are not orthogonal was not the scene's: search afresh
        for attempt in range(1 + params.search_retries):
            found = search_kernel(*lines, params.search_min_length_px, params.search_max_votes,
                                  params.search_hypotheses, params.search_expected_hits, sin_inlier, gate_sin,
                                  params.search_inlier_px, params.seed + attempt,
                                  math.sin(min(params.frame_skew_rad, 0.5 * math.pi)), *fit)
            if found[0] != NOT_ORTHOGONAL:
                break
        status, count, found_px, found_cov, inliers, ambiguity = found
        return _outcome(status, count, found_px, found_cov, inliers, ambiguity, True, params)
    point = np.asarray(prior.point_px, dtype=np.float64).reshape(2)
    prior_cov = np.ascontiguousarray(prior.cov_px2, dtype=np.float64).reshape(2, 2)
    if not (np.all(np.isfinite(point)) and np.all(np.isfinite(prior_cov))):
        raise ValueError("find_vanishing_point: the prior's point and covariance must be finite")
    fallback_guess = np.linalg.solve(camera.K, np.array([point[0], point[1], 1.0]))
    slack_info = np.linalg.inv(prior_cov + np.eye(2) * _PRIOR_SLACK_PX**2)
    if prior.vertical is None:
        up, vertical_sin = np.zeros(3), 0.0
    else:
        up = np.asarray(prior.vertical, dtype=np.float64).reshape(3)
        vertical_sin = math.sin(min(prior.vertical_tolerance_rad, 0.5 * math.pi))
    found = prior_kernel(*lines, point, prior_cov, math.sin(params.gate_rad), params.prior_gate_sigmas, _PAIR_LINES,
                         slack_info, sin_inlier, gate_sin, params.search_inlier_px, fallback_guess, up, vertical_sin,
                         *fit)
    status, count, found_px, found_cov, inliers = found
    return _outcome(status, count, found_px, found_cov, inliers, np.zeros((2, 2)), False, params)


def horizon_pairs(lines_px: np.ndarray, weights: np.ndarray, camera: CameraModel, pitch_rad: float,
                  pitch_tolerance_rad: float, max_abs_yaw_rad: float, min_length_px: float,
                  overshoot_px: float) -> np.ndarray:
    """Pairs of segments whose intersection could be the corridor VP of a camera of known pitch.

    With the camera's pitch calibrated and no roll, a horizontal scene direction vanishes on the
    horizon v = cy - fy tan(pitch): two segments meeting there give a third constraint on their two
    unknowns (used where only two corridor lines were seen). A pair qualifies when its intersection
    implies a pitch within ``pitch_tolerance_rad`` of ``pitch_rad`` and a yaw within
    ``max_abs_yaw_rad``, and lies beyond both segments: the image of a scene line ends short of its
    VP (points past it would be behind the camera), up to ``overshoot_px`` of end-point error.
    Segments that point within ``pitch_tolerance_rad`` of the vertical's direction (known from the
    pitch, no roll) are vertical edges, not corridor lines, and pair with none: a vertical edge
    extended meets the end of a floor line near the horizon wherever it stands on one.

    Parameters
    ----------
    lines_px : ndarray, shape (N, 4)
        Segment end points x1, y1, x2, y2, undistorted pixels of K.
    weights : ndarray, shape (N,)
        Zero excludes a line.
    camera : CameraModel
    pitch_rad, pitch_tolerance_rad, max_abs_yaw_rad : float
        Calibrated pitch, and the largest pitch difference and yaw a corridor VP may imply.
    min_length_px : float
        Only segments at least this long pair up.
    overshoot_px : float
        How far a segment may reach past the intersection.

    Returns
    -------
    ndarray, shape (K, 4)
        i, j (indices into ``lines_px``, i < j) and the intersection u, v (pixels) of each pair.
    """
    lines = np.ascontiguousarray(lines_px, dtype=np.float64).reshape(-1, 4)
    direction = lines[:, 2:] - lines[:, :2]
    homogeneous = np.cross(np.column_stack([lines[:, :2], np.ones(len(lines))]),
                           np.column_stack([lines[:, 2:], np.ones(len(lines))]))
    _, length, normals, _ = geometry_kernel(lines, camera.K_inv)
    up = rotation_corridor_from_camera(0.0, pitch_rad)[2]    # the corridor's up, camera frame
    vertical = np.abs(normals @ up) < math.sin(pitch_tolerance_rad)
    usable = np.flatnonzero((np.asarray(weights) > 0) & (length >= min_length_px) & ~vertical)
    found = []
    for a, i in enumerate(usable):
        for j in usable[a + 1:]:
            point = np.cross(homogeneous[i], homogeneous[j])
            if abs(point[2]) < 1e-12 * np.linalg.norm(point):
                continue    # parallel in the image: at infinity, not a forward direction
            u, v = point[0] / point[2], point[1] / point[2]
            yaw, pitch = yaw_pitch_from_vanishing_point(camera, u, v)
            if abs(pitch - pitch_rad) > pitch_tolerance_rad or abs(yaw) > max_abs_yaw_rad:
                continue
            along = ((np.array([u, v]) - lines[[i, j], :2]) * direction[[i, j]]).sum(axis=1) / length[[i, j]]
            if np.any((along > overshoot_px) & (along < length[[i, j]] - overshoot_px)):
                continue    # the intersection lies on a segment: they cross, they do not vanish together
            found.append((i, j, u, v))
    return np.array(found, dtype=np.float64).reshape(-1, 4)

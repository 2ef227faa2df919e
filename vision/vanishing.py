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
direction for a camera looking along a corridor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .camera_model import CameraModel
from .vanishing_kernels import (
    best_manhattan_frame,
    best_pair_direction,
    consistent_lines,
    covariance_kernel,
    eliminate,
    geometry_kernel,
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
    """

    point_px: np.ndarray
    cov_px2: np.ndarray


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
    """

    point_px: np.ndarray
    cov_px2: np.ndarray
    inliers: np.ndarray


@dataclass(frozen=True)
class NoVanishingPoint:
    """No vanishing point could be established; ``reason`` says why."""

    reason: str


@dataclass(frozen=True)
class _Lines:
    """Per-line geometry shared by every step, all shapes (N, ...)."""

    endpoints_px: np.ndarray   # (N, 4) undistorted
    midpoints_px: np.ndarray   # (N, 2)
    lengths_px: np.ndarray     # (N,)
    normals: np.ndarray        # (N, 3) unit normals of the back-projected planes
    mid_rays: np.ndarray       # (N, 3) unit rays through the midpoints


def _lines_geometry(lines_px: np.ndarray, camera: CameraModel) -> _Lines:
    ends = np.ascontiguousarray(np.asarray(lines_px, dtype=np.float64).reshape(-1, 4))
    return _Lines(ends, *geometry_kernel(ends, np.linalg.inv(camera.K)))


def _covariance_px2(lines: _Lines, index: np.ndarray, weights: np.ndarray, direction: np.ndarray,
                    camera: CameraModel, params: VanishingParams) -> np.ndarray:
    """VP covariance in pixels^2 from the lines' scatter (a-posteriori variance factor)."""
    return covariance_kernel(lines.normals, lines.mid_rays, lines.lengths_px, weights,
                             np.asarray(index, dtype=np.int64), direction, camera.fx, camera.fy,
                             params.angle_noise_floor_rad)


def _refine(lines: _Lines, candidates: np.ndarray, weights: np.ndarray, guess: np.ndarray,
            camera: CameraModel, params: VanishingParams) -> VanishingPoint | NoVanishingPoint:
    """LSQ intersection of the candidate lines with iterative elimination of the worst."""
    fit = _fit_direction(lines, candidates, weights, guess, camera, params)
    if isinstance(fit, NoVanishingPoint):
        return fit
    return _vanishing_point(lines, *fit, weights, camera, params)


def _fit_direction(lines: _Lines, candidates: np.ndarray, weights: np.ndarray, guess: np.ndarray,
                   camera: CameraModel, params: VanishingParams
                   ) -> tuple[np.ndarray, np.ndarray] | NoVanishingPoint:
    """(unit direction with z > 0, inlier indices) of :func:`_refine`, before its covariance."""
    candidates = np.asarray(candidates, dtype=np.int64)
    candidates = candidates[weights[candidates] > 0]
    direction, keep = eliminate(
        lines.normals, lines.mid_rays, lines.midpoints_px, lines.endpoints_px, lines.lengths_px,
        weights, np.ascontiguousarray(camera.K, dtype=np.float64), candidates,
        np.asarray(guess, dtype=np.float64) / np.linalg.norm(guess), params.max_residual_px,
        params.min_lines, 1.0 / (12.0 * camera.fx * camera.fy))
    index = candidates[keep]
    if len(index) < params.min_lines:
        return NoVanishingPoint(f"only {len(index)} lines agree on a vanishing point "
                                f"(need {params.min_lines})")
    if direction[2] < 0:
        direction = -direction
    if direction[2] < 1e-9:
        return NoVanishingPoint("the lines are parallel in the image: vanishing point at infinity")
    return direction, index


def _vanishing_point(lines: _Lines, direction: np.ndarray, index: np.ndarray, weights: np.ndarray,
                     camera: CameraModel, params: VanishingParams
                     ) -> VanishingPoint | NoVanishingPoint:
    """The fitted direction as a VP in pixels, with its covariance."""
    point = (camera.K @ direction)[:2] / direction[2]
    if not np.all(np.isfinite(point)):
        return NoVanishingPoint("vanishing point at infinity")
    cov = _covariance_px2(lines, index, weights, direction, camera, params)
    return VanishingPoint(point_px=point, cov_px2=cov, inliers=np.sort(index))


def _gate_by_prior(lines: _Lines, prior: VanishingPrior, params: VanishingParams) -> np.ndarray:
    """Lines whose extension passes the predicted VP within the gate, widened by its covariance."""
    point = np.asarray(prior.point_px, dtype=np.float64).reshape(2)
    cov = np.asarray(prior.cov_px2, dtype=np.float64).reshape(2, 2)
    ends = lines.endpoints_px
    direction = ends[:, 2:] - ends[:, :2]
    direction /= np.maximum(lines.lengths_px, 1e-12)[:, None]
    to_vp = point - lines.midpoints_px
    distance_to_vp = np.maximum(np.linalg.norm(to_vp, axis=1), 0.5 * lines.lengths_px)
    # perpendicular distance of the predicted VP from each (infinite) line
    miss_px = np.abs(direction[:, 0] * to_vp[:, 1] - direction[:, 1] * to_vp[:, 0])
    normal = np.column_stack([-direction[:, 1], direction[:, 0]])
    sigma_across_px = np.sqrt(np.maximum(np.einsum("ni,ij,nj->n", normal, cov, normal), 0.0))
    allowed = distance_to_vp * math.sin(params.gate_rad) + params.prior_gate_sigmas * sigma_across_px
    return np.flatnonzero(miss_px <= allowed)


def _gate_by_direction(lines: _Lines, direction: np.ndarray, camera: CameraModel,
                       angle_rad: float, end_px: float) -> np.ndarray:
    """Lines consistent with a scene direction: small angle and small end-point miss."""
    return consistent_lines(np.ascontiguousarray(camera.K, dtype=np.float64), direction,
                            lines.midpoints_px, lines.endpoints_px, lines.lengths_px,
                            math.sin(min(angle_rad, 0.5 * math.pi)), end_px)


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
    usable = np.all(np.isfinite(lines_arr), axis=1) & np.isfinite(weights) & (weights > 0)
    usable &= np.hypot(lines_arr[:, 2] - lines_arr[:, 0], lines_arr[:, 3] - lines_arr[:, 1]) > 1e-6
    if np.count_nonzero(usable) < params.min_lines:
        return NoVanishingPoint(f"only {np.count_nonzero(usable)} usable lines "
                                f"(need {params.min_lines})")
    weights = np.where(usable, weights, 0.0)
    lines = _lines_geometry(np.where(usable[:, None], lines_arr, [0.0, 0.0, 1.0, 0.0]), camera)
    if prior is not None:
        point = np.asarray(prior.point_px, dtype=np.float64).reshape(2)
        if not (np.all(np.isfinite(point)) and np.all(np.isfinite(prior.cov_px2))):
            raise ValueError("find_vanishing_point: the prior's point and covariance must be finite")
        candidates = _gate_by_prior(lines, prior, params)
        candidates = candidates[usable[candidates]]
        guess = np.linalg.solve(camera.K, np.array([point[0], point[1], 1.0]))
        # Start from the best-supported intersection of two gated lines that the prior allows,
        # not from a fit to every gated line: with a wide prior the gate also admits lines of
        # other directions, and a least-squares start among them can settle on a wrong cluster.
        slack = np.asarray(prior.cov_px2, dtype=np.float64) + np.eye(2) * _PRIOR_SLACK_PX**2
        start = best_pair_direction(
            lines.normals, lines.mid_rays, lines.lengths_px,
            candidates[np.argsort(-lines.lengths_px[candidates], kind="stable")][:_PAIR_LINES],
            candidates, np.ascontiguousarray(camera.K, dtype=np.float64), point,
            np.linalg.inv(slack), params.prior_gate_sigmas**2, math.sin(params.search_inlier_rad),
            params.search_inlier_px)
        if np.all(np.isfinite(start)):
            guess = start
            agreeing = _gate_by_direction(lines, start, camera, params.search_inlier_rad,
                                          params.search_inlier_px)
            candidates = np.intersect1d(candidates, agreeing)
        return _refine(lines, candidates, weights, guess, camera, params)
    return _search(lines, usable, weights, camera, params)


# Pair hypotheses with a prior: from this many of the longest gated lines (C(40, 2) = 780 pairs).
_PAIR_LINES = 40
# A hypothesis may lie this much beyond the prior's gate (pixels), for priors with tiny covariance.
_PRIOR_SLACK_PX = 2.0


def _search(lines: _Lines, usable: np.ndarray, weights: np.ndarray, camera: CameraModel,
            params: VanishingParams) -> VanishingPoint | NoVanishingPoint:
    """Whole-image search: best Manhattan frame, each direction refined, the most forward kept."""
    seeds = np.flatnonzero(usable & (lines.lengths_px >= params.search_min_length_px))
    if len(seeds) < 2:
        return NoVanishingPoint(f"only {len(seeds)} segments of at least "
                                f"{params.search_min_length_px:g} px to search with")
    votes = np.flatnonzero(usable)
    # the longest segments vote, longest first (the score bound then tightens fastest)
    votes = votes[np.argsort(-lines.lengths_px[votes], kind="stable")][:params.search_max_votes]
    frame = best_manhattan_frame(
        lines.normals, lines.mid_rays, lines.lengths_px, seeds, votes, params.search_hypotheses,
        params.search_expected_hits, math.sin(params.search_inlier_rad), params.search_inlier_px, params.seed)
    # Each direction's fit first, the covariance only for the one returned: the most forward.
    found: list[tuple[np.ndarray, np.ndarray]] = []
    reasons: list[str] = []
    for direction in frame:
        if not np.all(np.isfinite(direction)):
            continue
        candidates = _gate_by_direction(lines, direction, camera, params.search_inlier_rad,
                                        params.search_inlier_px)
        fit = _fit_direction(lines, candidates[usable[candidates]], weights, direction, camera, params)
        if not isinstance(fit, NoVanishingPoint):
            # once more from the fitted direction: the frame came from three segments only
            candidates = _gate_by_direction(lines, fit[0], camera, params.search_inlier_rad,
                                            params.search_inlier_px)
            fit = _fit_direction(lines, candidates[usable[candidates]], weights, fit[0], camera,
                                 params)
        if isinstance(fit, NoVanishingPoint):
            reasons.append(fit.reason)
        else:
            found.append(fit)
    if not found:
        return NoVanishingPoint("no direction is supported by enough lines"
                                + (f": {reasons[0]}" if reasons else ""))
    # a fitted direction is a unit vector with z > 0, so its z is the cosine to the optical axis
    direction, index = max(found, key=lambda fit: fit[0][2])
    return _vanishing_point(lines, direction, index, weights, camera, params)



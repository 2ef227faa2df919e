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
from .jit import njit_cached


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
    return _Lines(ends, *_geometry_kernel(ends, np.linalg.inv(camera.K)))


@njit_cached
def _geometry_kernel(ends, K_inv):
    """Midpoints (N, 2), lengths (N,), unit plane normals (N, 3) and unit midpoint rays (N, 3)
    of segments with end points ``ends`` (N, 4)."""
    n = ends.shape[0]
    midpoints = np.empty((n, 2))
    lengths = np.empty(n)
    normals = np.empty((n, 3))
    mid_rays = np.empty((n, 3))
    first = np.empty(3)
    second = np.empty(3)
    for i in range(n):
        for r in range(3):
            first[r] = K_inv[r, 0] * ends[i, 0] + K_inv[r, 1] * ends[i, 1] + K_inv[r, 2]
            second[r] = K_inv[r, 0] * ends[i, 2] + K_inv[r, 1] * ends[i, 3] + K_inv[r, 2]
        _cross(first, second, normals[i])
        norm = math.sqrt(normals[i, 0] ** 2 + normals[i, 1] ** 2 + normals[i, 2] ** 2)
        for r in range(3):
            normals[i, r] /= max(norm, 1e-300)
        midpoints[i, 0] = 0.5 * (ends[i, 0] + ends[i, 2])
        midpoints[i, 1] = 0.5 * (ends[i, 1] + ends[i, 3])
        norm = 0.0
        for r in range(3):
            mid_rays[i, r] = K_inv[r, 0] * midpoints[i, 0] + K_inv[r, 1] * midpoints[i, 1] + K_inv[r, 2]
            norm += mid_rays[i, r] * mid_rays[i, r]
        norm = math.sqrt(norm)
        for r in range(3):
            mid_rays[i, r] /= norm
        lengths[i] = math.hypot(ends[i, 2] - ends[i, 0], ends[i, 3] - ends[i, 1])
    return midpoints, lengths, normals, mid_rays


@njit_cached
def _residual_scale(mid_ray, length_px, direction, shift_coef):
    """Variance of n . d relative to the line's angle variance (``shift_coef`` = 1 / (12 fx fy)).

    Turning a segment by a small angle about its midpoint changes n . d by the angle times
    sin(D), D the angle between the midpoint's ray and d; moving it sideways by its position
    uncertainty (for a TLS fit, the angle's standard deviation times L / sqrt(12)) changes it by
    that shift over the focal length times cos(D). The second term keeps a segment whose midpoint
    lies near the VP from getting an unbounded weight.
    """
    along = mid_ray[0] * direction[0] + mid_ray[1] * direction[1] + mid_ray[2] * direction[2]
    sin2 = min(1.0, max(0.0, 1.0 - along * along))
    return sin2 + length_px * length_px * shift_coef * (1.0 - sin2)


def _covariance_px2(lines: _Lines, index: np.ndarray, weights: np.ndarray, direction: np.ndarray,
                    camera: CameraModel, params: VanishingParams) -> np.ndarray:
    """VP covariance in pixels^2 from the lines' scatter (a-posteriori variance factor)."""
    return _covariance_kernel(lines.normals, lines.mid_rays, lines.lengths_px, weights,
                              np.asarray(index, dtype=np.int64), direction, camera.fx, camera.fy,
                              params.angle_noise_floor_rad)


@njit_cached(error_model="numpy")   # a singular information gives an infinite covariance, not an exception
def _covariance_kernel(normals, mid_rays, lengths, weights, index, direction, fx, fy,
                       angle_noise_floor_rad):
    """:func:`_covariance_px2`: the Gauss-Newton information of the residuals n_i . d with
    respect to the VP's (u, v), scaled by the weighted residual scatter, inverted (2 x 2)."""
    shift_coef = 1.0 / (12.0 * fx * fy)
    scaled = np.empty(index.size)
    scatter = 0.0
    largest = 0.0
    for k in range(index.size):
        i = index[k]
        scaled[k] = weights[i] / _residual_scale(mid_rays[i], lengths[i], direction, shift_coef)
        residual = normals[i, 0] * direction[0] + normals[i, 1] * direction[1] + normals[i, 2] * direction[2]
        scatter += scaled[k] * residual * residual
        largest = max(largest, weights[i])
    # weights are relative inverse angle variances: factor / weights[i] is line i's variance
    factor = max(scatter / max(index.size - 2, 1), angle_noise_floor_rad**2 * largest)
    ray = direction / direction[2]  # K^-1 [u, v, 1] of the VP
    norm = math.sqrt(ray[0] ** 2 + ray[1] ** 2 + ray[2] ** 2)
    unit = ray / norm
    # d(unit direction) / d(u, v) = (I - unit unit^T) d(ray) / d(u, v) / |ray|, shape (3, 2)
    d_direction = np.empty((3, 2))
    for r in range(3):
        d_direction[r, 0] = ((1.0 if r == 0 else 0.0) - unit[r] * unit[0]) / (fx * norm)
        d_direction[r, 1] = ((1.0 if r == 1 else 0.0) - unit[r] * unit[1]) / (fy * norm)
    a = b = c = 0.0   # information [[a, b], [b, c]]
    for k in range(index.size):
        i = index[k]
        ju = normals[i, 0] * d_direction[0, 0] + normals[i, 1] * d_direction[1, 0] + normals[i, 2] * d_direction[2, 0]
        jv = normals[i, 0] * d_direction[0, 1] + normals[i, 1] * d_direction[1, 1] + normals[i, 2] * d_direction[2, 1]
        w = scaled[k] / factor
        a += w * ju * ju
        b += w * ju * jv
        c += w * jv * jv
    det = a * c - b * b
    cov = np.empty((2, 2))
    cov[0, 0] = c / det
    cov[0, 1] = -b / det
    cov[1, 0] = -b / det
    cov[1, 1] = a / det
    return cov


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
    direction, keep = _eliminate(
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


@njit_cached
def _end_residual_px(K, direction, midpoint, endpoint):
    """Distance of a segment's end point from the image line through its midpoint and the VP
    (K d in homogeneous pixels, so a VP at infinity is exact); 0 when the VP is the midpoint."""
    vx = K[0, 0] * direction[0] + K[0, 1] * direction[1] + K[0, 2] * direction[2]
    vy = K[1, 1] * direction[1] + K[1, 2] * direction[2]
    vz = direction[2]
    a = midpoint[1] * vz - vy
    b = vx - midpoint[0] * vz
    c = midpoint[0] * vy - midpoint[1] * vx
    scale = math.sqrt(a * a + b * b)
    if scale < 1e-9:
        return 0.0
    return abs(a * endpoint[0] + b * endpoint[1] + c) / scale


@njit_cached
def _consistent_lines(K, direction, midpoints, endpoints, lengths, sin_angle, end_px):
    """Indices of the segments whose end-point miss of ``direction`` (:func:`_end_residual_px`)
    is within ``end_px`` and, as an angle (sine: twice the miss over the length), within
    ``sin_angle``."""
    keep = np.empty(midpoints.shape[0], np.int64)
    count = 0
    for i in range(midpoints.shape[0]):
        miss = _end_residual_px(K, direction, midpoints[i], endpoints[i, :2])
        if miss <= end_px and 2.0 * miss <= sin_angle * max(lengths[i], 1e-12):
            keep[count] = i
            count += 1
    return keep[:count]


@njit_cached
def _smallest_eigenvector(matrix):
    """Unit eigenvector of the smallest eigenvalue of a symmetric 3 x 3 matrix.

    The eigenvalue in closed form (the trigonometric solution of the characteristic cubic), the
    vector as the best-conditioned cross product of two rows of (A - lambda I); numba's own
    eigh would need SciPy's LAPACK.
    """
    a = matrix
    off = a[0, 1] ** 2 + a[0, 2] ** 2 + a[1, 2] ** 2
    mean = (a[0, 0] + a[1, 1] + a[2, 2]) / 3.0
    spread = math.sqrt(((a[0, 0] - mean) ** 2 + (a[1, 1] - mean) ** 2 + (a[2, 2] - mean) ** 2
                        + 2.0 * off) / 6.0)
    out = np.zeros(3)
    if spread == 0.0:
        out[2] = 1.0  # a multiple of the identity: every direction is an eigenvector
        return out
    b = (a - mean * np.eye(3)) / spread
    half_det = 0.5 * (b[0, 0] * (b[1, 1] * b[2, 2] - b[1, 2] * b[2, 1])
                      - b[0, 1] * (b[1, 0] * b[2, 2] - b[1, 2] * b[2, 0])
                      + b[0, 2] * (b[1, 0] * b[2, 1] - b[1, 1] * b[2, 0]))
    angle = math.acos(min(1.0, max(-1.0, half_det))) / 3.0
    smallest = mean + 2.0 * spread * math.cos(angle + 2.0 * math.pi / 3.0)
    m = a - smallest * np.eye(3)
    best = -1.0
    for r1, r2 in ((0, 1), (0, 2), (1, 2)):
        x = m[r1, 1] * m[r2, 2] - m[r1, 2] * m[r2, 1]
        y = m[r1, 2] * m[r2, 0] - m[r1, 0] * m[r2, 2]
        z = m[r1, 0] * m[r2, 1] - m[r1, 1] * m[r2, 0]
        norm = x * x + y * y + z * z
        if norm > best:
            best = norm
            out[0] = x
            out[1] = y
            out[2] = z
    return out / math.sqrt(best)


@njit_cached
def _weighted_direction(normals, mid_rays, lengths, weights, index, active, guess, shift_coef):
    """Smallest eigenvector of sum w_i / s_i n_i n_i^T over the active lines (see
    :func:`_residual_scale` for s_i), re-weighted once with the first answer."""
    direction = guess.copy()
    for _ in range(2):
        scatter = np.zeros((3, 3))
        for k in range(index.size):
            if not active[k]:
                continue
            i = index[k]
            w = weights[i] / _residual_scale(mid_rays[i], lengths[i], direction, shift_coef)
            for r in range(3):
                for c in range(3):
                    scatter[r, c] += w * normals[i, r] * normals[i, c]
        new = _smallest_eigenvector(scatter)
        if new[0] * guess[0] + new[1] * guess[1] + new[2] * guess[2] < 0.0:
            new = -new
        direction = new
    return direction


@njit_cached
def _eliminate(normals, mid_rays, midpoints, endpoints, lengths, weights, K, index, guess,
               max_residual_px, min_lines, shift_coef):
    """Fit, drop the line with the largest end-point residual, refit, until all are within
    ``max_residual_px``. Then re-admit every candidate that fits the result and repeat (at most
    twice): an outlier with a large weight can pull the first fit so far that a good line is
    dropped before it. Returns the direction and which of ``index`` are inliers."""
    active = np.ones(index.size, np.bool_)
    n_active = index.size
    direction = guess.copy()
    for round_index in range(3):
        while True:
            if n_active < min_lines:
                return direction, active
            direction = _weighted_direction(normals, mid_rays, lengths, weights, index, active,
                                            direction, shift_coef)
            worst = -1
            worst_px = 0.0
            for k in range(index.size):
                if active[k]:
                    i = index[k]
                    r = _end_residual_px(K, direction, midpoints[i], endpoints[i, :2])
                    if r > worst_px:
                        worst_px = r
                        worst = k
            if worst_px <= max_residual_px:
                break
            active[worst] = False
            n_active -= 1
        if round_index == 2:
            break
        changed = False
        for k in range(index.size):
            i = index[k]
            fits = _end_residual_px(K, direction, midpoints[i], endpoints[i, :2]) <= max_residual_px
            if fits != active[k]:
                changed = True
                active[k] = fits
        n_active = 0
        for k in range(index.size):
            n_active += active[k]
        if not changed:
            break
    return direction, active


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
    return _consistent_lines(np.ascontiguousarray(camera.K, dtype=np.float64), direction,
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
        start = _best_pair_direction(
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


@njit_cached
def _best_pair_direction(normals, mid_rays, lengths, seeds, votes, K, prior_px, prior_info,
                         max_mahalanobis2, sin_inlier, inlier_px):
    """Direction through two seed segments, within the prior's gate, that the most voting
    segment length agrees with (soft score of :func:`_consistency`); NaNs when none qualifies."""
    best = np.full(3, np.nan)
    best_score = 0.0
    direction = np.empty(3)
    for a in range(seeds.size):
        for b in range(a + 1, seeds.size):
            if not _cross_unit(normals[seeds[a]], normals[seeds[b]], direction):
                continue
            if direction[2] < 0.0:
                direction[:] = -direction
            if direction[2] < 1e-9:
                continue
            du = K[0, 0] * direction[0] / direction[2] + K[0, 2] - prior_px[0]
            dv = K[1, 1] * direction[1] / direction[2] + K[1, 2] - prior_px[1]
            mahalanobis2 = (du * (prior_info[0, 0] * du + prior_info[0, 1] * dv)
                            + dv * (prior_info[1, 0] * du + prior_info[1, 1] * dv))
            if mahalanobis2 > max_mahalanobis2:
                continue
            score = 0.0
            for q in range(votes.size):
                line = votes[q]
                score += lengths[line] * _consistency(normals[line], mid_rays[line], lengths[line],
                                                      direction, sin_inlier, inlier_px)
            if score > best_score:
                best_score = score
                best[:] = direction
    return best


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
    frame = _best_manhattan_frame(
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


@njit_cached
def _best_manhattan_frame(normals, mid_rays, lengths, seeds, votes, n_hypotheses, expected_hits,
                          sin_inlier, inlier_px, seed):
    """Best of random Manhattan frames, as a (3, 3) array of unit directions (rows).

    Each hypothesis: two seed segments give d1 = n_i x n_j, a third gives d2 = n_k x d1 (on its
    plane and orthogonal to d1), d3 = d1 x d2. The score is the summed length of the voting
    segments consistent with one of the three (angle and end-point miss within the limits), each
    counted once, with a soft weight falling to zero at the limits.

    Stops early, RANSAC-style, once ``expected_hits`` hypotheses whose three segments are
    consistent with the best frame so far (two of one direction, the third of another) are
    expected to have been drawn, at most after ``n_hypotheses``.
    """
    np.random.seed(seed)
    n_seeds = seeds.size
    cumulative = np.empty(n_seeds, np.float64)
    total = 0.0
    for k in range(n_seeds):
        total += lengths[seeds[k]]
        cumulative[k] = total
    # remaining_after[q]: summed length of votes[q:], the most the rest of a score can add
    remaining_after = np.zeros(votes.size + 1)
    for q in range(votes.size - 1, -1, -1):
        remaining_after[q] = remaining_after[q + 1] + lengths[votes[q]]
    # per voting segment, contiguous: n x m (the score's triple product), m, squared limit
    vote_cross = np.empty((votes.size, 3))
    vote_ray = np.empty((votes.size, 3))
    vote_limit2 = np.empty(votes.size)
    for q in range(votes.size):
        line = votes[q]
        _cross(normals[line], mid_rays[line], vote_cross[q])
        vote_ray[q, :] = mid_rays[line]
        vote_limit2[q] = _limit2(lengths[line], sin_inlier, inlier_px)
    best_score = -1.0
    best = np.full((3, 3), np.nan)
    frame = np.empty((3, 3), np.float64)
    needed = float(n_hypotheses)
    for trial in range(n_hypotheses):
        if trial >= needed:
            break
        i = seeds[np.searchsorted(cumulative, np.random.random() * total)]
        j = seeds[np.searchsorted(cumulative, np.random.random() * total)]
        k = seeds[np.searchsorted(cumulative, np.random.random() * total)]
        if i == j or i == k or j == k:
            continue
        if not _cross_unit(normals[i], normals[j], frame[0]):
            continue
        if not _cross_unit(normals[k], frame[0], frame[1]):
            continue
        _cross_unit(frame[0], frame[1], frame[2])
        score = 0.0
        for q in range(votes.size):
            if score + remaining_after[q] <= best_score:
                break  # even if every remaining segment agreed, this frame could not win
            best_fit = 0.0
            for a in range(3):
                fit = _agreement(vote_cross[q], vote_ray[q], vote_limit2[q], frame[a])
                best_fit = max(best_fit, fit)
            score += best_fit * lengths[votes[q]]
        if score > best_score:
            best_score = score
            best[:, :] = frame
            needed = expected_hits / _hit_probability(normals, mid_rays, lengths, seeds, best,
                                                      total, sin_inlier, inlier_px)
    return best


@njit_cached
def _hit_probability(normals, mid_rays, lengths, seeds, frame, total_length, sin_inlier, inlier_px):
    """Chance that a length-weighted draw of three seeds gives two consistent with one direction
    of ``frame`` and the third with another (a hypothesis close to ``frame``); at least 1e-9."""
    share = np.zeros(3)
    for k in range(seeds.size):
        line = seeds[k]
        best_fit = 0.0
        best_axis = -1
        for a in range(3):
            fit = _consistency(normals[line], mid_rays[line], lengths[line], frame[a], sin_inlier,
                               inlier_px)
            if fit > best_fit:
                best_fit = fit
                best_axis = a
        if best_axis >= 0:
            share[best_axis] += lengths[line] / total_length
    consistent = share[0] + share[1] + share[2]
    probability = 0.0
    for a in range(3):
        probability += share[a] * share[a] * (consistent - share[a])
    return max(probability, 1e-9)


@njit_cached
def _cross(a, b, out):
    """out = a x b."""
    x = a[1] * b[2] - a[2] * b[1]
    y = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    out[0] = x
    out[1] = y


@njit_cached
def _cross_unit(a, b, out):
    """out = a x b normalised; False when a and b are (nearly) parallel."""
    x = a[1] * b[2] - a[2] * b[1]
    y = a[2] * b[0] - a[0] * b[2]
    z = a[0] * b[1] - a[1] * b[0]
    norm = math.sqrt(x * x + y * y + z * z)
    if norm < 1e-9:
        return False
    out[0] = x / norm
    out[1] = y / norm
    out[2] = z / norm
    return True


@njit_cached
def _consistency(normal, mid_ray, length_px, direction, sin_inlier, inlier_px):
    """Soft agreement in [0, 1] of a segment with a unit direction (1: passes exactly through it).

    The angle at the segment's midpoint between its great circle and the great circle through the
    midpoint and the direction; its sine times half the length approximates the end-point miss.
    """
    cross = np.empty(3)
    _cross(normal, mid_ray, cross)
    return _agreement(cross, mid_ray, _limit2(length_px, sin_inlier, inlier_px), direction)


@njit_cached
def _limit2(length_px, sin_inlier, inlier_px):
    """Squared sine limit of :func:`_consistency`: the angle, or the end-point miss at this length."""
    limit = min(sin_inlier, 2.0 * inlier_px / length_px)
    return limit * limit


@njit_cached
def _agreement(normal_x_ray, mid_ray, limit2, direction):
    """:func:`_consistency` from n x m (n the plane normal, m the unit midpoint ray) and the
    squared limit: the sine's numerator n . (m x d) is the triple product (n x m) . d and its
    denominator |m x d|^2 = 1 - (m . d)^2, so two dot products and no square root."""
    along = mid_ray[0] * direction[0] + mid_ray[1] * direction[1] + mid_ray[2] * direction[2]
    norm2 = 1.0 - along * along
    if norm2 < 1e-18:
        return 0.0
    dot = (normal_x_ray[0] * direction[0] + normal_x_ray[1] * direction[1]
           + normal_x_ray[2] * direction[2])
    sine2 = max(0.0, 1.0 - dot * dot / norm2)
    if sine2 >= limit2:
        return 0.0
    return 1.0 - sine2 / limit2

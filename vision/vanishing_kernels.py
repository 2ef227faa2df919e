"""Compiled kernels of the vanishing-point search and fit (:func:`vision.vanishing.find_vanishing_point`).

The method is described in :mod:`vision.vanishing`; this module runs it without Python overhead:
the usable lines and their geometry on the Gaussian sphere (:func:`prepare_lines`,
:func:`geometry_kernel`), then one kernel per path, :func:`search_kernel` (whole image: Manhattan
frames by :func:`best_manhattan_frame`, scored by :func:`consistency`, each direction gated by
:func:`consistent_lines` and fitted) or :func:`prior_kernel` (gated by the prior, started from
:func:`best_pair_direction`); both fit with iterative elimination (:func:`eliminate`) and give the
covariance from the lines' scatter (:func:`covariance_kernel`).
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit_cached


@njit_cached
def geometry_kernel(ends, K_inv):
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


@njit_cached(error_model="numpy")   # a singular information gives an infinite covariance, not an exception
def covariance_kernel(normals, mid_rays, lengths, weights, index, direction, fx, fy,
                      angle_noise_floor_rad):
    """The VP covariance of a fitted direction (:func:`_point_and_covariance`): the Gauss-Newton information of the residuals n_i . d with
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
def consistent_lines(K, direction, midpoints, endpoints, lengths, sin_angle, end_px):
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
def eliminate(normals, mid_rays, midpoints, endpoints, lengths, weights, K, index, guess,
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


@njit_cached
def best_pair_direction(normals, mid_rays, lengths, seeds, votes, K, prior_px, prior_info,
                        max_mahalanobis2, sin_inlier, inlier_px):
    """Direction through two seed segments, within the prior's gate, that the most voting
    segment length agrees with (soft score of :func:`consistency`); NaNs when none qualifies."""
    best = np.full(3, np.nan)
    best_score = 0.0
    direction = np.empty(3)
    # :func:`consistency`'s terms per voting segment, once (not allocated per pair and vote)
    vote_cross = np.empty((votes.size, 3))
    vote_limit2 = np.empty(votes.size)
    for q in range(votes.size):
        _cross(normals[votes[q]], mid_rays[votes[q]], vote_cross[q])
        vote_limit2[q] = _limit2(lengths[votes[q]], sin_inlier, inlier_px)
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
                score += lengths[line] * _agreement(vote_cross[q], mid_rays[line], vote_limit2[q], direction)
            if score > best_score:
                best_score = score
                best[:] = direction
    return best


@njit_cached
def best_manhattan_frame(normals, mid_rays, lengths, seeds, votes, n_hypotheses, expected_hits,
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
    # per voting segment, one array per component (the scoring loop then runs in SIMD lanes):
    # n x m (the score's triple product), m, squared limit, length
    n_votes = votes.size
    vote_cross = np.empty((3, n_votes))
    vote_ray = np.empty((3, n_votes))
    vote_limit2 = np.empty(n_votes)
    vote_length = np.empty(n_votes)
    cross = np.empty(3)
    for q in range(n_votes):
        line = votes[q]
        _cross(normals[line], mid_rays[line], cross)
        for r in range(3):
            vote_cross[r, q] = cross[r]
            vote_ray[r, q] = mid_rays[line, r]
        vote_limit2[q] = _limit2(lengths[line], sin_inlier, inlier_px)
        vote_length[q] = lengths[line]
    fits = np.empty(_SCORE_BLOCK)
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
        stopped = False
        # blocks of votes: each block's agreements in SIMD lanes, then summed in vote order with
        # the early stop checked per vote (the same sums and stop as one vote at a time)
        for start in range(0, n_votes, _SCORE_BLOCK):
            end = min(start + _SCORE_BLOCK, n_votes)
            if score + remaining_after[start] <= best_score:
                break  # even if every remaining segment agreed, this frame could not win
            _block_agreement(vote_cross, vote_ray, vote_limit2, frame, start, end, fits)
            for q in range(start, end):
                if score + remaining_after[q] <= best_score:
                    stopped = True
                    break
                score += fits[q - start] * vote_length[q]
            if stopped:
                break
        if score > best_score:
            best_score = score
            best[:, :] = frame
            needed = expected_hits / _hit_probability(normals, mid_rays, lengths, seeds, best,
                                                      total, sin_inlier, inlier_px)
    return best


#: votes scored per SIMD block in :func:`best_manhattan_frame`
_SCORE_BLOCK = 16


@njit_cached(error_model="numpy")   # a masked-out lane may divide by zero; no exception check in the loop
def _block_agreement(cross, ray, limit2, frame, start, end, out):
    """out[q - start] = max over the frame's three directions of :func:`_agreement` of vote q,
    for q in [start, end) (the same arithmetic, written branch-free so that it vectorises)."""
    for q in range(start, end):
        best_fit = 0.0
        for a in range(3):
            along = ray[0, q] * frame[a, 0] + ray[1, q] * frame[a, 1] + ray[2, q] * frame[a, 2]
            norm2 = 1.0 - along * along
            dot = cross[0, q] * frame[a, 0] + cross[1, q] * frame[a, 1] + cross[2, q] * frame[a, 2]
            sine2 = max(0.0, 1.0 - dot * dot / norm2)
            fit = 1.0 - sine2 / limit2[q]
            if norm2 < 1e-18 or sine2 >= limit2[q]:
                fit = 0.0
            best_fit = max(best_fit, fit)
        out[q - start] = best_fit


@njit_cached
def _hit_probability(normals, mid_rays, lengths, seeds, frame, total_length, sin_inlier, inlier_px):
    """Chance that a length-weighted draw of three seeds gives two consistent with one direction
    of ``frame`` and the third with another (a hypothesis close to ``frame``); at least 1e-9."""
    share = np.zeros(3)
    cross = np.empty(3)   # :func:`consistency`'s terms, once per seed and without its allocation
    for k in range(seeds.size):
        line = seeds[k]
        best_fit = 0.0
        best_axis = -1
        _cross(normals[line], mid_rays[line], cross)
        limit2 = _limit2(lengths[line], sin_inlier, inlier_px)
        for a in range(3):
            fit = _agreement(cross, mid_rays[line], limit2, frame[a])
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
def consistency(normal, mid_ray, length_px, direction, sin_inlier, inlier_px):
    """Soft agreement in [0, 1] of a segment with a unit direction (1: passes exactly through it).

    The angle at the segment's midpoint between its great circle and the great circle through the
    midpoint and the direction; its sine times half the length approximates the end-point miss.
    """
    cross = np.empty(3)
    _cross(normal, mid_ray, cross)
    return _agreement(cross, mid_ray, _limit2(length_px, sin_inlier, inlier_px), direction)


@njit_cached
def _limit2(length_px, sin_inlier, inlier_px):
    """Squared sine limit of :func:`consistency`: the angle, or the end-point miss at this length."""
    limit = min(sin_inlier, 2.0 * inlier_px / length_px)
    return limit * limit


@njit_cached
def _agreement(normal_x_ray, mid_ray, limit2, direction):
    """:func:`consistency` from n x m (n the plane normal, m the unit midpoint ray) and the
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


#: status codes of :func:`search_kernel` and :func:`prior_kernel` (the messages are in :mod:`vision.vanishing`)
FOUND = 0
FEW_SEEDS = 1          # fewer than 2 segments long enough to search with (count: how many)
NO_DIRECTION = 2       # every direction of the best frame was undefined
FEW_INLIERS = 3        # count: how many lines agreed (fewer than min_lines)
PARALLEL = 4           # the lines are parallel in the image (direction's z ~ 0)
AT_INFINITY = 5        # the fitted direction projects to a non-finite pixel
NOT_ORTHOGONAL = 6     # the most forward fitted direction is not orthogonal to another fitted one


@njit_cached
def prepare_lines(lines, weights, K_inv):
    """The usable segments and their geometry, in one pass.

    A segment is usable when its end points and weight are finite, its weight positive and its
    length above 1e-6 px. Returns (usable (N,) bool, how many are usable, weights with 0 for the
    unusable, end points (N, 4) with each unusable segment replaced by the unit segment
    (0, 0)-(1, 0) so that every array stays finite, then :func:`geometry_kernel`'s midpoints,
    lengths, normals, mid_rays).
    """
    n = lines.shape[0]
    usable = np.empty(n, np.bool_)
    clean = np.empty(n)
    ends = np.empty((n, 4))
    for i in range(n):
        ok = math.isfinite(weights[i]) and weights[i] > 0.0
        for c in range(4):
            ok = ok and math.isfinite(lines[i, c])
        ok = ok and math.hypot(lines[i, 2] - lines[i, 0], lines[i, 3] - lines[i, 1]) > 1e-6
        usable[i] = ok
        clean[i] = weights[i] if ok else 0.0
        for c in range(4):
            ends[i, c] = lines[i, c] if ok else (1.0 if c == 2 else 0.0)
    midpoints, lengths, normals, mid_rays = geometry_kernel(ends, K_inv)
    return usable, np.count_nonzero(usable), clean, ends, midpoints, lengths, normals, mid_rays


@njit_cached
def _fit_candidates(normals, mid_rays, midpoints, ends, lengths, weights, K, candidates, guess,
                    max_residual_px, min_lines, shift_coef):
    """:func:`eliminate` over the candidates of positive weight from the unit ``guess``:
    (status, inlier count, unit direction with z >= 0, inlier indices)."""
    keep_weighted = np.empty(candidates.size, np.bool_)
    for k in range(candidates.size):
        keep_weighted[k] = weights[candidates[k]] > 0.0
    weighted = candidates[keep_weighted]
    norm = math.sqrt(guess[0] * guess[0] + guess[1] * guess[1] + guess[2] * guess[2])
    direction, active = eliminate(normals, mid_rays, midpoints, ends, lengths, weights, K, weighted,
                                  guess / norm, max_residual_px, min_lines, shift_coef)
    index = weighted[active]
    if index.size < min_lines:
        return FEW_INLIERS, index.size, direction, index
    if direction[2] < 0.0:
        direction = -direction
    if direction[2] < 1e-9:
        return PARALLEL, index.size, direction, index
    return FOUND, index.size, direction, index


@njit_cached
def _usable_consistent(K, direction, midpoints, ends, lengths, usable, sin_angle, end_px):
    """:func:`consistent_lines` among the usable segments."""
    candidates = consistent_lines(K, direction, midpoints, ends, lengths, sin_angle, end_px)
    keep = np.empty(candidates.size, np.bool_)
    for k in range(candidates.size):
        keep[k] = usable[candidates[k]]
    return candidates[keep]


@njit_cached
def _point_and_covariance(normals, mid_rays, lengths, weights, K, direction, index, fx, fy,
                          angle_noise_floor_rad):
    """(status, VP pixels (2,), covariance (2, 2), sorted inlier indices) of a fitted direction."""
    point = np.empty(2)
    point[0] = (K[0, 0] * direction[0] + K[0, 1] * direction[1] + K[0, 2] * direction[2]) / direction[2]
    point[1] = (K[1, 0] * direction[0] + K[1, 1] * direction[1] + K[1, 2] * direction[2]) / direction[2]
    if not (math.isfinite(point[0]) and math.isfinite(point[1])):
        return AT_INFINITY, point, np.full((2, 2), np.nan), index
    cov = covariance_kernel(normals, mid_rays, lengths, weights, index, direction, fx, fy,
                            angle_noise_floor_rad)
    return FOUND, point, cov, np.sort(index)


@njit_cached
def search_kernel(usable, weights, ends, midpoints, lengths, normals, mid_rays, K, min_length_px,
                  max_votes, n_hypotheses, expected_hits, sin_inlier, gate_sin, inlier_px, seed,
                  max_skew_sin, max_residual_px, min_lines, shift_coef, fx, fy, angle_noise_floor_rad):
    """The whole-image search of :func:`vision.vanishing.find_vanishing_point` without a prior.

    Seeds (usable, at least ``min_length_px`` long) and votes (the ``max_votes`` longest usable,
    longest first) go to :func:`best_manhattan_frame`; each direction of its frame is gated
    (``gate_sin``, ``inlier_px``) and fitted, then gated and fitted once more from the fitted
    direction (the frame came from three segments only); of the directions found, the most
    forward (largest z, the first on a tie) gives the VP and its covariance, unless it is more than
    asin(``max_skew_sin``) from orthogonal to a fitted direction with more supporting length
    (NOT_ORTHOGONAL). The sixth result, the ambiguity (2, 2), is how far the inliers that pass the
    frame's vertical as well move the VP (:func:`_vertical_ambiguity`; zeros when none does).

    Returns (status, count, point (2,), cov (2, 2), inliers, ambiguity (2, 2)): on FOUND the VP;
    FEW_SEEDS with the
    number of seeds; NO_DIRECTION, or the FEW_INLIERS / PARALLEL (with its count) of the first
    direction that failed, when none was found; AT_INFINITY.
    """
    n = lengths.size
    is_seed = np.empty(n, np.bool_)
    for i in range(n):
        is_seed[i] = usable[i] and lengths[i] >= min_length_px
    seeds = np.flatnonzero(is_seed)
    nothing = np.empty(0, np.int64)
    if seeds.size < 2:
        return FEW_SEEDS, seeds.size, np.full(2, np.nan), np.full((2, 2), np.nan), nothing, np.zeros((2, 2))
    votes = np.flatnonzero(usable)
    # the longest segments vote, longest first (the score bound then tightens fastest)
    votes = votes[np.argsort(-lengths[votes], kind="mergesort")][:max_votes]
    frame = best_manhattan_frame(normals, mid_rays, lengths, seeds, votes, n_hypotheses, expected_hits,
                                 sin_inlier, inlier_px, seed)
    failure, failure_count = NO_DIRECTION, 0
    best_direction = np.full(3, np.nan)
    best_index = nothing
    best_axis = -1
    fitted = np.full((3, 3), np.nan)
    support = np.zeros(3)   # summed length of each fitted direction's lines
    best_support = 0.0
    for a in range(3):
        if not (math.isfinite(frame[a, 0]) and math.isfinite(frame[a, 1]) and math.isfinite(frame[a, 2])):
            continue
        guess = frame[a].copy()
        for _ in range(2):
            candidates = _usable_consistent(K, guess, midpoints, ends, lengths, usable, gate_sin, inlier_px)
            status, count, guess, index = _fit_candidates(normals, mid_rays, midpoints, ends, lengths, weights,
                                                          K, candidates, guess, max_residual_px, min_lines,
                                                          shift_coef)
            if status != FOUND:
                break
        if status != FOUND:
            if failure == NO_DIRECTION:
                failure, failure_count = status, count
            continue
        fitted[a] = guess
        for k in range(index.size):
            support[a] += lengths[index[k]]
        if best_index.size == 0 or guess[2] > best_direction[2]:
            best_direction, best_index, best_support, best_axis = guess, index, support[a], a
    if best_index.size == 0:
        return failure, failure_count, np.full(2, np.nan), np.full((2, 2), np.nan), nothing, np.zeros((2, 2))
    # each direction was refitted to its own lines: the one returned must still be orthogonal to
    # every better-supported one, or the frame was not the scene's (clutter fitted as a direction;
    # a poorly supported refit that drifted is the suspect, not the returned direction)
    for a in range(3):
        cosine = (fitted[a, 0] * best_direction[0] + fitted[a, 1] * best_direction[1]
                  + fitted[a, 2] * best_direction[2])
        if math.isfinite(cosine) and support[a] > best_support and abs(cosine) > max_skew_sin:
            return NOT_ORTHOGONAL, best_index.size, np.full(2, np.nan), np.full((2, 2), np.nan), nothing, np.zeros((2, 2))
    status, point, cov, inliers = _point_and_covariance(normals, mid_rays, lengths, weights, K, best_direction,
                                                        best_index, fx, fy, angle_noise_floor_rad)
    ambiguity = np.zeros((2, 2))
    if status == FOUND:
        _vertical_ambiguity(normals, mid_rays, lengths, weights, K, best_direction, best_index, point, fitted,
                            best_axis, midpoints, ends, gate_sin, inlier_px, shift_coef, fx, fy,
                            angle_noise_floor_rad, cov, ambiguity)
    return status, inliers.size, point, cov, inliers, ambiguity


@njit_cached
def _vertical_ambiguity(normals, mid_rays, lengths, weights, K, direction, index, point, fitted, axis, midpoints,
                        ends, sin_angle, end_px, shift_coef, fx, fy, angle_noise_floor_rad, cov, out):
    """Sets ``out`` (2, 2) to s s^T + (C_o - ``cov``)+, s the VP's shift (pixels) when the inliers that also
    pass the frame's vertical (the fitted direction other than row ``axis`` nearest the image's up-down
    axis, :func:`consistent_lines` with the search's gate) are left out of the fit, C_o the covariance
    of that fit (:func:`covariance_kernel`) and ( )+ a matrix's positive part.

    Such a line lies near the image line joining the returned VP and the vertical one, which runs
    up and down through the returned VP: a vertical edge standing straight ahead of the camera (a
    door frame at the corridor's end) passes both, and along that line a segment's direction cannot
    tell which it belongs to. Near the VP it pins the VP's u, and with it the yaw, with a large
    weight, whichever it is; the lines' scatter cannot show that (seed 3 result 683 of
    ``vision_synthetic``: a 18 px door edge 11 px from the VP moved it 3 px and the yaw 0.6 deg,
    reported at 0.1 deg), the shift between the fits with and without them does. The shift is one
    draw, though: where the other inliers leave the VP loose along their common direction (all on
    one wall, seen at a slant) and happen to meet near the ambiguous line, it is small while nothing
    but that line pins the VP (``vision_synthetic`` seed 24 result 225: a 47 px door edge 28 px from
    the VP, four lines of one wall within 5 deg of each other; 3.3 deg off at a reported 0.15 deg).
    So the information the ambiguous lines add is not trusted either: what the covariance of the
    others' fit has more than the whole fit's is added too. ``out`` stays
    zero when no inlier is ambiguous or fewer than 2 others are left (no fit to compare with). The
    horizon, the line joining the returned VP and the transverse one, is not treated so: lines on
    it pin v (the pitch, which the pipeline checks against its calibration), and on York Urban,
    where the camera's height makes such lines common (window rows), leaving them out moved good
    VPs by up to 16 px."""
    vertical = -1
    for a in range(3):
        if a != axis and math.isfinite(fitted[a, 0]) and math.isfinite(fitted[a, 1]) and math.isfinite(fitted[a, 2]):
            if vertical < 0 or abs(fitted[a, 1]) > abs(fitted[vertical, 1]):
                vertical = a
    if vertical < 0:
        return
    active = np.empty(index.size, np.bool_)
    others = 0
    for k in range(index.size):   # :func:`consistent_lines`' test, on the inliers only
        i = index[k]
        miss = _end_residual_px(K, fitted[vertical], midpoints[i], ends[i, :2])
        active[k] = not (miss <= end_px and 2.0 * miss <= sin_angle * max(lengths[i], 1e-12))
        others += active[k]
    if others == index.size or others < 2:
        return
    without = _weighted_direction(normals, mid_rays, lengths, weights, index, active, direction, shift_coef)
    if without[2] < 1e-9:
        return
    du = (K[0, 0] * without[0] + K[0, 1] * without[1]) / without[2] + K[0, 2] - point[0]
    dv = K[1, 1] * without[1] / without[2] + K[1, 2] - point[1]
    out[0, 0] = du * du
    out[0, 1] = du * dv
    out[1, 0] = du * dv
    out[1, 1] = dv * dv
    others_cov = covariance_kernel(normals, mid_rays, lengths, weights, index[active], without, fx, fy,
                                   angle_noise_floor_rad)
    _add_positive_part(others_cov[0, 0] - cov[0, 0], others_cov[0, 1] - cov[0, 1], others_cov[1, 1] - cov[1, 1], out)


@njit_cached
def _add_positive_part(a, b, c, out):
    """Adds the positive part of the symmetric [[a, b], [b, c]] (its eigenvalues floored at 0) to ``out``
    (2, 2); nothing when an entry is not finite."""
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
        return
    half_sum = (a + c) / 2
    radius = math.hypot((a - c) / 2, b)
    large = half_sum + radius
    if large <= 0.0:
        return
    small = half_sum - radius
    if small >= 0.0:
        out[0, 0] += a
        out[0, 1] += b
        out[1, 0] += b
        out[1, 1] += c
        return
    # rank one: large e e^T, e the eigenvector of the large eigenvalue
    ex, ey = (b, large - a) if abs(large - a) > abs(large - c) else (large - c, b)
    norm = math.hypot(ex, ey)
    if norm == 0.0:
        ex, ey, norm = (1.0, 0.0, 1.0) if a >= c else (0.0, 1.0, 1.0)
    ex /= norm
    ey /= norm
    out[0, 0] += large * ex * ex
    out[0, 1] += large * ex * ey
    out[1, 0] += large * ex * ey
    out[1, 1] += large * ey * ey


@njit_cached
def prior_kernel(usable, weights, ends, midpoints, lengths, normals, mid_rays, K, prior_px, prior_cov,
                 prior_gate_sin, prior_gate_sigmas, pair_lines, slack_info, sin_inlier, gate_sin, inlier_px,
                 fallback_guess, up, vertical_sin, max_residual_px, min_lines, shift_coef, fx, fy,
                 angle_noise_floor_rad):
    """The prior-gated search of :func:`vision.vanishing.find_vanishing_point`.

    Lines are gated by how closely their extension passes the predicted point ``prior_px``
    (angle ``prior_gate_sin`` from the midpoint, plus ``prior_gate_sigmas`` of the prior's
    covariance across the line), and a line whose plane holds the unit direction ``up`` within
    asin(``vertical_sin``) (|n . up| below it: a vertical edge; 0 admits all) is left out;
    :func:`best_pair_direction` over the ``pair_lines`` longest gated
    lines (information ``slack_info``) gives the start, and the gated lines consistent with it the
    candidates (all gated lines and ``fallback_guess`` when no pair qualifies); then the fit.

    Returns (status, count, point (2,), cov (2, 2), inliers) as :func:`search_kernel`, without the
    ambiguity (no frame here).
    """
    n = lengths.size
    gated = np.empty(n, np.bool_)
    for i in range(n):
        scale = max(lengths[i], 1e-12)
        dx = (ends[i, 2] - ends[i, 0]) / scale
        dy = (ends[i, 3] - ends[i, 1]) / scale
        tx = prior_px[0] - midpoints[i, 0]
        ty = prior_px[1] - midpoints[i, 1]
        distance_to_vp = max(math.sqrt(tx * tx + ty * ty), 0.5 * lengths[i])
        # perpendicular distance of the predicted VP from the (infinite) line
        miss_px = abs(dx * ty - dy * tx)
        across2 = (-dy * (prior_cov[0, 0] * -dy + prior_cov[0, 1] * dx)
                   + dx * (prior_cov[1, 0] * -dy + prior_cov[1, 1] * dx))
        allowed = distance_to_vp * prior_gate_sin + prior_gate_sigmas * math.sqrt(max(across2, 0.0))
        along_up = abs(normals[i, 0] * up[0] + normals[i, 1] * up[1] + normals[i, 2] * up[2]) < vertical_sin
        gated[i] = usable[i] and miss_px <= allowed and not along_up
    candidates = np.flatnonzero(gated)
    # Start from the best-supported intersection of two gated lines that the prior allows, not
    # from a fit to every gated line: with a wide prior the gate also admits lines of other
    # directions, and a least-squares start among them can settle on a wrong cluster.
    seeds = candidates[np.argsort(-lengths[candidates], kind="mergesort")][:pair_lines]
    start = best_pair_direction(normals, mid_rays, lengths, seeds, candidates, K, prior_px, slack_info,
                                prior_gate_sigmas**2, sin_inlier, inlier_px)
    guess = fallback_guess
    if math.isfinite(start[0]) and math.isfinite(start[1]) and math.isfinite(start[2]):
        guess = start
        agreeing = consistent_lines(K, start, midpoints, ends, lengths, gate_sin, inlier_px)
        is_agreeing = np.zeros(n, np.bool_)
        is_agreeing[agreeing] = True
        candidates = candidates[is_agreeing[candidates]]
    status, count, direction, index = _fit_candidates(normals, mid_rays, midpoints, ends, lengths, weights, K,
                                                      candidates, guess, max_residual_px, min_lines, shift_coef)
    if status != FOUND:
        return status, count, np.full(2, np.nan), np.full((2, 2), np.nan), index
    status, point, cov, inliers = _point_and_covariance(normals, mid_rays, lengths, weights, K, direction, index,
                                                        fx, fy, angle_noise_floor_rad)
    return status, inliers.size, point, cov, inliers

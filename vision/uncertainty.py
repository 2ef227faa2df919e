"""What makes a vanishing point wrong: the covariance terms of the VP used for the pose.

The measured yaw (and, through the VP, the lateral position) inherits the VP's covariance, which
is the sum of these terms, pixels^2:

* **lines**: the scatter of the segments through the VP (:func:`vp_lines_terms`: edge noise
  per supporting pixel, few or short lines, scaled up by chi^2 / dof when lines that almost pass
  the VP scatter more than that; the two edges of a narrow stripe count as their centre line in
  that test, :func:`stripe_pairs`; and, left out one at a time, what each line would move the VP
  by if it were clutter, weighed by the odds the other lines give that it is), or the search's own
  covariance when larger (:mod:`vision.vanishing`);
* **lens bow**: a straight scene line is a curve in a distorted image, and its segment's end points
  are moved onto the ideal line by :meth:`vision.camera_model.CameraModel.undistort_segments`
  (2/3 of the bow, exact for a parabolic bow over uniform support). What that rule leaves is
  computed from the lens model (:func:`bow_residual_px`: the rule applied to the exact curve of a
  straight line through each segment); it moves lines on the same side of the image the same way,
  so it does not average out over lines: its VP shift (:func:`vp_lines_terms`, linearised) times
  ``bow_correction_rel_std``. Measured: the real yaw error's least-squares slope on that shift is
  0.90 (equidistant, ``lens_models``), 1.16-1.22 (the barrel renders of ``vision_synthetic`` at
  640x480, correlation 0.57-0.77) and 1.33 (plumb_bob at 90 deg, correlation 0.93), hence 4/3, the
  largest; 0.18 on the rational_polynomial lens, whose real residual is below its computed one
  (before: 1/3 of the correction's whole shift, 15x that lens's real residual). Zero for a lens
  without distortion;
* **principal point** (``calibration_std_px``, isotropic): the calibration's principal point and
  residual distortion move the VP relative to the camera's axes like a VP error;
* **focal length** (``focal_length_rel_std``): a relative error e of f reads every pixel's angle e
  times too large, i.e. moves the VP radially by e times its distance from the principal point:
  e^2 (vp - c)(vp - c)^T, a yaw error of e sin(yaw) cos(yaw) (0.43 deg at 45 deg for e = 1.5 %).
  Measured, not assumed: on the York Urban photographs (one camera, f = 674.9 px from its
  calibration) the yaw error grows with sin(yaw) cos(yaw) as a focal error does, the least-squares
  slope being 1.52 % on the images at even positions of the list and 1.51 % on the odd ones
  (`python -m robotd.tools.eval.vp_real` at b530f9e; 1.34 % on the even half at 8b7df58, before
  the VP changes; each value keeps the other half within the targets); a
  cheap camera's calibration is rarely better. The lines' rays in the corner fit scale with f
  too; that effect on the lateral position (e times the distance to the wall, about 1.5 cm) is
  inside the corner fit's per-line model error (:class:`vision.corridor.MatchParams`
  ``lateral_model_std_m``) and not added again.

The last two describe how well the calibration is known, not the image: a simulated camera's
calibration is exact (:data:`EXACT_CALIBRATION`).

On the renders (exact calibration, exact world; `python -m robotd.tools.eval.vision_synthetic
--seeds 1-6`, and each frame's lines re-fitted about the true VP) what set a group's NEES were single
frames, and their causes are modelled, not scaled: (1) the two edges of floor seams and door frames
(18 % of the through-VP lines) miss the VP by opposite amounts (:func:`stripe_pairs`), which
inflated the chi^2 / dof of clean frames to 2.5 in the median while their VP is fine; (2) long
lines near the image's edges keep a bow residual (:func:`bow_residual_px`; seed 2 result 756: the
VP 1.45 px off, yaw z -4.4); (3) a floor seam a few cm inside a wall taken for its floor corner
(seed 4 results 474 and 492, seed 5 result 54: lateral z 3.8-4.5) shows in the corner rows' scatter
about the fit, which :mod:`vision.corridor` now tests against the per-row model it reports. The
other lines' misses are small against their model (median |z| 0.11 in clean renders: the pixel
noise floor is a real camera's), so the typical rendered frame stays conservative (yaw median |z|
0.34-0.53). The lateral variance's per-line model error (:class:`vision.corridor.MatchParams`
``lateral_model_std_m``, 1.5 cm for a real building) is 3 mm on renders, fitted
(:func:`robotd.tools.eval.consistency.rendered_pipeline` says how and on what).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .camera_model import CameraModel
from .jit import njit_cached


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
        The lens-bow term's standard deviation over the VP shift that the bow correction's computed
        residual makes (:func:`bow_residual_px`).
    """

    calibration_std_px: float = 0.4
    focal_length_rel_std: float = 0.015
    bow_correction_rel_std: float = 4.0 / 3.0


#: the defaults: a real camera with a typical calibration
DEFAULT_UNCERTAINTY = UncertaintyParams()
#: a simulated camera: principal point and focal length exactly known (the lens bow still applies)
EXACT_CALIBRATION = UncertaintyParams(calibration_std_px=0.0, focal_length_rel_std=0.0)


def through_lines(lines_px: np.ndarray, support: np.ndarray, residual_px: np.ndarray, vp_px: np.ndarray,
                  noise_floor_px: float, support_correlation: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How far each line passes a point, with its variance: the per-line model of the lines term.

    Parameters
    ----------
    lines_px : ndarray, shape (M, 4)
        Segments x1, y1, x2, y2 in undistorted pixels.
    support : ndarray, shape (M,)
        Supporting edge pixels of each segment.
    residual_px : ndarray, shape (M,)
        RMS orthogonal fit residual of each segment, pixels.
    vp_px : ndarray, shape (2,)
        The point (the VP), pixels.
    noise_floor_px : float
        Smallest per-pixel noise assumed, pixels.
    support_correlation : float
        Neighbouring edge pixels per independent sample.

    Returns
    -------
    normal : ndarray, shape (M, 2)
        Unit normal of each segment.
    mid : ndarray, shape (M, 2)
        Midpoint of each segment, pixels.
    variance : ndarray, shape (M,)
        Variance of the distance at which each segment's line passes ``vp_px``, pixels^2:
        sigma^2 / n (1 + 12 D^2 / L^2) with sigma the residual (at least the floor), n the
        effective samples (support / correlation, at least 2), D the distance from the midpoint
        to the point and L the length.
    """
    lines, line_support, residual = _as_lines(lines_px, support, residual_px)
    return _through_lines_kernel(lines, line_support, residual, float(vp_px[0]), float(vp_px[1]), noise_floor_px,
                                 support_correlation)


def _as_lines(lines_px: np.ndarray, support: np.ndarray, residual_px: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The kernels' argument types: (M, 4), (M,), (M,) float64, contiguous."""
    return (np.ascontiguousarray(lines_px, dtype=np.float64).reshape(-1, 4),
            np.ascontiguousarray(support, dtype=np.float64).reshape(-1),
            np.ascontiguousarray(residual_px, dtype=np.float64).reshape(-1))


@njit_cached
def _through_lines_kernel(lines_px, support, residual_px, vp_x, vp_y, noise_floor_px, support_correlation):
    """:func:`through_lines` compiled (the same float operations as its numpy form at 988517e)."""
    n = lines_px.shape[0]
    normal = np.empty((n, 2))
    mid = np.empty((n, 2))
    variance = np.empty(n)
    for i in range(n):
        dx = lines_px[i, 2] - lines_px[i, 0]
        dy = lines_px[i, 3] - lines_px[i, 1]
        length = max(math.sqrt(dx * dx + dy * dy), 1e-9)
        normal[i, 0] = -dy / length
        normal[i, 1] = dx / length
        mid[i, 0] = (lines_px[i, 0] + lines_px[i, 2]) / 2
        mid[i, 1] = (lines_px[i, 1] + lines_px[i, 3]) / 2
        ox = mid[i, 0] - vp_x
        oy = mid[i, 1] - vp_y
        distance = math.sqrt(ox * ox + oy * oy)
        residual = residual_px[i]
        noise = residual if (residual >= noise_floor_px or math.isnan(residual)) else noise_floor_px   # np.maximum
        samples = max(support[i] / support_correlation, 2.0)
        variance[i] = noise * noise / samples * (1.0 + 12.0 * (distance * distance) / (length * length))
    return normal, mid, variance


#: share of the segments passing a VP that are no line along the corridor (clutter, door frames,
#: lines of other directions that pass it by chance), the prior of :func:`vp_lines_terms`' mixture;
#: measured on renders (``vision_synthetic --seeds 1-6``, each unit's miss of the true VP over its
#: modelled std): beyond 3 sigma 2.1 % of those in clean frames, 1.2 % in degraded ones
CLUTTER_SHARE = 0.02

#: a 2x2 information matrix with a larger condition number is singular: the lines pin no point down
MAX_CONDITION = 1e12


def vp_lines_terms(lines_px: np.ndarray, support: np.ndarray, residual_px: np.ndarray, vp_px: np.ndarray,
                   bow_offset_px: np.ndarray, noise_floor_px: float, support_correlation: float,
                   clutter_share: float = CLUTTER_SHARE) -> tuple[np.ndarray, np.ndarray]:
    """The lines' VP covariance (pixels^2, (2, 2)) and the VP shift of their bow correction's residual (pixels, (2,)).

    Covariance: each segment's own line passes the VP at a distance with variance
    sigma^2 / n + D^2 * 12 sigma^2 / (n L^2) (offset and angle of its fit; n effective samples,
    D distance from its midpoint to the VP, L its length); the information matrix sums
    n_i n_i^T over those variances, and the result is scaled by chi^2 / dof when the lines scatter
    more than that (a stripe's two edges, whose errors are opposite, count once, as their mean:
    :func:`stripe_pairs`, variance (v1 + v2) / 4, exact when the two are independent, an upper
    bound when their errors are opposite). Lines all from one direction leave it large along that
    direction, which a search's own covariance has been seen to miss. Inf entries when fewer than
    3 lines or a singular geometry (condition number of the information above
    :data:`MAX_CONDITION`).

    Plus what a line of clutter would do (a mixture): a segment that runs along no corridor line but
    passes the VP within the classes' tolerance (an edge at the corridor's end, a line of another
    direction through the VP by chance) moves the VP. Where other lines cross it the scatter test
    sees it; where it alone fixes the VP along its normal nothing does (seed 16 result 678: a 29 px
    edge 15 px from the VP, the only line across one wall's bundle, put the VP 15 px off: 2.3 deg at
    a reported 0.07 deg). So each unit (a line, or a stripe's two edges) is left out in turn: the
    others' VP (linearised about ``vp_px``: shift s, covariance C_k scaled by the others' own scatter
    about it) predicts where the unit passes, with variance its own plus C_k's along its normal,
    while a line of random direction through its midpoint, at distance D from the VP, misses it by
    D sin(phi) with phi uniform: variance D^2 / 2 more. Where the unit's miss is likelier for a
    random line than for a corridor line, the posterior w that it is clutter (prior
    :data:`CLUTTER_SHARE`, the two predictions as Gaussians) adds w s s^T, what the unit would have
    moved the VP by. Elsewhere the scatter term covers it, and a unit without whom the others pin no
    point adds nothing either (its VP stays at face value). Measured on ``vision_synthetic`` seeds
    1-16 (13824 measurements): 7 accepted frames 1.3-2.3 deg off are refused (std 1.1-1.5 deg; the
    three of seed 16 result 678 were confidently wrong), and 12 within 1 deg and 5 cm. Counting w
    also where the miss does not point to clutter refused 46 such frames instead of 12 (a VP resting
    on one line across a bundle, whose shift is large but says nothing). The rest of the mixture's
    second moment about ``vp_px``, w (C_k - C) (the others' own spread), is left out: in an earlier
    form of this term it refused 42 more frames within 1 deg and 5 cm and one more that was off.
    ``clutter_share`` is that prior (0: no clutter term).

    Bow shift (linearised): each line is off by ``bow_offset_px`` along its normal at the VP (what
    the bow correction leaves, :func:`bow_residual_px`); the VP of a weighted least-squares
    intersection moves by (sum w n n^T)^-1 sum w n (offset). Zeros when fewer than 2 lines, a
    singular geometry or no distortion.

    Both from one weighted fit of the same lines, in one compiled pass (about 0.15 ms less per
    frame than the numpy form with its dozens of small array operations).
    """
    lines, line_support, residual = _as_lines(lines_px, support, residual_px)
    return _lines_terms_kernel(lines, line_support, residual, float(vp_px[0]), float(vp_px[1]),
                               np.ascontiguousarray(bow_offset_px, dtype=np.float64).reshape(-1), noise_floor_px,
                               support_correlation, MAX_CONDITION, STRIPE_PX, clutter_share)


@njit_cached
def _lines_terms_kernel(lines_px, support, residual_px, vp_x, vp_y, bow_offset_px, noise_floor_px, support_correlation,
                        max_condition, stripe_px, clutter_share):
    """:func:`vp_lines_terms` compiled: (covariance (2, 2), bow shift (2,))."""
    n = lines_px.shape[0]
    cov = np.full((2, 2), np.inf)
    shift = np.zeros(2)
    if n < 2:
        return cov, shift
    normal, mid, variance = _through_lines_kernel(lines_px, support, residual_px, vp_x, vp_y, noise_floor_px,
                                                  support_correlation)
    a = 0.0
    b = 0.0
    c = 0.0
    for i in range(n):
        a += normal[i, 0] / variance[i] * normal[i, 0]
        b += normal[i, 0] / variance[i] * normal[i, 1]
        c += normal[i, 1] / variance[i] * normal[i, 1]
    # inverse in closed form when the condition number (ratio of the eigenvalues) allows one
    half_sum = (a + c) / 2
    radius = math.hypot((a - c) / 2, b)
    largest = half_sum + radius
    smallest = half_sum - radius
    if not (smallest > 0 and largest <= max_condition * smallest):
        return cov, shift
    det = a * c - b * b
    i00 = c / det
    i01 = -b / det
    i11 = a / det
    wx = 0.0
    wy = 0.0
    for i in range(n):
        w = bow_offset_px[i] / variance[i]
        wx += normal[i, 0] * w
        wy += normal[i, 1] * w
    shift[0] = i00 * wx + i01 * wy
    shift[1] = i01 * wx + i11 * wy
    if n < 3:
        return cov, shift
    miss = np.empty(n)
    for i in range(n):
        miss[i] = normal[i, 0] * (vp_x - mid[i, 0]) + normal[i, 1] * (vp_y - mid[i, 1])
    pairs = _stripe_pairs_kernel(lines_px, vp_x, vp_y, stripe_px)
    single = np.ones(n, np.bool_)
    for k in range(pairs.shape[0]):
        single[pairs[k, 0]] = False
        single[pairs[k, 1]] = False
    chi2 = 0.0
    groups = pairs.shape[0]
    for i in range(n):
        if single[i]:
            chi2 += miss[i] * miss[i] / variance[i]
            groups += 1
    for k in range(pairs.shape[0]):
        i, j = pairs[k, 0], pairs[k, 1]
        # the normals of the pair may point opposite ways: the miss of the mean line uses one orientation
        dot = normal[i, 0] * normal[j, 0] + normal[i, 1] * normal[j, 1]
        sign = 1.0 if dot > 0.0 else (-1.0 if dot < 0.0 else 0.0)
        mean_miss = (miss[i] + sign * miss[j]) / 2
        chi2 += mean_miss * mean_miss / ((variance[i] + variance[j]) / 4)
    dof = groups - 2
    scale = max(1.0, chi2 / dof) if dof > 0 else 1.0
    clutter = _clutter_kernel(normal, mid, variance, miss, pairs, single, vp_x, vp_y, a, b, c, max_condition,
                              clutter_share)
    cov[0, 0] = i00 * scale + clutter[0, 0]
    cov[0, 1] = i01 * scale + clutter[0, 1]
    cov[1, 0] = i01 * scale + clutter[0, 1]
    cov[1, 1] = i11 * scale + clutter[1, 1]
    return cov, shift


@njit_cached
def _clutter_kernel(normal, mid, variance, miss, pairs, single, vp_x, vp_y, a, b, c, max_condition, clutter_share):
    """The VP covariance a line of clutter among the lines adds, pixels^2, (2, 2): see :func:`vp_lines_terms`."""
    n = normal.shape[0]
    out = np.zeros((2, 2))
    gx = 0.0
    gy = 0.0
    for i in range(n):
        gx += normal[i, 0] * miss[i] / variance[i]
        gy += normal[i, 1] * miss[i] / variance[i]
    # units: each single line, then each stripe's two edges together (as in the scatter test)
    units = pairs.shape[0]
    for i in range(n):
        units += 1 if single[i] else 0
    members = np.full((units, 2), -1, np.int64)
    u = 0
    for i in range(n):
        if single[i]:
            members[u, 0] = i
            u += 1
    for k in range(pairs.shape[0]):
        members[u, 0] = pairs[k, 0]
        members[u, 1] = pairs[k, 1]
        u += 1
    unit_miss = np.empty(units)
    unit_var = np.empty(units)
    for u in range(units):
        # the information and moment of the other lines, and the spread of a random line's miss
        ka, kb, kc, kx, ky, spread = a, b, c, gx, gy, 0.0
        for m in range(2):
            i = members[u, m]
            if i >= 0:
                ka -= normal[i, 0] * normal[i, 0] / variance[i]
                kb -= normal[i, 0] * normal[i, 1] / variance[i]
                kc -= normal[i, 1] * normal[i, 1] / variance[i]
                kx -= normal[i, 0] * miss[i] / variance[i]
                ky -= normal[i, 1] * miss[i] / variance[i]
                spread = max(spread, ((mid[i, 0] - vp_x) ** 2 + (mid[i, 1] - vp_y) ** 2) / 2)
        half_sum = (ka + kc) / 2
        radius = math.hypot((ka - kc) / 2, kb)
        if not (half_sum - radius > 0 and half_sum + radius <= max_condition * (half_sum - radius)):
            continue   # the others alone pin no point down
        det = ka * kc - kb * kb
        j00, j01, j11 = kc / det, -kb / det, ka / det
        # the VP of the others (linearised about vp) as a shift; every unit's miss of it
        sx = -(j00 * kx + j01 * ky)
        sy = -(j01 * kx + j11 * ky)
        for v in range(units):
            i, j = members[v, 0], members[v, 1]
            unit_miss[v] = miss[i] + normal[i, 0] * sx + normal[i, 1] * sy
            unit_var[v] = variance[i]
            if j >= 0:
                sign = 1.0 if normal[i, 0] * normal[j, 0] + normal[i, 1] * normal[j, 1] > 0.0 else -1.0
                unit_miss[v] = (unit_miss[v] + sign * (miss[j] + normal[j, 0] * sx + normal[j, 1] * sy)) / 2
                unit_var[v] = (variance[i] + variance[j]) / 4
        # the others' own scatter about their VP scales their prediction (not the unit's own misfit)
        chi2 = 0.0
        for v in range(units):
            if v != u:
                chi2 += unit_miss[v] * unit_miss[v] / unit_var[v]
        scale = max(1.0, chi2 / (units - 3)) if units > 3 else 1.0
        nx, ny = normal[members[u, 0], 0], normal[members[u, 0], 1]
        predicted = scale * (unit_var[u] + nx * (j00 * nx + j01 * ny) + ny * (j01 * nx + j11 * ny))
        deleted = unit_miss[u]
        corridor = math.exp(-0.5 * deleted * deleted / predicted) / math.sqrt(predicted)
        random = math.exp(-0.5 * deleted * deleted / (predicted + spread)) / math.sqrt(predicted + spread)
        if random <= corridor:
            continue   # the miss does not point to clutter: the scatter term covers the line
        odds = clutter_share * random
        weight = odds / (odds + (1.0 - clutter_share) * corridor)
        out[0, 0] += weight * sx * sx
        out[0, 1] += weight * sx * sy
        out[1, 1] += weight * sy * sy
    out[1, 0] = out[0, 1]
    return out


#: two segments running side by side closer than this are the two edges of one narrow stripe, pixels
STRIPE_PX = 6.0


def stripe_pairs(lines_px: np.ndarray, vp_px: np.ndarray) -> np.ndarray:
    """Pairs of segments through a point that are the two edges of one narrow stripe, shape (P, 2) int.

    A floor seam, a door frame's edge or a skirting's lip is a stripe whose two edges run to the VP
    side by side. Where it narrows toward the VP below the edge operator's reach (the 3x3 Sobel
    and the sub-pixel peak, widened by blur), each edge's gradient is pushed away from the other's
    opposite-signed one: the two segments are tilted by equal and opposite amounts, and their mean,
    the stripe's centre line, is not. Measured on renders (vision_synthetic seeds 1-6, each line's
    miss of the true VP over its modelled std): the two lines' errors correlate -0.75 / -0.82 at
    1-2 / 2-3 px apart in clean frames, -0.78 / -0.72 / -0.51 at 2-3 / 3-4 / 4-6 px in blurred
    degraded ones, and about 0 beyond; such lines are 18 % of those through the VP but nearly all
    of those missing it by more than 3 sigma.

    Side by side: their directions from ``vp_px`` differ by at most :data:`STRIPE_PX` at the nearer
    midpoint, and their spans of distance from the point overlap by half the shorter one (pieces of
    one broken line follow each other instead). Each segment is in at most one pair, the closest first.
    """
    return _stripe_pairs_kernel(np.ascontiguousarray(lines_px, dtype=np.float64).reshape(-1, 4), float(vp_px[0]),
                                float(vp_px[1]), STRIPE_PX)


@njit_cached
def _stripe_pairs_kernel(lines_px, vp_x, vp_y, stripe_px):
    """:func:`stripe_pairs` compiled."""
    n = lines_px.shape[0]
    distance = np.empty(n)
    angle = np.empty(n)
    near = np.empty(n)
    far = np.empty(n)
    for i in range(n):
        ox = (lines_px[i, 0] + lines_px[i, 2]) / 2 - vp_x
        oy = (lines_px[i, 1] + lines_px[i, 3]) / 2 - vp_y
        distance[i] = math.hypot(ox, oy)
        angle[i] = math.atan2(oy, ox)
        first = math.hypot(lines_px[i, 0] - vp_x, lines_px[i, 1] - vp_y)
        second = math.hypot(lines_px[i, 2] - vp_x, lines_px[i, 3] - vp_y)
        near[i] = min(first, second)
        far[i] = max(first, second)
    # candidates (i < j) in row-major order, then taken closest first (a stable sort keeps that order on ties)
    cand_i = np.empty(n * (n - 1) // 2 + 1, np.int64)
    cand_j = np.empty(cand_i.size, np.int64)
    cand_apart = np.empty(cand_i.size)
    count = 0
    for i in range(n):
        for j in range(i + 1, n):
            turn = angle[i] - angle[j]
            apart = abs(math.atan2(math.sin(turn), math.cos(turn))) * min(distance[i], distance[j])
            overlap = min(far[i], far[j]) - max(near[i], near[j])
            shorter = min(far[i] - near[i], far[j] - near[j])
            if apart < stripe_px and overlap > 0.5 * shorter:
                cand_i[count] = i
                cand_j[count] = j
                cand_apart[count] = apart
                count += 1
    order = np.argsort(cand_apart[:count], kind="mergesort")
    taken = np.zeros(n, np.bool_)
    pairs = np.empty((count, 2), np.int64)
    n_pairs = 0
    for k in order:
        i, j = cand_i[k], cand_j[k]
        if not (taken[i] or taken[j]):
            taken[i] = True
            taken[j] = True
            pairs[n_pairs, 0] = i
            pairs[n_pairs, 1] = j
            n_pairs += 1
    return pairs[:n_pairs].copy()


#: points per segment at which :func:`bow_residual_px` follows the curve (within 0.01 px of 4000 points)
BOW_SAMPLES = 33


def bow_residual_px(camera: CameraModel, lines_px: np.ndarray, vp_px: np.ndarray) -> np.ndarray:
    """How far the bow correction leaves each segment's line off a straight scene line, at the VP, pixels.

    For each undistorted, bow-corrected segment the straight ideal line through its ends is imaged
    through the lens (:data:`BOW_SAMPLES` points), fitted as the Hough stage fits it (total least
    squares with the edge pixels uniform along the distorted curve, the ends projected onto the
    fit) and corrected by :meth:`vision.camera_model.CameraModel.undistort_segments`. The result
    misses that ideal line; the offset is the distance between the two at the VP, along the
    segment's normal (sign as :func:`vp_lines_terms` uses it). The 2/3 rule is exact for a parabolic
    bow; a real lens's bow is not one (its higher radial terms, a line far off the image centre), so
    the rest is largest on long lines near the image's edges. Zeros for a lens without distortion.

    Parameters
    ----------
    camera : CameraModel
    lines_px : ndarray, shape (N, 4)
        Undistorted, bow-corrected segments x1, y1, x2, y2, pixels.
    vp_px : ndarray, shape (2,)
        The VP, undistorted pixels.

    Returns
    -------
    ndarray, shape (N,)
    """
    lines = np.asarray(lines_px, dtype=np.float64).reshape(-1, 4)
    n = len(lines)
    if n == 0 or not camera.has_distortion:
        return np.zeros(n)
    t = np.linspace(0.0, 1.0, BOW_SAMPLES)
    ideal = lines[:, None, :2] + t[None, :, None] * (lines[:, None, 2:] - lines[:, None, :2])
    rays = np.concatenate([ideal.reshape(-1, 2), np.ones((n * BOW_SAMPLES, 1))], axis=1) @ camera.K_inv.T
    curve = camera.project(rays).reshape(n, BOW_SAMPLES, 2)
    # each point weighs its share of the distorted curve's length (edge pixels are uniform along it)
    step = np.hypot(*np.diff(curve, axis=1).transpose(2, 0, 1))
    weight = np.zeros((n, BOW_SAMPLES))
    weight[:, 1:] += step
    weight[:, :-1] += step
    weight /= weight.sum(axis=1, keepdims=True)
    centre = np.einsum("ns,nsi->ni", weight, curve)
    spread = curve - centre[:, None, :]
    moments = np.einsum("ns,nsi,nsj->nij", weight, spread, spread)
    angle = 0.5 * np.arctan2(2 * moments[:, 0, 1], moments[:, 0, 0] - moments[:, 1, 1])
    direction = np.column_stack([np.cos(angle), np.sin(angle)])
    ends = [centre + np.sum(spread[:, k] * direction, axis=1)[:, None] * direction for k in (0, -1)]
    corrected, _ = camera.undistort_segments(np.hstack(ends))
    normal, miss = _normal_and_miss(lines, vp_px)
    normal_corrected, miss_corrected = _normal_and_miss(corrected, vp_px)
    return miss - miss_corrected * np.sign(np.sum(normal * normal_corrected, axis=1))


def _normal_and_miss(lines: np.ndarray, vp_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (N, 2) of segments (N, 4) and the signed distance of ``vp_px`` from each line, pixels."""
    direction = lines[:, 2:] - lines[:, :2]
    normal = np.column_stack([-direction[:, 1], direction[:, 0]]) / np.maximum(np.hypot(*direction.T), 1e-12)[:, None]
    return normal, np.sum(normal * (np.asarray(vp_px, dtype=np.float64) - lines[:, :2]), axis=1)


def vp_cov_terms(camera: CameraModel, vp_px: np.ndarray, lines_cov_px2: np.ndarray, bow_shift_px: np.ndarray,
                 params: UncertaintyParams) -> dict[str, np.ndarray]:
    """The VP covariance terms for the pose, pixels^2, each (2, 2): "lines", "lens bow",
    "principal point", "focal length" (their sum is the VP covariance the pose uses)."""
    # 2x2 outer products written out (the same products as np.outer; a few microseconds instead of
    # tens per frame once the numpy calls are out of the CPU caches)
    radial_u, radial_v = float(vp_px[0]) - camera.cx, float(vp_px[1]) - camera.cy
    bow_u = params.bow_correction_rel_std * float(bow_shift_px[0])
    bow_v = params.bow_correction_rel_std * float(bow_shift_px[1])
    point_var = params.calibration_std_px**2
    focal_var = params.focal_length_rel_std**2
    return {"lines": lines_cov_px2, "lens bow": np.array([[bow_u * bow_u, bow_u * bow_v], [bow_v * bow_u, bow_v * bow_v]]),
            "principal point": np.array([[point_var, 0.0], [0.0, point_var]]),
            "focal length": np.array([[focal_var * (radial_u * radial_u), focal_var * (radial_u * radial_v)],
                                      [focal_var * (radial_v * radial_u), focal_var * (radial_v * radial_v)]])}


def yaw_var_from_vp(camera: CameraModel, vp_px: np.ndarray, vp_cov_px2: np.ndarray) -> float | np.ndarray:
    """Variance of the yaw computed from a VP with covariance ``vp_cov_px2``, rad^2.

    ``vp_cov_px2`` is one covariance (2, 2) -> a float, or a stack (K, 2, 2) -> shape (K,). The
    gradient of yaw = atan((u - cx) cos(pitch) / fx), pitch = -atan((v - cy) / fy)
    (:func:`vision.geometry.yaw_pitch_from_vanishing_point`) is analytic: with g = (u - cx) / fx,
    t = (v - cy) / fy and q = g / sqrt(1 + t^2) = tan(yaw), d yaw / du = 1 / ((1 + q^2) fx sqrt(1 + t^2))
    and d yaw / dv = -g t / ((1 + q^2) fy (1 + t^2)^1.5).
    """
    g = (float(vp_px[0]) - camera.cx) / camera.fx
    t = (float(vp_px[1]) - camera.cy) / camera.fy
    root = math.sqrt(1.0 + t * t)
    q = g / root
    scale = 1.0 / (1.0 + q * q)
    du, dv = scale / (camera.fx * root), -scale * g * t / (camera.fy * root**3)
    # (C g) . g written out, in plain floats: numpy's matmul costs tens of microseconds per frame
    # once it is out of the CPU caches
    covs = np.asarray(vp_cov_px2, dtype=np.float64)
    flat = covs.reshape(-1, 4).tolist()
    variances = [(uu * du + uv * dv) * du + (vu * du + vv * dv) * dv for uu, uv, vu, vv in flat]
    return variances[0] if covs.ndim == 2 else np.array(variances).reshape(covs.shape[:-2])

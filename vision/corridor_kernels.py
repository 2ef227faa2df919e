"""Compiled inner loop of the corner matcher: grow every seed into a consensus hypothesis.

:func:`grow_hypotheses` is the hot part of :func:`vision.corridor.fit_corners` (tens of seeds, each
iterated to a stable set of member lines, every frame). The method is described in
:mod:`vision.corridor`; this module only runs it without Python overhead. Conventions: a corner row
reads y_c = y_w - (z_w - h) cot, a baseboard-top row y_c + cot b = y_w + h cot (cot = r_y / r_z of
the line's cross-section ray, h the camera height, b the baseboard height); "no baseboard" is nan.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit_cached

# numpy's floating-point semantics (inf/nan, never ZeroDivisionError), as the array code this
# replaces: a degenerate line (a ray straight down, cot = 0) must drop out, not raise
_kernel = njit_cached(error_model="numpy")


@_kernel
def solve_rows(wall_y, corner_z, cot, corners, boards, weights, height_m):
    """Weighted least squares (camera y, baseboard height or nan) from the member rows.

    Parameters: per candidate (shape (M,)) wall y, corner z, cot, corner and baseboard membership
    (bool) and weight; the camera height. Solved by its 2x2 normal equations.
    """
    a11 = a12 = a22 = r1 = r2 = 0.0
    any_board = False
    for i in range(len(cot)):
        w = weights[i]
        if corners[i]:
            a11 += w
            r1 += w * (wall_y[i] - (corner_z[i] - height_m) * cot[i])
        elif boards[i]:
            any_board = True
            rhs = wall_y[i] + height_m * cot[i]
            a11 += w
            a12 += w * cot[i]
            a22 += w * cot[i] * cot[i]
            r1 += w * rhs
            r2 += w * cot[i] * rhs
    if not any_board:
        return r1 / a11, math.nan
    det = a11 * a22 - a12 * a12
    if abs(det) <= 1e-12 * max(a11 * a22, 1e-300):
        return r1 / a11, math.nan   # baseboard rows all alike: their height is not determined
    return (a22 * r1 - a12 * r2) / det, (a11 * r2 - a12 * r1) / det


@_kernel
def _likeliest_baseboard(wall_y, cot, cot_std, lower, corners, camera_y, height_m, floor_m, gate_sigmas,
                         low_m, high_m):
    """Baseboard height most lower non-corner lines agree on (both walls first, then count); nan if none."""
    n = len(cot)
    heights = np.empty(n)
    plausible = np.zeros(n, dtype=np.bool_)
    top = min(high_m, height_m - low_m)
    for i in range(n):
        if lower[i] and not corners[i]:
            heights[i] = height_m - (camera_y - wall_y[i]) / cot[i]
            plausible[i] = low_m <= heights[i] <= top
    best = math.nan
    best_sides, best_count = 0, 0
    for k in range(n):
        if not plausible[k]:
            continue
        total, count = 0.0, 0
        left = right = False
        for j in range(n):
            if not plausible[j]:
                continue
            lateral_std = math.hypot(abs(height_m - heights[k]) * cot_std[j], floor_m)
            if abs(heights[j] - heights[k]) <= gate_sigmas * lateral_std / abs(cot[j]):
                total += heights[j]
                count += 1
                if wall_y[j] > 0:
                    left = True
                else:
                    right = True
        sides = int(left) + int(right)
        if sides > best_sides or (sides == best_sides and count > best_count):
            best, best_sides, best_count = total / count, sides, count
    return best


@_kernel
def _sides(wall_y, members):
    left = right = False
    for i in range(len(wall_y)):
        if members[i]:
            if wall_y[i] > 0:
                left = True
            else:
                right = True
    return int(left) + int(right)


@_kernel
def _crossed(wall_y, lower, corners, boards):
    """Whether one wall shows only its floor corner and the other only its baseboard top.

    A baseboard is one band of one material along both walls, so whichever of its edges shows
    (its top against the wall, its foot against the floor) shows on both walls alike.
    """
    corner_left = corner_right = board_left = board_right = False
    for i in range(len(wall_y)):
        if boards[i] or (corners[i] and lower[i]):
            left = wall_y[i] > 0
            if boards[i]:
                board_left |= left
                board_right |= not left
            else:
                corner_left |= left
                corner_right |= not left
    return (corner_left and not board_left and board_right and not corner_right) or \
        (corner_right and not board_right and board_left and not corner_left)


@_kernel
def grow_hypotheses(seed_camera_y, seed_baseboard, wall_y, corner_z, corner_index, cot, cot_std, height_m,
                    floor_m, gate_sigmas, low_m, high_m, corner_score, side_score, segment_score,
                    max_segments_per_line, prior_mean_m, prior_std_m):
    """Grow each seed (camera y, baseboard height or nan) into the consensus of the candidates.

    Parameters
    ----------
    seed_camera_y, seed_baseboard : ndarray, shape (S,)
        Starting camera y and baseboard height (nan: none), metres.
    wall_y, corner_z, corner_index, cot, cot_std : ndarray, shape (M,)
        Per candidate: its quadrant's wall y and corner z (metres), corner index, cross-section
        cot and its standard deviation.
    height_m, floor_m, gate_sigmas, low_m, high_m
        Camera height, per-line model floor, gate, baseboard height range.
    corner_score, side_score, segment_score, max_segments_per_line
        Scoring (see :class:`vision.corridor.MatchParams`).
    prior_mean_m, prior_std_m : float
        Prior camera y; prior_std_m nan when there is no prior.

    Returns
    -------
    valid (S,) bool, corners (S, M) bool, boards (S, M) bool, camera_y (S,), baseboard (S,) (nan: none),
    chi2 (S,), n_corners (S,) int, n_sides (S,) int, score (S,)
    """
    n_seeds, n = len(seed_camera_y), len(cot)
    valid = np.zeros(n_seeds, dtype=np.bool_)
    out_corners = np.zeros((n_seeds, n), dtype=np.bool_)
    out_boards = np.zeros((n_seeds, n), dtype=np.bool_)
    out_y = np.full(n_seeds, math.nan)
    out_b = np.full(n_seeds, math.nan)
    out_chi2 = np.zeros(n_seeds)
    out_nc = np.zeros(n_seeds, dtype=np.int64)
    out_ns = np.zeros(n_seeds, dtype=np.int64)
    out_score = np.full(n_seeds, -np.inf)
    lower = corner_z == 0.0
    corner_y = wall_y - (corner_z - height_m) * cot
    corner_std = np.empty(n)
    for i in range(n):
        corner_std[i] = math.hypot(abs(corner_z[i] - height_m) * cot_std[i], floor_m)
    corners = np.zeros(n, dtype=np.bool_)
    boards = np.zeros(n, dtype=np.bool_)
    prev_corners = np.zeros(n, dtype=np.bool_)
    prev_boards = np.zeros(n, dtype=np.bool_)
    weights = np.empty(n)
    corner_ratio = np.empty(n)
    top = min(high_m, height_m - low_m)
    for s in range(n_seeds):
        camera_y, baseboard = seed_camera_y[s], seed_baseboard[s]
        without_baseboard = False
        have_prev, prev_none, failed = False, False, False
        for _ in range(10):
            any_corner = any_board = False
            for i in range(n):
                corner_ratio[i] = abs(corner_y[i] - camera_y) / corner_std[i]
                corners[i] = corner_ratio[i] <= gate_sigmas
                boards[i] = False
            if not math.isnan(baseboard) and not without_baseboard:
                for i in range(n):
                    if lower[i]:
                        board_std = math.hypot(abs(height_m - baseboard) * cot_std[i], floor_m)
                        ratio = abs(wall_y[i] + (height_m - baseboard) * cot[i] - camera_y) / board_std
                        if ratio <= gate_sigmas and ratio < corner_ratio[i]:
                            boards[i] = True
                            corners[i] = False
            for i in range(n):
                any_corner |= corners[i]
                any_board |= boards[i]
            if any_board and not any_corner and _sides(wall_y, boards) < 2:
                boards[:] = False   # one baseboard alone cannot fix both its height and y_c
                any_board = False
            if any_board and _crossed(wall_y, lower, corners, boards):
                boards[:] = False   # a baseboard showing its top on one wall and its foot on the other
                any_board = False
                without_baseboard = True
            if not any_corner and not any_board:
                failed = True
                break
            board_height = 0.0 if math.isnan(baseboard) else baseboard
            for i in range(n):
                std = math.hypot(abs(height_m - board_height) * cot_std[i], floor_m) if boards[i] else corner_std[i]
                weights[i] = 1.0 / (std * std)
            camera_y, baseboard = solve_rows(wall_y, corner_z, cot, corners, boards, weights, height_m)
            if not math.isnan(baseboard) and not low_m <= baseboard <= top:
                if not any_corner:
                    failed = True
                    break
                boards[:] = False   # the corners stand; the lines taken for baseboards do not fit one
                camera_y, baseboard = solve_rows(wall_y, corner_z, cot, corners, boards, weights, height_m)
                without_baseboard = True
            if math.isnan(baseboard) and not without_baseboard:
                baseboard = _likeliest_baseboard(wall_y, cot, cot_std, lower, corners, camera_y, height_m,
                                                 floor_m, gate_sigmas, low_m, high_m)
            none = math.isnan(baseboard)
            if have_prev and none == prev_none and np.array_equal(corners, prev_corners) \
                    and np.array_equal(boards, prev_boards):
                break
            prev_corners[:] = corners
            prev_boards[:] = boards
            prev_none, have_prev = none, True
        if failed:
            continue
        any_board = False
        for i in range(n):
            any_board |= boards[i]
        if not any_board:
            baseboard = math.nan
        board_height = 0.0 if math.isnan(baseboard) else baseboard
        chi2, weight_sum = 0.0, 0.0
        corner_counts = np.zeros(4, dtype=np.int64)
        side_counts = np.zeros(2, dtype=np.int64)
        for i in range(n):
            if corners[i]:
                residual = corner_y[i] - camera_y
                corner_counts[corner_index[i]] += 1
            elif boards[i]:
                residual = wall_y[i] + (height_m - board_height) * cot[i] - camera_y
                side_counts[1 if wall_y[i] > 0 else 0] += 1
            else:
                continue
            chi2 += weights[i] * residual * residual
            weight_sum += weights[i]
        n_corners, n_sides, explained = 0, 0, 0
        for k in range(4):
            n_corners += int(corner_counts[k] > 0)
            explained += min(corner_counts[k], max_segments_per_line)
        for k in range(2):
            n_sides += int(side_counts[k] > 0)
            explained += min(side_counts[k], max_segments_per_line)
        score = corner_score * (n_corners + side_score * n_sides) + segment_score * explained - chi2
        if not math.isnan(prior_std_m):
            score -= (camera_y - prior_mean_m) ** 2 / (prior_std_m**2 + 1.0 / weight_sum)
        valid[s] = True
        out_corners[s] = corners
        out_boards[s] = boards
        out_y[s], out_b[s], out_chi2[s] = camera_y, baseboard, chi2
        out_nc[s], out_ns[s], out_score[s] = n_corners, n_sides, score
    return valid, out_corners, out_boards, out_y, out_b, out_chi2, out_nc, out_ns, out_score


@_kernel
def candidate_geometry(lines, support, residual, classes, through_vp, vp_x, vp_y, to_corridor, half_width_m,
                       corridor_height_m, height_m, noise_floor_px, support_correlation, min_elevation_rad,
                       max_fitting_length_m, end_error_px):
    """Cross-section geometry of the through-VP segments that can say something about lateral position.

    Parameters
    ----------
    lines : ndarray, shape (N, 4)
        All segments' undistorted end points, pixels.
    support, residual : ndarray, shape (N,)
        Their supporting pixels and RMS fit residual (pixels).
    classes : ndarray, shape (N,) int8; through_vp : int
        Line classes and the code of the segments that run to the VP (the only candidates).
    vp_x, vp_y : float
        The vanishing point, pixels.
    to_corridor : ndarray, shape (3, 3)
        R K^-1 (a pixel [u, v, 1] to its ray (r_x, r_y, r_z) in the corridor frame).
    half_width_m, corridor_height_m, height_m
        Corridor cross-section and camera height, metres.
    noise_floor_px, support_correlation, min_elevation_rad, max_fitting_length_m, end_error_px
        As :class:`vision.corridor.MatchParams` (``end_error_px``: ``seam_end_error_px``).

    Returns
    -------
    index (K,) int indices into ``lines`` of the segments kept: midpoint more than 1 px from the VP,
    ray at least ``min_elevation_rad`` from the horizon, and above the camera spanning more of the
    corridor than ``max_fitting_length_m`` (a shorter one may be a door head or a light fitting; its
    ends' rays reach the ceiling corner's height at x = (z - h) r_x / r_z). For those: corner index
    (K,) into :data:`vision.geometry.CORNERS` order from the ray's quadrant, that corner's wall y
    and z (K,), midpoints (K, 2), cot = r_y / r_z (K,) and its standard deviation (K,) from the
    segment's angle error about the VP, and the distances along the corridor (K, 2) of its near
    and far end were it at that corner's height, metres (at the floor's for a lower segment: a
    baseboard top then seems a little nearer). Last, whether some through-VP segment reaches past the VP
    (ends farther than ``end_error_px`` on both sides of it): a line along the corridor cannot.
    """
    n = lines.shape[0]
    index = np.empty(n, np.int64)
    corner = np.empty(n, np.int64)
    wall_y = np.empty(n)
    corner_z = np.empty(n)
    mid = np.empty((n, 2))
    cot = np.empty(n)
    cot_std = np.empty(n)
    along = np.empty((n, 2))
    ends = np.empty(2)
    straddled = False
    a00, a01, a02 = to_corridor[1, 0], to_corridor[1, 1], to_corridor[1, 2]
    a10, a11, a12 = to_corridor[2, 0], to_corridor[2, 1], to_corridor[2, 2]
    k = 0
    for i in range(n):
        if classes[i] != through_vp:
            continue
        d1x, d1y = lines[i, 0] - vp_x, lines[i, 1] - vp_y
        d2x, d2y = lines[i, 2] - vp_x, lines[i, 3] - vp_y
        if d1x * d2x + d1y * d2y < 0 and min(math.hypot(d1x, d1y), math.hypot(d2x, d2y)) > end_error_px:
            straddled = True
        mx = (lines[i, 0] + lines[i, 2]) / 2
        my = (lines[i, 1] + lines[i, 3]) / 2
        tx = mx - vp_x
        ty = my - vp_y
        distance = math.sqrt(tx * tx + ty * ty)
        if not distance > 1.0:
            continue
        ray_y = mx * a00 + my * a01 + a02
        ray_z = mx * a10 + my * a11 + a12
        if not math.atan2(abs(ray_z), abs(ray_y)) >= min_elevation_rad:
            continue
        # the ends' distances along the corridor were the segment at its corner's height
        rise = corridor_height_m - height_m if ray_z > 0 else -height_m
        for e in range(2):
            x, y = lines[i, 2 * e], lines[i, 2 * e + 1]
            ends[e] = rise * (x * to_corridor[0, 0] + y * to_corridor[0, 1] + to_corridor[0, 2]) / (x * a10 + y * a11 + a12)
        if ray_z > 0 and abs(ends[1] - ends[0]) <= max_fitting_length_m:
            continue
        length = math.hypot(lines[i, 2] - lines[i, 0], lines[i, 3] - lines[i, 1])
        noise_px = max(residual[i], noise_floor_px)
        samples = max(support[i] / support_correlation, 2.0)
        # angle about the VP of a line fitted through it: sigma / (sqrt(n) * rms distance from the VP)
        angle_std = noise_px / (math.sqrt(samples) * math.sqrt(distance * distance + length * length / 12))
        offset_std = angle_std * distance
        # the midpoint moved across the line by that offset: how much the ray's cot moves
        sx = mx + -ty / distance * offset_std
        sy = my + tx / distance * offset_std
        shifted_y = sx * a00 + sy * a01 + a02
        shifted_z = sx * a10 + sy * a11 + a12
        # CORNERS order: floor_left, floor_right, ceiling_left, ceiling_right
        ceiling, right = ray_z > 0, ray_y <= 0
        index[k] = i
        corner[k] = 2 * int(ceiling) + int(right)
        wall_y[k] = -half_width_m if right else half_width_m
        corner_z[k] = corridor_height_m if ceiling else 0.0
        mid[k, 0] = mx
        mid[k, 1] = my
        cot[k] = ray_y / ray_z
        cot_std[k] = abs(shifted_y / shifted_z - cot[k])
        along[k, 0] = min(ends[0], ends[1])
        along[k, 1] = max(ends[0], ends[1])
        k += 1
    return index[:k], corner[:k], wall_y[:k], corner_z[:k], mid[:k], cot[:k], cot_std[:k], along[:k], straddled


@_kernel
def hypothesis_seeds(order, wall_y, corner_z, cot, height_m, max_per_side, low_m, high_m, resolution_m):
    """Starting points of :func:`grow_hypotheses`: camera y and baseboard height (nan: none), shape (S,) each.

    Each candidate taken as its corner (in ``order``, best-measured first), then each left/right
    pair of lower lines (the first ``max_per_side`` of each side in ``order``) taken as the tops of
    a baseboard whose height, solved from the pair, is in [low_m, min(high_m, height_m - low_m)].
    Seeds that round to the same (camera y, baseboard height) on a ``resolution_m`` grid start one
    hypothesis (pieces of one broken line): only the first is kept. (Skipping seeds that an earlier
    hypothesis explains is not safe: growth depends on the start, and a missed rival hides an
    ambiguity.)
    """
    n = len(order)
    seed_y = np.empty(n + max_per_side * max_per_side)
    seed_b = np.empty(n + max_per_side * max_per_side)
    for k in range(n):
        i = order[k]
        seed_y[k] = wall_y[i] - (corner_z[i] - height_m) * cot[i]
        seed_b[k] = math.nan
    left = np.empty(max_per_side, np.int64)
    right = np.empty(max_per_side, np.int64)
    n_left = n_right = 0
    for k in range(n):
        i = order[k]
        if corner_z[i] != 0.0:
            continue
        if wall_y[i] > 0:
            if n_left < max_per_side:
                left[n_left] = i
                n_left += 1
        elif wall_y[i] < 0 and n_right < max_per_side:
            right[n_right] = i
            n_right += 1
    count = n
    top = min(high_m, height_m - low_m)
    for a in range(n_left):
        i = left[a]
        for b in range(n_right):
            j = right[b]
            det = cot[j] - cot[i]
            if abs(det) < 1e-9:
                continue
            rhs_i = wall_y[i] + height_m * cot[i]
            rhs_j = wall_y[j] + height_m * cot[j]
            baseboard = (rhs_j - rhs_i) / det
            if low_m <= baseboard <= top:
                seed_y[count] = rhs_i - cot[i] * baseboard
                seed_b[count] = baseboard
                count += 1
    key_y = np.empty(count, np.int64)
    key_b = np.empty(count, np.int64)
    kept = 0
    for s in range(count):
        ky = round(seed_y[s] / resolution_m)
        kb = -1 if math.isnan(seed_b[s]) else round(seed_b[s] / resolution_m)
        duplicate = False
        for t in range(kept):
            if key_y[t] == ky and key_b[t] == kb:
                duplicate = True
                break
        if duplicate:
            continue
        key_y[kept] = ky
        key_b[kept] = kb
        seed_y[kept] = seed_y[s]
        seed_b[kept] = seed_b[s]
        kept += 1
    return seed_y[:kept], seed_b[:kept]


@_kernel
def seams_outside(camera_y_m, offset_m, tolerance_m, limit_m):
    """Per camera y (H,): how many transverse floor segments (offsets and tolerances (K, 2)) have
    an end farther than ``limit_m`` plus its tolerance from the corridor's centre line."""
    out = np.zeros(len(camera_y_m), np.int64)
    for h in range(len(camera_y_m)):
        for k in range(offset_m.shape[0]):
            for e in range(2):
                if abs(camera_y_m[h] + offset_m[k, e]) > limit_m + tolerance_m[k, e]:
                    out[h] += 1
                    break
    return out


@_kernel
def inside_baseboard_band(wall_y, cot, cot_std, lines, members, camera_y, baseboard, height_m, floor_m, gate_sigmas):
    """Per hypothesis (H,): how many of the ``lines`` (M,) bool, not its ``members`` (H, M) bool, it
    puts on a wall inside the baseboard's band (0, ``baseboard`` (H,), nan: none) beyond their error.

    A line at cot (M,) seen from camera y (H,) at height ``height_m`` meets its wall (wall y (M,))
    at z = h + (y_w - y_c) / cot; its error there is ``gate_sigmas`` times that of its cot
    (``cot_std`` (M,)) and of the corner lines' model error ``floor_m`` (metres, across the wall).
    """
    out = np.zeros(len(camera_y), np.int64)
    for k in range(len(camera_y)):
        if not baseboard[k] > 0.0:
            continue
        for i in range(len(cot)):
            if not lines[i] or members[k, i]:
                continue
            reach = wall_y[i] - camera_y[k]
            z = height_m + reach / cot[i]
            margin = gate_sigmas * math.hypot(abs(reach) * cot_std[i] / (cot[i] * cot[i]), floor_m / abs(cot[i]))
            if z - margin > 0.0 and z + margin < baseboard[k]:
                out[k] += 1
    return out


@_kernel
def rank_hypotheses(valid, corners, boards, camera_y, score, wall_limit_m):
    """Distinct grown hypotheses that keep the camera off the walls, best score first.

    A hypothesis is its set of corner and baseboard members; of several seeds that grew into the
    same set the first counts. Ties in score keep seed order. Returns indices into the seeds.
    """
    n_seeds, n = corners.shape
    ranked = np.empty(n_seeds, np.int64)
    count = 0
    for s in range(n_seeds):
        if not valid[s]:
            continue
        duplicate = False
        for t in range(s):
            if not valid[t]:
                continue
            same = True
            for i in range(n):
                if corners[s, i] != corners[t, i] or boards[s, i] != boards[t, i]:
                    same = False
                    break
            if same:
                duplicate = True
                break
        # the camera is on a robot: it cannot be in (or within a body's width of) a wall
        if duplicate or not abs(camera_y[s]) < wall_limit_m:
            continue
        # insertion by descending score, after every equal score (a stable sort)
        j = count
        while j > 0 and score[ranked[j - 1]] < score[s]:
            ranked[j] = ranked[j - 1]
            j -= 1
        ranked[j] = s
        count += 1
    return ranked[:count]


@_kernel
def floor_seam_ends(lines, to_corridor, height_m, end_error_px, horizon_error_px, tolerance_m):
    """Floor offsets of the ends of transverse segments that lie below the horizon.

    Parameters
    ----------
    lines : ndarray, shape (K, 4)
        Transverse segments' undistorted end points, pixels.
    to_corridor : ndarray, shape (2, 3)
        The y and z rows of R K^-1.
    height_m, end_error_px, horizon_error_px, tolerance_m
        Camera height; the pixel error of an end (each end is moved that far towards the other to
        see how far its floor position moves); the error of the horizon's height in the image (each
        end is also raised that far: it moves a far end farther); the least tolerance, metres.

    Returns
    -------
    offset (J, 2): floor y of each end relative to the camera's y, of the J segments whose ends
    (and the moved ends) are all below the horizon; tolerance (J, 2): ``tolerance_m`` plus how far
    the moved end lands from it.
    """
    n = lines.shape[0]
    offset = np.empty((n, 2))
    tolerance = np.empty((n, 2))
    a00, a01, a02 = to_corridor[0, 0], to_corridor[0, 1], to_corridor[0, 2]
    a10, a11, a12 = to_corridor[1, 0], to_corridor[1, 1], to_corridor[1, 2]
    count = 0
    for i in range(n):
        below = True
        for e in range(2):
            x, y = lines[i, 2 * e], lines[i, 2 * e + 1]
            step_x, step_y = lines[i, 2 - 2 * e] - x, lines[i, 3 - 2 * e] - y
            scale = end_error_px / max(math.sqrt(step_x * step_x + step_y * step_y), 1e-9)
            moved_x, moved_y = x + step_x * scale, y + step_y * scale
            ray_y = x * a00 + y * a01 + a02
            ray_z = x * a10 + y * a11 + a12
            moved_ray_y = moved_x * a00 + moved_y * a01 + a02
            moved_ray_z = moved_x * a10 + moved_y * a11 + a12
            # an error of the VP's height (the horizon's) moves a far end farther away (up: no roll);
            # at the horizon that is unbounded and the segment says nothing
            raised_ray_y = x * a00 + (y - horizon_error_px) * a01 + a02
            raised_ray_z = x * a10 + (y - horizon_error_px) * a11 + a12
            below = below and ray_z < 0 and moved_ray_z < 0 and raised_ray_z < 0
            offset[count, e] = -height_m * ray_y / ray_z
            tolerance[count, e] = tolerance_m + max(abs(offset[count, e] - -height_m * moved_ray_y / moved_ray_z),
                                                    abs(offset[count, e] - -height_m * raised_ray_y / raised_ray_z))
        if below:
            count += 1
    return offset[:count], tolerance[:count]


@_kernel
def _yaw_and_cross_section(vp_x, vp_y, fx, fy, cx, cy, k_inverse):
    """Yaw of a VP and the y and z rows of R K^-1 (2, 3), as :func:`vision.geometry.yaw_pitch_from_vanishing_point`
    and :func:`vision.geometry.rotation_corridor_from_camera` give them."""
    pitch = -math.atan((vp_y - cy) / fy)
    yaw = math.atan((vp_x - cx) * math.cos(pitch) / fx)
    c_yaw, s_yaw, c_pitch, s_pitch = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    # the y and z rows of R = yaw rotation @ level: [-cos(yaw), -sin(yaw) sin(pitch), sin(yaw) cos(pitch)]
    # and [0, -cos(pitch), -sin(pitch)]
    rotation = ((-c_yaw, -s_yaw * s_pitch, s_yaw * c_pitch), (0.0, -c_pitch, -s_pitch))
    out = np.empty((2, 3))
    for r in range(2):
        for c in range(3):
            out[r, c] = rotation[r][0] * k_inverse[0, c] + rotation[r][1] * k_inverse[1, c] + rotation[r][2] * k_inverse[2, c]
    return yaw, out


@_kernel
def lateral_at_vps(vps, fx, fy, cx, cy, k_inverse, midpoint, used, wall_y, corner_z, cot, corners, boards, weights,
                   height_m, forward_m, left_m):
    """Yaw and robot y of a matched set of rows, re-measured with the VP at each of ``vps`` (P, 2), shape (P, 2).

    The rows keep their membership and weights; only each used row's cot (its midpoint's ray, shape
    (M, 2) midpoints, ``used`` (M,) bool) follows the VP. For the covariance's numerical Jacobian
    wrt the VP: the VP moves the yaw and every line at once.
    """
    out = np.empty((vps.shape[0], 2))
    moved = cot.copy()
    for p in range(vps.shape[0]):
        yaw, to_corridor = _yaw_and_cross_section(vps[p, 0], vps[p, 1], fx, fy, cx, cy, k_inverse)
        for i in range(len(cot)):
            if used[i]:
                mx, my = midpoint[i, 0], midpoint[i, 1]
                ray_y = mx * to_corridor[0, 0] + my * to_corridor[0, 1] + to_corridor[0, 2]
                ray_z = mx * to_corridor[1, 0] + my * to_corridor[1, 1] + to_corridor[1, 2]
                moved[i] = ray_y / ray_z
        camera_y, _ = solve_rows(wall_y, corner_z, moved, corners, boards, weights, height_m)
        out[p, 0] = yaw
        out[p, 1] = camera_y - forward_m * math.sin(yaw) - left_m * math.cos(yaw)
    return out


@_kernel
def line_noise_variance(cot, cot_std, wall_y, corner_z, corners, boards, weights, baseboard_m, height_m, model_std_m,
                        camera_y_m):
    """Variance of the solved camera y from each member row's own error, m^2, and the rows' chi-square.

    Each row moves the solution by its gain (d camera y / d row's lateral estimate: the first row of
    (A^T W A)^-1 A^T W for rows [1, c], c = cot for a baseboard top and 0 for a corner; w_i / sum(w)
    without baseboard tops) times its error: its cot's (|h - z_row| cot_std) and the per-line model
    error ``model_std_m``, independent from line to line. ``baseboard_m`` nan: no baseboard rows.
    The chi-square is that of the rows' camera y about ``camera_y_m`` with those same variances (the
    model the variance reports), to check it against the rows' scatter.
    """
    a11 = a12 = a22 = 0.0
    for i in range(len(cot)):
        if corners[i] or boards[i]:
            c = cot[i] if boards[i] else 0.0
            a11 += weights[i]
            a12 += weights[i] * c
            a22 += weights[i] * c * c
    with_boards = not math.isnan(baseboard_m) and a12 != 0.0
    det = a11 * a22 - a12 * a12
    total = chi2 = 0.0
    for i in range(len(cot)):
        if not (corners[i] or boards[i]):
            continue
        if with_boards:
            c = cot[i] if boards[i] else 0.0
            gain = weights[i] * (a22 - a12 * c) / det
        else:
            gain = weights[i] / a11
        row_z = baseboard_m if boards[i] else corner_z[i]
        line_std = abs(height_m - row_z) * cot_std[i]
        variance = line_std * line_std + model_std_m * model_std_m
        total += gain * gain * variance
        residual = wall_y[i] + (height_m - row_z) * cot[i] - camera_y_m
        chi2 += residual * residual / variance
    return total, chi2


@_kernel
def solve_height(cot, wall_y, corner_z, corner_index, corners, weights):
    """Camera height solved freely (with y) from the corner rows: (z_m, z_std_m), nan if degenerate.

    A corner row y_c - cot z_c = y_w - cot z_w is linear in (y_c, z_c); needs two corners
    (``corner_index``) and rays that are not nearly parallel (condition number below ~1e8).
    """
    a11 = a12 = a22 = r1 = r2 = 0.0
    first, distinct = -1, False
    for i in range(len(cot)):
        if not corners[i]:
            continue
        if first < 0:
            first = corner_index[i]
        elif corner_index[i] != first:
            distinct = True
        w, c = weights[i], cot[i]
        rhs = wall_y[i] - c * corner_z[i]
        a11 += w
        a12 -= w * c
        a22 += w * c * c
        r1 += w * rhs
        r2 -= w * c * rhs
    det = a11 * a22 - a12 * a12
    trace = a11 + a22
    if not distinct or det <= 1e-8 * trace * trace:
        return math.nan, math.nan
    return (a11 * r2 - a12 * r1) / det, math.sqrt(a11 / det)


@_kernel
def crossed_by_floor_lines(lines, index, lower, transverse, to_corridor, end_error_px):
    """Which lower candidates a transverse floor segment crosses in the image, shape (M,) bool.

    Parameters
    ----------
    lines : ndarray, shape (N, 4)
        All segments' undistorted end points, pixels.
    index : ndarray, shape (M,) int
        The candidates' rows in ``lines``; ``lower`` (M,) bool: those below the horizon.
    transverse : ndarray, shape (K, 4)
        Segments running across the corridor, pixels; only those wholly below the horizon are
        floor lines (floor seams, a door's threshold).
    to_corridor : ndarray, shape (2, 3)
        The y and z rows of R K^-1.
    end_error_px : float
        Pixel error of a segment's end: a crossing counts only when both ends of the transverse
        segment lie farther than this on either side of the candidate's line, at a point farther
        than this inside the candidate's ends.

    Notes
    -----
    The floor inside the corridor images to one side of a wall's foot line (and of the baseboard
    top above it), so a floor line cannot cross either where that wall stands, and the wall stands
    wherever its foot line is seen. A line crossed by a floor line is a floor line itself.
    """
    out = np.zeros(len(index), dtype=np.bool_)
    below = np.zeros(transverse.shape[0], dtype=np.bool_)
    for t in range(transverse.shape[0]):
        below[t] = True
        for e in range(2):
            x, y = transverse[t, 2 * e], transverse[t, 2 * e + 1]
            below[t] = below[t] and x * to_corridor[1, 0] + y * to_corridor[1, 1] + to_corridor[1, 2] < 0
    for k in range(len(index)):
        if not lower[k]:
            continue
        qx, qy = lines[index[k], 0], lines[index[k], 1]
        dx, dy = lines[index[k], 2] - qx, lines[index[k], 3] - qy
        length = math.sqrt(dx * dx + dy * dy)
        if not length > 2 * end_error_px:
            continue
        ux, uy = dx / length, dy / length
        for t in range(transverse.shape[0]):
            if not below[t]:
                continue
            # signed distances of the transverse ends from the candidate's line, and where along it
            # the transverse segment crosses
            d1 = (transverse[t, 0] - qx) * -uy + (transverse[t, 1] - qy) * ux
            d2 = (transverse[t, 2] - qx) * -uy + (transverse[t, 3] - qy) * ux
            if not (d1 * d2 < 0 and min(abs(d1), abs(d2)) > end_error_px):
                continue
            a1 = (transverse[t, 0] - qx) * ux + (transverse[t, 1] - qy) * uy
            a2 = (transverse[t, 2] - qx) * ux + (transverse[t, 3] - qy) * uy
            along = a1 + (a2 - a1) * d1 / (d1 - d2)
            if end_error_px < along < length - end_error_px:
                out[k] = True
                break
    return out


@_kernel
def inner_floor_rows(wall_y, corner_z, cot, cot_std, corners, height_m, model_std_m, gate_sigmas):
    """Floor-corner members (``corners`` (M,) bool, lower rows) inside the outermost one of their wall, shape (M,) bool.

    Each floor row's own camera y is y_w + h cot, with std hypot(h cot_std, ``model_std_m``); the
    row putting the camera farthest from its wall is the outermost; a row nearer that wall by more
    than ``gate_sigmas`` times the two rows' combined std is inside it (a floor seam).
    """
    n = len(cot)
    inner = np.zeros(n, dtype=np.bool_)
    for side in (1.0, -1.0):
        outer, count = -1, 0
        for i in range(n):
            if corners[i] and corner_z[i] == 0.0 and wall_y[i] * side > 0:
                count += 1
                if outer < 0 or side * (wall_y[i] + height_m * cot[i]) < side * (wall_y[outer] + height_m * cot[outer]):
                    outer = i
        if count < 2:
            continue
        outer_std = math.hypot(height_m * cot_std[outer], model_std_m)
        for i in range(n):
            if corners[i] and corner_z[i] == 0.0 and wall_y[i] * side > 0:
                toward = side * (wall_y[i] + height_m * cot[i] - (wall_y[outer] + height_m * cot[outer]))
                inner[i] = toward > gate_sigmas * math.hypot(math.hypot(height_m * cot_std[i], model_std_m), outer_std)
    return inner


@_kernel
def propagate_vp_cov(measured, step_px, vp_cov):
    """Covariance (2, 2) of [yaw, lateral] from the VP's (``vp_cov`` (2, 2), px^2), J C J^T.

    ``measured`` (5, 2): :func:`lateral_at_vps` at the VP and at the VP moved by +-``step_px`` in u,
    then in v; J is their central differences. Made exactly symmetric (rounding leaves the
    off-diagonal entries a bit apart).
    """
    jacobian = np.empty((2, 2))
    for r in range(2):
        for c in range(2):
            jacobian[r, c] = (measured[1 + 2 * c, r] - measured[2 + 2 * c, r]) / (2 * step_px)
    half = np.empty((2, 2))
    for r in range(2):
        for c in range(2):
            half[r, c] = jacobian[r, 0] * vp_cov[0, c] + jacobian[r, 1] * vp_cov[1, c]
    cov = np.empty((2, 2))
    for r in range(2):
        for c in range(2):
            cov[r, c] = half[r, 0] * jacobian[c, 0] + half[r, 1] * jacobian[c, 1]
    out = np.empty((2, 2))
    for r in range(2):
        for c in range(2):
            out[r, c] = (cov[r, c] + cov[c, r]) / 2
    return out

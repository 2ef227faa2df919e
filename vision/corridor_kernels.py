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

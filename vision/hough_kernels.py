"""Compiled kernels of the segmented Hough transform (:func:`vision.hough.detect_segments`).

:func:`segment_kernel` runs steps 2-5 of the method described in :mod:`vision.hough` on one
image's edge pixels: bucket the pixels by tile and angle bin, vote and take each tile's peaks with
their supporting pixels, merge pieces across tiles, extend the ends and fit the final lines. This
module only runs it without Python overhead; the parameters and their effect are in
``docs/vision-lines.md``.

:func:`_tile_segments` (about 160 lines) and :func:`_merge_segments` (about 125) stay long on
purpose: their inner loops share a dozen per-tile and per-segment arrays, and helpers split out of
them would take those arrays as arguments on every call, per peak or per segment pair; an array
argument costs a reference-count update per call, which made a helper-per-step version of the
renderer's kernel spend most of its time in them (``drivers/sim/render_kernel.py``). Not
re-measured here: the two loops were moved unchanged.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit_cached

# numpy's floating-point error model: no zero-divisor test before each division (the divisors here
# are tile sizes, bin counts and pixel counts, positive for any non-empty image); 2-4 % of the time on renders
# and photographs, the same results
_kernel = njit_cached(error_model="numpy")


@_kernel
def _tls_from_sums(n, sx, sy, sxx, sxy, syy):
    """Centroid, direction angle and mean squared orthogonal residual of a point set's sums."""
    mx = sx / n
    my = sy / n
    cxx = sxx / n - mx * mx
    cxy = sxy / n - mx * my
    cyy = syy / n - my * my
    angle = 0.5 * math.atan2(2.0 * cxy, cxx - cyy)
    half_trace = 0.5 * (cxx + cyy)
    spread = math.sqrt(0.25 * (cxx - cyy) ** 2 + cxy * cxy)
    return mx, my, angle, max(0.0, half_trace - spread)


@_kernel
def _folded_angle(a):
    """Angle difference folded to [-pi/2, pi/2) (line directions are defined modulo pi)."""
    return (a + 0.5 * math.pi) % math.pi - 0.5 * math.pi


@_kernel
def _sort_peaks_by_votes(votes, rho, theta, count):
    """Sort the first ``count`` peaks by votes, strongest first, in place (few per tile: an
    insertion sort beats allocating for argsort)."""
    for i in range(1, count):
        v, r, t = votes[i], rho[i], theta[i]
        j = i - 1
        while j >= 0 and votes[j] < v:
            votes[j + 1], rho[j + 1], theta[j + 1] = votes[j], rho[j], theta[j]
            j -= 1
        votes[j + 1], rho[j + 1], theta[j + 1] = v, r, t


@_kernel
def _insertion_sort(keys, values, count):
    """Sort the first ``count`` keys ascending, carrying values along, in place."""
    for i in range(1, count):
        key, value = keys[i], values[i]
        j = i - 1
        while j >= 0 and keys[j] > key:
            keys[j + 1], values[j + 1] = keys[j], values[j]
            j -= 1
        keys[j + 1], values[j + 1] = key, value


@_kernel
def _fit_tile_segment(chosen, n_chosen, xs, ys, unit_gradient, fit_band_px, seg_pixels, store_at,
                      sums_out, grad_out):
    """TLS fit to the chosen pixels, then keep those within the band; returns how many.

    The kept pixel indices go to ``seg_pixels[store_at:]``, their coordinate sums (n, sx, sy, sxx,
    sxy, syy) to ``sums_out`` and the sum of their unit gradient vectors to ``grad_out``.
    """
    sx = 0.0
    sy = 0.0
    sxx = 0.0
    sxy = 0.0
    syy = 0.0
    for k in range(np.uint64(n_chosen)):
        p = chosen[k]
        sx += xs[p]
        sy += ys[p]
        sxx += xs[p] * xs[p]
        sxy += xs[p] * ys[p]
        syy += ys[p] * ys[p]
    mx, my, angle, _ = _tls_from_sums(float(n_chosen), sx, sy, sxx, sxy, syy)
    nx = -math.sin(angle)
    ny = math.cos(angle)
    count = 0
    sums_out[:] = 0.0
    grad_out[:] = 0.0
    for k in range(np.uint64(n_chosen)):
        p = chosen[k]
        if abs((xs[p] - mx) * nx + (ys[p] - my) * ny) > fit_band_px:
            continue
        seg_pixels[np.uint64(store_at + count)] = p
        count += 1
        sums_out[1] += xs[p]
        sums_out[2] += ys[p]
        sums_out[3] += xs[p] * xs[p]
        sums_out[4] += xs[p] * ys[p]
        sums_out[5] += ys[p] * ys[p]
        grad_out[0] += unit_gradient[p, 0]
        grad_out[1] += unit_gradient[p, 1]
    sums_out[0] = count
    return count


@_kernel
def segment_kernel(cols, rows, xs, ys, directions, unit_gradient, width, height, tile_px, rho_lut,
                   n_theta, window, peak_votes, orientation_tol, fit_band_px, merge_angle,
                   merge_gap_px, merge_rms_px, merge_max_px, min_length_px):
    """Steps 2-5 of :mod:`vision.hough` on one image's edge pixels.

    The pixel arrays are the fields of :class:`vision.edges.EdgePixels` (``unit_gradient`` (K, 2):
    the orientation and polarity tests; ``directions``: the angle bins). Returns end points (N, 4),
    support (N,) and RMS residual (N,) of the final lines.
    """
    n_tx = (width + tile_px - 1) // tile_px
    n_ty = (height + tile_px - 1) // tile_px
    n_tiles = n_tx * n_ty
    tolerance_bins = min(int(orientation_tol / (math.pi / n_theta)) + 1, (n_theta - 1) // 2)
    # orientation agreement as |sin(angle difference)|: no angle folding in the inner loops
    sin_tol = math.sin(min(orientation_tol, 0.5 * math.pi))
    theta_bin, order, key_start = _bucket_pixels(cols, rows, directions, tile_px, n_tx, n_tiles,
                                                 n_theta)
    removed = np.zeros(cols.size, np.bool_)
    seg_pixels, seg_first, seg_count, seg_tile, sums, grad_sum, tile_seg_start = _tile_segments(
        cols, rows, xs, ys, unit_gradient, theta_bin, order, key_start, removed, n_tx, n_tiles,
        tile_px, rho_lut, n_theta, window, tolerance_bins, peak_votes, sin_tol, fit_band_px)
    parent, group_sums, next_in_group = _merge_segments(
        xs, ys, seg_pixels, seg_first, seg_count, seg_tile, sums, grad_sum, tile_seg_start, n_tx,
        n_ty, merge_angle, merge_gap_px, merge_rms_px, merge_max_px)
    return _final_lines(xs, ys, unit_gradient, removed, order, key_start, seg_pixels,
                        seg_first, seg_count, grad_sum, parent, group_sums, next_in_group, n_tx,
                        n_ty, tile_px, n_theta, tolerance_bins, fit_band_px, sin_tol,
                        min_length_px)


@_kernel
def _bucket_pixels(cols, rows, directions, tile_px, n_tx, n_tiles, n_theta):
    """Normal-angle bin of each pixel, and the pixels sorted by (tile, angle bin)."""
    n_pixels = cols.size
    bin_rad = math.pi / n_theta
    # Per pixel: normal angle in [0, pi) and its bin; bucket the pixels by (tile, angle bin) with
    # a counting sort, so that a tile's pixels are order[tile_start[tile]:tile_start[tile + 1]]
    # and those of one angle bin b in it order[key_start[tile * n_theta + b]:...+1].
    theta_bin = np.empty(n_pixels, np.int64)
    key_of = np.empty(n_pixels, np.int64)
    key_start = np.zeros(n_tiles * n_theta + 1, np.int64)
    # tile row / column of an image row / column from a table: numba's floor division by a
    # run-time divisor is an idiv plus sign fix-ups, per pixel twice
    tile_of = np.arange(max(n_tx, n_tiles // n_tx) * tile_px) // tile_px
    # unsigned pixel and key indices, as in _tile_segments: no negative-index wrap-around
    for p in range(np.uint64(n_pixels)):
        a = directions[p]
        if a < 0.0:
            a += math.pi
        if a >= math.pi:
            a -= math.pi
        b = int(a / bin_rad + 0.5)
        theta_bin[p] = 0 if b >= n_theta else b
        key_of[p] = (tile_of[np.uint64(rows[p])] * n_tx + tile_of[np.uint64(cols[p])]) * n_theta + theta_bin[p]
        key_start[np.uint64(key_of[p] + 1)] += 1
    running = 0
    for key in range(n_tiles * n_theta):   # the running total in a register: a sum re-read from
        running += key_start[key + 1]      # memory waits for the store each step (15 of 20 us per
        key_start[key + 1] = running       # frame on an empty 640x480 image, 19200 keys)
    order = np.empty(n_pixels, np.uint64)
    fill = np.empty(n_tiles * n_theta, np.int64)
    for key in range(n_tiles * n_theta):  # a loop: numba copies a slice element by element
        fill[key] = key_start[key]        # through its generic iterator, 10x slower
    for p in range(np.uint64(n_pixels)):
        key = np.uint64(key_of[p])
        order[np.uint64(fill[key])] = p
        fill[key] += 1
    return theta_bin, order, key_start


@_kernel
def _tile_segments(cols, rows, xs, ys, unit_gradient, theta_bin, order, key_start, removed,
                   n_tx, n_tiles, tile_px, rho_lut, n_theta, window, tolerance_bins, peak_votes,
                   sin_tol, fit_band_px):
    """Segments of each tile (step 3); the pixels they take are marked in ``removed``.

    Returns the supporting pixel lists (``seg_pixels[seg_first[s]:][:seg_count[s]]``), each
    segment's tile, coordinate sums (n, sx, sy, sxx, sxy, syy) and summed unit gradient (its
    polarity), and ``tile_seg_start`` (segments of tile t: tile_seg_start[t]:tile_seg_start[t + 1]).
    """
    n_pixels = cols.size
    bin_rad = math.pi / n_theta
    tile_start = key_start[::n_theta]
    n_rho = int(rho_lut.max()) + 1
    acc = np.zeros((n_rho, n_theta), np.int32)
    # Pixel lists (order, candidates, seg_pixels) are unsigned, and the loops over pixels run over
    # unsigned ranges and index flat views with unsigned offsets: numba then emits no negative-index
    # wrap-around per access (in the voting loops a tenth of the kernel's time, measured on renders
    # and photographs; in the candidate, fit, merge and extension loops another 5 % on renders, 8 %
    # on photographs).
    acc_flat = acc.reshape(-1)
    lut_flat = rho_lut.reshape(-1)
    theta_stride = np.uint64(n_theta)
    candidates = np.empty(n_pixels, np.uint64)
    chosen = np.empty(n_pixels, np.uint64)

    # Tile segments: supporting pixel lists in one buffer, plus sums for the merge step.
    max_segments = n_pixels // 2 + 1
    seg_pixels = np.empty(n_pixels, np.uint64)
    seg_first = np.empty(max_segments, np.int64)
    seg_count = np.empty(max_segments, np.int64)
    seg_tile = np.empty(max_segments, np.int64)
    sums = np.empty((max_segments, 6), np.float64)      # n, sx, sy, sxx, sxy, syy
    grad_sum = np.empty((max_segments, 2), np.float64)  # sum of unit gradient vectors (polarity)
    n_segments = 0
    n_stored = 0
    max_peaks = n_rho * n_theta
    peak_rho = np.empty(max_peaks, np.int64)
    peak_theta_bin = np.empty(max_peaks, np.int64)
    peak_votes_of = np.empty(max_peaks, np.int64)
    hot_rho = np.empty(max_peaks, np.int64)
    hot_theta = np.empty(max_peaks, np.int64)
    # wrapped_bin[b + window + dt] = (b + dt) mod n_theta: the voting window without a modulo
    wrapped_bin = np.empty(n_theta + 2 * window, np.uint64)
    for j in range(n_theta + 2 * window):
        wrapped_bin[j] = (j - window + n_theta) % n_theta
    # each angle bin's normal (cos, sin), computed once rather than per peak
    bin_cos = np.empty(n_theta, np.float64)
    bin_sin = np.empty(n_theta, np.float64)
    for t in range(n_theta):
        bin_cos[t] = math.cos(t * bin_rad)
        bin_sin[t] = math.sin(t * bin_rad)
    # near_bin[b + tolerance_bins + db] = (b + db) mod n_theta: a peak's bins without a modulo
    near_bin = np.empty(n_theta + 2 * tolerance_bins, np.int64)
    for j in range(n_theta + 2 * tolerance_bins):
        near_bin[j] = (j - tolerance_bins + n_theta) % n_theta
    tile_seg_start = np.zeros(n_tiles + 1, np.int64)
    # free pixels per (tile, angle bin): a peak whose bins hold fewer than peak_votes free pixels
    # cannot have that many candidates (a quarter of the peaks on renders, mostly the neighbours
    # of a line just taken), so it is passed over without looking at its pixels
    free_in_key = np.empty(n_tiles * n_theta, np.int64)
    for key in range(n_tiles * n_theta):  # a loop, not an expression on slices (see _bucket_pixels)
        free_in_key[key] = key_start[key + 1] - key_start[key]

    for tile in range(n_tiles):
        tile_seg_start[tile] = n_segments
        first = tile_start[tile]
        last = tile_start[tile + 1]
        if last - first < peak_votes:
            continue
        origin_x = (tile % n_tx) * tile_px
        origin_y = (tile // n_tx) * tile_px
        n_hot = 0
        for k in range(np.uint64(first), np.uint64(last)):
            p = order[k]
            lut_row = np.uint64(((rows[p] - origin_y) * tile_px + cols[p] - origin_x) * n_theta)
            for j in range(np.uint64(theta_bin[p]), np.uint64(theta_bin[p] + 2 * window + 1)):
                t = wrapped_bin[j]
                r = np.uint64(lut_flat[lut_row + t])
                cell = r * theta_stride + t
                acc_flat[cell] += 1
                if acc_flat[cell] == peak_votes:  # remember each cell once, when it reaches the threshold
                    hot_rho[n_hot] = r
                    hot_theta[n_hot] = t
                    n_hot += 1
        # Peaks: local maxima of the accumulator above the threshold, strongest first. Votes of
        # pixels taken by an earlier, stronger line are not subtracted; instead each peak's
        # support is recounted over the pixels still free, which costs one pass per peak.
        n_peaks = 0
        for h in range(n_hot):
            r = hot_rho[h]
            t = hot_theta[h]
            votes = acc[r, t]
            is_max = True
            for dr in range(-1, 2):
                for dt in range(-1, 2):
                    rr = r + dr
                    tt = t + dt
                    if (dr == 0 and dt == 0) or rr < 0 or rr >= n_rho or tt < 0 or tt >= n_theta:
                        continue
                    other = acc[rr, tt]
                    # ties: only the first cell in scan order is a maximum
                    if other > votes or (other == votes and (dr < 0 or (dr == 0 and dt < 0))):
                        is_max = False
            if is_max:
                peak_rho[n_peaks] = r
                peak_theta_bin[n_peaks] = t
                peak_votes_of[n_peaks] = votes
                n_peaks += 1
        for k in range(np.uint64(first), np.uint64(last)):
            p = order[k]
            lut_row = np.uint64(((rows[p] - origin_y) * tile_px + cols[p] - origin_x) * n_theta)
            for j in range(np.uint64(theta_bin[p]), np.uint64(theta_bin[p] + 2 * window + 1)):
                t = wrapped_bin[j]
                # leave the accumulator zero for the next tile
                acc_flat[np.uint64(lut_flat[lut_row + t]) * theta_stride + t] = 0
        _sort_peaks_by_votes(peak_votes_of, peak_rho, peak_theta_bin, n_peaks)
        for q in range(n_peaks):
            best_r = peak_rho[q]
            best_t = peak_theta_bin[q]
            peak_cos = bin_cos[best_t]
            peak_sin = bin_sin[best_t]
            # Free pixels in the +-1 bin band whose gradient agrees with the peak (only the angle
            # bins near the peak's are looked at), by polarity (the two sides of a thin stripe
            # are two lines, not one).
            n_free = 0
            for db in range(-tolerance_bins, tolerance_bins + 1):
                n_free += free_in_key[tile * n_theta + near_bin[best_t + tolerance_bins + db]]
            if n_free < peak_votes:
                continue
            n_candidates = 0
            unsigned_t = np.uint64(best_t)
            for db in range(-tolerance_bins, tolerance_bins + 1):
                key = tile * n_theta + near_bin[best_t + tolerance_bins + db]
                # branch-free (written always, counted when it passes): the tests' outcomes
                # vary from pixel to pixel, and mispredicted branches cost more than the work
                for k in range(np.uint64(key_start[key]), np.uint64(key_start[key + 1])):
                    p = order[k]
                    local = np.uint64((rows[p] - origin_y) * tile_px + cols[p] - origin_x)
                    near = abs(int(lut_flat[local * theta_stride + unsigned_t]) - best_r) <= 1
                    agrees = abs(unit_gradient[p, 0] * peak_sin - unit_gradient[p, 1] * peak_cos) <= sin_tol
                    candidates[n_candidates] = p
                    n_candidates += (not removed[p]) & near & agrees
            if n_candidates < peak_votes:
                continue
            for polarity in (1.0, -1.0):
                n_chosen = 0
                for k in range(np.uint64(n_candidates)):
                    p = candidates[k]
                    chosen[n_chosen] = p
                    n_chosen += (unit_gradient[p, 0] * peak_cos + unit_gradient[p, 1] * peak_sin) * polarity > 0.0
                if n_chosen < peak_votes:
                    continue
                count = _fit_tile_segment(chosen, n_chosen, xs, ys, unit_gradient, fit_band_px,
                                          seg_pixels, n_stored, sums[n_segments],
                                          grad_sum[n_segments])
                if count < peak_votes:
                    continue
                for k in range(np.uint64(n_stored), np.uint64(n_stored + count)):
                    removed[seg_pixels[k]] = True
                    free_in_key[tile * n_theta + theta_bin[seg_pixels[k]]] -= 1
                seg_first[n_segments] = n_stored
                seg_count[n_segments] = count
                seg_tile[n_segments] = tile
                n_stored += count
                n_segments += 1
    tile_seg_start[n_tiles] = n_segments
    return (seg_pixels, seg_first[:n_segments], seg_count[:n_segments], seg_tile[:n_segments],
            sums[:n_segments], grad_sum[:n_segments], tile_seg_start)


@_kernel
def _merge_segments(xs, ys, seg_pixels, seg_first, seg_count, seg_tile, sums, grad_sum,
                    tile_seg_start, n_tx, n_ty, merge_angle, merge_gap_px, merge_rms_px,
                    merge_max_px):
    """Union of tile segments that fit one line (step 4).

    Returns ``parent`` (a segment is a group's root when parent[s] == s), each root's summed
    coordinates, and ``next_in_group``, the linked list of each group's segments from its root.
    """
    n_segments = seg_first.size
    # Per tile segment: centroid, direction and extent along it, for the merge candidates.
    centre = np.empty((n_segments, 2), np.float64)
    seg_angle = np.empty(n_segments, np.float64)
    seg_direction = np.empty((n_segments, 2), np.float64)  # (cos, sin) of seg_angle
    extent = np.empty((n_segments, 2), np.float64)
    for s in range(n_segments):
        mx, my, angle, _ = _tls_from_sums(sums[s, 0], sums[s, 1], sums[s, 2], sums[s, 3],
                                          sums[s, 4], sums[s, 5])
        centre[s, 0] = mx
        centre[s, 1] = my
        seg_angle[s] = angle
        ux = math.cos(angle)
        uy = math.sin(angle)
        seg_direction[s, 0] = ux
        seg_direction[s, 1] = uy
        lo = 1e300
        hi = -1e300
        for k in range(np.uint64(seg_first[s]), np.uint64(seg_first[s] + seg_count[s])):
            p = seg_pixels[k]
            along = (xs[p] - mx) * ux + (ys[p] - my) * uy
            lo = min(lo, along)
            hi = max(hi, along)
        extent[s, 0] = lo
        extent[s, 1] = hi

    # Merge candidates: the same tile or the next tiles to the right and below.
    max_pairs = n_segments * 64 + 1
    pair_a = np.empty(max_pairs, np.int64)
    pair_b = np.empty(max_pairs, np.int64)
    pair_cost = np.empty(max_pairs, np.float64)
    n_pairs = 0
    neighbour_dx = (0, 1, -1, 0, 1)
    neighbour_dy = (0, 0, 1, 1, 1)
    for s in range(n_segments):
        tx = seg_tile[s] % n_tx
        ty = seg_tile[s] // n_tx
        ux = seg_direction[s, 0]
        uy = seg_direction[s, 1]
        for j in range(5):
            ntx = tx + neighbour_dx[j]
            nty = ty + neighbour_dy[j]
            if ntx < 0 or ntx >= n_tx or nty >= n_ty:
                continue
            other_tile = nty * n_tx + ntx
            for o in range(tile_seg_start[other_tile], tile_seg_start[other_tile + 1]):
                if j == 0 and o <= s:
                    continue
                if n_pairs >= max_pairs:
                    break
                if grad_sum[s, 0] * grad_sum[o, 0] + grad_sum[s, 1] * grad_sum[o, 1] <= 0.0:
                    continue  # opposite polarity: two sides of a stripe, not one edge
                difference = abs(_folded_angle(seg_angle[o] - seg_angle[s]))
                if difference > merge_angle:
                    continue
                # The other segment's ends, in this segment's line frame.
                uox = seg_direction[o, 0]
                uoy = seg_direction[o, 1]
                lo = 1e300
                hi = -1e300
                far = 0.0
                for e in range(2):
                    ex = centre[o, 0] + extent[o, e] * uox
                    ey = centre[o, 1] + extent[o, e] * uoy
                    along = (ex - centre[s, 0]) * ux + (ey - centre[s, 1]) * uy
                    across = -(ex - centre[s, 0]) * uy + (ey - centre[s, 1]) * ux
                    lo = min(lo, along)
                    hi = max(hi, along)
                    far = max(far, abs(across))
                if far > merge_max_px + merge_angle * (hi - lo):
                    continue
                gap = max(lo - extent[s, 1], extent[s, 0] - hi)
                if gap > merge_gap_px:
                    continue
                pair_a[n_pairs] = s
                pair_b[n_pairs] = o
                pair_cost[n_pairs] = difference
                n_pairs += 1

    # Greedy union, best-aligned pairs first; accept only when the union fits one line.
    parent = np.arange(n_segments)
    group_sums = sums[:n_segments].copy()
    next_in_group = np.full(n_segments, -1, np.int64)
    group_tail = np.arange(n_segments)
    merged = np.empty(6, np.float64)  # one buffer: an array expression would allocate per pair
    for q in np.argsort(pair_cost[:n_pairs]):
        a = pair_a[q]
        while parent[a] != a:
            a = parent[a]
        b = pair_b[q]
        while parent[b] != b:
            b = parent[b]
        if a == b:
            continue
        for i in range(6):
            merged[i] = group_sums[a, i] + group_sums[b, i]
        mx, my, angle, mean_sq = _tls_from_sums(merged[0], merged[1], merged[2], merged[3],
                                                merged[4], merged[5])
        if mean_sq > merge_rms_px * merge_rms_px:
            continue
        nx = -math.sin(angle)
        ny = math.cos(angle)
        worst = 0.0
        for root in (a, b):
            s = root
            while s >= 0 and worst <= merge_max_px:
                for k in range(np.uint64(seg_first[s]), np.uint64(seg_first[s] + seg_count[s])):
                    p = seg_pixels[k]
                    worst = max(worst, abs((xs[p] - mx) * nx + (ys[p] - my) * ny))
                s = next_in_group[s]
        if worst > merge_max_px:
            continue
        parent[b] = a
        group_sums[a, :] = merged
        next_in_group[group_tail[a]] = b
        group_tail[a] = group_tail[b]
    return parent, group_sums, next_in_group


@_kernel
def _final_lines(xs, ys, unit_gradient, removed, order, key_start, seg_pixels, seg_first,
                 seg_count, grad_sum, parent, group_sums, next_in_group, n_tx, n_ty, tile_px,
                 n_theta, tolerance_bins, fit_band_px, sin_tol, min_length_px):
    """End extension, final TLS fit and end points of every group (step 5)."""
    n_pixels = xs.size
    n_segments = seg_first.size
    # Extend each end over free pixels that continue it (a line's last piece in a
    # tile it only clips has too few pixels for a peak there), then the TLS fit over all
    # supporting pixels, ends from the extreme pixels.
    endpoints = np.empty((n_segments, 4), np.float64)
    support = np.empty(n_segments, np.int32)
    residual = np.empty(n_segments, np.float64)
    extension_index = np.empty(n_pixels, np.uint64)
    extension_along = np.empty(n_pixels, np.float64)
    n_lines = 0
    g = np.empty(6, np.float64)  # the group's sums, extended; one buffer for all groups
    for root in range(n_segments):
        if parent[root] != root:
            continue
        g[:] = group_sums[root]
        mx, my, angle, _ = _tls_from_sums(g[0], g[1], g[2], g[3], g[4], g[5])
        ux = math.cos(angle)
        uy = math.sin(angle)
        lo = 1e300
        hi = -1e300
        polarity_x = 0.0
        polarity_y = 0.0
        s = root
        while s >= 0:
            polarity_x += grad_sum[s, 0]
            polarity_y += grad_sum[s, 1]
            for k in range(np.uint64(seg_first[s]), np.uint64(seg_first[s] + seg_count[s])):
                p = seg_pixels[k]
                along = (xs[p] - mx) * ux + (ys[p] - my) * uy
                lo = min(lo, along)
                hi = max(hi, along)
            s = next_in_group[s]
        for side in (-1.0, 1.0):
            end = _extend_end(mx, my, ux, uy, hi if side > 0 else lo, side, polarity_x, polarity_y,
                              xs, ys, unit_gradient, removed, order, key_start, n_theta,
                              tolerance_bins, n_tx, n_ty, tile_px, fit_band_px, sin_tol,
                              extension_index,
                              extension_along, g)
            if side > 0:
                hi = end
            else:
                lo = end
        if hi - lo < min_length_px:
            continue
        # the ends found along the first fit, moved onto the final one
        fx, fy, angle, mean_sq = _tls_from_sums(g[0], g[1], g[2], g[3], g[4], g[5])
        vx = math.cos(angle)
        vy = math.sin(angle)
        for e, along in enumerate((lo, hi)):
            px = mx + along * ux - fx
            py = my + along * uy - fy
            t = px * vx + py * vy
            endpoints[n_lines, 2 * e] = fx + t * vx
            endpoints[n_lines, 2 * e + 1] = fy + t * vy
        support[n_lines] = int(g[0])
        residual[n_lines] = math.sqrt(mean_sq)
        n_lines += 1
    return endpoints[:n_lines].copy(), support[:n_lines].copy(), residual[:n_lines].copy()


@_kernel
def _extend_end(mx, my, ux, uy, end_along, side, polarity_x, polarity_y, xs, ys, unit_gradient,
                removed, order, key_start, n_theta, tolerance_bins, n_tx, n_ty,
                tile_px, band_px, sin_tol, index_buffer, along_buffer, sums):
    """Continue a line's end over the free edge pixels just beyond it.

    Looks at the free pixels of the tiles around the end that lie within ``band_px`` of the
    line, agree with its direction and polarity and are at most one tile beyond the end; walks out
    from the end while the next such pixel is within 3 px. The pixels taken are marked removed and
    added to ``sums`` (n, sx, sy, sxx, sxy, syy). Returns the new end, as a position along the line.
    """
    max_step_px = 3.0
    end_x = mx + end_along * ux
    end_y = my + end_along * uy
    reach_x = end_x + side * ux * tile_px
    reach_y = end_y + side * uy * tile_px
    # only the tiles that the stretch from the end to one tile beyond it overlaps
    tile_x0 = max(0, int(max(0.0, min(end_x, reach_x) - band_px)) // tile_px)
    tile_x1 = min(n_tx - 1, int(max(0.0, max(end_x, reach_x) + band_px)) // tile_px)
    tile_y0 = max(0, int(max(0.0, min(end_y, reach_y) - band_px)) // tile_px)
    tile_y1 = min(n_ty - 1, int(max(0.0, max(end_y, reach_y) + band_px)) // tile_px)
    line_normal = math.atan2(ux, -uy) % math.pi
    line_bin = int(line_normal / (math.pi / n_theta) + 0.5) % n_theta
    n_found = 0
    for ty in range(tile_y0, tile_y1 + 1):
        for tx in range(tile_x0, tile_x1 + 1):
            tile = ty * n_tx + tx
            for db in range(-tolerance_bins, tolerance_bins + 1):
                b = line_bin + db  # |db| < n_theta / 2: one wrap at most, no modulo
                key = tile * n_theta + (b + n_theta if b < 0 else b - n_theta if b >= n_theta else b)
                for k in range(np.uint64(key_start[key]), np.uint64(key_start[key + 1])):
                    p = order[k]
                    if removed[p]:
                        continue
                    # the rest branch-free (written always, counted when it passes): beyond the
                    # end by at most a tile, within the band, the gradient across the line (sin
                    # of its angle to the normal small) and of the line's polarity
                    beyond = ((xs[p] - mx) * ux + (ys[p] - my) * uy - end_along) * side
                    passes = ((beyond > 0.0) & (beyond <= tile_px)
                              & (abs(-(xs[p] - mx) * uy + (ys[p] - my) * ux) <= band_px)
                              & (abs(unit_gradient[p, 0] * ux + unit_gradient[p, 1] * uy) <= sin_tol)
                              & (unit_gradient[p, 0] * polarity_x + unit_gradient[p, 1] * polarity_y > 0.0))
                    index_buffer[n_found] = p
                    along_buffer[n_found] = beyond
                    n_found += passes
    _insertion_sort(along_buffer, index_buffer, n_found)
    reached = 0.0
    for k in range(n_found):
        if along_buffer[k] - reached > max_step_px:
            break
        reached = along_buffer[k]
        p = index_buffer[k]
        removed[p] = True
        sums[0] += 1.0
        sums[1] += xs[p]
        sums[2] += ys[p]
        sums[3] += xs[p] * xs[p]
        sums[4] += xs[p] * ys[p]
        sums[5] += ys[p] * ys[p]
    return end_along + side * reached

"""Edge pixels with sub-pixel positions and gradient directions, the input of the segmented Hough.

OpenCV's 3x3 Sobel gives the gradients. One compiled kernel then does OpenCV's Canny on them (the
same non-maximum suppression and hysteresis rules, so the same edge map, bit for bit: checked
against ``cv2.Canny`` in tests/vision/test_hough.py) and moves each edge pixel to the peak of the
gradient magnitude across the edge (a parabola through three samples, horizontally or vertically
as the gradient is more horizontal or vertical, as Devernay's sub-pixel Canny does), which is what
lets the line fits reach tenths of a pixel. One pass instead of ``cv2.Canny`` and a scan of its
edge map: on the 640x480 renders 0.50 instead of 0.62 ms per frame in the benchmark's loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .jit import njit_cached


@dataclass(frozen=True)
class EdgePixels:
    """Edge pixels of one image, in scan order.

    Attributes
    ----------
    col_px, row_px : ndarray, shape (K,), int32
        Integer pixel position (column, row).
    x_px, y_px : ndarray, shape (K,), float64
        Sub-pixel position in input-image pixels (pixel (0, 0) is the centre of the top-left pixel).
    direction_rad : ndarray, shape (K,), float64
        Gradient direction atan2(gy, gx) in (-pi, pi]: the edge normal, pointing from dark to bright.
    unit_gradient : ndarray, shape (K, 2), float64
        The gradient divided by its length, (cos, sin) of the exact gradient direction (which
        ``direction_rad`` approximates to 1e-5 rad); the Hough's orientation and polarity tests use
        it (two divisions here instead of a cos and a sin per pixel there).
    """

    col_px: np.ndarray
    row_px: np.ndarray
    x_px: np.ndarray
    y_px: np.ndarray
    direction_rad: np.ndarray
    unit_gradient: np.ndarray

    def __len__(self) -> int:
        return int(self.col_px.size)


def detect_edges(grey: np.ndarray, low_threshold: float, high_threshold: float) -> EdgePixels:
    """Canny edges with sub-pixel positions and gradient directions.

    Parameters
    ----------
    grey : ndarray, shape (H, W), uint8
        Grey image.
    low_threshold, high_threshold : float
        Canny hysteresis thresholds on the L1 magnitude |gx| + |gy| of the 3x3 Sobel gradient (a
        step of contrast C grey levels gives 4 C).

    Returns
    -------
    EdgePixels
        The pixels of ``cv2.Canny(grad_x, grad_y, low_threshold, high_threshold)``'s edge map.
    """
    grad_x = cv2.Sobel(grey, cv2.CV_16S, 1, 0, ksize=3)
    grad_y = cv2.Sobel(grey, cv2.CV_16S, 0, 1, ksize=3)
    # OpenCV's integer thresholds: the magnitude is an integer, and it is "> floor(t)" exactly when "> t"
    low, high = sorted((math.floor(low_threshold), math.floor(high_threshold)))
    return EdgePixels(*_canny_subpixel_edges(grad_x, grad_y, low, high))


@njit_cached
def _fast_atan2(y, x):
    """atan2 to within 1e-5 rad (a minimax polynomial): directions only bin and gate, and the
    library call costs as much as the rest of the per-pixel work."""
    ax = abs(x)
    ay = abs(y)
    if ax == 0.0 and ay == 0.0:
        return 0.0
    swap = ay > ax
    z = ax / ay if swap else ay / ax
    z2 = z * z
    a = z * (0.99997726 + z2 * (-0.33262347 + z2 * (0.19354346 + z2 * (
        -0.11643287 + z2 * (0.05265332 + z2 * -0.01172120)))))
    if swap:
        a = 0.5 * math.pi - a
    if x < 0.0:
        a = math.pi - a
    return -a if y < 0.0 else a


#: tan(22.5 deg) in 15-bit fixed point, rounded as OpenCV's Canny rounds it: the boundaries between
#: the horizontal, diagonal and vertical sectors of the non-maximum suppression
_TAN_22_5_Q15 = 13573


@njit_cached
def _canny_subpixel_edges(grad_x, grad_y, low, high):
    """OpenCV's Canny on the given gradients (its exact rules, checked against ``cv2.Canny`` in
    tests/vision/test_hough.py), then the sub-pixel position of each edge pixel, in one pass.

    Canny (L1 magnitude m = |gx| + |gy|, zero outside the image): a pixel with m > low is kept when
    m is a maximum across the edge, in the sector of its gradient direction (horizontal when
    |gy| < tan(22.5 deg) |gx|, vertical when |gy| > tan(67.5 deg) |gx|, else the diagonal the
    gradient's signs give; "> before and >= after" horizontally and vertically, "> both" on a
    diagonal); kept pixels 8-connected through kept pixels to one with m > high are the edges.
    Compiled as one pass it does not write the full magnitude image or an edge map only to scan
    it again: three magnitude rows, the pixels above ``low`` listed per row without a branch per
    pixel, and the edge list taken from the kept pixels (which are in scan order).
    """
    height, width = grad_x.shape
    step = width + 2   # state rows hold one border pixel on each side
    # Indices are unsigned (np.uint64) in the per-pixel loops: numba then emits no negative-index
    # wrap-around per array access, which with the register spills it causes was about a third
    # of the instructions of the suppression and output loops. Mixing them with signed integers
    # would make numba compute in float64, hence the typed constants.
    zero = np.uint64(0)
    one = np.uint64(1)
    ustep = np.uint64(step)
    uwidth = np.uint64(width)
    state = np.ones((height + 2) * step, np.uint8)   # 1: cannot be an edge, 0: may be, 2: is one
    ring = np.zeros(3 * step, np.int16)   # magnitude rows r - 1, r, r + 1 (zero borders, zero outside)
    n_words = (width + 7) // 8
    above = np.zeros(8 * n_words, np.uint8)   # m > low in the current row
    words = above.view(np.uint64)
    listed = np.empty(8 * n_words + 8, np.uint64)   # + 8: the branch-free fill writes past the last
    # kept pixels: flat image index and state index (state rows are 2 longer: at = pix + 2 row + step + 1)
    kept_pix = np.empty(max(1024, width * 8), np.uint64)
    kept_at = np.empty(kept_pix.size, np.uint64)
    n_kept = np.uint64(0)
    # the magnitude is at most 2 x 4 x 255: a threshold clamped to int16 passes the same pixels,
    # and the row's comparison stays in 16-bit lanes
    low_16 = np.int16(min(max(low, -32768), 32767))
    gx_flat = grad_x.reshape(-1)
    gy_flat = grad_y.reshape(-1)
    # row r's magnitudes are in ring slot (r + 1) % 3; slot 0 starts as row -1 (zeros)
    if height > 0:
        _magnitudes(gx_flat[:width], gy_flat[:width], ring[step + 1:step + 1 + width])
    for r in range(height):
        prev = np.uint64((r % 3) * step + 1)
        cur = np.uint64(((r + 1) % 3) * step + 1)
        nxt = np.uint64(((r + 2) % 3) * step + 1)
        if r + 1 < height:
            source = (r + 1) * width
            _magnitudes(gx_flat[source:source + width], gy_flat[source:source + width], ring[nxt:nxt + uwidth])
        else:
            ring[nxt:nxt + uwidth] = 0
        current = ring[cur:cur + uwidth]
        for c in range(width):
            above[c] = current[c] > low_16
        n_listed = 0
        for w in range(n_words):
            if words[w] != 0:
                for c in range(8 * w, 8 * w + 8):
                    listed[n_listed] = c
                    n_listed += above[c]
        if n_kept + np.uint64(n_listed) > np.uint64(kept_pix.size):
            kept_pix = _grown(kept_pix, np.int64(n_kept) + n_listed)
            kept_at = _grown(kept_at, np.int64(n_kept) + n_listed)
        row_pix = np.uint64(r * width)
        row_state = np.uint64((r + 1) * step + 1)
        for k in range(np.uint64(n_listed)):
            c = listed[k]
            m = ring[cur + c]
            xs = np.int64(gx_flat[row_pix + c])
            ys = np.int64(gy_flat[row_pix + c])
            x = abs(xs)
            y = abs(ys) << 15
            tg22x = x * _TAN_22_5_Q15
            horizontal = y < tg22x
            vertical = y > tg22x + (x << 16)
            # neighbours across the edge: (r, c -+ 1), (r -+ 1, c) or a diagonal (r -+ 1, c -+ s);
            # shift = 1 + the column step s, in 0..2 (unsigned), and the rows, in arithmetic: a
            # branch on the sector is mispredicted at random
            h = np.uint64(horizontal)
            v = np.uint64(vertical)
            shift = h + h + v + (one - h - v) * (np.uint64((xs ^ ys) >= 0) << one)
            before = ring[prev + h * (cur - prev) + c + one - shift]
            after = ring[nxt + h * (cur - nxt) + c - one + shift]
            keep = (m > before) & ((m > after) | ((m == after) & (horizontal | vertical)))
            strong = keep & (m > high)
            state[row_state + c] = np.uint8(1) - np.uint8(keep) + np.uint8(2) * np.uint8(strong)
            kept_pix[n_kept] = row_pix + c
            kept_at[n_kept] = row_state + c
            n_kept += np.uint64(keep)
    # hysteresis: every kept pixel 8-connected to a strong one becomes an edge (each is pushed once)
    stack = np.empty(n_kept + one, np.uint64)
    top = zero
    for k in range(n_kept):
        at = kept_at[k]
        stack[top] = at
        top += np.uint64(state[at] == 2)
    while top > zero:
        top -= one
        at = stack[top]
        for neighbour in (at - ustep - one, at - ustep, at - ustep + one, at - one, at + one, at + ustep - one,
                          at + ustep, at + ustep + one):
            if state[neighbour] == 0:
                state[neighbour] = 2
                stack[top] = neighbour
                top += one
    count = 0
    for k in range(n_kept):
        count += state[kept_at[k]] == 2
    cols = np.empty(count, np.int32)
    rows = np.empty(count, np.int32)
    x_px = np.empty(count, np.float64)
    y_px = np.empty(count, np.float64)
    direction = np.empty(count, np.float64)
    unit_gradient = np.empty((count, 2), np.float64)
    i = zero
    for k in range(n_kept):
        at = kept_at[k]
        if state[at] != 2:
            continue
        pix = kept_pix[k]
        row = (at - pix - ustep - one) >> one
        col = pix - row * uwidth
        cols[i] = col
        rows[i] = row
        gx = float(gx_flat[pix])
        gy = float(gy_flat[pix])
        direction[i] = _fast_atan2(gy, gx)
        centre = math.sqrt(gx * gx + gy * gy)
        # Canny keeps only pixels above its low threshold, so centre > 0 unless that is 0
        unit_gradient[i, 0] = gx / centre if centre > 0.0 else 1.0
        unit_gradient[i, 1] = gy / centre if centre > 0.0 else 0.0
        x_px[i] = col
        y_px[i] = row
        i += one
        horizontal = abs(gx) >= abs(gy)
        if horizontal:
            if col == zero or col == uwidth - one:
                continue
            offset_pix = one
        else:
            if row == zero or row == np.uint64(height) - one:
                continue
            offset_pix = uwidth
        bx = float(gx_flat[pix - offset_pix])
        by = float(gy_flat[pix - offset_pix])
        ax = float(gx_flat[pix + offset_pix])
        ay = float(gy_flat[pix + offset_pix])
        before = math.sqrt(bx * bx + by * by)
        after = math.sqrt(ax * ax + ay * ay)
        curvature = before - 2.0 * centre + after
        if curvature >= 0.0:
            continue  # not a maximum along this axis (hysteresis kept a shoulder): no shift
        offset = min(0.5, max(-0.5, 0.5 * (before - after) / curvature))
        if horizontal:
            x_px[i - one] += offset
        else:
            y_px[i - one] += offset
    return cols, rows, x_px, y_px, direction, unit_gradient


@njit_cached
def _magnitudes(gx, gy, out):
    """out = |gx| + |gy| (a loop of its own: compiled to vector instructions)."""
    for c in range(out.size):
        out[c] = abs(gx[c]) + abs(gy[c])


@njit_cached
def _grown(array, needed):
    """``array`` copied into one at least twice as long and holding ``needed`` entries."""
    bigger = np.empty(max(2 * array.size, needed), array.dtype)
    bigger[:array.size] = array
    return bigger

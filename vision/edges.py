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
    state = np.ones((height + 2) * step, np.uint8)   # 1: cannot be an edge, 0: may be, 2: is one
    ring = np.zeros(3 * step, np.int16)   # magnitude rows r - 1, r, r + 1 (zero borders, zero outside)
    n_words = (width + 7) // 8
    above = np.zeros(8 * n_words, np.uint8)   # m > low in the current row
    words = above.view(np.uint64)
    listed = np.empty(8 * n_words + 8, np.int64)   # + 8: the branch-free fill writes past the last
    kept_pix = np.empty(max(1024, width * 8), np.int64)
    kept_row = np.empty(kept_pix.size, np.int32)
    n_kept = 0
    gx_flat = grad_x.reshape(-1)
    gy_flat = grad_y.reshape(-1)
    # row r's magnitudes are in ring slot (r + 1) % 3; slot 0 starts as row -1 (zeros)
    if height > 0:
        _magnitudes(gx_flat[:width], gy_flat[:width], ring[step + 1:step + 1 + width])
    for r in range(height):
        prev = (r % 3) * step + 1
        cur = ((r + 1) % 3) * step + 1
        nxt = ((r + 2) % 3) * step + 1
        if r + 1 < height:
            source = (r + 1) * width
            _magnitudes(gx_flat[source:source + width], gy_flat[source:source + width], ring[nxt:nxt + width])
        else:
            ring[nxt:nxt + width] = 0
        current = ring[cur:cur + width]
        for c in range(width):
            above[c] = current[c] > low
        n_listed = 0
        for w in range(n_words):
            if words[w] != 0:
                for c in range(8 * w, 8 * w + 8):
                    listed[n_listed] = c
                    n_listed += above[c]
        if n_kept + n_listed > kept_pix.size:
            kept_pix = _grown(kept_pix, n_kept + n_listed)
            kept_row = _grown(kept_row, n_kept + n_listed)
        row_pix = r * width
        row_state = (r + 1) * step + 1
        for k in range(n_listed):
            c = listed[k]
            m = ring[cur + c]
            xs = np.int64(gx_flat[row_pix + c])
            ys = np.int64(gy_flat[row_pix + c])
            x = abs(xs)
            y = abs(ys) << 15
            tg22x = x * _TAN_22_5_Q15
            horizontal = y < tg22x
            vertical = y > tg22x + (x << 16)
            # neighbours across the edge: (r, c -+ 1), (r -+ 1, c) or a diagonal (r -+ 1, c -+ s)
            dc = 1 if horizontal else (0 if vertical else (-1 if (xs ^ ys) < 0 else 1))
            before = ring[(cur if horizontal else prev) + c - dc]
            after = ring[(cur if horizontal else nxt) + c + dc]
            keep = (m > before) & ((m > after) | ((m == after) & (horizontal | vertical)))
            strong = keep & (m > high)
            state[row_state + c] = np.uint8(1) - np.uint8(keep) + np.uint8(2) * np.uint8(strong)
            kept_pix[n_kept] = row_pix + c
            kept_row[n_kept] = r
            n_kept += keep
    # hysteresis: every kept pixel 8-connected to a strong one becomes an edge (each is pushed once)
    stack = np.empty(n_kept + 1, np.int64)
    top = 0
    for k in range(n_kept):
        at = kept_pix[k] + 2 * np.int64(kept_row[k]) + step + 1
        stack[top] = at
        top += state[at] == 2
    while top > 0:
        top -= 1
        at = stack[top]
        for neighbour in (at - step - 1, at - step, at - step + 1, at - 1, at + 1, at + step - 1, at + step, at + step + 1):
            if state[neighbour] == 0:
                state[neighbour] = 2
                stack[top] = neighbour
                top += 1
    count = 0
    for k in range(n_kept):
        count += state[kept_pix[k] + 2 * np.int64(kept_row[k]) + step + 1] == 2
    cols = np.empty(count, np.int32)
    rows = np.empty(count, np.int32)
    x_px = np.empty(count, np.float64)
    y_px = np.empty(count, np.float64)
    direction = np.empty(count, np.float64)
    unit_gradient = np.empty((count, 2), np.float64)
    i = 0
    for k in range(n_kept):
        pix = kept_pix[k]
        row = kept_row[k]
        if state[pix + 2 * np.int64(row) + step + 1] != 2:
            continue
        col = pix - np.int64(row) * width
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
        i += 1
        horizontal = abs(gx) >= abs(gy)
        if horizontal:
            if col == 0 or col == width - 1:
                continue
            offset_pix = 1
        else:
            if row == 0 or row == height - 1:
                continue
            offset_pix = width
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
            x_px[i - 1] += offset
        else:
            y_px[i - 1] += offset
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

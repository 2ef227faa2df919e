"""Edge pixels with sub-pixel positions and gradient directions, the input of the segmented Hough.

OpenCV's Canny does the non-maximum suppression and hysteresis (SIMD code that a numba loop does not
beat); it is fed the same Sobel gradients we keep for the directions, so the image is filtered once.
A compiled kernel then moves each edge pixel to the peak of the gradient magnitude across the edge
(a parabola through three samples, horizontally or vertically as the gradient is more horizontal or
vertical, as Devernay's sub-pixel Canny does), which is what lets the line fits reach tenths of a
pixel.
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
    """
    grad_x = cv2.Sobel(grey, cv2.CV_16S, 1, 0, ksize=3)
    grad_y = cv2.Sobel(grey, cv2.CV_16S, 0, 1, ksize=3)
    edge_map = cv2.Canny(grad_x, grad_y, low_threshold, high_threshold)
    return EdgePixels(*_subpixel_edges(edge_map, grad_x, grad_y))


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


@njit_cached
def _subpixel_edges(edge_map, grad_x, grad_y):
    height, width = edge_map.shape
    # The edge map is mostly zero: test it eight bytes at a time, and list the edge pixels without
    # a branch per byte; then one pass over the list. Every index is unsigned, so that numba emits
    # no negative-index wrap-around per access (together 40 % less time than one loop over
    # (row, col) doing both on the renders, 10 % less on the photographs' denser edge maps).
    flat = edge_map.reshape(-1)
    n_words = flat.size // 8
    words = flat[:8 * n_words].view(np.uint64)
    count = 0
    for w in range(n_words):
        if words[w] != 0:
            for b in range(8 * w, 8 * w + 8):
                count += flat[b] != 0
    for b in range(8 * n_words, flat.size):
        count += flat[b] != 0
    index = np.empty(count + 8, np.uint64)  # + 8: the branch-free fill writes past the last
    i = 0
    for w in range(n_words):
        if words[w] != 0:
            for b in range(8 * w, 8 * w + 8):
                index[i] = b
                i += flat[b] != 0
    for b in range(8 * n_words, flat.size):
        index[i] = b
        i += flat[b] != 0
    cols = np.empty(count, np.int32)
    rows = np.empty(count, np.int32)
    x_px = np.empty(count, np.float64)
    y_px = np.empty(count, np.float64)
    direction = np.empty(count, np.float64)
    unit_gradient = np.empty((count, 2), np.float64)
    gx_flat = grad_x.reshape(-1)
    gy_flat = grad_y.reshape(-1)
    one = np.uint64(1)
    row_step = np.uint64(width)
    row = np.uint64(0)
    row_start = np.uint64(0)
    for i in range(count):
        c = index[i]
        while c - row_start >= row_step:  # the list is in scan order: rows only increase
            row += one
            row_start += row_step
        col = c - row_start
        cols[i] = col
        rows[i] = row
        gx = float(gx_flat[c])
        gy = float(gy_flat[c])
        direction[i] = _fast_atan2(gy, gx)
        centre = math.sqrt(gx * gx + gy * gy)
        # Canny keeps only pixels above its low threshold, so centre > 0 unless that is 0
        unit_gradient[i, 0] = gx / centre if centre > 0.0 else 1.0
        unit_gradient[i, 1] = gy / centre if centre > 0.0 else 0.0
        x_px[i] = col
        y_px[i] = row
        horizontal = abs(gx) >= abs(gy)
        if horizontal:
            if col == 0 or col == width - 1:
                continue
            step = one
        else:
            if row == 0 or row == height - 1:
                continue
            step = row_step
        bx = float(gx_flat[c - step])
        by = float(gy_flat[c - step])
        ax = float(gx_flat[c + step])
        ay = float(gy_flat[c + step])
        before = math.sqrt(bx * bx + by * by)
        after = math.sqrt(ax * ax + ay * ay)
        curvature = before - 2.0 * centre + after
        if curvature >= 0.0:
            continue  # not a maximum along this axis (hysteresis kept a shoulder): no shift
        offset = min(0.5, max(-0.5, 0.5 * (before - after) / curvature))
        if horizontal:
            x_px[i] += offset
        else:
            y_px[i] += offset
    return cols, rows, x_px, y_px, direction, unit_gradient

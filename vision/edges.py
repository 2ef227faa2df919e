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
    """

    col_px: np.ndarray
    row_px: np.ndarray
    x_px: np.ndarray
    y_px: np.ndarray
    direction_rad: np.ndarray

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
def _magnitude(grad_x, grad_y, row, col):
    gx = float(grad_x[row, col])
    gy = float(grad_y[row, col])
    return math.sqrt(gx * gx + gy * gy)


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
    count = 0
    for row in range(height):
        for col in range(width):
            count += edge_map[row, col] != 0  # branch-free: vectorises
    cols = np.empty(count, np.int32)
    rows = np.empty(count, np.int32)
    x_px = np.empty(count, np.float64)
    y_px = np.empty(count, np.float64)
    direction = np.empty(count, np.float64)
    i = 0
    for row in range(height):
        if i == count:
            break
        for col in range(width):
            if not edge_map[row, col]:
                continue
            cols[i] = col
            rows[i] = row
            gx = float(grad_x[row, col])
            gy = float(grad_y[row, col])
            direction[i] = _fast_atan2(gy, gx)
            x_px[i] = col
            y_px[i] = row
            i += 1
            centre = math.sqrt(gx * gx + gy * gy)
            if abs(gx) >= abs(gy):
                if col == 0 or col == width - 1:
                    continue
                before = _magnitude(grad_x, grad_y, row, col - 1)
                after = _magnitude(grad_x, grad_y, row, col + 1)
            else:
                if row == 0 or row == height - 1:
                    continue
                before = _magnitude(grad_x, grad_y, row - 1, col)
                after = _magnitude(grad_x, grad_y, row + 1, col)
            curvature = before - 2.0 * centre + after
            if curvature >= 0.0:
                continue  # not a maximum along this axis (hysteresis kept a shoulder): no shift
            offset = min(0.5, max(-0.5, 0.5 * (before - after) / curvature))
            if abs(gx) >= abs(gy):
                x_px[i - 1] += offset
            else:
                y_px[i - 1] += offset
    return cols, rows, x_px, y_px, direction

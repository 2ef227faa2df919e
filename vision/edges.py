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


def detect_edges(gray: np.ndarray, low_threshold: float, high_threshold: float) -> EdgePixels:
    """Canny edges with sub-pixel positions and gradient directions.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8
        Grey image.
    low_threshold, high_threshold : float
        Canny hysteresis thresholds on the L1 magnitude |gx| + |gy| of the 3x3 Sobel gradient (a
        step of contrast C grey levels gives 4 C).

    Returns
    -------
    EdgePixels
    """
    grad_x = cv2.Sobel(gray, cv2.CV_16S, 1, 0, ksize=3)
    grad_y = cv2.Sobel(gray, cv2.CV_16S, 0, 1, ksize=3)
    edge_map = cv2.Canny(grad_x, grad_y, low_threshold, high_threshold)
    points = cv2.findNonZero(edge_map)
    if points is None:
        empty_i = np.zeros(0, np.int32)
        empty_f = np.zeros(0, np.float64)
        return EdgePixels(empty_i, empty_i.copy(), empty_f, empty_f.copy(), empty_f.copy())
    points = points.reshape(-1, 2)
    cols = np.ascontiguousarray(points[:, 0])
    rows = np.ascontiguousarray(points[:, 1])
    x_px, y_px, direction = _subpixel_edges(grad_x, grad_y, cols, rows)
    return EdgePixels(cols, rows, x_px, y_px, direction)


@njit_cached
def _magnitude(grad_x, grad_y, row, col):
    gx = float(grad_x[row, col])
    gy = float(grad_y[row, col])
    return math.sqrt(gx * gx + gy * gy)


@njit_cached
def _subpixel_edges(grad_x, grad_y, cols, rows):
    count = cols.size
    height, width = grad_x.shape
    x_px = np.empty(count, np.float64)
    y_px = np.empty(count, np.float64)
    direction = np.empty(count, np.float64)
    for i in range(count):
        col = cols[i]
        row = rows[i]
        gx = float(grad_x[row, col])
        gy = float(grad_y[row, col])
        direction[i] = math.atan2(gy, gx)
        x_px[i] = col
        y_px[i] = row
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
        offset = 0.5 * (before - after) / curvature
        offset = min(0.5, max(-0.5, offset))
        if abs(gx) >= abs(gy):
            x_px[i] += offset
        else:
            y_px[i] += offset
    return x_px, y_px, direction

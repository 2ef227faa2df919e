"""Compiled loop of :func:`vision.line_classes.classify_lines`: each segment against three directions.

A segment runs along a direction when both its end points lie near the line joining its midpoint
and that direction's (homogeneous) vanishing point; see :mod:`vision.line_classes` for the method.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit_cached

# numpy's floating-point semantics (inf/nan, never ZeroDivisionError), as the array code this
# replaces: a degenerate line (a ray straight down, cot = 0) must drop out, not raise
_kernel = njit_cached(error_model="numpy")


@_kernel
def endpoint_deviation_px(x1, y1, x2, y2, px, py, pw):
    """Distance of the segment's end points from the line joining its midpoint and (px, py, pw), pixels.

    Both end points are equally far by symmetry; a midpoint on the point itself gives 0 (it runs
    along any line through it).
    """
    mid_x, mid_y = (x1 + x2) / 2, (y1 + y2) / 2
    # the joining line = midpoint x point, written out
    a, b = mid_y * pw - py, px - mid_x * pw
    c = mid_x * py - mid_y * px
    norm = math.hypot(a, b)
    if norm <= 1e-12:
        return 0.0
    return abs(a * x1 + b * y1 + c) / norm


@_kernel
def direction_points(K, rotation):
    """Homogeneous vanishing points of the corridor x, z and y axes, shape (3, 3), rows of unit
    norm: K R^T e for each axis e (``rotation`` R takes optical-frame vectors to the corridor frame,
    so R^T e is row e of R)."""
    points = np.empty((3, 3))
    for k, axis in enumerate((0, 2, 1)):
        norm2 = 0.0
        for r in range(3):
            points[k, r] = K[r, 0] * rotation[axis, 0] + K[r, 1] * rotation[axis, 1] + K[r, 2] * rotation[axis, 2]
            norm2 += points[k, r] * points[k, r]
        norm = math.sqrt(norm2)
        for r in range(3):
            points[k, r] /= norm
    return points


@_kernel
def classify_kernel(lines_px, residual_px, K, rotation, vp_cov_px2, codes, other_code, tolerance_px,
                    tolerance_sigmas):
    """:func:`vision.line_classes.classify_lines` after its checks: the directions' vanishing points
    (:func:`direction_points`), the corridor VP's largest standard deviation (nan when
    ``vp_cov_px2`` holds nan or the VP is at infinity), then :func:`classify_segments`."""
    points = direction_points(K, rotation)
    vp_std = math.nan
    if not math.isnan(vp_cov_px2[0, 0] + vp_cov_px2[0, 1] + vp_cov_px2[1, 1]) and abs(points[0, 2]) > 1e-12:
        # largest eigenvalue of the symmetric 2 x 2 covariance, in closed form
        middle = 0.5 * (vp_cov_px2[0, 0] + vp_cov_px2[1, 1])
        radius = math.hypot(0.5 * (vp_cov_px2[0, 0] - vp_cov_px2[1, 1]), vp_cov_px2[0, 1])
        vp_std = math.sqrt(max(middle + radius, 0.0))
    return classify_segments(lines_px, residual_px, points, codes, other_code, vp_std, tolerance_px,
                             tolerance_sigmas)


@_kernel
def classify_segments(lines_px, residual_px, points_h, codes, other_code, vp_std_px, tolerance_px,
                      tolerance_sigmas):
    """Class code per segment, shape (N,) int8.

    Parameters
    ----------
    lines_px : ndarray, shape (N, 4)
        Undistorted segments, pixels.
    residual_px : ndarray, shape (N,)
        RMS fit residual per segment, pixels.
    points_h : ndarray, shape (3, 3)
        Homogeneous vanishing points of the directions, one per row (the first: the corridor's).
    codes : ndarray, shape (3,) int8
        Class code of each direction; ``other_code`` when none fits.
    vp_std_px : float
        Standard deviation of the corridor VP (nan: not known, or the VP is at infinity); widens
        the first direction's tolerance by vp_std * (L/2) / (distance of the midpoint to the VP).
    tolerance_px, tolerance_sigmas : float
        Tolerance = tolerance_px + tolerance_sigmas * sigma of the end point.
    """
    n = lines_px.shape[0]
    classes = np.full(n, other_code, dtype=np.int8)
    for i in range(n):
        x1, y1, x2, y2 = lines_px[i, 0], lines_px[i, 1], lines_px[i, 2], lines_px[i, 3]
        half_length = math.hypot(x2 - x1, y2 - y1) / 2
        best = math.inf
        for k in range(3):
            px, py, pw = points_h[k, 0], points_h[k, 1], points_h[k, 2]
            var = residual_px[i] ** 2
            if k == 0 and not math.isnan(vp_std_px):
                distance = max(math.hypot((x1 + x2) / 2 - px / pw, (y1 + y2) / 2 - py / pw), 1.0)
                var += (vp_std_px * half_length / distance) ** 2
            ratio = endpoint_deviation_px(x1, y1, x2, y2, px, py, pw) / (tolerance_px + tolerance_sigmas * math.sqrt(var))
            if ratio <= 1.0 and ratio < best:
                classes[i] = codes[k]
                best = ratio
    return classes

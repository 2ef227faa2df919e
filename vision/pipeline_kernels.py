"""Compiled per-segment arithmetic of :class:`vision.pipeline.VisionPipeline` (one pass instead of a
dozen small numpy calls per frame)."""

from __future__ import annotations

import math

import numpy as np

from .jit import njit_cached


@njit_cached
def segment_terms(lines_px, support, residual_px, bow_px, bow_rms, noise_floor_px):
    """The segments' support as float64, their fit residuals without their lens bow, and their VP weights.

    Parameters
    ----------
    lines_px : ndarray, shape (N, 4)
        Undistorted end points, pixels.
    support : ndarray, shape (N,)
        Supporting edge pixels per segment (any numeric type, e.g. the Hough's int32).
    residual_px : ndarray, shape (N,)
        RMS residual of the supporting pixels about the fitted (distorted-image) line, pixels.
    bow_px : ndarray, shape (N,)
        Sagitta of each segment's curve (:meth:`vision.camera_model.CameraModel.undistort_segments`).
    bow_rms : float
        RMS of a parabola about its chord per unit of sagitta.
    noise_floor_px : float
        Smallest residual trusted.

    Returns
    -------
    support_f : ndarray, shape (N,), float64
        ``support`` as float64 (converted here: one numpy call less per frame).
    residual : ndarray, shape (N,)
        sqrt(max(residual^2 - (bow_rms bow)^2, 0)), pixels: the bow of a curved edge is in the fit
        residual, but the undistorted end points no longer carry it.
    weights : ndarray, shape (N,)
        support L^2 / max(residual, floor)^2 (relative inverse angular variance), scaled to max 1
        (unscaled when none is positive or one is nan).
    """
    n = lines_px.shape[0]
    support_f = np.empty(n)
    residual = np.empty(n)
    weights = np.empty(n)
    top = 0.0
    unscaled = False   # as numpy's max, a nan weight leaves them all unscaled
    for i in range(n):
        support_f[i] = support[i]
        residual[i] = math.sqrt(max(residual_px[i] ** 2 - (bow_rms * bow_px[i]) ** 2, 0.0))
        length = math.hypot(lines_px[i, 2] - lines_px[i, 0], lines_px[i, 3] - lines_px[i, 1])
        weights[i] = support_f[i] * length**2 / max(residual[i], noise_floor_px) ** 2
        unscaled = unscaled or math.isnan(weights[i])
        top = max(top, weights[i])
    if top > 0 and not unscaled:
        for i in range(n):
            weights[i] /= top
    return support_f, residual, weights

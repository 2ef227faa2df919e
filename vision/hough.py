"""Segmented Hough transform: straight segments with sub-pixel end points from one grey image.

How it works (see docs/vision-lines.md for the parameters and their effect):

1. Edges: Canny on 3x3 Sobel gradients, each edge pixel moved to the sub-pixel peak of the gradient
   magnitude and kept with its gradient direction and unit gradient vector (:mod:`vision.edges`).
2. The image is cut into square tiles. Tile-local pixel coordinates repeat from tile to tile, so ONE
   lookup table ``rho_index[local_y, local_x, theta]`` (rho measured from the tile centre, 1 px bins)
   serves every tile: no trigonometry at run time, and the small accumulator stays in cache. With
   gradient-restricted voting an edge pixel votes only for the angles within a few bins of its own
   gradient direction.
3. Per tile: the local maxima of the accumulator with at least ``peak_votes`` votes, strongest
   first. For each, the pixels not yet taken within +-1 rho bin whose gradient agrees with the
   peak's angle are collected (recounting rather than subtracting votes: only the angle bins near
   the peak are looked at), split by polarity (dark-to-bright side), fitted by total least squares on
   their sub-pixel positions; those within ``fit_band_px`` of the fit become a segment and are taken.
4. Segments in the same or neighbouring tiles are merged, best-aligned pairs first, when their angles
   and polarities agree, their ends are close, and the union of their supporting pixels fits one line
   (RMS orthogonal residual <= ``merge_rms_px`` and max <= ``merge_max_px``).
5. Each end of a merged line is continued over free pixels on the line (its last piece in a tile
   it only clips is too small for a peak there); the line is the TLS fit to all its supporting
   pixels and its end points are the extreme supporting pixels projected onto it.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import numpy as np

from .edges import detect_edges
from .hough_kernels import segment_kernel


@dataclass(frozen=True)
class HoughParams:
    """Settings of :func:`detect_segments`; the defaults suit 320x240 to 640x480 corridor images.

    Attributes
    ----------
    canny_low, canny_high : float
        Canny hysteresis thresholds on the L1 Sobel magnitude (a step of C grey levels gives 4 C).
        Lower finds fainter edges (and more texture).
    tile_px : int
        Tile side. Smaller tiles need fewer angle bins and follow curved edges less; larger tiles
        collect more votes per line piece.
    n_theta : int
        Angle bins over [0, pi). About ``2 * tile_px`` keeps the quantisation below a pixel across
        a tile; the final fit is continuous in any case.
    gradient_window_bins : int or None
        Each pixel votes for the angles within this many bins of its gradient direction; ``None``
        votes over all angles (slower, and more spurious peaks through texture).
    peak_votes : int
        Minimum votes (pixels) for a peak inside one tile, about 0.4 x ``tile_px``.
    orientation_tolerance_rad : float
        A pixel supports a peak only if its gradient direction is within this angle of the peak's
        normal (widened automatically to cover the voting window).
    fit_band_px : float
        After the first fit, pixels farther than this from the line are not part of the segment.
    merge_angle_rad : float
        Segments whose directions differ by more than this are not merge candidates.
    merge_gap_px : float
        Largest gap along the line between the ends of two segments that may merge.
    merge_rms_px, merge_max_px : float
        The union of the supporting pixels must fit one line within this RMS and maximum
        orthogonal residual.
    min_length_px : float
        Shorter final segments are dropped.
    """

    canny_low: float = 40.0
    canny_high: float = 100.0
    tile_px: int = 32
    n_theta: int = 64
    gradient_window_bins: int | None = 2
    peak_votes: int = 12
    orientation_tolerance_rad: float = math.radians(12.0)
    fit_band_px: float = 1.5
    merge_angle_rad: float = math.radians(6.0)
    merge_gap_px: float = 20.0
    merge_rms_px: float = 1.0
    merge_max_px: float = 2.5
    min_length_px: float = 15.0

    def __post_init__(self) -> None:
        if self.tile_px < 4 or self.tile_px > 128:
            raise ValueError(f"HoughParams.tile_px must be in 4..128, got {self.tile_px}")
        if self.n_theta < 4 or self.n_theta > 1024:
            raise ValueError(f"HoughParams.n_theta must be in 4..1024, got {self.n_theta}")
        if self.gradient_window_bins is not None and self.gradient_window_bins < 0:
            raise ValueError(f"HoughParams.gradient_window_bins must be >= 0 or None, "
                             f"got {self.gradient_window_bins}")
        if self.peak_votes < 2:
            raise ValueError(f"HoughParams.peak_votes must be >= 2, got {self.peak_votes}")


@dataclass(frozen=True)
class Segments:
    """Line segments found in one image.

    Attributes
    ----------
    endpoints_px : ndarray, shape (N, 4), float64
        x1, y1, x2, y2 in input-image (distorted) pixels.
    support : ndarray, shape (N,), int32
        Supporting edge pixels.
    residual_px : ndarray, shape (N,), float64
        RMS orthogonal residual of the supporting pixels to the fitted line.
    edges_s, lines_s : float
        Stage times, seconds: edge detection; voting, peaks, fitting and merging.
    """

    endpoints_px: np.ndarray
    support: np.ndarray
    residual_px: np.ndarray
    edges_s: float
    lines_s: float

    def __len__(self) -> int:
        return int(self.support.size)

    @property
    def lengths_px(self) -> np.ndarray:
        """Segment lengths, shape (N,), pixels."""
        e = self.endpoints_px
        return np.hypot(e[:, 2] - e[:, 0], e[:, 3] - e[:, 1])


@functools.lru_cache(maxsize=8)
def rho_lookup_table(tile_px: int, n_theta: int) -> np.ndarray:
    """The shared table ``rho_index[local_y, local_x, theta]``, shape (T, T, n_theta), uint8.

    rho = (x - c) cos(theta) + (y - c) sin(theta) about the tile centre c = (T - 1) / 2, rounded
    to 1 px bins and offset so that index 0 is the most negative rho.
    """
    centre = (tile_px - 1) / 2.0
    offsets = np.arange(tile_px) - centre
    theta = np.arange(n_theta) * (math.pi / n_theta)
    rho = (offsets[None, :, None] * np.cos(theta)[None, None, :]
           + offsets[:, None, None] * np.sin(theta)[None, None, :])
    rho_max = math.ceil(centre * math.sqrt(2.0))
    return np.ascontiguousarray((np.rint(rho).astype(np.int64) + rho_max).astype(np.uint8))


def detect_segments(grey: np.ndarray, params: HoughParams = HoughParams()) -> Segments:
    """Find straight segments in a grey image with the segmented Hough transform.

    Parameters
    ----------
    grey : ndarray, shape (H, W), uint8
        Grey image (a colour image must be converted first).
    params : HoughParams
        Thresholds and tiling.

    Returns
    -------
    Segments
        End points in the input (distorted) image's pixels, support, residual and stage times.

    Raises
    ------
    ValueError
        If ``grey`` is not a 2-D uint8 array.
    """
    grey = np.asarray(grey)
    if grey.ndim != 2 or grey.dtype != np.uint8:
        raise ValueError(f"detect_segments needs a 2-D uint8 grey image, got shape {grey.shape} "
                         f"dtype {grey.dtype}")
    grey = np.ascontiguousarray(grey)
    t0 = time.perf_counter()
    edges = detect_edges(grey, params.canny_low, params.canny_high)
    t1 = time.perf_counter()
    height, width = grey.shape
    window = params.n_theta if params.gradient_window_bins is None else params.gradient_window_bins
    window = min(window, params.n_theta // 2)
    bin_rad = math.pi / params.n_theta
    orientation_tolerance = max(params.orientation_tolerance_rad, (window + 1) * bin_rad)
    if params.gradient_window_bins is None:
        orientation_tolerance = math.pi / 2.0
    endpoints, support, residual = segment_kernel(
        edges.col_px, edges.row_px, edges.x_px, edges.y_px, edges.direction_rad,
        edges.unit_gradient, width, height, params.tile_px, rho_lookup_table(params.tile_px, params.n_theta),
        params.n_theta, window, params.peak_votes, orientation_tolerance, params.fit_band_px,
        params.merge_angle_rad, params.merge_gap_px, params.merge_rms_px, params.merge_max_px,
        params.min_length_px)
    t2 = time.perf_counter()
    return Segments(endpoints, support, residual, edges_s=t1 - t0, lines_s=t2 - t1)

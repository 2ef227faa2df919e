"""Segmented Hough transform on drawn images whose true lines are known exactly."""

import math

import cv2
import numpy as np
import pytest

from robotd.vision.edges import detect_edges
from robotd.vision.hough import HoughParams, Segments, detect_segments, rho_lookup_table

SUPERSAMPLE = 8


def draw_polygons(shape, polygons, background=60, noise_std=0.0, seed=0):
    """Render filled polygons (vertex lists in image pixels, with grey levels) with exact area
    anti-aliasing: draw at 8x and average each 8x8 block. Pixel (0, 0) is centred at (0, 0)."""
    height, width = shape
    big = np.full((height * SUPERSAMPLE, width * SUPERSAMPLE), background, np.uint8)
    for vertices, grey in polygons:
        hi_res = np.asarray(vertices, float) * SUPERSAMPLE + (SUPERSAMPLE - 1) / 2.0
        cv2.fillPoly(big, [np.rint(hi_res * 16).astype(np.int32)], int(grey), shift=4)
    image = cv2.resize(big, (width, height), interpolation=cv2.INTER_AREA).astype(float)
    if noise_std:
        image += np.random.default_rng(seed).normal(0.0, noise_std, image.shape)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def distance_to_line(points, a, b):
    """Orthogonal distances of points (N, 2) to the infinite line through a and b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    direction = (b - a) / np.linalg.norm(b - a)
    rel = np.asarray(points, float) - a
    return np.abs(rel[:, 0] * direction[1] - rel[:, 1] * direction[0])


def segments_near(segments: Segments, a, b, tolerance_px=1.0):
    """Indices of segments whose both end points lie within tolerance of the line a-b."""
    e = segments.endpoints_px
    d1 = distance_to_line(e[:, :2], a, b)
    d2 = distance_to_line(e[:, 2:], a, b)
    return np.flatnonzero((d1 < tolerance_px) & (d2 < tolerance_px))


def test_lookup_table_is_rho_about_tile_centre():
    table = rho_lookup_table(32, 64)
    assert table.shape == (32, 32, 64) and table.dtype == np.uint8
    centre = 15.5
    theta = 10 * math.pi / 64
    rho = (3 - centre) * math.cos(theta) + (29 - centre) * math.sin(theta)
    offset = math.ceil(centre * math.sqrt(2))
    assert table[29, 3, 10] == round(rho) + offset


def test_long_oblique_edge_is_one_subpixel_segment_across_many_tiles():
    a, b = (50.3, 400.6), (600.2, 100.1)
    image = draw_polygons((480, 640), [([a, b, (639, 100.1), (639, 479), (0, 479), (0, 400.6)], 200)])
    segments = detect_segments(image)
    hits = segments_near(segments, a, b, tolerance_px=0.5)
    assert len(hits) == 1, segments.endpoints_px
    line = segments.endpoints_px[hits[0]]
    # one segment spanning (nearly) the whole drawn edge, crossing ~20 tiles
    assert np.linalg.norm(line[2:] - line[:2]) > 0.95 * math.dist(a, b)
    # sub-pixel: both end points within 0.1 px of the true line, direction within 0.02 deg
    assert distance_to_line(line.reshape(2, 2), a, b).max() < 0.1
    true_angle = math.atan2(b[1] - a[1], b[0] - a[0])
    found_angle = math.atan2(line[3] - line[1], line[2] - line[0])
    folded = (found_angle - true_angle + math.pi / 2) % math.pi - math.pi / 2
    assert abs(math.degrees(folded)) < 0.02
    assert segments.residual_px[hits[0]] < 0.2
    assert segments.support[hits[0]] > 500


@pytest.mark.parametrize("angle_deg", [0.0, 7.0, 33.0, 45.0, 61.0, 90.0, 101.0, 147.0, 178.5])
def test_edges_at_many_angles_are_found_with_their_end_points(angle_deg):
    centre = np.array([320.4, 240.7])
    direction = np.array([math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))])
    normal = np.array([-direction[1], direction[0]])
    half_length = 150.0
    a, b = centre - half_length * direction, centre + half_length * direction
    # a bright band 40 px wide whose one long side is the edge a-b
    band = [a, b, b + 40 * normal, a + 40 * normal]
    image = draw_polygons((480, 640), [(band, 190)], noise_std=2.0)
    segments = detect_segments(image)
    hits = segments_near(segments, a, b, tolerance_px=0.3)
    assert len(hits) == 1, segments.endpoints_px
    line = segments.endpoints_px[hits[0]].reshape(2, 2)
    # end points from the supporting pixels: within 2 px of the true corners (either order)
    ends = min(np.abs(line - [a, b]).max(), np.abs(line - [b, a]).max())
    assert ends < 2.0


def test_parallel_close_lines_of_opposite_polarity_are_not_merged():
    # a thin bright stripe 3 px wide: two edges 3 px apart, gradients pointing opposite ways
    a, b = (40.0, 100.3), (600.0, 180.8)
    offset = np.array([-(b[1] - a[1]), b[0] - a[0]]) / math.dist(a, b) * 3.0
    stripe = [a, b, np.add(b, offset), np.add(a, offset)]
    image = draw_polygons((480, 640), [(stripe, 220)])
    segments = detect_segments(image)
    first = segments_near(segments, a, b, tolerance_px=0.3)
    second = segments_near(segments, np.add(a, offset), np.add(b, offset), tolerance_px=0.3)
    assert len(first) == 1 and len(second) == 1
    assert first[0] != second[0]
    for index in (first[0], second[0]):
        assert segments.lengths_px[index] > 500


def test_collinear_pieces_with_a_wide_gap_stay_apart():
    left = [(20.0, 200.0), (250.0, 200.0), (250.0, 300.0), (20.0, 300.0)]
    right = [(330.0, 200.0), (620.0, 200.0), (620.0, 300.0), (330.0, 300.0)]
    image = draw_polygons((480, 640), [(left, 200), (right, 200)])
    segments = detect_segments(image)
    top = segments_near(segments, (0.0, 200.0), (640.0, 200.0), tolerance_px=0.3)
    spans = sorted((min(e[0], e[2]), max(e[0], e[2])) for e in segments.endpoints_px[top])
    assert len(spans) == 2
    assert spans[0][1] < 260 and spans[1][0] > 320


def test_blank_and_tiny_images_give_no_segments():
    for image in (np.zeros((480, 640), np.uint8), np.full((240, 320), 128, np.uint8),
                  np.full((5, 7), 9, np.uint8)):
        segments = detect_segments(image)
        assert len(segments) == 0
        assert segments.endpoints_px.shape == (0, 4)
        assert segments.support.dtype == np.int32


def test_pure_noise_gives_few_short_segments():
    image = np.random.default_rng(1).integers(0, 256, (240, 320)).astype(np.uint8)
    segments = detect_segments(image)
    assert len(segments) < 20
    assert np.all(segments.lengths_px < 60)


def test_ungated_voting_finds_the_same_edge():
    a, b = (30.2, 50.5), (300.7, 210.1)
    image = draw_polygons((240, 320), [([a, b, (319, 239), (0, 239)], 30)], background=170)
    gated = detect_segments(image)
    ungated = detect_segments(image, HoughParams(gradient_window_bins=None))
    for segments in (gated, ungated):
        hits = segments_near(segments, a, b, tolerance_px=0.15)
        assert len(hits) == 1


def test_bad_input_is_refused_with_a_clear_error():
    with pytest.raises(ValueError, match="uint8"):
        detect_segments(np.zeros((10, 10), np.float32))
    with pytest.raises(ValueError, match="2-D"):
        detect_segments(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="tile_px"):
        HoughParams(tile_px=2)


def test_numba_cache_goes_to_a_writable_user_directory(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    probe = "import os, vision.jit, numba; print(os.environ['NUMBA_CACHE_DIR']); print(numba.config.CACHE_DIR)"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", probe], env=env, cwd=root, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == [str(tmp_path / "robotd" / "numba")] * 2
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "chosen")
    out = subprocess.run([sys.executable, "-c", probe], env=env, cwd=root, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == [str(tmp_path / "chosen")] * 2


def reference_edges(grey, low, high):
    """detect_edges written out in numpy: the pixels of OpenCV's Canny map in scan order, each
    moved to the parabola peak of the gradient magnitude along its dominant gradient axis."""
    grad_x = cv2.Sobel(grey, cv2.CV_16S, 1, 0, ksize=3).astype(float)
    grad_y = cv2.Sobel(grey, cv2.CV_16S, 0, 1, ksize=3).astype(float)
    edge_map = cv2.Canny(cv2.Sobel(grey, cv2.CV_16S, 1, 0, ksize=3),
                         cv2.Sobel(grey, cv2.CV_16S, 0, 1, ksize=3), low, high)
    rows, cols = np.nonzero(edge_map)
    magnitude = np.sqrt(grad_x * grad_x + grad_y * grad_y)
    padded = np.pad(magnitude, 1)
    gx, gy = grad_x[rows, cols], grad_y[rows, cols]
    horizontal = np.abs(gx) >= np.abs(gy)
    step_x, step_y = horizontal.astype(int), (~horizontal).astype(int)
    before = padded[rows + 1 - step_y, cols + 1 - step_x]
    after = padded[rows + 1 + step_y, cols + 1 + step_x]
    centre = magnitude[rows, cols]
    curvature = before - 2.0 * centre + after
    height, width = grey.shape
    inside = np.where(horizontal, (cols > 0) & (cols < width - 1), (rows > 0) & (rows < height - 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = np.clip(0.5 * (before - after) / curvature, -0.5, 0.5)
    offset = np.where(inside & (curvature < 0.0), offset, 0.0)
    x_px = cols + np.where(horizontal, offset, 0.0)
    y_px = rows + np.where(horizontal, 0.0, offset)
    return cols, rows, x_px, y_px, np.column_stack([gx, gy]) / centre[:, None]


@pytest.mark.parametrize("shape", [(480, 640), (29, 37), (1, 13), (240, 321)])
def test_edge_pixels_match_a_numpy_reference_at_any_image_size(shape):
    # sizes that are not a multiple of 8 bytes exercise the edge-map scan's tail
    height, width = shape
    rng = np.random.default_rng(3)
    bright = [(0.3 * width, -1), (width + 1, 0.6 * height), (0.2 * width, height + 1)]
    dark = [(0.1 * width, 0.2 * height), (0.5 * width, 0.1 * height), (0.4 * width, 0.9 * height)]
    image = draw_polygons(shape, [(bright, 190), (dark, 20)], noise_std=3.0)
    image[rng.random(shape) < 0.002] = 255  # isolated dots: edge pixels at the image border too
    edges = detect_edges(image, 40.0, 100.0)
    cols, rows, x_px, y_px, unit_gradient = reference_edges(image, 40.0, 100.0)
    assert len(edges) == cols.size
    assert edges.col_px.dtype == np.int32 and edges.x_px.dtype == np.float64
    np.testing.assert_array_equal(edges.col_px, cols)
    np.testing.assert_array_equal(edges.row_px, rows)
    np.testing.assert_array_equal(edges.x_px, x_px)  # the same float64 operations: bit-equal
    np.testing.assert_array_equal(edges.y_px, y_px)
    np.testing.assert_allclose(edges.unit_gradient, unit_gradient, rtol=0, atol=1e-12)
    # direction_rad is the 1e-5 rad approximation of the unit gradient's angle
    angle_error = np.angle(np.exp(1j * (edges.direction_rad
                                        - np.arctan2(unit_gradient[:, 1], unit_gradient[:, 0]))))
    assert np.max(np.abs(angle_error), initial=0.0) < 2e-5


@pytest.mark.parametrize("blur_px", [0.0, 0.8, 1.5])
@pytest.mark.parametrize("thresholds", [(40.0, 100.0), (100.0, 40.0), (20.5, 60.7), (0.0, 10.0)])
def test_edge_pixels_are_opencvs_canny_map_on_noise(blur_px, thresholds):
    # noise at several scales puts pixels in every non-maximum-suppression sector, on ties and at
    # the borders; swapped and fractional thresholds as cv2.Canny takes them
    rng = np.random.default_rng(11)
    image = rng.integers(0, 256, (97, 131), dtype=np.uint8)
    if blur_px > 0.0:
        image = cv2.GaussianBlur(image, (0, 0), blur_px)
    edges = detect_edges(image, *thresholds)
    edge_map = cv2.Canny(cv2.Sobel(image, cv2.CV_16S, 1, 0, ksize=3), cv2.Sobel(image, cv2.CV_16S, 0, 1, ksize=3),
                         *thresholds)
    rows, cols = np.nonzero(edge_map)
    assert cols.size > 100
    np.testing.assert_array_equal(edges.row_px, rows)
    np.testing.assert_array_equal(edges.col_px, cols)

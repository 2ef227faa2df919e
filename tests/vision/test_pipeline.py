"""VisionPipeline on rendered corridors with known poses: accuracy, sign conventions, bad input."""

import math

import cv2
import numpy as np
import pytest

from robotd.drivers.sim.calibration import camera_info
from robotd.drivers.sim.render import CorridorRenderer, degrade
from robotd.drivers.sim.world import CorridorWorld
from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import (
    CameraMount,
    Corridor,
    camera_position,
    rotation_corridor_from_camera,
    vanishing_point,
    yaw_pitch_from_vanishing_point,
)
from robotd.vision.pipeline import Prior, VisionPipeline
from robotd.vision.vanishing import NoVanishingPoint, find_vanishing_point

CORRIDOR = Corridor(width_m=2.0, height_m=2.5)
WORLD = CorridorWorld.generate(CORRIDOR, length_m=60.0, seed=3)
IDEAL = CameraModel.from_dict(camera_info(640, 480, 65.0, (0.0,) * 5), source="ideal")
BARREL = CameraModel.from_dict(camera_info(640, 480, 70.0, (-0.28, 0.09, 0.0008, -0.0005, 0.0)), source="barrel")
SMALL = CameraModel.from_dict(camera_info(320, 240, 65.0, (0.0,) * 5), source="small")
MOUNT = CameraMount(height_m=0.32, pitch_rad=math.radians(4.0), forward_m=0.12, left_m=-0.02)

_renderers: dict[str, CorridorRenderer] = {}


def render(camera, x_m, y_m, yaw_deg, mount=MOUNT, exposure=1.0):
    renderer = _renderers.setdefault(camera.name, CorridorRenderer(WORLD, camera))
    return renderer.render(x_m, y_m, math.radians(yaw_deg), mount, exposure)


def pipeline(camera, mount=MOUNT, corridor=CORRIDOR):
    return VisionPipeline(camera, mount, corridor, expected_pitch_rad=None if mount is None else mount.pitch_rad)


def assert_pose(measurement, y_m, yaw_deg, pitch_deg=4.0, yaw_tol_deg=0.2, lateral_tol_m=0.03):
    assert measurement.ok, measurement.error
    assert math.degrees(measurement.yaw_rad) == pytest.approx(yaw_deg, abs=yaw_tol_deg)
    assert math.degrees(measurement.pitch_rad) == pytest.approx(pitch_deg, abs=0.3)
    assert measurement.lateral_m == pytest.approx(y_m, abs=lateral_tol_m)


@pytest.mark.parametrize("x_m,y_m,yaw_deg", [(3.0, 0.0, 0.0), (12.0, 0.35, 12.0), (20.0, -0.45, -18.0)])
def test_known_poses_on_rendered_corridor(x_m, y_m, yaw_deg):
    measurement = pipeline(IDEAL).measure(render(IDEAL, x_m, y_m, yaw_deg), t_capture_s=12.5)
    assert_pose(measurement, y_m, yaw_deg)
    assert measurement.t_capture_s == 12.5
    assert len(measurement.corners) >= 1
    assert measurement.cov.shape == (2, 2) and np.all(np.linalg.eigvalsh(measurement.cov) > 0)
    assert set(measurement.timings_s) == {"edges", "lines", "vp", "matching", "total"}
    assert measurement.lines_px.shape[1] == 4 and len(measurement.line_classes) == len(measurement.lines_px)


def test_signs_left_of_centre_is_positive_lateral_and_turning_left_is_positive_yaw():
    measure = pipeline(IDEAL).measure
    left = measure(render(IDEAL, 8.0, 0.4, 0.0))
    right = measure(render(IDEAL, 8.0, -0.4, 0.0))
    turned_left = measure(render(IDEAL, 8.0, 0.0, 10.0))
    turned_right = measure(render(IDEAL, 8.0, 0.0, -10.0))
    assert left.ok and right.ok and turned_left.ok and turned_right.ok
    assert left.lateral_m > 0.3 and right.lateral_m < -0.3
    assert turned_left.yaw_rad > math.radians(9) and turned_right.yaw_rad < math.radians(-9)
    assert turned_left.vp_px[0] > IDEAL.cx > turned_right.vp_px[0]   # turning left moves the VP right


def test_lens_distortion_from_camera_info_is_undone():
    measurement = pipeline(BARREL).measure(render(BARREL, 10.0, 0.2, 8.0))
    assert_pose(measurement, 0.2, 8.0, yaw_tol_deg=0.3)
    # reported lines stay in the distorted input image: a long line's ends lie on its curve
    assert np.all(measurement.lines_px >= -1) and np.all(measurement.lines_px[:, [0, 2]] <= 640)


def test_small_degraded_image():
    image = degrade(render(SMALL, 15.0, -0.25, -6.0, exposure=0.7), np.random.default_rng(1),
                    noise_std=3.0, motion_blur_px=2.0, blur_sigma_px=0.5, jpeg_quality=80)
    assert_pose(pipeline(SMALL).measure(image), -0.25, -6.0, yaw_tol_deg=0.3, lateral_tol_m=0.04)


def test_prior_gives_the_same_answer():
    image = render(IDEAL, 12.0, 0.35, 12.0)
    prior = Prior(yaw_rad=math.radians(10.0), lateral_m=0.25, cov=np.diag([math.radians(3.0) ** 2, 0.15**2]))
    without, with_prior = pipeline(IDEAL).measure(image), pipeline(IDEAL).measure(image, prior)
    assert with_prior.ok and with_prior.lateral_m == pytest.approx(without.lateral_m, abs=1e-3)


def test_colour_image_is_converted_to_grey():
    grey = render(IDEAL, 12.0, 0.35, 12.0)
    colour = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    a, b = pipeline(IDEAL).measure(grey), pipeline(IDEAL).measure(colour)
    assert b.ok and b.lateral_m == a.lateral_m and b.yaw_rad == a.yaw_rad


def test_without_corridor_gives_yaw_and_pitch_only():
    measurement = pipeline(IDEAL, mount=None, corridor=None).measure(render(IDEAL, 12.0, 0.35, 12.0))
    assert measurement.ok and measurement.lateral_m is None
    assert math.degrees(measurement.yaw_rad) == pytest.approx(12.0, abs=0.2)
    assert math.isinf(measurement.cov[1, 1]) and 0 < measurement.cov[0, 0] < math.radians(0.5) ** 2


def test_wrong_camera_height_is_not_reported_as_a_good_lateral():
    told = CameraMount(height_m=0.45, pitch_rad=MOUNT.pitch_rad, forward_m=MOUNT.forward_m, left_m=MOUNT.left_m)
    for y_m, yaw_deg in [(0.35, 12.0), (-0.45, -18.0), (0.0, 0.0)]:
        measurement = pipeline(IDEAL, mount=told).measure(render(IDEAL, 12.0, y_m, yaw_deg))
        assert not measurement.ok or abs(measurement.lateral_m - y_m) <= 0.15


def test_wrong_pitch_calibration_is_rejected():
    measurement = VisionPipeline(IDEAL, MOUNT, CORRIDOR, expected_pitch_rad=math.radians(12.0)).measure(
        render(IDEAL, 12.0, 0.0, 0.0))
    # the whole-image VP disagrees with the calibration; the retry gated by the calibrated pitch
    # finds no corridor VP that the corner lines confirm either
    assert not measurement.ok and measurement.cov is None


@pytest.mark.parametrize("image,words", [
    (np.zeros((240, 320), np.uint8), "240"),                       # size differs from the calibration
    (np.full((480, 640), 128, np.uint8), "blank"),
    (np.zeros((480, 640), np.float32), "dtype"),
    (np.zeros((480, 640, 2), np.uint8), "shape"),
    ([[0, 1], [2, 3]], "numpy"),
    (np.tile(np.linspace(0, 255, 640).astype(np.uint8), (480, 1)), "featureless"),
])
def test_bad_images_give_a_reason_not_an_exception(image, words):
    measurement = pipeline(IDEAL).measure(image)
    assert not measurement.ok and measurement.cov is None and measurement.lateral_m is None
    assert words in measurement.error


@pytest.mark.parametrize("x_m,y_m,yaw_deg", [(8.0, 0.2, -5.0), (16.0, 0.3, -10.0)])
def test_one_wall_gives_y_from_its_corner_and_baseboard_top_or_with_a_tight_prior(x_m, y_m, yaw_deg):
    image = render(IDEAL, x_m, y_m, yaw_deg).copy()
    image[:, :300] = 90   # the left wall hidden (as by a passer-by): only the right wall's lines remain
    measure = pipeline(IDEAL).measure
    # the right wall's floor corner and baseboard top give y; where a floor seam beside them fits
    # as well, the frame is ambiguous alone and a tracking prior chooses
    alone = measure(image)
    assert (alone.ok and abs(alone.lateral_m - y_m) < 0.05) or "ambiguous" in alone.error
    tracking = Prior(yaw_rad=math.radians(yaw_deg + 0.3), lateral_m=y_m + 0.02,
                     cov=np.diag([math.radians(0.5) ** 2, 0.03**2]))
    assert_pose(measure(image, tracking), y_m, yaw_deg)


def _project(camera, x_m, y_m, yaw_rad, points_m):
    """Undistorted pixels (N, 2) of corridor-frame points seen from a robot pose with MOUNT."""
    rotation = rotation_corridor_from_camera(yaw_rad, MOUNT.pitch_rad)
    rays = (np.asarray(points_m, dtype=np.float64) - camera_position(x_m, y_m, yaw_rad, MOUNT)) @ rotation
    pixels = rays @ np.asarray(camera.K).T
    return pixels[:, :2] / pixels[:, 2:]


def _segments(camera, x_m, y_m, yaw_rad, ends_m):
    """Segments (N, 4) of corridor-frame end-point pairs (N, 2, 3), with Hough-like support and residuals."""
    pixels = _project(camera, x_m, y_m, yaw_rad, np.asarray(ends_m, dtype=np.float64).reshape(-1, 3))
    lines = pixels.reshape(-1, 4)
    support = np.linalg.norm(lines[:, 2:] - lines[:, :2], axis=1)
    return lines, support, np.full(len(lines), 0.3)


def _door_edges(y_m, xs_m):
    return [((x, y_m, 0.1), (x, y_m, 2.0)) for x in xs_m]


def test_two_corridor_lines_and_the_calibrated_horizon_give_the_vp():
    """Only the two floor corners run along the corridor (the door edges are vertical): the search
    finds the vertical, the pitch retry too few lines, and the two lines meeting on the horizon the VP."""
    yaw_rad = math.radians(7.0)
    half = CORRIDOR.width_m / 2
    ends = [((3.0, half, 0.0), (7.0, half, 0.0)), ((3.5, -half, 0.0), (8.0, -half, 0.0))]
    ends += _door_edges(half, (4.0, 5.5, 7.0)) + _door_edges(-half, (4.5, 6.0, 7.5))
    lines, support, residual = _segments(IDEAL, 0.0, 0.1, yaw_rad, ends)
    vision = pipeline(IDEAL)
    weights = support / residual**2
    assert isinstance(find_vanishing_point(lines, weights, IDEAL, vision._vanishing_prior(None)), NoVanishingPoint)
    found, error, from_pair = vision._vanishing_step(lines, support, residual, weights, None)
    assert error is None and from_pair, error
    assert sorted(found.inliers) == [0, 1]
    truth = vanishing_point(IDEAL, yaw_rad, MOUNT.pitch_rad)
    miss = found.point_px - truth
    assert float(miss @ np.linalg.solve(found.cov_px2, miss)) < 9.0
    yaw, pitch = yaw_pitch_from_vanishing_point(IDEAL, *found.point_px)
    assert math.degrees(yaw) == pytest.approx(7.0, abs=0.05)
    assert math.degrees(pitch) == pytest.approx(4.0, abs=0.05)
    assert np.all(np.linalg.eigvalsh(found.cov_px2) > 0)


def _towards(start, target, reach):
    """A segment from ``start`` a share ``reach`` of the way to ``target`` (pixels)."""
    start, target = np.asarray(start, dtype=np.float64), np.asarray(target, dtype=np.float64)
    return (*start, *(start + reach * (target - start)))


@pytest.mark.parametrize("case", ["off the horizon", "crossing", "two pairs"])
def test_two_lines_that_are_not_the_corridors_are_refused(case):
    """Two lines meeting 8 deg below the horizon, two lines crossing on it, or two pairs meeting on
    it at different points give no VP (with scene-vertical edges, which the search returns)."""
    horizon_v = IDEAL.cy - IDEAL.fy * math.tan(MOUNT.pitch_rad)
    below_v = IDEAL.cy - IDEAL.fy * math.tan(MOUNT.pitch_rad - math.radians(8.0))
    down_vp = (IDEAL.cx, IDEAL.cy + IDEAL.fy / math.tan(MOUNT.pitch_rad))
    verticals = [_towards((u, 60.0), down_vp, 0.05) for u in (60.0, 200.0, 420.0, 580.0, 120.0, 500.0)]
    on_horizon, elsewhere, below = (250.0, horizon_v), (450.0, horizon_v), (320.0, below_v)
    pairs = {"off the horizon": [_towards((100.0, 470.0), below, 0.8), _towards((600.0, 470.0), below, 0.8)],
             "crossing": [_towards((150.0, horizon_v - 60.0), on_horizon, 1.9),
                          _towards((150.0, horizon_v + 80.0), on_horizon, 1.9)],
             "two pairs": [_towards((30.0, 470.0), on_horizon, 0.8), _towards((30.0, 10.0), on_horizon, 0.8),
                           _towards((630.0, 470.0), elsewhere, 0.8), _towards((630.0, 10.0), elsewhere, 0.8)]}
    lines = np.array(pairs[case] + verticals, dtype=np.float64)
    support = np.linalg.norm(lines[:, 2:] - lines[:, :2], axis=1)
    residual = np.full(len(lines), 0.3)
    found, error, from_pair = pipeline(IDEAL)._vanishing_step(lines, support, residual, support / residual**2, None)
    assert not from_pair and error is not None and "pairs of lines meet on the calibrated horizon" in error, error


@pytest.mark.parametrize("x_m,y_m,yaw_deg,noise_seed", [(26.49510324331941, -0.07477137515092447, 4.8085380806151115, 1024983737),
                                                        (40.09026731414186, 0.2991963797161148, -7.108531010406729, 651194369),
                                                        (19.96565701393249, 0.07690764311626208, 1.112803124499095, 297556289)])
def test_degraded_render_with_two_corridor_lines_is_measured_from_the_horizon_pair(monkeypatch, x_m, y_m, yaw_deg,
                                                                                  noise_seed):
    """Degraded small renders (poses found by scanning random ones) where no search finds three
    lines along the corridor: the pair meeting on the calibrated horizon gives the VP, and the
    corner fit confirms the known pose."""
    used_pair = []
    step = VisionPipeline._vanishing_step

    def recording_step(self, *args):
        found = step(self, *args)
        used_pair.append(found[2])
        return found

    monkeypatch.setattr(VisionPipeline, "_vanishing_step", recording_step)
    image = degrade(render(SMALL, x_m, y_m, yaw_deg), np.random.default_rng(noise_seed), noise_std=5.0,
                    motion_blur_px=3.0, motion_blur_angle_rad=0.5, blur_sigma_px=0.8, jpeg_quality=70)
    measurement = pipeline(SMALL).measure(image)
    assert used_pair == [True]
    assert_pose(measurement, y_m, yaw_deg, yaw_tol_deg=0.3, lateral_tol_m=0.02)

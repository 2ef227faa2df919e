"""The simulated corridor renderer: geometry, lens distortion, signs, determinism and degradation.

Edges are checked against the camera model itself: a 3-D corner line projected with
``CameraModel.project`` must be where the rendered intensity step is, to a fraction of a pixel.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from robotd.drivers.sim.render import CorridorRenderer, degrade, motion_blur_kernel
from robotd.drivers.sim.world import (
    END_WALL,
    LEFT_WALL,
    START_WALL,
    CeilingLight,
    CorridorWorld,
    Door,
    EndDoor,
    Lighting,
    Surfaces,
)
from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import CameraMount, Corridor, camera_position, rotation_corridor_from_camera

WIDTH_PX, HEIGHT_PX = 320, 240
CORRIDOR = Corridor(width_m=2.0, height_m=2.5)


def make_camera(dist=(0.0, 0.0, 0.0, 0.0, 0.0), focal_px=260.0) -> CameraModel:
    K = np.array([[focal_px, 0.0, (WIDTH_PX - 1) / 2.0],
                  [0.0, focal_px, (HEIGHT_PX - 1) / 2.0],
                  [0.0, 0.0, 1.0]])
    return CameraModel(WIDTH_PX, HEIGHT_PX, K, np.array(dist, dtype=float), name="test")


PINHOLE = make_camera()
# barrel distortion of a cheap wide-angle USB camera
DISTORTED = make_camera(dist=(-0.28, 0.09, 0.001, -0.0005, 0.0))
# ROS's other two models: a ~120 deg fisheye (equidistant) with a small skew in K, and a wide lens
# calibrated with the 8-term rational model
FISHEYE = CameraModel(WIDTH_PX, HEIGHT_PX, np.array([[150.0, 0.2, 160.6], [0.0, 150.5, 119.1], [0.0, 0.0, 1.0]]),
                      np.array([0.03, -0.012, 0.004, -0.0008]), "fisheye", "equidistant")
RATIONAL = CameraModel(WIDTH_PX, HEIGHT_PX, np.array([[190.0, 0.0, 159.3], [0.0, 189.5, 120.7], [0.0, 0.0, 1.0]]),
                       np.array([0.9, 0.15, 0.0006, -0.0004, 0.002, 1.25, 0.35, 0.01]), "rational",
                       "rational_polynomial")


def plain_world(**surfaces) -> CorridorWorld:
    return CorridorWorld(CORRIDOR, length_m=40.0, surfaces=Surfaces(**surfaces))


def project_corner_row(camera, pose, mount, y_m, z_m, row_px):
    """Column where the 3-D line {(x, y_m, z_m)} crosses image row ``row_px`` (distorted pixels)."""
    x_m, y_robot_m, yaw_rad = pose
    centre = camera_position(x_m, y_robot_m, yaw_rad, mount)
    rotation = rotation_corridor_from_camera(yaw_rad, mount.pitch_rad)
    xs = np.linspace(centre[0] + 0.3, centre[0] + 30.0, 20000)
    points = np.column_stack([xs, np.full_like(xs, y_m), np.full_like(xs, z_m)])
    cam = (points - centre) @ rotation          # rows: R^T (P - C)
    cam = cam[cam[:, 2] > 0.05]
    pixels = camera.project(cam)
    order = np.argsort(pixels[:, 1])
    return float(np.interp(row_px, pixels[order, 1], pixels[order, 0]))


def step_column(row, guess_px, half_window_px=6):
    """Sub-pixel position of the one intensity step in a profile within half_window_px of guess_px.

    A pixel's value is the share of its square on either side of the edge, so summed over a window
    whose ends lie fully on each side the shares give the edge's distance from the window's start,
    at any edge slope: exact for a straight, anti-aliased edge.
    """
    lo = int(round(guess_px)) - half_window_px
    hi = int(round(guess_px)) + half_window_px
    profile = row[lo:hi + 1].astype(float)
    first, last = profile[0], profile[-1]
    assert abs(first - last) > 20, f"no step near {guess_px:.1f}: {profile}"
    share_first = (profile - last) / (first - last)
    assert np.all((share_first > -0.05) & (share_first < 1.05)), f"not one clean step: {profile}"
    return lo - 0.5 + float(share_first.sum())


POSE = (0.0, 0.17, 0.12)                           # x_m, y_m, yaw_rad: left of centre, turned left
MOUNT = CameraMount(height_m=0.42, pitch_rad=0.06, forward_m=0.1, left_m=-0.02)


@pytest.mark.parametrize("camera", [PINHOLE, DISTORTED, FISHEYE, RATIONAL],
                         ids=["pinhole", "distorted", "fisheye", "rational"])
@pytest.mark.parametrize("supersample", [1, 2])
def test_floor_corners_are_where_the_camera_model_projects_them(camera, supersample):
    image = CorridorRenderer(plain_world(), camera, supersample).render(*POSE, MOUNT)
    errors = []
    for _name, y_m in (("floor_left", CORRIDOR.width_m / 2), ("floor_right", -CORRIDOR.width_m / 2)):
        for row in range(126, 236, 6):
            expected = project_corner_row(camera, POSE, MOUNT, y_m, 0.0, row)
            if not 8 < expected < WIDTH_PX - 9:
                continue
            errors.append(step_column(image[row], expected) - expected)
    assert len(errors) >= 6
    assert np.max(np.abs(errors)) < 0.05, errors


def test_distortion_moves_the_corner_as_the_camera_model_says():
    """The same pose through a distorted lens puts the corner pixels away from the pinhole line."""
    pose = (0.0, 0.0, 0.0)
    image = CorridorRenderer(plain_world(), DISTORTED, 2).render(*pose, MOUNT)
    shifts = []
    for row in (140, 150, 160):
        pinhole_px = project_corner_row(PINHOLE, pose, MOUNT, CORRIDOR.width_m / 2, 0.0, row)
        distorted_px = project_corner_row(DISTORTED, pose, MOUNT, CORRIDOR.width_m / 2, 0.0, row)
        shifts.append(abs(distorted_px - pinhole_px))
        assert step_column(image[row], distorted_px) == pytest.approx(distorted_px, abs=0.05)
    assert max(shifts) > 2.0                     # forty times the tolerance: the lens matters


def test_baseboard_top_runs_just_inside_the_floor_corner():
    world = plain_world(baseboard_height_m=0.1, baseboard_albedo=0.1)
    image = CorridorRenderer(world, PINHOLE, 2).render(*POSE, MOUNT)
    for row in (140, 150, 160):
        expected = project_corner_row(PINHOLE, POSE, MOUNT, CORRIDOR.width_m / 2, 0.1, row)
        corner = project_corner_row(PINHOLE, POSE, MOUNT, CORRIDOR.width_m / 2, 0.0, row)
        assert abs(expected - corner) > 10.0     # a separate line, not the corner itself
        assert step_column(image[row], expected) == pytest.approx(expected, abs=0.05)


def test_door_top_runs_to_the_vanishing_point_where_projected():
    """The top of a flush door is a horizontal line along the wall: an impostor for the ceiling corner."""
    door = Door(side=LEFT_WALL, x_min_m=3.0, x_max_m=4.0, height_m=2.0, frame_width_m=0.0,
                leaf_albedo=0.3)
    world = dataclasses.replace(plain_world(wall_albedo=0.7), doors=(door,))
    pose, mount = (0.0, -0.4, 0.35), CameraMount(height_m=1.0)
    image = CorridorRenderer(world, DISTORTED, 1).render(*pose, mount)
    centre = camera_position(*pose, mount)
    rotation = rotation_corridor_from_camera(pose[2], mount.pitch_rad)
    xs = np.linspace(3.05, 3.95, 2000)
    top = np.column_stack([xs, np.full_like(xs, CORRIDOR.width_m / 2), np.full_like(xs, 2.0)])
    pixels = DISTORTED.project((top - centre) @ rotation)
    checked = 0
    for column in range(int(pixels[:, 0].min()) + 2, int(pixels[:, 0].max()) - 1, 3):
        expected = float(np.interp(column, pixels[:, 0], pixels[:, 1]))
        assert step_column(image[:, column], expected, 4) == pytest.approx(expected, abs=0.05)
        checked += 1
    assert checked >= 5


def test_centred_level_camera_sees_a_left_right_symmetric_corridor():
    mount = CameraMount(height_m=0.4, pitch_rad=0.0)
    image = CorridorRenderer(plain_world(), PINHOLE, 1).render(0.0, 0.0, 0.0, mount).astype(int)
    assert np.abs(image - image[:, ::-1]).max() <= 1
    moved = CorridorRenderer(plain_world(), PINHOLE, 1).render(0.0, 0.3, 0.0, mount).astype(int)
    assert np.abs(moved - moved[:, ::-1]).max() > 50


def end_wall_centroid(camera, yaw_rad, pitch_rad):
    world = CorridorWorld(CORRIDOR, length_m=8.0, x_min_m=-1.0,
                          surfaces=Surfaces(wall_albedo=0.7, floor_albedo=0.3, ceiling_albedo=0.9,
                                            end_wall_albedo=0.5))
    image = CorridorRenderer(world, camera, 1).render(0.0, 0.0, yaw_rad, CameraMount(1.25, pitch_rad))
    rows, cols = np.nonzero(np.abs(image.astype(int) - round(0.5 * 255)) <= 1)
    assert rows.size > 100
    return cols.mean(), rows.mean()


def test_turning_left_moves_the_vanishing_point_right_and_looking_down_moves_it_up():
    """Camera at mid-height on the centreline: the end wall is centred on the vanishing point."""
    u0, v0 = end_wall_centroid(PINHOLE, 0.0, 0.0)
    assert u0 == pytest.approx(PINHOLE.cx, abs=0.5) and v0 == pytest.approx(PINHOLE.cy, abs=0.5)
    u_left, _ = end_wall_centroid(PINHOLE, 0.1, 0.0)
    # the VP is at cx + fx tan(yaw); the end wall's centre, 7 m ahead, projects close to it
    assert u_left - PINHOLE.cx == pytest.approx(PINHOLE.fx * math.tan(0.1), rel=0.1)
    _, v_down = end_wall_centroid(PINHOLE, 0.0, 0.1)
    assert PINHOLE.cy - v_down == pytest.approx(PINHOLE.fy * math.tan(0.1), rel=0.05)


def test_rendering_is_deterministic():
    world = CorridorWorld.generate(CORRIDOR, length_m=30.0, seed=7)
    first = CorridorRenderer(world, DISTORTED, 1).render(1.0, -0.2, -0.15, MOUNT)
    again = CorridorRenderer(CorridorWorld.generate(CORRIDOR, length_m=30.0, seed=7), DISTORTED, 1)
    assert np.array_equal(first, again.render(1.0, -0.2, -0.15, MOUNT))
    other = CorridorRenderer(CorridorWorld.generate(CORRIDOR, length_m=30.0, seed=8), DISTORTED, 1)
    assert not np.array_equal(first, other.render(1.0, -0.2, -0.15, MOUNT))


def test_generated_world_has_the_details_in_place():
    world = CorridorWorld.generate(CORRIDOR, length_m=60.0, seed=3)
    assert world == CorridorWorld.generate(CORRIDOR, length_m=60.0, seed=3)
    assert len(world.doors) >= 6 and len(world.lights) >= 10
    assert 0.08 <= world.surfaces.baseboard_height_m <= 0.12
    for side in (1, -1):
        doors = sorted((d for d in world.doors if d.side == side), key=lambda d: d.x_min_m)
        for a, b in zip(doors, doors[1:]):
            assert a.x_max_m + a.frame_width_m < b.x_min_m - b.frame_width_m
        for door in doors:
            assert door.height_m + door.frame_width_m < CORRIDOR.height_m
            for poster in world.posters:
                if poster.side == side:
                    assert (poster.x_max_m < door.x_min_m - door.frame_width_m
                            or poster.x_min_m > door.x_max_m + door.frame_width_m)
    for light in world.lights:
        assert -CORRIDOR.width_m / 2 < light.y_min_m < light.y_max_m < CORRIDOR.width_m / 2


def test_recessed_door_shows_its_jamb_and_a_flush_door_does_not():
    """Looking obliquely at a recessed opening, the near jamb is visible between frame and leaf."""
    door = dict(side=LEFT_WALL, x_min_m=4.0, x_max_m=4.9, height_m=2.0, frame_width_m=0.0,
                leaf_albedo=0.3, frame_albedo=0.9)
    mount = CameraMount(height_m=1.0)
    jamb_level = round(0.9 * 0.75 * 255)           # frame albedo in the recess's shade

    def jamb_pixels(recess_m):
        world = dataclasses.replace(plain_world(wall_albedo=0.6),
                                    doors=(Door(recess_m=recess_m, **door),))
        image = CorridorRenderer(world, PINHOLE, 1).render(0.0, -0.5, 0.0, mount)
        return int(np.count_nonzero(np.abs(image.astype(int) - jamb_level) <= 1))

    assert jamb_pixels(0.2) > 200
    assert jamb_pixels(0.0) == 0


def test_floor_is_brightest_under_a_light_and_dims_with_distance():
    """Looking straight down the centreline: fittings 4 m and 10 m ahead, falloff with distance."""
    lighting = Lighting(ambient=0.5, light_reach_m=1.0, falloff_depth=0.4, falloff_distance_m=10.0)
    light = CeilingLight(x_min_m=3.7, x_max_m=4.3, y_min_m=-0.15, y_max_m=0.15, radiance=1.5)
    far_light = dataclasses.replace(light, x_min_m=9.7, x_max_m=10.3)
    world = dataclasses.replace(plain_world(), lights=(light, far_light), lighting=lighting)
    mount = CameraMount(height_m=0.4)
    image = CorridorRenderer(world, PINHOLE, 1).render(0.0, 0.0, 0.0, mount).astype(float)
    camera_z_m = mount.height_m

    def floor_row(distance_m):                  # image row of the floor point straight ahead
        return int(round(PINHOLE.cy + PINHOLE.fy * camera_z_m / distance_m))

    column = int(round(PINHOLE.cx))
    under, beyond = image[floor_row(4.0), column], image[floor_row(2.0), column]
    # the pool under the fitting has twice the ambient light (ambient 0.5 + 0.5)
    falloff = [1.0 - 0.4 * r * r / (r * r + 100.0) for r in (4.0, 2.0)]
    assert under / beyond == pytest.approx(2.0 * falloff[0] / falloff[1], rel=0.03)
    ceiling_row = int(round(PINHOLE.cy - PINHOLE.fy * (CORRIDOR.height_m - camera_z_m) / 10.0))
    assert image[ceiling_row, column] == 255      # the fitting itself saturates


def test_exposure_gain_scales_the_image():
    renderer = CorridorRenderer(plain_world(), PINHOLE, 1)
    full = renderer.render(*POSE, MOUNT).astype(float)
    half = renderer.render(*POSE, MOUNT, exposure_gain=0.5).astype(float)
    assert np.abs(half - full / 2).max() <= 1.0


def test_bad_poses_and_arguments_are_refused_with_the_reason():
    renderer = CorridorRenderer(plain_world(), PINHOLE, 1)
    with pytest.raises(ValueError, match="outside the corridor"):
        renderer.render(0.0, 1.2, 0.0, MOUNT)
    with pytest.raises(ValueError, match="outside the corridor"):
        renderer.render(0.0, 0.0, 0.0, CameraMount(height_m=3.0))
    with pytest.raises(ValueError, match="yaw_rad must be finite"):
        renderer.render(0.0, 0.0, float("nan"), MOUNT)
    with pytest.raises(ValueError, match="supersample"):
        CorridorRenderer(plain_world(), PINHOLE, 0)
    with pytest.raises(ValueError, match="length_m"):
        CorridorWorld(CORRIDOR, length_m=-1.0)
    with pytest.raises(ValueError, match="Surfaces.tile_width_m"):
        CorridorWorld(CORRIDOR, length_m=10.0, surfaces=Surfaces(tile_width_m=-0.3))
    with pytest.raises(ValueError, match="Lighting.falloff_distance_m"):
        CorridorWorld(CORRIDOR, length_m=10.0, lighting=Lighting(falloff_distance_m=0.0))


def test_degrade_keeps_shape_and_type_and_adds_the_requested_noise():
    flat = np.full((HEIGHT_PX, WIDTH_PX), 120, dtype=np.uint8)
    noisy = degrade(flat, np.random.default_rng(1), noise_std=4.0)
    assert noisy.shape == flat.shape and noisy.dtype == np.uint8
    assert np.std(noisy.astype(float)) == pytest.approx(4.0, rel=0.05)
    assert np.array_equal(noisy, degrade(flat, np.random.default_rng(1), noise_std=4.0))
    assert np.array_equal(degrade(flat, np.random.default_rng(1)), flat)


def test_motion_blur_spreads_an_edge_along_its_direction_only():
    image = np.zeros((60, 60), dtype=np.uint8)
    image[:, 30:] = 200
    horizontal = degrade(image, np.random.default_rng(0), motion_blur_px=8.0)
    ramp = np.nonzero((horizontal[30] > 5) & (horizontal[30] < 195))[0]
    assert 6 <= ramp.size <= 9
    vertical = degrade(image, np.random.default_rng(0), motion_blur_px=8.0,
                       motion_blur_angle_rad=math.pi / 2)
    assert np.array_equal(vertical, image)
    kernel = motion_blur_kernel(5.5, 0.3)
    assert kernel.sum() == pytest.approx(1.0) and kernel.shape[0] % 2 == 1


def test_blur_and_jpeg_change_pixels_but_keep_the_picture():
    image = CorridorRenderer(CorridorWorld.generate(CORRIDOR, 30.0, seed=2), PINHOLE, 1).render(
        *POSE, MOUNT)
    rng = np.random.default_rng(0)
    for kwargs in ({"blur_sigma_px": 1.0}, {"jpeg_quality": 40}):
        out = degrade(image, rng, **kwargs)
        assert out.shape == image.shape and out.dtype == np.uint8
        difference = np.abs(out.astype(int) - image.astype(int))
        assert difference.max() > 10 and difference.mean() < 4


@pytest.mark.parametrize("kwargs, match", [
    ({"noise_std": -1.0}, "noise_std"),
    ({"motion_blur_px": float("inf")}, "motion_blur_px"),
    ({"jpeg_quality": 0}, "jpeg_quality"),
])
def test_degrade_refuses_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        degrade(np.zeros((4, 4), np.uint8), np.random.default_rng(0), **kwargs)
    with pytest.raises(ValueError, match="2-D uint8"):
        degrade(np.zeros((4, 4), np.float32), np.random.default_rng(0))


@pytest.mark.parametrize("model,K,dist", [
    ("equidistant", [[300.0, 0.4, 321.3], [0.0, 301.0, 238.2], [0.0, 0.0, 1.0]], (0.03, -0.012, 0.004, -0.0008)),
    ("rational_polynomial", [[380.0, 0.0, 318.7], [0.0, 379.0, 241.4], [0.0, 0.0, 1.0]],
     (0.9, 0.15, 0.0006, -0.0004, 0.002, 1.25, 0.35, 0.01)),
])
def test_frames_rendered_through_each_lens_model_measure_the_known_pose(model, K, dist):
    """The renderer applies the camera model's own distortion, so the real pipeline, given the same
    camera_info, measures the pose the frame was rendered at."""
    from robotd.vision.pipeline import VisionPipeline

    info = {"image_width": 640, "image_height": 480, "distortion_model": model,
            "camera_matrix": {"rows": 3, "cols": 3, "data": [v for row in K for v in row]},
            "distortion_coefficients": {"rows": 1, "cols": len(dist), "data": list(dist)}}
    camera = CameraModel.from_dict(info, source=model)
    world = CorridorWorld.generate(CORRIDOR, length_m=60.0, seed=3)
    mount = CameraMount(height_m=0.32, pitch_rad=math.radians(4.0), forward_m=0.12, left_m=-0.02)
    renderer = CorridorRenderer(world, camera)
    pipeline = VisionPipeline(camera, mount, CORRIDOR, expected_pitch_rad=mount.pitch_rad)
    for x_m, y_m, yaw_deg in ((10.0, 0.2, 8.0), (20.0, -0.4, -15.0), (5.0, 0.0, 0.0)):
        measurement = pipeline.measure(renderer.render(x_m, y_m, math.radians(yaw_deg), mount))
        assert measurement.ok, measurement.error
        assert math.degrees(measurement.yaw_rad) == pytest.approx(yaw_deg, abs=0.5)
        assert math.degrees(measurement.pitch_rad) == pytest.approx(4.0, abs=0.3)
        assert measurement.lateral_m == pytest.approx(y_m, abs=0.03)


# --- end walls ----------------------------------------------------------------------------------------
def project_point(camera, pose, mount, point_m) -> np.ndarray:
    """Distorted pixel (u, v) of a corridor-frame point seen from ``pose``."""
    centre = camera_position(*pose, mount)
    cam = (np.asarray(point_m, float) - centre) @ rotation_corridor_from_camera(pose[2], mount.pitch_rad)
    return camera.project(cam.reshape(1, 3))[0]


def test_an_end_wall_closes_the_corridor_where_the_camera_model_projects_it():
    """Facing an end wall 8 m away (the whole of it in this narrow view): its edges with the floor, the ceiling and both side walls are
    where they project, and outside it the picture is the open corridor's."""
    surfaces = Surfaces(end_wall_albedo=0.5)
    walled = CorridorWorld(CORRIDOR, length_m=11.0, x_min_m=-1.0, surfaces=surfaces)
    pose = (2.0, 0.1, 0.0)
    image = CorridorRenderer(walled, PINHOLE, 2).render(*pose, MOUNT)
    open_image = CorridorRenderer(plain_world(end_wall_albedo=0.5), PINHOLE, 2).render(*pose, MOUNT)
    y_c = camera_position(*pose, MOUNT)[1]
    u_floor, v_floor = project_point(PINHOLE, pose, MOUNT, (10.0, y_c, 0.0))
    _, v_ceiling = project_point(PINHOLE, pose, MOUNT, (10.0, y_c, CORRIDOR.height_m))
    u_left, v_mid = project_point(PINHOLE, pose, MOUNT, (10.0, 1.0, 1.0))
    u_right, _ = project_point(PINHOLE, pose, MOUNT, (10.0, -1.0, 1.0))
    assert v_ceiling + 40 < v_floor and u_left + 60 < u_right       # a wall of some size in view
    # 0.1 px: the steps are 38-90 grey levels, so 8-bit rounding alone moves them by a few hundredths
    for u in (int(u_floor) - 10, int(u_floor), int(u_floor) + 10):
        column = image[:, u]
        assert step_column(column, v_floor) == pytest.approx(v_floor, abs=0.1)     # horizontal
        assert step_column(column, v_ceiling) == pytest.approx(v_ceiling, abs=0.1)
    for v in (int(v_mid) - 5, int(v_mid), int(v_mid) + 5):
        assert step_column(image[v], u_left) == pytest.approx(u_left, abs=0.1)      # vertical corners
        assert step_column(image[v], u_right) == pytest.approx(u_right, abs=0.1)
    # the wall's own paint inside, the open corridor's picture well outside it
    inside = image[int(v_ceiling) + 3:int(v_floor) - 2, int(u_left) + 3:int(u_right) - 2]
    assert np.all(np.abs(inside.astype(int) - round(255 * 0.5)) <= 1)
    assert np.abs(open_image[int(v_ceiling) + 3:int(v_floor) - 2, int(u_left) + 3:int(u_right) - 2]
                  .astype(int) - round(255 * 0.5)).mean() > 20
    outside = np.ones(image.shape, bool)
    outside[int(v_ceiling) - 2:int(v_floor) + 3, int(u_left) - 2:int(u_right) + 3] = False
    np.testing.assert_array_equal(image[outside], open_image[outside])


@pytest.mark.parametrize("end, pose", [(END_WALL, (2.0, 0.1, 0.0)), (START_WALL, (7.0, -0.1, math.pi))],
                         ids=["end", "start"])
def test_an_end_walls_door_is_painted_where_projected(end, pose):
    door = EndDoor(end=end, y_min_m=-0.2, y_max_m=0.4, height_m=2.0, frame_width_m=0.06, leaf_albedo=0.2,
                   frame_albedo=0.9)
    world = CorridorWorld(CORRIDOR, length_m=11.0, x_min_m=-1.0, end_doors=(door,),
                          surfaces=Surfaces(end_wall_albedo=0.5))
    image = CorridorRenderer(world, PINHOLE, 2).render(*pose, MOUNT)
    x_wall = 10.0 if end == END_WALL else -1.0
    v_row = int(project_point(PINHOLE, pose, MOUNT, (x_wall, 0.1, 1.0))[1])
    edges = [project_point(PINHOLE, pose, MOUNT, (x_wall, y_m, 1.0))[0] for y_m in (-0.26, -0.2, 0.4, 0.46)]
    for u in edges:                               # frame outside and inside, both sides
        assert step_column(image[v_row], u, half_window_px=1) == pytest.approx(u, abs=0.1)
    _, v_top = project_point(PINHOLE, pose, MOUNT, (x_wall, 0.1, 2.0 + 0.06))
    u_mid = int(project_point(PINHOLE, pose, MOUNT, (x_wall, 0.1, 1.0))[0])
    assert step_column(image[:, u_mid], v_top, half_window_px=1) == pytest.approx(v_top, abs=0.1)
    assert abs(int(image[v_row, u_mid]) - round(255 * 0.2)) <= 1            # the leaf


def test_end_doors_outside_their_wall_or_two_on_one_wall_are_refused():
    door = EndDoor(end=END_WALL, y_min_m=-0.4, y_max_m=0.4, height_m=2.0)
    with pytest.raises(ValueError, match="one door each"):
        CorridorWorld(CORRIDOR, length_m=11.0, end_doors=(door, door))
    with pytest.raises(ValueError, match="must lie inside the end wall"):
        CorridorWorld(CORRIDOR, length_m=11.0, end_doors=(dataclasses.replace(door, y_max_m=0.97),))
    with pytest.raises(ValueError, match="must lie inside the end wall"):
        CorridorWorld(CORRIDOR, length_m=11.0, end_doors=(dataclasses.replace(door, height_m=2.48),))


@pytest.mark.parametrize("seed", [2, 4])
def test_vision_measures_the_pose_facing_an_end_wall_3_to_6_m_away(seed):
    """The end wall's edges (and its door's) run across the image and are not taken for corridor
    lines: every fix is right, and nearly every frame gives one."""
    from robotd.drivers.sim.end_wall_trial import facing_end_wall

    assert len(CorridorWorld.generate(Corridor(2.0, 2.6), 11.0, seed=seed, x_min_m=-1.0).end_doors) == 2
    fixes = facing_end_wall(seed, (3.0, 4.0, 5.0, 6.0))
    assert sum(fix.ok for fix in fixes) >= 18, [fix.error for fix in fixes if not fix.ok]
    for fix in fixes:
        if fix.ok:
            assert abs(fix.yaw_error_deg) < 0.3 and abs(fix.lateral_error_m) < 0.02, fix


@pytest.mark.xfail(strict=True, reason="vision: 2.5 m from the end wall of world seed 6, at y -0.2 m and yaw 20 deg, "
                   "the pipeline gives a lateral fix 0.66 m off; at 1-2 m it gives none wrong since session 6's "
                   "matching rules (python -m robotd.drivers.sim.end_wall_trial counts them)")
def test_close_to_an_end_wall_vision_gives_a_right_fix_or_none():
    """Close to the wall the corridor lines in view are short: no fix is fine, a wrong one is not
    (it would steer a robot that is about to turn)."""
    from robotd.drivers.sim.end_wall_trial import facing_end_wall

    fixes = facing_end_wall(6, (1.0, 1.5, 2.0, 2.5))
    assert [fix for fix in fixes if fix.wrong] == []

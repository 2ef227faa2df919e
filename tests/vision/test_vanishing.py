"""Vanishing point from drawn line sets whose true vanishing point is known exactly."""

import math

import numpy as np
import pytest

from robotd.vision.camera_model import CameraModel
from robotd.vision.vanishing import (
    NoVanishingPoint,
    VanishingParams,
    VanishingPoint,
    VanishingPrior,
    find_vanishing_point,
)

CAMERA = CameraModel(640, 480, np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]),
                     np.zeros(5), "test")


def lines_through(vp_px, count, rng, noise_px=0.0, length_px=(40.0, 200.0)):
    """Segments inside the image whose extensions pass through vp_px (plus end-point noise)."""
    lines = []
    while len(lines) < count:
        start = rng.uniform([20, 20], [620, 460])
        towards = np.asarray(vp_px, float) - start
        direction = towards / np.linalg.norm(towards)
        end = start + rng.uniform(*length_px) * direction
        if np.all((end >= 0) & (end <= [639, 479])):
            lines.append(np.concatenate([start, end]))
    lines = np.array(lines)
    return lines + rng.normal(0.0, noise_px, lines.shape) if noise_px else lines


def random_lines(count, rng):
    start = rng.uniform([20, 20], [620, 460], (count, 2))
    angle = rng.uniform(0, math.pi, count)
    end = start + rng.uniform(40, 150, (count, 1)) * np.column_stack([np.cos(angle), np.sin(angle)])
    return np.column_stack([start, end])


def weights_for(lines):
    length = np.hypot(lines[:, 2] - lines[:, 0], lines[:, 3] - lines[:, 1])
    return length**2 / np.max(length**2)  # end-point noise: angle variance ~ 1 / L^2


def manhattan_scene(yaw_rad, pitch_rad, rng, per_direction=25):
    """Segments of a box-like scene with three orthogonal directions; returns lines and the forward
    direction's VP (pixels)."""
    cy, sy, cp, sp = math.cos(yaw_rad), math.sin(yaw_rad), math.cos(pitch_rad), math.sin(pitch_rad)
    # camera axes (right, down, forward) in a world with x forward, y left, z up
    forward = np.array([cy * cp, sy * cp, -sp])
    right = np.array([sy, -cy, 0.0])
    down = np.cross(forward, right)
    world_to_camera = np.vstack([right, down, forward])
    lines = []
    for axis in np.eye(3):
        found = 0
        while found < per_direction:
            start_world = rng.uniform([2.0, -3.0, -1.5], [12.0, 3.0, 1.5])
            ends_cam = [world_to_camera @ start_world, world_to_camera @ (start_world + 0.8 * axis)]
            if min(e[2] for e in ends_cam) < 0.5:
                continue
            pixels = [CAMERA.K @ e / e[2] for e in ends_cam]
            segment = np.array([pixels[0][0], pixels[0][1], pixels[1][0], pixels[1][1]])
            inside = np.all((segment[[0, 2]] >= 0) & (segment[[0, 2]] <= 639)
                            & (segment[[1, 3]] >= 0) & (segment[[1, 3]] <= 479))
            if inside and math.hypot(*(segment[2:] - segment[:2])) > 30:
                lines.append(segment)
                found += 1
    vp = CAMERA.K @ (world_to_camera @ np.array([1.0, 0.0, 0.0]))
    return np.array(lines), vp[:2] / vp[2]


def test_prior_gates_out_outliers_and_finds_the_point_exactly():
    rng = np.random.default_rng(3)
    vp = np.array([410.0, 205.0])
    true_lines = lines_through(vp, 30, rng)
    lines = np.vstack([true_lines, random_lines(30, rng)])
    prior = VanishingPrior(point_px=vp + [6.0, -4.0], cov_px2=np.diag([30.0, 30.0]))
    found = find_vanishing_point(lines, weights_for(lines), CAMERA, prior)
    assert isinstance(found, VanishingPoint)
    np.testing.assert_allclose(found.point_px, vp, atol=1e-6)
    assert set(range(30)) <= set(found.inliers.tolist())
    # a random line may pass the VP by chance, but not many
    assert len(found.inliers) < 34
    assert np.all(np.linalg.eigvalsh(found.cov_px2) > 0)


def test_noisy_lines_give_an_accurate_point_and_an_honest_covariance():
    vp = np.array([250.0, 215.0])
    errors, covariances = [], []
    for trial in range(60):
        rng = np.random.default_rng(100 + trial)
        lines = lines_through(vp, 20, rng, noise_px=0.3)
        prior = VanishingPrior(point_px=vp + [3.0, 2.0], cov_px2=np.diag([100.0, 100.0]))
        found = find_vanishing_point(lines, weights_for(lines), CAMERA, prior)
        assert isinstance(found, VanishingPoint)
        errors.append(found.point_px - vp)
        covariances.append(found.cov_px2)
    errors = np.array(errors)
    assert np.median(np.linalg.norm(errors, axis=1)) < 1.0
    # the reported covariance matches the scatter: mean Mahalanobis^2 near 2 (its dimension)
    mahalanobis2 = [e @ np.linalg.solve(c, e) for e, c in zip(errors, covariances)]
    assert 1.0 < np.mean(mahalanobis2) < 4.0


def test_far_vanishing_point_is_handled_on_the_sphere():
    rng = np.random.default_rng(5)
    vp = np.array([20000.0, 260.0])  # almost parallel lines in the image, 88.6 deg off axis
    lines = lines_through(vp, 15, rng)
    prior = VanishingPrior(point_px=vp + [500.0, 0.0], cov_px2=np.diag([1e6, 100.0]))
    found = find_vanishing_point(lines, weights_for(lines), CAMERA, prior)
    assert isinstance(found, VanishingPoint)
    ray_true = np.linalg.solve(CAMERA.K, [*vp, 1.0])
    ray_found = np.linalg.solve(CAMERA.K, [*found.point_px, 1.0])
    cosine = ray_true @ ray_found / np.linalg.norm(ray_true) / np.linalg.norm(ray_found)
    assert math.degrees(math.acos(min(1.0, cosine))) < 1e-4


@pytest.mark.parametrize("yaw_deg, pitch_deg", [(0.0, 0.0), (12.0, 4.0), (-20.0, -3.0), (24.0, 8.0)])
def test_search_without_prior_returns_the_forward_direction_of_a_manhattan_scene(yaw_deg, pitch_deg):
    rng = np.random.default_rng(abs(int(yaw_deg * 10 + pitch_deg)))
    lines, forward_vp = manhattan_scene(math.radians(yaw_deg), math.radians(pitch_deg), rng)
    noisy = lines + rng.normal(0.0, 0.2, lines.shape)
    clutter = random_lines(25, rng)
    all_lines = np.vstack([noisy, clutter])
    found = find_vanishing_point(all_lines, weights_for(all_lines), CAMERA)
    assert isinstance(found, VanishingPoint)
    assert np.linalg.norm(found.point_px - forward_vp) < 2.0
    # the inliers are the forward lines (the first 25); a few others may happen to point at it
    assert set(range(25)) <= set(found.inliers.tolist())
    assert len(found.inliers) <= 25 + 6


def test_too_few_lines_is_no_vanishing_point():
    rng = np.random.default_rng(0)
    two = lines_through([300.0, 200.0], 2, rng)
    result = find_vanishing_point(two, np.ones(2), CAMERA)
    assert isinstance(result, NoVanishingPoint) and "need 3" in result.reason
    prior = VanishingPrior(np.array([300.0, 200.0]), np.eye(2))
    assert isinstance(find_vanishing_point(two, np.ones(2), CAMERA, prior), NoVanishingPoint)
    empty = find_vanishing_point(np.zeros((0, 4)), np.zeros(0), CAMERA)
    assert isinstance(empty, NoVanishingPoint)


def test_prior_far_from_every_line_is_no_vanishing_point():
    rng = np.random.default_rng(1)
    lines = lines_through([320.0, 240.0], 20, rng)
    prior = VanishingPrior(np.array([600.0, 30.0]), np.diag([4.0, 4.0]))
    result = find_vanishing_point(lines, weights_for(lines), CAMERA, prior)
    assert isinstance(result, NoVanishingPoint)


def test_zero_weight_and_degenerate_lines_are_ignored():
    rng = np.random.default_rng(2)
    vp = np.array([330.0, 250.0])
    lines = np.vstack([lines_through(vp, 10, rng), [[5.0, 5.0, 5.0, 5.0]], random_lines(1, rng)])
    weights = np.ones(len(lines))
    weights[-1] = 0.0
    found = find_vanishing_point(lines, weights, CAMERA, VanishingPrior(vp, np.diag([50.0, 50.0])))
    assert isinstance(found, VanishingPoint)
    assert 10 not in found.inliers and 11 not in found.inliers
    np.testing.assert_allclose(found.point_px, vp, atol=1e-6)


def test_mismatched_weights_and_bad_params_are_refused():
    with pytest.raises(ValueError, match="weights"):
        find_vanishing_point(np.zeros((3, 4)), np.ones(2), CAMERA)
    with pytest.raises(ValueError, match="min_lines"):
        VanishingParams(min_lines=1)


def test_wide_prior_admitting_other_directions_still_finds_the_right_point():
    rng = np.random.default_rng(11)
    lines, forward_vp = manhattan_scene(math.radians(8.0), math.radians(3.0), rng, per_direction=40)
    lines = lines + rng.normal(0.0, 0.2, lines.shape)
    prior = VanishingPrior(point_px=forward_vp + [25.0, -15.0], cov_px2=np.diag([40.0**2, 40.0**2]))
    found = find_vanishing_point(lines, weights_for(lines), CAMERA, prior)
    assert isinstance(found, VanishingPoint)
    assert np.linalg.norm(found.point_px - forward_vp) < 1.5
    assert np.mean(found.inliers < 40) > 0.8


@pytest.mark.parametrize("yaw_deg, pitch_deg, lateral_m", [(9.0, 4.0, 0.3), (-17.0, -2.0, -0.45)])
def test_rendered_corridor_gives_the_true_yaw_and_pitch(yaw_deg, pitch_deg, lateral_m):
    """Segments of a rendered corridor (lens distortion, noise) through the VP stage: the VP is the
    corridor's +x direction to within 0.15 deg, with and without a prior."""
    from robotd.drivers.sim.render import CorridorRenderer, degrade
    from robotd.drivers.sim.world import CorridorWorld
    from robotd.vision.geometry import CameraMount, Corridor, vanishing_point, yaw_pitch_from_vanishing_point
    from robotd.vision.hough import detect_segments

    camera = CameraModel(640, 480, CAMERA.K, np.array([-0.15, 0.03, 0.0, 0.0, 0.0]), "distorted")
    world = CorridorWorld.generate(Corridor(width_m=2.2, height_m=2.7), 60.0, seed=4)
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    image = CorridorRenderer(world, camera).render(6.0, lateral_m, yaw,
                                                   CameraMount(height_m=0.35, pitch_rad=pitch))
    image = degrade(image, np.random.default_rng(0), noise_std=2.0)
    segments = detect_segments(image)
    ideal = camera.undistort_points(segments.endpoints_px.reshape(-1, 2)).reshape(-1, 4)
    lengths = np.hypot(ideal[:, 2] - ideal[:, 0], ideal[:, 3] - ideal[:, 1])
    weights = segments.support * lengths**2 / np.maximum(segments.residual_px, 0.3) ** 2
    prior = VanishingPrior(vanishing_point(camera, yaw + math.radians(1.5), pitch),
                           np.diag([20.0**2, 10.0**2]))
    for given in (None, prior):
        found = find_vanishing_point(ideal, weights / weights.max(), camera, given)
        assert isinstance(found, VanishingPoint)
        found_yaw, found_pitch = yaw_pitch_from_vanishing_point(camera, *found.point_px)
        assert abs(math.degrees(found_yaw) - yaw_deg) < 0.15  # measured: 0.05 and 0.08
        assert abs(math.degrees(found_pitch) - pitch_deg) < 0.15


@pytest.mark.parametrize("angle_deg", [0.0, 0.5, 1.5, 1.99, 2.5, 30.0])
def test_search_consistency_is_the_angle_between_great_circles(angle_deg):
    # the great circle through the midpoint ray m and the direction d, turned about m by the angle:
    # the search's square-root-free score must give 1 - (sin(angle) / limit)^2 inside the limit
    from robotd.vision.vanishing_kernels import consistency

    mid_ray = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    direction = np.array([-0.3, 0.05, 1.0]) / np.linalg.norm([-0.3, 0.05, 1.0])
    through = np.cross(mid_ray, direction)
    through /= np.linalg.norm(through)
    angle = math.radians(angle_deg)
    normal = math.cos(angle) * through + math.sin(angle) * np.cross(mid_ray, through)
    sin_inlier, inlier_px, length_px = math.sin(math.radians(2.0)), 2.0, 100.0
    limit = min(sin_inlier, 2.0 * inlier_px / length_px)
    expected = max(0.0, 1.0 - (math.sin(angle) / limit) ** 2)
    assert consistency(normal, mid_ray, length_px, direction, sin_inlier, inlier_px) == \
        pytest.approx(expected, abs=1e-9)


def test_adaptive_stop_of_the_search_gives_the_exhaustive_answer():
    rng = np.random.default_rng(5)
    lines, forward_vp = manhattan_scene(math.radians(10.0), math.radians(2.0), rng)
    all_lines = np.vstack([lines + rng.normal(0.0, 0.2, lines.shape), random_lines(25, rng)])
    adaptive = find_vanishing_point(all_lines, weights_for(all_lines), CAMERA)
    exhaustive = find_vanishing_point(all_lines, weights_for(all_lines), CAMERA,
                                      params=VanishingParams(search_expected_hits=math.inf))
    assert isinstance(adaptive, VanishingPoint) and isinstance(exhaustive, VanishingPoint)
    assert np.linalg.norm(adaptive.point_px - exhaustive.point_px) < 0.05
    assert np.linalg.norm(adaptive.point_px - forward_vp) < 2.0


def test_block_scoring_agrees_exactly_with_the_one_vote_agreement():
    # the search scores votes in SIMD blocks; the values must be those of the scalar agreement,
    # bit for bit, or the chosen frame could change with the block size
    from robotd.vision.vanishing_kernels import _agreement, _block_agreement, _cross, _limit2

    rng = np.random.default_rng(5)
    lines = np.vstack([lines_through((900.0, 200.0), 30, rng, 0.3), lines_through((300.0, 5000.0), 30, rng, 0.3),
                       rng.uniform([0, 0, 0, 0], [639, 479, 639, 479], (40, 4))])
    found = find_vanishing_point(lines, np.ones(len(lines)), CAMERA)
    assert isinstance(found, VanishingPoint)
    from robotd.vision.vanishing_kernels import geometry_kernel

    _, lengths, normals, mid_rays = geometry_kernel(lines, CAMERA.K_inv)
    n = len(lines)
    cross, ray = np.empty((3, n)), np.ascontiguousarray(mid_rays.T)
    limit2 = np.array([_limit2(length, math.sin(math.radians(2.0)), 2.0) for length in lengths])
    for q in range(n):
        out = np.empty(3)
        _cross(normals[q], mid_rays[q], out)
        cross[:, q] = out
    # a frame with the found direction, so that some votes agree (partly) and most do not
    d1 = np.linalg.solve(CAMERA.K, [*found.point_px, 1.0])
    d1 /= np.linalg.norm(d1)
    d2 = np.cross(d1, [1.0, 0.0, 0.0])
    d2 /= np.linalg.norm(d2)
    frame = np.array([d1, d2, np.cross(d1, d2)])
    block = np.empty(n)
    _block_agreement(cross, ray, limit2, frame, 0, n, block)
    scalar = np.array([max(0.0, *(_agreement(cross[:, q].copy(), mid_rays[q], limit2[q], frame[a])
                                  for a in range(3))) for q in range(n)])
    assert np.count_nonzero(scalar) >= 20 and np.count_nonzero(scalar == 0.0) >= 20
    assert np.array_equal(block, scalar)


def test_a_frame_partly_from_clutter_is_searched_again(yud_dir):
    # York Urban P1080023 (a hallway): with seed 2 the search's best frame had the true vertical
    # and a clutter direction 15.5 deg from the true forward one, whose refit came out 15 deg from
    # orthogonal to the better-supported refit of the third; it was reported with a 0.17 deg std.
    # A frame that is no longer orthogonal after its refits is searched again with the next seed.
    import dataclasses

    from robotd.tools.eval.vp_real import angular_errors_deg, forward_index, load_scenes
    from robotd.vision.hough import detect_segments

    camera, scenes = load_scenes(yud_dir)
    scene = next(s for s in scenes if s.name == "P1080023")
    segments = detect_segments(scene.image)
    ideal, _ = camera.undistort_segments(segments.endpoints_px)
    lengths = np.hypot(ideal[:, 2] - ideal[:, 0], ideal[:, 3] - ideal[:, 1])
    weights = segments.support * lengths**2 / np.maximum(segments.residual_px, 0.3) ** 2
    weights /= weights.max()
    forward = forward_index(scene.directions)
    for seed in range(8):
        found = find_vanishing_point(ideal, weights, camera, params=dataclasses.replace(VanishingParams(), seed=seed))
        assert isinstance(found, VanishingPoint)
        assert angular_errors_deg(camera, found.point_px, scene.directions)[forward] < 2.0   # measured 0.6-1.5
    without = find_vanishing_point(ideal, weights, camera,
                                   params=dataclasses.replace(VanishingParams(), seed=2, frame_skew_rad=math.pi / 2))
    assert isinstance(without, VanishingPoint)
    assert angular_errors_deg(camera, without.point_px, scene.directions)[forward] > 10.0


def corridor_with_a_door_edge_ahead():
    """A corridor seen along its right wall: three floor-level lines from one side (they meet at a
    shallow angle, so the VP's u is weakly fixed), door edges (vertical), floor lines across, and
    last a door edge at the corridor's end 5 mm beside the line of sight. Returns the lines, the
    true VP (pixels) and the scene's up in the camera frame."""
    yaw, pitch = math.radians(10.0), math.radians(2.0)
    forward = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), -math.sin(pitch)])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    world_to_camera = np.vstack([right, np.cross(forward, right), forward])

    def segment(start, end):
        first, second = (CAMERA.K @ (world_to_camera @ np.asarray(p, float)) for p in (start, end))
        return np.concatenate([first[:2] / first[2], second[:2] / second[2]])

    lines = [segment([2.5, -1.0, z], [6.0, -1.0, z]) for z in (-0.4, -0.3, -0.2)]
    lines += [segment([x, y, -0.4], [x, y, 1.0]) for x in (3.0, 4.0, 5.0, 6.5, 8.0) for y in (-1.0, 1.0)]
    lines += [segment([x, -1.0, -0.4], [x, 1.0, -0.4]) for x in (4.0, 7.0)]
    lines.append(segment([12.0, 0.005, -0.6], [12.0, 0.005, 0.3]))
    truth = CAMERA.K @ world_to_camera[:, 0]    # the VP of the corridor's direction, world x
    return np.array(lines), truth[:2] / truth[2], world_to_camera[:, 2]


def test_a_vertical_edge_straight_ahead_that_pins_the_vp_is_reported_as_ambiguity():
    lines, truth, _ = corridor_with_a_door_edge_ahead()
    alone = find_vanishing_point(lines[:-1], weights_for(lines[:-1]), CAMERA)
    assert isinstance(alone, VanishingPoint)
    np.testing.assert_allclose(alone.point_px, truth, atol=1e-6)
    np.testing.assert_array_equal(alone.ambiguity_px2, np.zeros((2, 2)))   # no line passes both VPs
    # the door edge passes the VP within the gate, pins its u and moves it 0.21 px, while the
    # lines' scatter says 0.025 px
    found = find_vanishing_point(lines, weights_for(lines), CAMERA)
    assert isinstance(found, VanishingPoint)
    assert len(lines) - 1 in found.inliers
    miss_u = found.point_px[0] - truth[0]
    assert abs(miss_u) > 0.15 and abs(miss_u) > 5.0 * math.sqrt(found.cov_px2[0, 0])
    assert abs(miss_u) <= 1.5 * math.sqrt(found.cov_px2[0, 0] + found.ambiguity_px2[0, 0])



def test_a_vp_that_a_vertical_edge_alone_pins_is_reported_no_better_than_the_other_lines_know_it():
    # the three floor lines meet at a shallow angle: alone they leave the VP's u loose; the door
    # edge ahead pins it, but a door edge is no corridor line, so its information is not trusted
    lines, _, _ = corridor_with_a_door_edge_ahead()
    alone = find_vanishing_point(lines[:-1], weights_for(lines[:-1]), CAMERA)
    found = find_vanishing_point(lines, weights_for(lines), CAMERA)
    assert isinstance(alone, VanishingPoint) and isinstance(found, VanishingPoint)
    assert alone.cov_px2[0, 0] > 4.0 * found.cov_px2[0, 0]
    shift_u = found.point_px[0] - alone.point_px[0]
    assert found.ambiguity_px2[0, 0] >= shift_u**2 + 0.99 * (alone.cov_px2[0, 0] - found.cov_px2[0, 0])
    assert found.cov_px2[0, 0] + found.ambiguity_px2[0, 0] >= 0.99 * alone.cov_px2[0, 0]
    # a positive semi-definite addition
    assert np.all(np.linalg.eigvalsh(found.ambiguity_px2) >= -1e-9 * found.ambiguity_px2[0, 0])

def test_a_prior_with_the_vertical_leaves_vertical_edges_out_of_the_fit():
    lines, truth, up = corridor_with_a_door_edge_ahead()
    wide = np.diag([30.0**2, 10.0**2])
    pulled = find_vanishing_point(lines, weights_for(lines), CAMERA, VanishingPrior(truth + [8.0, 3.0], wide))
    assert isinstance(pulled, VanishingPoint) and len(lines) - 1 in pulled.inliers
    assert abs(pulled.point_px[0] - truth[0]) > 0.15
    found = find_vanishing_point(lines, weights_for(lines), CAMERA,
                                 VanishingPrior(truth + [8.0, 3.0], wide, vertical=up))
    assert isinstance(found, VanishingPoint)
    np.testing.assert_array_equal(found.inliers, [0, 1, 2])
    np.testing.assert_allclose(found.point_px, truth, atol=1e-6)

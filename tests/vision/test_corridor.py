"""Line classes and corner matching on exactly projected corridor lines: known poses, impostors, faults."""

import math

import numpy as np
import pytest

from robotd.vision.camera_model import CameraModel
from robotd.vision.corridor import MatchParams, NoCornerFit, fit_corners
from robotd.vision.geometry import (
    CORNERS,
    CameraMount,
    Corridor,
    camera_position,
    rotation_corridor_from_camera,
    vanishing_point,
)
from robotd.vision.line_classes import OTHER, THROUGH_VP, TRANSVERSE, VERTICAL, classify_lines

CAMERA = CameraModel(640, 480, np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]), np.zeros(5))
CORRIDOR = Corridor(width_m=2.0, height_m=2.5)
VP_COV = np.eye(2) * 0.25

# (y, z) of lines that run along the corridor but are not corners: baseboard tops, door tops,
# ceiling lights, floor tile seams
IMPOSTORS = [(1.0, 0.12), (-1.0, 0.12), (1.0, 2.05), (-1.0, 2.05), (0.3, 2.5), (-0.3, 2.5), (0.4, 0.0), (-0.4, 0.0)]


def project_segment(start, end, yaw, mount, robot_y):
    position = camera_position(0.0, robot_y, yaw, mount)
    R = rotation_corridor_from_camera(yaw, mount.pitch_rad)
    points = (R.T @ (np.array([start, end], dtype=float) - position).T).T
    return CAMERA.project(points).reshape(-1)


def corridor_lines(yaw, mount, robot_y, corners=tuple(CORNERS), impostors=IMPOSTORS):
    """Segments 3..25 m ahead along the chosen corners and impostors, plus a door frame and a seam across."""
    lines = [project_segment([3, *CORRIDOR.corner(name)], [25, *CORRIDOR.corner(name)], yaw, mount, robot_y)
             for name in corners]
    lines += [project_segment([4, y, z], [20, y, z], yaw, mount, robot_y) for y, z in impostors]
    lines.append(project_segment([6, 1.0, 0.0], [6, 1.0, 2.0], yaw, mount, robot_y))    # vertical door edge
    lines.append(project_segment([6, -0.8, 0.0], [6, 0.8, 0.0], yaw, mount, robot_y))   # transverse seam
    return np.array(lines)


def fit(lines, yaw, mount, support=None, prior=None, corridor=CORRIDOR):
    residual = np.full(len(lines), 0.3)
    support = np.full(len(lines), 150.0) if support is None else support
    classes = classify_lines(lines, residual, CAMERA, yaw, mount.pitch_rad, VP_COV)
    vp = vanishing_point(CAMERA, yaw, mount.pitch_rad)
    return fit_corners(lines, support, residual, classes, vp, VP_COV, CAMERA, mount, corridor, prior)


@pytest.mark.parametrize("robot_y,yaw_deg,height,pitch_deg", [
    (0.0, 0.0, 0.30, 0.0), (0.45, 12.0, 0.25, 5.0), (-0.55, -20.0, 0.45, -2.0), (0.2, -8.0, 0.40, 8.0)])
def test_recovers_lateral_position_with_impostors_present(robot_y, yaw_deg, height, pitch_deg):
    yaw = math.radians(yaw_deg)
    mount = CameraMount(height_m=height, pitch_rad=math.radians(pitch_deg), forward_m=0.12, left_m=-0.03)
    result = fit(corridor_lines(yaw, mount, robot_y), yaw, mount)
    assert not isinstance(result, NoCornerFit), result
    assert result.lateral_m == pytest.approx(robot_y, abs=1e-6)
    assert result.corners == tuple(CORNERS)
    assert result.height_from_corners_m == pytest.approx(height, abs=1e-6)
    # the matched lines are exactly the four corners, in order; no impostor joined
    assert result.line_corner[:4].tolist() == [0, 1, 2, 3]
    assert np.all(result.line_corner[4:] == -1)
    # the baseboard tops (lines 4 and 5) are recognised as such, with their height
    assert result.baseboard_lines.tolist() == [4, 5]
    assert result.baseboard_height_m == pytest.approx(0.12, abs=1e-6)
    assert result.cov.shape == (2, 2) and np.all(np.linalg.eigvalsh(result.cov) > 0)
    assert math.sqrt(result.cov[1, 1]) < 0.03


def test_classifies_corridor_vertical_and_transverse_lines():
    yaw, mount = math.radians(10.0), CameraMount(height_m=0.3, pitch_rad=math.radians(4.0))
    lines = corridor_lines(yaw, mount, 0.1)
    crooked = np.array([[100.0, 100.0, 160.0, 130.0]])   # runs to none of the three vanishing points
    classes = classify_lines(np.vstack([lines, crooked]), np.full(len(lines) + 1, 0.3), CAMERA, yaw,
                             mount.pitch_rad)
    assert np.all(classes[:-3] == THROUGH_VP)
    assert classes[-3:].tolist() == [VERTICAL, TRANSVERSE, OTHER]


def test_stronger_baseboards_do_not_displace_the_corners():
    yaw, mount = math.radians(-6.0), CameraMount(height_m=0.3, pitch_rad=math.radians(3.0))
    lines = corridor_lines(yaw, mount, 0.25)
    support = np.full(len(lines), 60.0)
    support[4:6] = 600.0   # baseboard tops: ten times the corners' support
    result = fit(lines, yaw, mount, support=support)
    assert result.lateral_m == pytest.approx(0.25, abs=1e-6)
    assert np.all(result.line_corner[4:6] == -1)
    assert result.corners == tuple(CORNERS)


def test_baseboard_tops_stand_in_for_hidden_floor_corners():
    """Dark baseboard on a dark floor: no floor corner edge, only the baseboard tops and a ceiling corner."""
    yaw, mount = math.radians(8.0), CameraMount(height_m=0.35, pitch_rad=math.radians(5.0), forward_m=0.1)
    lines = corridor_lines(yaw, mount, -0.3, corners=("ceiling_left",),
                           impostors=[(1.0, 0.1), (-1.0, 0.1), (0.4, 0.0), (-0.2, 0.0), (0.3, 2.5)])
    result = fit(lines, yaw, mount)
    assert result.lateral_m == pytest.approx(-0.3, abs=1e-6)
    assert result.corners == ("ceiling_left",)
    assert result.baseboard_lines.tolist() == [1, 2]
    assert result.baseboard_height_m == pytest.approx(0.1, abs=1e-6)


def test_one_corner_is_not_enough_without_a_tight_prior():
    yaw, mount = math.radians(5.0), CameraMount(height_m=0.3, pitch_rad=math.radians(2.0))
    lines = corridor_lines(yaw, mount, -0.2, corners=("floor_left",), impostors=[(-0.3, 0.0)])
    assert isinstance(fit(lines, yaw, mount), NoCornerFit)
    # a 5 cm prior cannot rule out an impostor tens of centimetres off: its gate is too wide
    assert isinstance(fit(lines, yaw, mount, prior=(-0.18, 0.05)), NoCornerFit)


def test_one_corner_agreeing_with_a_tight_prior_is_accepted_as_resting_on_it():
    yaw, mount = math.radians(5.0), CameraMount(height_m=0.3, pitch_rad=math.radians(2.0))
    lines = corridor_lines(yaw, mount, -0.2, corners=("floor_left",), impostors=[(-0.3, 0.0)])
    result = fit(lines, yaw, mount, prior=(-0.17, 0.02))
    assert result.lateral_m == pytest.approx(-0.2, abs=1e-6)
    assert result.corners == ("floor_left",) and result.relies_on_prior
    # the prior only chose and confirmed: it is not mixed into the measurement
    assert fit(lines, yaw, mount, prior=(-0.23, 0.02)).lateral_m == pytest.approx(-0.2, abs=1e-6)
    # a tight prior that disagrees (by 3.5 of its sigmas) confirms nothing
    assert isinstance(fit(lines, yaw, mount, prior=(-0.13, 0.02)), NoCornerFit)
    # checked fits do not rest on the prior
    assert not fit(corridor_lines(yaw, mount, -0.2), yaw, mount, prior=(-0.17, 0.02)).relies_on_prior


def test_corner_and_baseboard_top_of_one_wall_give_the_camera_y():
    """Floor-left corner and the baseboard top above it: the corner gives y from the camera height,
    the top a baseboard height in its range."""
    yaw, mount = math.radians(5.0), CameraMount(height_m=0.3, pitch_rad=math.radians(2.0))
    lines = corridor_lines(yaw, mount, -0.2, corners=("floor_left",), impostors=[(1.0, 0.12)])
    result = fit(lines, yaw, mount)
    assert result.lateral_m == pytest.approx(-0.2, abs=1e-6)
    assert result.corners == ("floor_left",) and result.baseboard_lines.tolist() == [1]
    assert result.baseboard_height_m == pytest.approx(0.12, abs=1e-6) and not result.relies_on_prior


def test_a_floor_seam_beside_one_walls_corner_and_baseboard_makes_it_ambiguous():
    """A seam on the floor, the corner and the baseboard top of one wall: seam = corner and corner =
    baseboard top fit as well as the truth (the camera 23 cm nearer that wall), while no floor line
    across tells the seam from the corner (the last line of ``corridor_lines`` is one: left out)."""
    yaw, mount = math.radians(5.0), CameraMount(height_m=0.3, pitch_rad=math.radians(2.0))
    lines = corridor_lines(yaw, mount, -0.2, corners=("floor_left",), impostors=[(1.0, 0.12), (0.4, 0.0)])
    result = fit(lines[:-1], yaw, mount)
    assert isinstance(result, NoCornerFit) and "ambiguous" in result.reason


def test_a_floor_line_crossing_a_seam_shows_it_is_no_corner():
    """The same lines with a floor seam across, from y -0.8 to 0.8 m at 6 m: it crosses the seam at
    y 0.4 m in the image, which therefore lies on the floor; the floor inside the corridor images to one
    side of a wall's foot, so no floor line can cross a corner or baseboard top. The truth remains."""
    yaw, mount = math.radians(5.0), CameraMount(height_m=0.3, pitch_rad=math.radians(2.0))
    lines = corridor_lines(yaw, mount, -0.2, corners=("floor_left",), impostors=[(1.0, 0.12), (0.4, 0.0)])
    result = fit(lines, yaw, mount)
    assert not isinstance(result, NoCornerFit), result
    assert result.lateral_m == pytest.approx(-0.2, abs=1e-6)
    assert result.baseboard_height_m == pytest.approx(0.12, abs=1e-6)


def test_corners_of_one_wall_alone_are_not_enough():
    """A baseboard top and a door head can stand in for one wall's floor and ceiling corners."""
    yaw, mount = math.radians(5.0), CameraMount(height_m=0.3, pitch_rad=math.radians(2.0))
    one_wall = corridor_lines(yaw, mount, -0.2, corners=("floor_left", "ceiling_left"), impostors=[])
    for prior in (None, (-0.18, 0.05)):
        assert isinstance(fit(one_wall, yaw, mount, prior=prior), NoCornerFit)
    both = corridor_lines(yaw, mount, -0.2, corners=("floor_left", "ceiling_left", "floor_right"),
                          impostors=[(1.0, 0.12)])
    result = fit(both, yaw, mount)
    assert result.lateral_m == pytest.approx(-0.2, abs=1e-6)
    assert result.corners == ("floor_left", "floor_right", "ceiling_left")


def test_wrong_camera_height_is_rejected_not_believed():
    yaw, truth = math.radians(3.0), CameraMount(height_m=0.3, pitch_rad=math.radians(2.0))
    lines = corridor_lines(yaw, truth, 0.1, impostors=[])
    # 10 cm too high: rejected, or (when the floor seam happens to span the wrongly scaled floor)
    # off by no more than the height error implies
    result = fit(lines, yaw, CameraMount(height_m=0.4, pitch_rad=truth.pitch_rad))
    assert isinstance(result, NoCornerFit) or abs(result.lateral_m - 0.1) < 0.05
    assert isinstance(fit(lines, yaw, CameraMount(height_m=0.5, pitch_rad=truth.pitch_rad)), NoCornerFit)


def test_wrong_corridor_width_is_rejected_not_believed():
    yaw, mount = math.radians(-4.0), CameraMount(height_m=0.35, pitch_rad=math.radians(1.0))
    lines = corridor_lines(yaw, mount, 0.0, impostors=[])
    result = fit(lines, yaw, mount, corridor=Corridor(width_m=2.6, height_m=2.5))
    assert isinstance(result, NoCornerFit)


def test_no_corridor_lines_is_a_reason_not_a_guess():
    yaw, mount = 0.0, CameraMount(height_m=0.3)
    lines = corridor_lines(yaw, mount, 0.0, corners=(), impostors=[])   # only the door frame and seam
    result = fit(lines, yaw, mount)
    assert isinstance(result, NoCornerFit) and "vanishing point" in result.reason


def test_floor_seams_running_wall_to_wall_confirm_one_corner():
    """One corner alone is unchecked, unless floor seams end at both walls there."""
    yaw, mount, robot_y = math.radians(5.0), CameraMount(height_m=0.3, pitch_rad=math.radians(2.0)), -0.2
    lines = corridor_lines(yaw, mount, robot_y, corners=("floor_left",), impostors=[])
    assert isinstance(fit(lines, yaw, mount), NoCornerFit)
    # (3-4 m ahead their ends' floor positions are known to < 10 cm, what tells rivals apart)
    seams = [project_segment([x, -1.0, 0.0], [x, 1.0, 0.0], yaw, mount, robot_y) for x in (3.0, 3.5)]
    result = fit(np.vstack([lines, seams]), yaw, mount)
    assert result.lateral_m == pytest.approx(robot_y, abs=1e-6)
    # seams that stop short of the walls confirm nothing
    short = [project_segment([x, -0.6, 0.0], [x, 0.6, 0.0], yaw, mount, robot_y) for x in (3.0, 3.5)]
    assert isinstance(fit(np.vstack([lines, short]), yaw, mount), NoCornerFit)


def test_a_line_straight_below_the_camera_drops_out_of_the_compiled_growth():
    """cot = 0 (a floor line right under the camera) must not raise in the kernel nor count as a baseboard."""
    from robotd.vision.corridor_kernels import grow_hypotheses
    height, wall_y = 0.3, np.array([1.0, -1.0, 1.0])
    cot = np.array([(0.1 - 1.0) / height, (0.1 + 1.0) / height, 0.0])   # floor corners for camera y 0.1
    valid, corners, boards, camera_y, baseboard, *_ = grow_hypotheses(
        np.array([0.1]), np.array([math.nan]), wall_y, np.zeros(3), np.array([0, 1, 0]), cot, np.full(3, 0.01),
        height, 0.015, 3.0, 0.04, 0.2, 10.0, 0.7, 1.0, 3, math.nan, math.nan)
    assert valid[0] and camera_y[0] == pytest.approx(0.1)
    assert corners[0].tolist() == [True, True, False] and not boards[0].any() and math.isnan(baseboard[0])


def test_seeds_on_one_grid_cell_and_repeated_hypotheses_count_once_best_score_first():
    from robotd.vision.corridor_kernels import hypothesis_seeds, rank_hypotheses

    # candidates 0 and 1 give camera y 0.1000 and 0.1001 (one 5 mm cell): one seed, the first
    wall_y = np.array([1.0, 1.0, -1.0])
    corner_z = np.array([0.0, 0.0, 0.0])
    height = 0.3
    cot = (np.array([0.1, 0.1001, -0.4]) - wall_y) / height   # a floor corner row: y_c = y_w + h cot
    seed_y, seed_b = hypothesis_seeds(np.arange(3), wall_y, corner_z, cot, height, 8, 0.04, 0.20, 0.005)
    # (the left/right pairs solve to a baseboard 10 cm below the floor: no baseboard seed)
    assert np.allclose(seed_y, [0.1, -0.4]) and np.all(np.isnan(seed_b))
    # hypotheses: 0 and 2 have the same members (2 is a repeat), 3 is in the wall, 1 and 4 tie
    corners = np.array([[1, 0], [0, 1], [1, 0], [1, 1], [1, 1]], dtype=bool)
    boards = np.zeros_like(corners)
    boards[4, 0] = True
    valid = np.array([True, True, True, True, True])
    camera_y = np.array([0.0, 0.1, 0.0, 0.95, -0.2])
    score = np.array([5.0, 7.0, 9.0, 20.0, 7.0])
    ranked = rank_hypotheses(valid, corners, boards, camera_y, score, 0.9)
    assert ranked.tolist() == [1, 4, 0]


def test_a_door_head_and_a_light_edge_agreeing_with_a_baseboard_top_are_not_corners():
    """Seed 1 frame 771 of vision_synthetic, rebuilt from exact lines: a baseboard top on each wall,
    a door head at 1.99 m and a light fitting's edge 0.45 m off the centre put the camera at y +0.85 m
    as floor-right, ceiling-right and ceiling-left corners (the code before issue 11 accepted that,
    80 cm off). Both are a metre long: no ceiling corner; the baseboard pair gives the truth."""
    wide = Corridor(width_m=2.6, height_m=3.0)
    yaw, mount, robot_y = math.radians(-21.5), CameraMount(height_m=0.28, pitch_rad=math.radians(-2.5)), 0.048

    def along(y, z, x0, x1):
        return project_segment([x0, y, z], [x1, y, z], yaw, mount, robot_y)

    lines = np.array([along(1.3, 0.104, 4, 20), along(-1.3, 0.104, 4, 20), along(-1.3, 0.104, 22, 30),
                      along(-1.3, 1.989, 6.0, 7.0), along(0.503, 3.0, 8.0, 9.2)])
    result = fit(lines, yaw, mount, corridor=wide)
    assert result.lateral_m == pytest.approx(robot_y, abs=1e-6)
    assert result.corners == () and result.baseboard_lines.tolist() == [0, 1, 2]
    assert result.baseboard_height_m == pytest.approx(0.104, abs=1e-6)


def test_a_segment_reaching_past_the_vp_bars_a_one_wall_fit():
    """A line along the corridor ends at the VP; a segment through it is a vertical or transverse
    edge the VP may rest on, which one wall's near-parallel lines cannot show."""
    yaw, mount = math.radians(5.0), CameraMount(height_m=0.3, pitch_rad=math.radians(2.0))
    lines = corridor_lines(yaw, mount, -0.2, corners=("floor_left",), impostors=[(1.0, 0.12)])
    vp = vanishing_point(CAMERA, yaw, mount.pitch_rad)
    through = np.array([[vp[0] + 0.2, vp[1] - 20.0, vp[0] - 0.2, vp[1] + 20.0]])
    result = fit(np.vstack([lines, through]), yaw, mount)
    assert isinstance(result, NoCornerFit) and "check each other" in result.reason


def render_setting(seed, setting, x_m, y_m, yaw_deg, height_m, pitch_rad):
    """A clean frame of ``vision_synthetic --seed seed`` (setting = (corridor index, hfov, size, lens)) and its pipeline."""
    import itertools

    import robotd.tools.eval.vision_synthetic as synthetic
    from robotd.drivers.sim.calibration import camera_info
    from robotd.drivers.sim.render import CorridorRenderer
    from robotd.drivers.sim.world import CorridorWorld
    from robotd.tools.eval.consistency import rendered_pipeline

    settings = list(itertools.product(range(len(synthetic.CORRIDORS)), synthetic.HFOV_DEG, synthetic.RESOLUTIONS,
                                      synthetic.LENSES))
    corridor_index, hfov, (width, height), lens = setting
    corridor = synthetic.CORRIDORS[corridor_index]
    camera = CameraModel.from_dict(camera_info(width, height, hfov, synthetic.LENSES[lens]), source=lens)
    world = CorridorWorld.generate(corridor, length_m=60.0, seed=seed * 1000 + settings.index(setting))
    mount = CameraMount(height_m=height_m, pitch_rad=pitch_rad, forward_m=synthetic.MOUNT_FORWARD_M,
                        left_m=synthetic.MOUNT_LEFT_M)
    image = CorridorRenderer(world, camera).render(x_m, y_m, math.radians(yaw_deg), mount)
    return image, rendered_pipeline(camera, mount, corridor)


@pytest.mark.parametrize("seed,setting,pose,corners", [
    # one wall's floor corner and baseboard top (before: "too few to check each other")
    (1, (2, 55.0, (320, 240), "ideal"), (17.964, -0.1333, 23.092, 0.4812, 0.00215), ("floor_left",)),
    # both floor corners, a floor seam beside one of them (before: "ambiguous corner lines")
    (3, (1, 55.0, (640, 480), "barrel"), (26.541, 0.1012, 1.349, 0.3299, 0.01828), ("floor_left", "floor_right")),
])
def test_rendered_frames_the_old_matcher_refused_are_measured(seed, setting, pose, corners):
    image, pipeline = render_setting(seed, setting, *pose)
    measurement = pipeline.measure(image)
    x_m, y_m, yaw_deg, *_ = pose
    assert measurement.ok, measurement.error
    assert measurement.corners == corners
    assert abs(measurement.lateral_m - y_m) < 0.02 and abs(math.degrees(measurement.yaw_rad) - yaw_deg) < 0.5


def test_a_floor_line_across_beyond_a_wall_refutes_one_walls_corner_and_baseboard():
    """Turned far, the VP found may be the direction across the corridor: tile seams pass for one
    wall's corner and baseboard top, and the corridor's own lines then seem to run across, beyond
    a wall. One wall's lines are checked by nothing else, so that contradiction refuses them."""
    yaw, mount = math.radians(5.0), CameraMount(height_m=0.3, pitch_rad=math.radians(2.0))
    lines = corridor_lines(yaw, mount, -0.2, corners=("floor_left",), impostors=[(1.0, 0.12)])
    # 0.8 m beyond the left wall, at 2.5 m: nearer than the corner segment starts (3 m), so it crosses
    # no line in the image (a crossing alone would show the corner to be a floor line)
    across = project_segment([2.5, -0.5, 0.0], [2.5, 1.8, 0.0], yaw, mount, -0.2)
    result = fit(np.vstack([lines, across]), yaw, mount)
    assert isinstance(result, NoCornerFit) and "check each other" in result.reason


def test_a_door_leafs_foot_in_its_recess_is_no_corner_for_one_wall():
    """A baseboard top along the left wall and, 23 cm behind the wall plane, the foot of a recessed
    door leaf 1 m wide (the corner itself unseen): taken for the corner, with the top above it, the
    two fit exactly with the camera 23 cm off. A floor corner seen over no more than a doorway's width
    does not carry a one-wall fit. The same lines with the foot running 3 m along are accepted, as
    that wall's corner (the limit of the rule: nothing in one wall's lines tells a long floor line
    behind the wall plane from the corner), with the camera 23 cm nearer the right wall."""
    yaw, mount = math.radians(5.0), CameraMount(height_m=0.3, pitch_rad=math.radians(2.0))
    top = corridor_lines(yaw, mount, -0.2, corners=(), impostors=[(1.0, 0.12)])
    door_foot = project_segment([6.0, 1.23, 0.0], [7.0, 1.23, 0.0], yaw, mount, -0.2)
    result = fit(np.vstack([top, door_foot]), yaw, mount)
    assert isinstance(result, NoCornerFit), result
    long_foot = project_segment([6.0, 1.23, 0.0], [9.0, 1.23, 0.0], yaw, mount, -0.2)
    result = fit(np.vstack([top, long_foot]), yaw, mount)
    assert not isinstance(result, NoCornerFit), result
    assert result.lateral_m == pytest.approx(-0.2 - 0.23, abs=1e-6)


def _fit_with_seam(seam_y_m, vp_cov=VP_COV * 0.04):
    """The four corners at robot y -0.2 m, with and without a floor seam at ``seam_y_m`` along the
    left wall, fitted with a well-pinned VP and a 3 mm per-line model error (a render's)."""
    yaw, mount = math.radians(5.0), CameraMount(height_m=0.3, pitch_rad=math.radians(2.0))
    params = MatchParams(lateral_model_std_m=0.003)
    alone = corridor_lines(yaw, mount, -0.2, impostors=[])
    seam = project_segment([4.0, seam_y_m, 0.0], [20.0, seam_y_m, 0.0], yaw, mount, -0.2)
    results = []
    for lines in (alone, np.vstack([alone, seam])):
        residual = np.full(len(lines), 0.3)
        classes = classify_lines(lines, residual, CAMERA, yaw, mount.pitch_rad, VP_COV)
        results.append(fit_corners(lines, np.full(len(lines), 150.0), residual, classes,
                                   vanishing_point(CAMERA, yaw, mount.pitch_rad), vp_cov, CAMERA, mount, CORRIDOR,
                                   params=params))
    assert not any(isinstance(result, NoCornerFit) for result in results), results
    return results


def test_a_floor_seam_inside_a_walls_foot_is_no_part_of_its_corner():
    """A seam 3 cm inside the left wall passes the 4.5 cm matching gate with the wall's foot, but
    every floor line lies inside the walls: of the two, which disagree by more than their model, the
    outer is the foot. The fit is the one without the seam."""
    exact, with_seam = _fit_with_seam(0.97)
    assert np.count_nonzero(with_seam.line_corner >= 0) == np.count_nonzero(exact.line_corner >= 0)
    assert with_seam.lateral_m == pytest.approx(-0.2, abs=1e-9)
    np.testing.assert_allclose(with_seam.cov, exact.cov, rtol=1e-9)


def test_rows_scattered_beyond_their_model_widen_the_lateral_not_the_yaw():
    """A seam 1.4 cm inside the left wall is within the lines' model of its foot and stays matched;
    the rows then disagree by more than that model (3 mm per line) says, so the rows' own part of the
    lateral variance grows with their chi-square and covers the pull of the seam, while the yaw
    variance, the VP's, stays as it is."""
    exact, scattered = _fit_with_seam(0.986)
    assert np.count_nonzero(scattered.line_corner >= 0) == np.count_nonzero(exact.line_corner >= 0) + 1
    assert scattered.cov[0, 0] == pytest.approx(exact.cov[0, 0], rel=1e-9)
    assert math.sqrt(scattered.cov[1, 1]) > 1.3 * math.sqrt(exact.cov[1, 1])
    assert 0.002 < scattered.lateral_m - -0.2 < 1.5 * math.sqrt(scattered.cov[1, 1])


def _two_floor_corners(pitch_error_px, right_far_m=25.0):
    """Exact floor corners of both walls, 3 m to 25 m (right: to ``right_far_m``), fitted with the VP
    ``pitch_error_px`` below the true one (VP std 2 px)."""
    yaw, mount, robot_y = math.radians(8.0), CameraMount(height_m=0.3, pitch_rad=math.radians(4.0)), 0.2
    lines = np.array([project_segment([3, *CORRIDOR.corner("floor_left")], [25, *CORRIDOR.corner("floor_left")],
                                      yaw, mount, robot_y),
                      project_segment([3, *CORRIDOR.corner("floor_right")], [right_far_m, *CORRIDOR.corner("floor_right")],
                                      yaw, mount, robot_y)])
    vp = vanishing_point(CAMERA, yaw, mount.pitch_rad) + np.array([0.0, pitch_error_px])
    classes = np.full(2, THROUGH_VP, dtype=np.int8)
    return lambda **kw: fit_corners(lines, np.full(2, 150.0), np.full(2, 0.3), classes, vp, np.eye(2) * 4.0, CAMERA,
                                    mount, CORRIDOR, **kw)


def test_corners_on_both_walls_that_disagree_through_a_vp_error_are_joined_by_shifting_the_vp():
    # a 2 px (0.23 deg) pitch error moves the two walls' corners' camera y apart by more than the
    # matching gate: matched at that VP, each wall's corner stands alone
    fit_at = _two_floor_corners(2.0)
    assert isinstance(fit_at(refine_vp=False), NoCornerFit)
    result = fit_at()
    assert not isinstance(result, NoCornerFit), result
    assert result.corners == ("floor_left", "floor_right")
    assert result.lateral_m == pytest.approx(0.2, abs=0.005)


def test_a_vp_shift_joins_no_corner_that_is_shorter_than_a_doorway():
    # the shift spends the check the two walls gave: a piece of floor line 1 m long (a door leaf's foot) joins nothing
    result = _two_floor_corners(2.0, right_far_m=4.0)()
    assert isinstance(result, NoCornerFit)
    assert "too few to check each other" in result.reason


def test_a_floor_line_shorter_than_a_doorway_does_not_check_the_other_wall():
    """Rendered frame (vision_synthetic --seeds 7, clean, no prior) that was accepted 25 cm off: the
    left baseboard top and two short pieces of a right floor seam fitted as the two floor corners, the
    right baseboard top as a baseboard 19 cm high, and the camera height solved from them agreed with
    the mount by chance (0.450 vs 0.452 m). A piece of floor line seen over no more than a doorway
    (a seam piece, a recessed leaf's foot) is not taken as the check one wall's lines need."""
    image, pipeline = render_setting(7, (0, 55.0, (320, 240), "barrel"),
                                     15.4048, -0.09173, -8.7132, 0.45189, 0.062826)
    measurement = pipeline.measure(image)
    assert not measurement.ok or abs(measurement.lateral_m + 0.09173) < 0.05, measurement


def test_a_recessed_leafs_foot_standing_in_for_a_baseboard_top_widens_the_lateral():
    """Both walls' baseboard tops and, 36 cm behind the right wall plane, 0.6 m of a recessed door
    leaf's foot: the left top with either right line fits exactly, 3.6 cm apart (inside the lines'
    own model error, where a rival used to count as the same lines). The rival explains the image
    with another line in place of one: its offset, at its odds, is part of the lateral variance
    (seed 9 #346 had been reported at 0.2 cm, 3.3 cm off)."""
    yaw, mount, robot_y = math.radians(5.0), CameraMount(height_m=0.35, pitch_rad=math.radians(3.0)), 0.2
    tops = corridor_lines(yaw, mount, robot_y, corners=(), impostors=[(1.0, 0.10), (-1.0, 0.10)])[:2]
    foot = project_segment([6.0, -1.36, 0.0], [6.6, -1.36, 0.0], yaw, mount, robot_y)
    result = fit(np.vstack([tops, foot]), yaw, mount)
    assert not isinstance(result, NoCornerFit), result
    assert abs(result.lateral_m - robot_y) > 0.03   # (the leaf's foot wins the tie)
    assert math.sqrt(result.cov[1, 1]) > 0.7 * abs(result.lateral_m - robot_y)


@pytest.mark.parametrize("seed,setting,pose,prior_yaw_deg,prior_lateral_m", [
    # a right seam 5 cm inside the wall's foot, the foot itself inside the baseboard band (before: 5.1 cm off)
    (16, (1, 55.0, (320, 240), "barrel"), (24.2047, 0.03936, -23.12, 0.48169, 0.133281), -22.4337, 0.0572),
    # (before: "ambiguous corner lines")
    (5, (2, 55.0, (640, 480), "ideal"), (11.022, 0.25854, 18.8189, 0.28434, 0.099133), 18.5881, 0.27732),
])
def test_a_line_along_the_baseboard_band_refutes_the_hypothesis_that_puts_it_there(seed, setting, pose, prior_yaw_deg,
                                                                                   prior_lateral_m):
    """A baseboard is one band of one material from a wall's foot to its top: a hypothesis that puts a
    lower line reaching farther than a doorway (a recessed leaf's foot images onto the band too, but
    spans one doorway) on a wall inside that band is contradicted by the image. Rendered clean frames
    of vision_synthetic with their tracking prior."""
    from robotd.vision.pipeline import Prior

    image, pipeline = render_setting(seed, setting, *pose)
    prior = Prior(yaw_rad=math.radians(prior_yaw_deg), lateral_m=prior_lateral_m,
                  cov=np.diag([math.radians(0.5) ** 2, 0.03**2]))
    measurement = pipeline.measure(image, prior)
    x_m, y_m, yaw_deg, *_ = pose
    assert measurement.ok, measurement.error
    assert abs(measurement.lateral_m - y_m) < 0.05 and abs(math.degrees(measurement.yaw_rad) - yaw_deg) < 1.0

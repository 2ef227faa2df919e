"""Sign conventions of the shared frames, checked against projections of known 3-D points."""

import math

import numpy as np
import pytest

from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import (
    CameraMount,
    camera_position,
    rotation_corridor_from_camera,
    vanishing_point,
    yaw_pitch_from_vanishing_point,
)

K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
CAMERA = CameraModel(640, 480, K, np.zeros(5))


def project_world_point(point, yaw, pitch, position):
    R = rotation_corridor_from_camera(yaw, pitch)
    return CAMERA.project((R.T @ (np.asarray(point) - position))[None])[0]


def test_rotation_is_proper():
    R = rotation_corridor_from_camera(0.3, 0.1)
    assert np.allclose(R @ R.T, np.eye(3))
    assert math.isclose(np.linalg.det(R), 1.0)


@pytest.mark.parametrize("yaw_deg,pitch_deg", [(0, 0), (10, 0), (-20, 5), (15, -3)])
def test_vanishing_point_is_limit_of_far_points(yaw_deg, pitch_deg):
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    far = project_world_point([1e7, 0.3, 0.0], yaw, pitch, np.array([0.0, 0.0, 0.3]))
    vp = vanishing_point(CAMERA, yaw, pitch)
    assert np.allclose(far, vp, atol=1e-3)
    assert np.allclose(yaw_pitch_from_vanishing_point(CAMERA, *vp), (yaw, pitch))


def test_signs_turning_left_moves_vp_right_and_looking_down_moves_it_up():
    centre = vanishing_point(CAMERA, 0.0, 0.0)
    assert vanishing_point(CAMERA, 0.1, 0.0)[0] > centre[0]
    assert vanishing_point(CAMERA, 0.0, 0.1)[1] < centre[1]


def test_left_wall_appears_on_the_left_and_floor_below():
    position = np.array([0.0, 0.0, 0.3])
    left = project_world_point([3.0, 1.0, 0.3], 0.0, 0.0, position)
    floor = project_world_point([3.0, 0.0, 0.0], 0.0, 0.0, position)
    assert left[0] < CAMERA.cx and floor[1] > CAMERA.cy


def test_camera_position_applies_mount_offsets_in_robot_frame():
    mount = CameraMount(height_m=0.3, forward_m=0.1, left_m=0.05)
    assert np.allclose(camera_position(1.0, 2.0, math.pi / 2, mount), [0.95, 2.1, 0.3])

"""camera_info parsing, errors that name the key, and point undistortion."""

import numpy as np
import pytest

from robotd.vision.camera_model import CalibrationError, CameraModel

INFO = """image_width: 640
image_height: 480
camera_name: test
camera_matrix: {rows: 3, cols: 3, data: [500.0, 0.0, 320.0, 0.0, 510.0, 240.0, 0.0, 0.0, 1.0]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [-0.25, 0.08, 0.001, -0.0005, 0.0]}
"""


def test_reads_intrinsics(tmp_path):
    path = tmp_path / "cam.yaml"
    path.write_text(INFO)
    cam = CameraModel.from_camera_info(path)
    assert (cam.width_px, cam.height_px, cam.fx, cam.fy, cam.cx, cam.cy) == (640, 480, 500, 510, 320, 240)
    assert cam.has_distortion


def test_undistort_inverts_projection(tmp_path):
    path = tmp_path / "cam.yaml"
    path.write_text(INFO)
    cam = CameraModel.from_camera_info(path)
    rays = np.array([[0.5, 0.4, 1.0], [-0.6, -0.4, 1.0], [0.0, 0.0, 1.0]])
    distorted = cam.project(rays)
    ideal = cam.undistort_points(distorted)
    expected = (cam.K @ rays.T).T[:, :2]
    assert np.allclose(ideal, expected, atol=1e-6)
    assert not np.allclose(distorted, expected, atol=1.0)


@pytest.mark.parametrize("text,key", [
    ("image_width: 640\n", "image_height"),
    (INFO.replace("image_width: 640", "image_width: -640"), "image_width"),
    (INFO.replace("500.0, 0.0, 320.0,", "500.0, 0.0,"), "camera_matrix.data"),
    (INFO.replace("plumb_bob", "equidistant"), "distortion_model"),
    ("image_width: [unclosed\n", "not valid YAML"),
])
def test_bad_files_name_the_key(tmp_path, text, key):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(CalibrationError, match=key) as info:
        CameraModel.from_camera_info(path)
    assert str(path) in str(info.value)


def test_missing_file_names_the_file(tmp_path):
    with pytest.raises(CalibrationError, match="nope.yaml"):
        CameraModel.from_camera_info(tmp_path / "nope.yaml")


def test_scaled_keeps_rays():
    cam = CameraModel(640, 480, np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]), np.zeros(5))
    half = cam.scaled(320, 240)
    assert (half.fx, half.cx, half.cy) == (250.0, 159.5, 119.5)

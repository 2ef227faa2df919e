"""camera_info parsing, errors that name the key, and point undistortion."""

import copy
import math
import random

import cv2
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
    (INFO.replace("plumb_bob", "fisheye"), "distortion_model' is 'fisheye'; supported: plumb_bob, "
                                           "rational_polynomial, equidistant"),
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


# ---------------------------------------------------------------------------- the three ROS models
# K with a small skew (as cv2.fisheye's calibration fits it) and an off-centre principal point
SKEWED_K = [300.0, 0.4, 321.3, 0.0, 301.0, 238.2, 0.0, 0.0, 1.0]
FISHEYE = (0.03, -0.012, 0.004, -0.0008)
RATIONAL = (0.9, 0.15, 0.0006, -0.0004, 0.002, 1.25, 0.35, 0.01)
RATIONAL_K = [380.0, 0.0, 318.7, 0.0, 379.0, 241.4, 0.0, 0.0, 1.0]


def info(model, coefficients, K=SKEWED_K, width=640, height=480, **extra):
    data = {"image_width": width, "image_height": height, "camera_name": "wide",
            "camera_matrix": {"rows": 3, "cols": 3, "data": list(K)}, "distortion_model": model,
            "distortion_coefficients": {"rows": 1, "cols": len(coefficients), "data": list(coefficients)}}
    data.update(extra)
    return data


def distort_reference(model, d, x, y):
    """The models written out from their definitions (OpenCV's and ROS's docs), for comparison."""
    if model == "equidistant":
        r = np.hypot(x, y)
        theta = np.arctan(r)
        theta_d = theta * (1 + d[0] * theta**2 + d[1] * theta**4 + d[2] * theta**6 + d[3] * theta**8)
        scale = np.where(r > 0, theta_d / np.where(r > 0, r, 1.0), 1.0)
        return x * scale, y * scale
    k1, k2, p1, p2, k3 = d[:5]
    k4, k5, k6 = d[5:8] if len(d) == 8 else (0.0, 0.0, 0.0)
    r2 = x * x + y * y
    radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def grid_rays(half_angle_deg=60.0, n=9):
    t = math.tan(math.radians(half_angle_deg))
    x, y = np.meshgrid(np.linspace(-t, t, n), np.linspace(-0.75 * t, 0.75 * t, n))
    return np.column_stack([x.ravel(), y.ravel(), np.ones(x.size)])


@pytest.mark.parametrize("model,coefficients,K", [
    ("equidistant", FISHEYE, SKEWED_K), ("rational_polynomial", RATIONAL, RATIONAL_K),
    ("rational_polynomial", RATIONAL, SKEWED_K), ("plumb_bob", (-0.25, 0.08, 0.001, -0.0005, 0.0), SKEWED_K)])
def test_projection_follows_the_model_definition_skew_included(model, coefficients, K):
    cam = CameraModel.from_dict(info(model, coefficients, K), source="wide.yaml")
    assert cam.distortion_model == model and cam.skew_px == K[1] and cam.K[0, 1] == 0.0
    rays = grid_rays(55.0)
    xd, yd = distort_reference(model, np.array(coefficients), rays[:, 0], rays[:, 1])
    fx, skew, cx, _, fy, cy = K[:6]
    expected = np.column_stack([fx * xd + skew * yd + cx, fy * yd + cy])
    np.testing.assert_allclose(cam.project(rays), expected, atol=1e-9)
    # and back: the ideal image is the pinhole image of K without the skew
    ideal = cam.undistort_points(expected)
    np.testing.assert_allclose(ideal, (cam.K @ rays.T).T[:, :2], atol=1e-6)
    np.testing.assert_allclose(cam.normalized_rays(expected), rays[:, :2], atol=1e-8)


@pytest.mark.parametrize("model,coefficients", [("equidistant", FISHEYE), ("rational_polynomial", RATIONAL)])
def test_undistortion_matches_opencv_without_skew(model, coefficients):
    K = np.array(RATIONAL_K).reshape(3, 3)
    cam = CameraModel.from_dict(info(model, coefficients, RATIONAL_K), source="wide.yaml")
    pixels = np.random.default_rng(4).uniform((0, 0), (639, 479), (200, 2))
    d = np.array(coefficients)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    if model == "equidistant":
        reference = cv2.fisheye.undistortPoints(pixels.reshape(-1, 1, 2), K, d, P=K, criteria=criteria)
    else:
        reference = cv2.undistortPoints(pixels.reshape(-1, 1, 2), K, d, P=K, criteria=criteria)
    np.testing.assert_allclose(cam.undistort_points(pixels), reference.reshape(-1, 2), atol=1e-6)


def test_equidistant_with_zero_coefficients_is_still_a_fisheye():
    cam = CameraModel.from_dict(info("equidistant", (0, 0, 0, 0), RATIONAL_K), source="f.yaml")
    assert cam.has_distortion
    ray = np.array([[math.tan(math.radians(50.0)), 0.0, 1.0]])
    # equidistant: r = f theta, not f tan(theta)
    assert cam.project(ray)[0, 0] == pytest.approx(318.7 + 380.0 * math.radians(50.0))


def test_scaled_carries_the_skew():
    cam = CameraModel.from_dict(info("equidistant", FISHEYE), source="f.yaml")
    half = cam.scaled(320, 240)
    rays = grid_rays(50.0)
    np.testing.assert_allclose(half.project(rays), (cam.project(rays) + 0.5) / 2 - 0.5, atol=1e-9)


@pytest.mark.parametrize("change,message", [
    ({"distortion_model": "fisheye"}, "'distortion_model' is 'fisheye'; supported: plumb_bob, rational_polynomial, "
                                      "equidistant"),
    ({"distortion_model": "equidistance"}, "(did you mean equidistant?)"),
    ({"distortion_model": ["plumb_bob"]}, "key 'distortion_model' is ['plumb_bob'] (did you mean plumb_bob?)"),
    ({"distortion_coefficents": {"rows": 1, "cols": 5, "data": [-0.36, 0.1, 0, 0, 0]},
      "distortion_coefficients": None}, "unknown key 'distortion_coefficents' (did you mean 'distortion_coefficients'?)"),
    ({"distortion_coefficients": None}, "key 'distortion_coefficients' is missing (ROS refuses"),
    ({"distortion_coefficients": {"rows": 1, "cols": 8, "data": [0.1, 0, 0, 0, 0, 0.2, 0, 0]}},
     "has 8 terms; plumb_bob takes 5 (is it rational_polynomial?)"),
    ({"distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.1, 0, 0, 0]}}, "rows x cols = 1x5 but its data holds 4"),
    ({"camera_matrix": {"data": [500.0, 0, 700.0, 0, 500.0, 240.0, 0, 0, 1]}},
     "principal point cx = 700 px is outside the image (-0.5..639.5)"),
    ({"camera_matrix": {"data": [1e300, 0, 320.0, 0, 1e300, 240.0, 0, 0, 1]}}, "camera_matrix fx = 1e+300 px is outside"),
    ({"camera_matrix": {"data": [500.0, 0, 320.0, 0, 1500.0, 240.0, 0, 0, 1]}}, "fy / fx = 3 is outside"),
    ({"camera_matrix": {"data": [500.0, 60.0, 320.0, 0, 500.0, 240.0, 0, 0, 1]}}, "skew K[0,1] = 60 px"),
    ({"camera_matrix": {"data": [500.0, 0, 320.0, 0, 500.0, 240.0, 0.1, 0, 1]}}, "must be [fx, s, cx, 0, fy, cy, 0, 0, 1]"),
    ({"camera_matrix": {"data": [500.0, 0, 320.0, 0, 500.0, float("nan"), 0, 0, 1]}}, "must hold finite numbers"),
    ({"image_width": 100000}, "key 'image_width' must be 16..8192 px, got 100000"),
    ({"distortion_coefficients": {"data": [-2.0, 0, 0, 0, 0]}}, "folds back inside the image"),
    ({"distortion_coefficients": {"data": [1e300, 0, 0, 0, 0]}}, "exceeds 10000 in magnitude"),
])
def test_bad_calibrations_are_refused_with_the_key_and_numbers(change, message):
    data = info("plumb_bob", (-0.25, 0.08, 0.001, -0.0005, 0.0), [500.0, 0, 319.5, 0, 500.0, 239.5, 0, 0, 1])
    for key, value in change.items():
        if value is None:
            del data[key]
        else:
            data[key] = value
    with pytest.raises(CalibrationError) as error:
        CameraModel.from_dict(data, source="cam.yaml")
    assert str(error.value).startswith("cam.yaml: ") and message in str(error.value), str(error.value)
    assert "\n" not in str(error.value)


def test_a_fisheye_wider_than_the_pinhole_geometry_is_refused():
    # 800x503 at f = 290 px: the corners are 93 deg off the axis
    data = info("equidistant", (-0.03, -0.02, 0.002, 0.001), [290.0, 0, 400.0, 0, 289.4, 273.9, 0, 0, 1], 800, 503)
    with pytest.raises(CalibrationError, match=r"pixel \(-0.5, -0.5\) looks more than 85.0 deg off the optical axis; robotd handles at most 85"):
        CameraModel.from_dict(data, source="fisheye.yaml")
    # the same file labelled plumb_bob (as found in the wild) folds back
    data["distortion_model"] = "plumb_bob"
    data["distortion_coefficients"]["data"].append(0.0)
    data["distortion_coefficients"]["cols"] = 5
    with pytest.raises(CalibrationError, match="labelled plumb_bob"):
        CameraModel.from_dict(data, source="fisheye.yaml")


def test_other_keys_are_ignored_and_projection_and_rectification_too(tmp_path):
    path = tmp_path / "cam.yaml"
    path.write_text(INFO + "calibration_date: 2024-03-01\nnum_calibration_frames: 24\n"
                    "rectification_matrix: {rows: 3, cols: 3, data: [0, 0, 0, 0, 0, 0, 0, 0, 0]}\n"
                    "projection_matrix: {rows: 3, cols: 4, data: [1, 2, 3]}\n")
    cam = CameraModel.from_camera_info(path)
    assert cam.fx == 500.0


@pytest.mark.parametrize("content,message", [
    (b"\x89PNG\r\n\x1a\n" + bytes(100), "is a PNG image, not a camera calibration"),
    (INFO.encode("utf-16"), "is UTF-16 text"),
    (INFO.replace("test", "caméra").encode("latin-1"), "is not UTF-8 text (byte 0xe9 on line 3)"),
    (b"a: &a [1, *a]\n", "recursive"),
    (b"image_width: !!binary aGVsbG8=\n", "key 'image_width' (line 1) has the tag !!binary"),
])
def test_hostile_files_give_one_line_naming_the_file(tmp_path, content, message):
    path = tmp_path / "cam.yaml"
    path.write_bytes(content)
    with pytest.raises(CalibrationError) as error:
        CameraModel.from_camera_info(path)
    assert str(error.value).startswith(f"{path}: ") and message in str(error.value), str(error.value)


def test_an_image_size_written_as_a_whole_float_is_accepted():
    data = info("plumb_bob", (0.0,) * 5, RATIONAL_K, width=640.0, height=480.0)
    assert CameraModel.from_dict(data).width_px == 640
    with pytest.raises(CalibrationError, match="key 'image_width' must be an integer, got 640.5"):
        CameraModel.from_dict(info("plumb_bob", (0.0,) * 5, RATIONAL_K, width=640.5))


def test_the_skew_is_given_once():
    K = np.array([[500.0, 0.3, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
    assert CameraModel(640, 480, K, np.zeros(5)).skew_px == 0.3
    with pytest.raises(CalibrationError, match="the skew is given twice"):
        CameraModel(640, 480, K, np.zeros(5), skew_px=0.3)


ODD_VALUES = [None, "x", "", [], {}, [1.0] * 9, [1.0] * 5, [1.0] * 4, [1.0] * 8, 1e308, -1e308, -1, 0, 2**63,
              float("nan"), float("inf"), True, 1.5, "equidistant", "rational_polynomial", ["a"], {"a": {"b": 1}},
              {"data": None}, {"data": "abc"}, {"data": [[1, 2, 3]]}, {"rows": "a", "cols": None, "data": [0.0] * 5},
              {"rows": 1, "cols": 5, "data": [1e300] * 5}]
ODD_ENTRIES = [1e300, -1e300, 0.0, -5.0, 5e3, 1e-300, 3.0, 700.0, -0.5]


def mutated(rng, data):
    """A camera_info mapping with one to three keys, fields or matrix entries replaced or removed."""
    data = copy.deepcopy(data)
    for _ in range(rng.randint(1, 3)):
        key = rng.choice([*data, "extra"])
        entry = data.get(key)
        if key in data and rng.random() < 0.2:
            del data[key]
        elif isinstance(entry, dict) and isinstance(entry.get("data"), list) and entry["data"] and rng.random() < 0.5:
            entry["data"][rng.randrange(len(entry["data"]))] = rng.choice(ODD_ENTRIES)
        elif isinstance(entry, dict) and rng.random() < 0.5:
            entry[rng.choice(["rows", "cols", "data"])] = copy.deepcopy(rng.choice(ODD_VALUES))
        else:
            data[key] = copy.deepcopy(rng.choice(ODD_VALUES))
    return data


def test_mutated_camera_infos_give_a_usable_camera_or_a_one_line_calibration_error():
    """Seeded mutations of every key, field and matrix entry: a model that projects, undistorts
    and scales, or a CalibrationError; never another exception."""
    rng = random.Random(7)
    base = info("plumb_bob", (-0.1, 0.01, 0.0, 0.0, 0.0), [500.0, 0, 319.5, 0, 500.0, 239.5, 0, 0, 1])
    refused = 0
    for _ in range(2000):
        data = mutated(rng, base)
        try:
            cam = CameraModel.from_dict(data, source="f.yaml")
        except CalibrationError as error:
            refused += 1
            assert str(error).startswith("f.yaml: ") and "\n" not in str(error) and len(str(error)) < 400
            continue
        assert np.all(np.isfinite(cam.undistort_points([[0.0, 0.0], [639.0, 479.0]])))
        assert np.all(np.isfinite(cam.project([[0.1, 0.1, 1.0]])))
        cam.scaled(320, 240)
    assert 500 < refused < 2000        # both outcomes are exercised


def test_a_kalibr_camchain_is_named_as_such(tmp_path):
    path = tmp_path / "camchain.yaml"
    path.write_text("cam0:\n  camera_model: pinhole\n  intrinsics: [461.6, 460.2, 362.7, 246.0]\n"
                    "  distortion_model: equidistant\n  distortion_coeffs: [0.003, -0.0006, 0.0004, -0.0001]\n"
                    "  resolution: [752, 480]\n")
    with pytest.raises(CalibrationError, match=r"camchain.yaml: a Kalibr camchain file .*not a ROS camera_info"):
        CameraModel.from_camera_info(path)

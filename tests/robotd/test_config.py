"""robotd.config: the example file loads, every key is checked, errors name the file and key."""

from __future__ import annotations

import math
import random
import shutil
from pathlib import Path

import msgpack
import numpy as np
import pytest
import yaml

from robotd.config import SCHEMA, ConfigError, config_from_dict, load_config
from robotd.fusion.estimator import Estimator

REPO_ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = REPO_ROOT / "robotd.example.yaml"

CAMERA_INFO = {
    "image_width": 640, "image_height": 480, "camera_name": "test",
    "camera_matrix": {"rows": 3, "cols": 3, "data": [500.0, 0, 319.5, 0, 500.0, 239.5, 0, 0, 1]},
    "distortion_model": "plumb_bob",
    "distortion_coefficients": {"rows": 1, "cols": 5, "data": [-0.1, 0.01, 0, 0, 0]},
}


@pytest.fixture
def example_dir(tmp_path: Path) -> Path:
    """A copy of the example config beside a camera_info.yaml, as a user would set it up."""
    shutil.copy(EXAMPLE, tmp_path / "robotd.yaml")
    (tmp_path / "camera_info.yaml").write_text(yaml.safe_dump(CAMERA_INFO))
    return tmp_path


def example_data() -> dict:
    data = yaml.safe_load(EXAMPLE.read_text())
    data["camera"]["calibration"] = CAMERA_INFO
    return data


def test_example_loads_with_documented_meanings(example_dir):
    config = load_config(example_dir / "robotd.yaml")
    assert config.robot.wheel_base_m == 0.30 and config.robot.ticks_per_rev == 2048
    assert config.camera.mount.pitch_rad == pytest.approx(math.radians(3.0))
    assert config.camera.mount.height_m == 0.30
    assert config.camera.calibration.fx == 500.0 and config.camera.calibration.dist[0] == -0.1
    assert config.corridor.width_m == 2.0 and config.corridor.height_m == 2.6
    assert config.initial_pose.yaw_rad == 0.0
    assert config.camera.exposure_ms is None and config.camera.pixel_format == "MJPG"
    assert config.mcu.url == "/dev/ttyACM0" and config.mcu.command_timeout_s == 0.25
    assert config.vision.tile_px == 32
    fusion = config.fusion
    assert fusion.wheel_radius_m == 0.05 and fusion.outlier_lateral_range_m == 2.0
    Estimator(fusion)       # usable as is


def test_every_schema_key_is_documented_in_the_example():
    data = yaml.safe_load(EXAMPLE.read_text())
    for section, keys in SCHEMA.items():
        assert set(data[section]) == set(keys), section
    lines = EXAMPLE.read_text().splitlines()
    section = None
    for number, line in enumerate(lines):
        if line and not line.startswith((" ", "#")):
            section = line.rstrip(":")
        elif line.startswith("  ") and not line.strip().startswith("#"):
            name = line.strip().split(":")[0]
            assert name in SCHEMA[section], f"{section}.{name}"
            assert lines[number - 1].strip().startswith("#"), f"{section}.{name} has no comment"


def test_optional_sections_and_keys_take_their_defaults():
    data = example_data()
    for section in ("mcu", "fusion", "vision"):
        del data[section]
    del data["robot"]["max_wheel_speed_mps"]
    del data["camera"]["width_px"], data["camera"]["height_px"], data["camera"]["source"]
    config = config_from_dict(data, "mini.yaml")
    assert config.mcu.baudrate == 115200 and config.vision.n_theta == 64
    assert config.robot.max_wheel_speed_mps == 1.0
    assert (config.camera.width_px, config.camera.height_px) == (640, 480)
    assert config.camera.source == "v4l2:/dev/video0"
    assert config.fusion.history_s == 1.0


@pytest.mark.parametrize("section, key, value, message", [
    ("robot", "wheel_base_m", -0.3, "mini.yaml: robot.wheel_base_m must be within [0.02, 5], got -0.3"),
    ("robot", "wheel_radius_m", "5 cm", "mini.yaml: robot.wheel_radius_m must be a finite number, got '5 cm'"),
    ("robot", "ticks_per_rev", 2048.5, "mini.yaml: robot.ticks_per_rev must be an integer, got 2048.5"),
    ("robot", "ticks_per_rev", True, "mini.yaml: robot.ticks_per_rev must be an integer, got True"),
    ("robot", "max_wheel_speed_mps", float("nan"), "robot.max_wheel_speed_mps must be a finite number"),
    ("camera", "pitch_deg", 95.0, "mini.yaml: camera.pitch_deg must be within +-90 deg, got 95.0"),
    ("camera", "height_m", 3.0, "camera.height_m must be below corridor.height_m"),
    ("camera", "source", "usb0", "camera.source must be v4l2:DEVICE, files:DIR or sim[:ENDPOINT]"),
    ("camera", "pixel_format", "RGB3", "camera.pixel_format must be one of MJPG, YUYV, got 'RGB3'"),
    ("camera", "exposure", "manual", "camera.exposure must be 'auto' or a positive number of milliseconds"),
    ("camera", "exposure", -5, "camera.exposure must be 'auto' or a positive number"),
    ("camera", "exposure", None, "camera.exposure must be 'auto' or a positive number of milliseconds up to 10000, got None"),
    ("camera", "width_px", 800, "camera.width_px x camera.height_px = 800x480 does not have the aspect ratio"),
    ("corridor", "width_m", 0, "mini.yaml: corridor.width_m must be within [0.3, 100], got 0"),
    ("initial_pose", "y_m", 1.5, "initial_pose.y_m must be inside the corridor"),
    ("initial_pose", "yaw_std_deg", 0.0, "initial_pose.yaw_std_deg must be within [1e-06, 180]"),
    ("mcu", "baudrate", "fast", "mcu.baudrate must be an integer"),
    ("mcu", "url", " ", "mcu.url must not be empty"),
    ("fusion", "vision_accept_probability", 1.0, "fusion.vision_accept_probability must be between 0 and 1"),
    ("fusion", "wheel_noise_m2_per_m", -1e-5, "fusion.wheel_noise_m2_per_m must be within [0, 1]"),
    ("fusion", "max_history_samples", 1, "fusion.max_history_samples must be within [2, 100000]"),
    ("vision", "canny_low", 150.0, "vision.canny_low must be < vision.canny_high"),
])
def test_bad_value_names_file_and_key(section, key, value, message):
    data = example_data()
    data[section][key] = value
    with pytest.raises(ConfigError) as error:
        config_from_dict(data, "mini.yaml")
    assert message in str(error.value)


def test_missing_required_key_and_section():
    data = example_data()
    del data["robot"]["wheel_base_m"]
    with pytest.raises(ConfigError, match=r"^mini.yaml: robot.wheel_base_m is required$"):
        config_from_dict(data, "mini.yaml")
    data = example_data()
    del data["corridor"]
    with pytest.raises(ConfigError, match="mini.yaml: section corridor is missing"):
        config_from_dict(data, "mini.yaml")


def test_unknown_keys_are_errors_with_a_suggestion():
    data = example_data()
    data["robot"]["wheel_bse_m"] = 0.3
    with pytest.raises(ConfigError, match=r"unknown key robot.wheel_bse_m \(did you mean robot.wheel_base_m\?\)"):
        config_from_dict(data, "mini.yaml")
    data = example_data()
    data["steering"] = {}
    with pytest.raises(ConfigError, match="mini.yaml: unknown key steering"):
        config_from_dict(data, "mini.yaml")


def test_calibration_errors_name_the_config_key_and_the_calibration_file(example_dir):
    (example_dir / "camera_info.yaml").write_text("image_width: 640\n")
    with pytest.raises(ConfigError) as error:
        load_config(example_dir / "robotd.yaml")
    text = str(error.value)
    assert text.startswith(f"{example_dir / 'robotd.yaml'}: camera.calibration: ")
    assert "camera_info.yaml" in text and "image_height" in text
    (example_dir / "camera_info.yaml").unlink()
    with pytest.raises(ConfigError, match="camera.calibration: .*cannot read camera calibration"):
        load_config(example_dir / "robotd.yaml")


def test_unreadable_or_malformed_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "absent.yaml")
    (tmp_path / "bad.yaml").write_text("robot: {wheel_radius_m: 0.05\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: not valid YAML \(line"):
        load_config(tmp_path / "bad.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="list.yaml: expected a mapping of sections, got list"):
        load_config(tmp_path / "list.yaml")


def test_relative_paths_resolve_against_the_config_file(example_dir):
    text = (example_dir / "robotd.yaml").read_text().replace("source: v4l2:/dev/video0", "source: files:images")
    (example_dir / "sub").mkdir()
    (example_dir / "sub" / "robotd.yaml").write_text(text.replace("calibration: camera_info.yaml",
                                                                  "calibration: ../camera_info.yaml"))
    config = load_config(example_dir / "sub" / "robotd.yaml")
    assert config.camera.source == f"files:{example_dir / 'sub' / 'images'}"
    assert config.camera.calibration.fx == 500.0


def test_capture_size_scales_the_calibration():
    data = example_data()
    data["camera"]["width_px"], data["camera"]["height_px"] = 320, 240
    config = config_from_dict(data, "mini.yaml")
    assert config.camera.calibration.width_px == 320
    assert config.camera.calibration.fx == pytest.approx(250.0)


def test_to_dict_round_trips_and_is_self_contained(example_dir):
    config = load_config(example_dir / "robotd.yaml")
    data = config.to_dict()
    yaml.safe_dump(data)            # plain types only (it goes into a log header)
    again = config_from_dict(data, "log header")
    assert again.to_dict() == data
    assert again.fusion == config.fusion and again.camera.mount == config.camera.mount
    np.testing.assert_array_equal(again.camera.calibration.K, config.camera.calibration.K)


MY_SECTIONS = ("robot", "camera", "corridor", "initial_pose", "fusion", "vision")


@pytest.mark.parametrize("section,key", [(s, k) for s in MY_SECTIONS for k, spec in SCHEMA[s].items()
                                         if spec.kind in ("float", "int")])
@pytest.mark.parametrize("value", [1e300, -1e300, 10**19])
def test_every_number_has_a_range_and_the_message_names_file_key_and_value(section, key, value):
    """No number the file may hold passes validation and then overflows or allocates without bound."""
    data = example_data()
    data[section][key] = value
    with pytest.raises(ConfigError) as error:
        config_from_dict(data, "mini.yaml")
    assert str(error.value).startswith(f"mini.yaml: {section}.{key} "), str(error.value)
    assert f"got {value!r}" in str(error.value) or f"got {float(value)!r}" in str(error.value) or (
        "corridor" in str(error.value)), str(error.value)


def test_numbers_as_a_user_writes_them(tmp_path):
    text = EXAMPLE.read_text().replace("wheel_noise_m2_per_m: 1.0e-5", "wheel_noise_m2_per_m: 1e-5")
    text = text.replace("max_history_samples: 4096", "max_history_samples: 4.096e3")
    (tmp_path / "robotd.yaml").write_text(text)
    (tmp_path / "camera_info.yaml").write_text(yaml.safe_dump(CAMERA_INFO) + "calibration_date: 2024-03-01\n")
    config = load_config(tmp_path / "robotd.yaml")
    assert config.fusion.wheel_noise_m2_per_m == 1e-5
    assert config.fusion.max_history_samples == 4096 and isinstance(config.fusion.max_history_samples, int)
    assert config.to_dict()["camera"]["calibration"]["calibration_date"] == "2024-03-01"
    msgpack.packb(config.to_dict())        # the log header holds it


@pytest.mark.parametrize("content,message", [
    (b"\x89PNG\r\n\x1a\n" + bytes(40), "robotd.yaml: is a PNG image, not a config"),
    ("robot: {a: 1}\n".encode("utf-16"), "robotd.yaml: is UTF-16 text"),
    (b"", "robotd.yaml: the config file is empty"),
    (b"robot: &r {x: *r}\n", "robotd.yaml: key 'robot.x' (line 1) is an alias of a collection it is inside"),
    (b"robot: {}\nrobot: {}\n", "robotd.yaml: the document has the key 'robot' twice (line 1 and line 2)"),
])
def test_hostile_config_files(tmp_path, content, message):
    (tmp_path / "robotd.yaml").write_bytes(content)
    with pytest.raises(ConfigError) as error:
        load_config(tmp_path / "robotd.yaml")
    assert message in str(error.value) and "\n" not in str(error.value), str(error.value)


def test_a_mapping_from_a_log_header_keeps_the_loaders_bounds():
    data = example_data()
    deep: list = []
    for _ in range(5000):
        deep = [deep]
    data["camera"]["calibration"] = dict(CAMERA_INFO, notes=deep)
    with pytest.raises(ConfigError, match=r"^run.log header: key 'camera.calibration.notes\[0\]\[0\]"):
        config_from_dict(data, "run.log header")
    data = example_data()
    data["robot"]["wheel_radius_m"] = b"\x00"
    with pytest.raises(ConfigError, match="key 'robot.wheel_radius_m' holds a bytes"):
        config_from_dict(data, "run.log header")


ODD_VALUES = [None, "x", "", [], {}, 1e308, -1e308, -1, 0, 1, 2, 7, 2**63 - 1, 2**64 - 1, float("nan"), float("inf"),
              True, 1e-300, 0.5, 1e6, 100000, 1.5, "auto", 8, 128, 1024, 2040.0, 0.3, 100.0, 16, 8192]


def test_mutated_configs_load_and_run_or_give_a_one_line_config_error():
    """Seeded random values in one to three keys of any section: either a ConfigError, or a config
    whose every part can be built (estimator, Hough settings, msgpack header, reloaded header)."""
    rng = random.Random(11)
    loaded = 0
    for _ in range(800):
        data = example_data()
        for _ in range(rng.randint(1, 3)):
            section = rng.choice(list(SCHEMA))
            key = rng.choice([name for name in SCHEMA[section] if name != "calibration"])
            data.setdefault(section, {})[key] = rng.choice(ODD_VALUES)
        try:
            config = config_from_dict(data, "f.yaml")
        except ConfigError as error:
            assert str(error).startswith("f.yaml: ") and "\n" not in str(error) and len(str(error)) < 400
            continue
        msgpack.packb(config.to_dict())
        config.vision.hough_params()
        Estimator(config.fusion)
        assert config_from_dict(config.to_dict(), "header").to_dict() == config.to_dict()
        loaded += 1
    assert 20 < loaded < 800


@pytest.mark.parametrize("edit,message", [
    ({"corridor": {"start_x_m": -1.0}}, r"corridor.start_x_m is set but corridor.end_x_m is not"),
    ({"corridor": {"start_x_m": 2.0, "end_x_m": 2.5}}, r"corridor.end_x_m must be at least 1 m beyond"),
    ({"corridor": {"start_x_m": 1.0, "end_x_m": 9.0}}, r"initial_pose.x_m must be between"),
    ({"navigation": {"cruise_mps": 0.8}}, r"navigation.cruise_mps must be <= safety.max_linear_mps \(0.5\)"),
    ({"navigation": {"turn_radps": 2.0}}, r"navigation.turn_radps must be <= safety.max_angular_radps"),
    ({"vision": {"enabled": "yes"}}, r"vision.enabled must be true or false"),
    ({"safety": {"max_blind_distance_m": -1.0}}, r"safety.max_blind_distance_m must be within"),
])
def test_navigation_keys_are_checked_against_each_other(edit, message):
    data = example_data()
    for section, values in edit.items():
        data.setdefault(section, {}).update(values)
    with pytest.raises(ConfigError, match="mini.yaml: " + message):
        config_from_dict(data, "mini.yaml")


def test_corridor_ends_and_a_blind_distance_of_null():
    data = example_data()
    data["corridor"].update(start_x_m=-1.0, end_x_m=12.0)
    data.setdefault("safety", {})["max_blind_distance_m"] = None
    config = config_from_dict(data, "mini.yaml")
    assert config.navigation.x_range_m == (-1.0, 12.0)
    assert config.safety.max_blind_distance_m is None
    assert config.corridor.width_m == data["corridor"]["width_m"]
    assert config_from_dict(config.to_dict(), "header").navigation.x_range_m == (-1.0, 12.0)

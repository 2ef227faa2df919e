"""robotd-vision run as a real subprocess: JSON per image in order, overlays, bad input, bad flags."""

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from robotd.drivers.sim.calibration import camera_info
from robotd.drivers.sim.render import CorridorRenderer
from robotd.drivers.sim.world import CorridorWorld
from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import CameraMount, Corridor

REPO = Path(__file__).resolve().parents[2]
KEYS = {"image", "ok", "vp", "yaw_deg", "pitch_deg", "lateral_m", "cov", "corners", "lines", "error"}
CORRIDOR = Corridor(width_m=2.0, height_m=2.5)
MOUNT = CameraMount(height_m=0.3, pitch_rad=math.radians(3.0))
POSE = (10.0, 0.3, math.radians(8.0))   # x, y, yaw of the rendered image
CORRIDOR_FLAGS = ["--corridor-width-m", "2.0", "--corridor-height-m", "2.5", "--camera-height-m", "0.3",
                  "--camera-pitch-deg", "3.0"]


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "robotd.tools.vision_cli", *map(str, args)], cwd=cwd or REPO,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    info = camera_info(640, 480, 65.0, (-0.1, 0.02, 0.0, 0.0, 0.0))
    (root / "camera_info.yaml").write_text(yaml.safe_dump(info))
    camera = CameraModel.from_dict(info)
    image = CorridorRenderer(CorridorWorld.generate(CORRIDOR, seed=3), camera).render(*POSE, MOUNT)
    cv2.imwrite(str(root / "good.png"), image)
    cv2.imwrite(str(root / "colour.jpg"), cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
    cv2.imwrite(str(root / "small.png"), cv2.resize(image, (320, 240)))
    cv2.imwrite(str(root / "blank.png"), np.full((480, 640), 90, np.uint8))
    (root / "notes.png").write_text("this is not an image\n")
    (root / "bad_camera.yaml").write_text("image_width: [640\n")
    return root


def test_one_json_object_per_image_in_input_order(files):
    images = ["good.png", "notes.png", "missing.png", "small.png", "blank.png", "colour.jpg"]
    result = run_cli(*images, "--camera", "camera_info.yaml", *CORRIDOR_FLAGS, cwd=files)
    assert result.returncode == 0, result.stderr
    rows = [json.loads(line) for line in result.stdout.splitlines()]
    assert [row["image"] for row in rows] == images
    assert all(set(row) == KEYS for row in rows)
    good, notes, missing, small, blank, colour = rows
    assert good["ok"] and good["error"] is None
    assert good["yaw_deg"] == pytest.approx(8.0, abs=0.2) and good["pitch_deg"] == pytest.approx(3.0, abs=0.3)
    assert good["lateral_m"] == pytest.approx(0.3, abs=0.03)
    assert len(good["cov"]) == 2 and good["cov"][0][1] == good["cov"][1][0] and good["cov"][1][1] > 0
    assert len(good["corners"]) >= 1 and all(len(line) == 4 for line in good["lines"])
    assert colour["ok"] and colour["lateral_m"] == pytest.approx(0.3, abs=0.03)
    assert not notes["ok"] and "not an image" in notes["error"]
    assert not missing["ok"] and "No such file" in missing["error"]
    assert not small["ok"] and "320x240" in small["error"]
    assert not blank["ok"] and "blank" in blank["error"]
    assert all(row["cov"] is None and row["lateral_m"] is None for row in rows[1:5])


def test_without_corridor_flags_gives_vp_yaw_and_pitch_only(files):
    result = run_cli("good.png", "--camera", "camera_info.yaml", cwd=files)
    row = json.loads(result.stdout)
    assert row["ok"] and row["lateral_m"] is None and row["corners"] == []
    assert row["yaw_deg"] == pytest.approx(8.0, abs=0.2)
    camera = CameraModel.from_camera_info(files / "camera_info.yaml")
    assert row["vp"][0] == pytest.approx(camera.cx + camera.fx * math.tan(POSE[2]) / math.cos(MOUNT.pitch_rad), abs=3)
    assert row["cov"][1][1] is None   # lateral unknown: infinite variance, null in JSON


def test_overlay_pictures(files, tmp_path):
    result = run_cli("good.png", "blank.png", "good.png", "--camera", "camera_info.yaml", *CORRIDOR_FLAGS,
                     "--overlay", tmp_path / "overlays", cwd=files)
    assert result.returncode == 0, result.stderr
    written = sorted(p.name for p in (tmp_path / "overlays").iterdir())
    assert written == ["blank.png", "good-2.png", "good.png"]
    picture = cv2.imread(str(tmp_path / "overlays" / "good.png"), cv2.IMREAD_UNCHANGED)
    assert picture.shape == (480, 640, 3)
    # coloured annotations (lines by class, VP, corners) were drawn over the grey image
    assert np.count_nonzero(np.ptp(picture.astype(int), axis=2) > 60) > 500


def test_config_file_and_flags_overriding_it(files):
    config = {"robot": {"wheel_radius_m": 0.05, "wheel_base_m": 0.3, "ticks_per_rev": 2048},
              "camera": {"calibration": "camera_info.yaml", "height_m": 0.3, "pitch_deg": 3.0},
              "corridor": {"width_m": 2.0, "height_m": 2.5},
              "initial_pose": {"x_m": 0.0, "y_m": 0.0, "yaw_deg": 0.0}}
    (files / "robot.yaml").write_text(yaml.safe_dump(config))
    row = json.loads(run_cli("good.png", "--config", "robot.yaml", cwd=files).stdout)
    assert row["ok"] and row["lateral_m"] == pytest.approx(0.3, abs=0.03)
    # a camera-height flag overrides the config: told 0.45 m, the frame is rejected or far from 0.3
    told = json.loads(run_cli("good.png", "--config", "robot.yaml", "--camera-height-m", "0.45", cwd=files).stdout)
    assert not told["ok"] or abs(told["lateral_m"] - 0.3) > 0.05


@pytest.mark.parametrize("args,words", [
    (["good.png"], "--camera"),
    (["good.png", "--camera", "camera_info.yaml", "--corridor-width-m", "-2", "--corridor-height-m", "2.5",
      "--camera-height-m", "0.3"], "positive"),
    (["good.png", "--camera", "camera_info.yaml", "--corridor-width-m", "2"], "together"),
    (["good.png", "--camera", "camera_info.yaml", "--prior-yaw-deg", "3"], "together"),
    (["good.png", "--camera", "camera_info.yaml", "--frobnicate"], "unrecognized"),
    (["good.png", "--camera", "camera_info.yaml", "--camera-height-m", "abc"], "invalid float"),
    (["good.png", "--camera", "bad_camera.yaml"], "not valid YAML"),
    (["good.png", "--camera", "nowhere.yaml"], "nowhere.yaml"),
    (["good.png", "--config", "nowhere.yaml"], "nowhere.yaml"),
    ([], "IMAGE"),
])
def test_bad_flags_give_one_line_and_status_2(files, args, words):
    result = run_cli(*args, cwd=files)
    assert result.returncode == 2
    assert result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
    assert words in result.stderr

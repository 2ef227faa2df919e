"""camera_info files as ROS's camera_calibration writes them, one per distortion model, through the
real robotd-vision: a frame rendered through each lens is measured at the pose it was rendered at."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from robotd.drivers.sim.render import CorridorRenderer
from robotd.drivers.sim.world import CorridorWorld
from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import CameraMount, Corridor

CORRIDOR = Corridor(width_m=2.0, height_m=2.5)
MOUNT = CameraMount(height_m=0.3, pitch_rad=math.radians(3.0))
POSE = (12.0, -0.25, math.radians(-7.0))
FLAGS = ["--corridor-width-m", "2.0", "--corridor-height-m", "2.5", "--camera-height-m", "0.3",
         "--camera-pitch-deg", "3.0"]

# Written the way camera_calibration writes ost.yaml (block matrices, a P that is not K, a
# rectification that is not the identity: both must be ignored), with a key other tools add.
TEMPLATE = """image_width: 640
image_height: 480
camera_name: {model}_cam
calibration_date: 2024-03-01
camera_matrix:
  rows: 3
  cols: 3
  data: [{K}]
distortion_model: {model}
distortion_coefficients:
  rows: 1
  cols: {n}
  data: [{D}]
rectification_matrix:
  rows: 3
  cols: 3
  data: [0.999, -0.021, 0.008, 0.021, 0.999, 0.001, -0.008, -0.001, 0.999]
projection_matrix:
  rows: 3
  cols: 4
  data: [97.4, 0.0, -65.9, 0.0, 0.0, 97.4, 214.1, 0.0, 0.0, 0.0, 1.0, 0.0]
"""
LENSES = {
    "plumb_bob": ("520.3, 0.0, 318.2, 0.0, 519.1, 243.6, 0.0, 0.0, 1.0", "-0.31, 0.11, 0.0007, -0.0004, -0.02"),
    "rational_polynomial": ("380.0, 0.0, 318.7, 0.0, 379.0, 241.4, 0.0, 0.0, 1.0",
                            "0.9, 0.15, 0.0006, -0.0004, 0.002, 1.25, 0.35, 0.01"),
    "equidistant": ("300.0, 0.4, 321.3, 0.0, 301.0, 238.2, 0.0, 0.0, 1.0", "0.03, -0.012, 0.004, -0.0008"),
}


@pytest.mark.parametrize("model", sorted(LENSES))
def test_robotd_vision_measures_a_frame_through_each_ros_model(tmp_path: Path, model: str):
    K, D = LENSES[model]
    path = tmp_path / "ost.yaml"
    path.write_text(TEMPLATE.format(model=model, K=K, D=D, n=len(D.split(","))))
    camera = CameraModel.from_camera_info(path)
    image = CorridorRenderer(CorridorWorld.generate(CORRIDOR, seed=5), camera).render(*POSE, MOUNT)
    cv2.imwrite(str(tmp_path / "frame.png"), image)
    result = subprocess.run([sys.executable, "-m", "robotd.tools.vision_cli", "frame.png", "--camera", "ost.yaml",
                             *FLAGS], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    row = json.loads(result.stdout)
    assert row["ok"], row["error"]
    assert row["yaw_deg"] == pytest.approx(math.degrees(POSE[2]), abs=0.5)
    assert row["pitch_deg"] == pytest.approx(3.0, abs=0.3)
    assert row["lateral_m"] == pytest.approx(POSE[1], abs=0.03)

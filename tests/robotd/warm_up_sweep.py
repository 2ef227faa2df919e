"""Run in a fresh interpreter by test_warm_up.py: the daemon's warm-up, then what a daemon meets live
(rendered frames all round the compass, clean and degraded, with and without a prior, through the
localiser as the daemon drives it; photographs when given), and print (as JSON) every kernel that
compiled or loaded after the warm-up. A fresh process, because kernels stay compiled for the life
of an interpreter: in pytest's own, other tests would have compiled them already.

    python warm_up_sweep.py LENS [YUD_DIR]        LENS: plumb_bob | pinhole | equidistant | yud
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np

from robotd.config import config_from_dict
from robotd.drivers.sim.render import CorridorRenderer, degrade
from robotd.drivers.sim.world import CorridorWorld
from robotd.factory import build_pipeline
from robotd.fusion.estimator import Estimator
from robotd.localiser import Localiser
from robotd.simchild import default_config
from robotd.vision.jit import compiled_signatures, new_kernels
from robotd.warm_up import warm_up
from robotd.yamlfile import load_yaml

WORLD_SEEDS = (1, 2)
X_M = (1.0, 6.0)
Y_M = (-0.5, 0.0, 0.5)
YAW_STEP_DEG = 15


def config_for(lens: str, yud_dir: Path | None) -> dict:
    """The simulated robot's configuration with another lens (or the York Urban camera)."""
    config = default_config(640, 480)
    calibration = config["camera"]["calibration"]
    if lens == "pinhole":
        calibration["distortion_coefficients"]["data"] = [0.0] * 5
    elif lens == "equidistant":
        calibration["distortion_model"] = "equidistant"
        calibration["distortion_coefficients"] = {"rows": 1, "cols": 4, "data": [-0.02, 0.003, 0.0, 0.0]}
    elif lens == "yud":
        assert yud_dir is not None
        config["camera"]["calibration"] = load_yaml(yud_dir / "camera_info.yaml", "camera calibration")
    return config


def sweep(pipeline, localiser: Localiser, images: list[np.ndarray]) -> None:
    """Each image through the localiser's steps, as the daemon runs them, with encoder runs between."""
    t_s, ticks = 0.0, 0
    for image in images:
        times = [t_s + 0.005 * (k + 1) for k in range(6)]
        localiser.add_encoders(times, [ticks + 3 * (k + 1) for k in range(6)], [ticks - 3 * (k + 1) for k in range(6)])
        t_s, ticks = times[-1], ticks + 18
        for prior in (None, localiser.prior(t_s - 0.01)):
            measurement = pipeline.measure(image, prior, t_capture_s=t_s - 0.01)
            if prior is not None:
                localiser.apply_measurement(measurement)


def rendered(pipeline, mount, corridor) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    images = []
    for seed in WORLD_SEEDS:
        renderer = CorridorRenderer(CorridorWorld.generate(corridor, seed=seed), pipeline.camera)
        for x_m in X_M:
            for y_m in Y_M:
                for yaw_deg in range(-180, 180, YAW_STEP_DEG):
                    image = renderer.render(x_m, y_m, math.radians(yaw_deg), mount)
                    if rng.random() < 0.5:
                        image = degrade(image, rng, noise_std=4.0, blur_sigma_px=0.8, jpeg_quality=60)
                    images.append(image)
    return images


def main() -> None:
    lens = sys.argv[1]
    yud_dir = Path(sys.argv[2]) if len(sys.argv) > 2 else None
    config = config_from_dict(config_for(lens, yud_dir), base_dir=yud_dir)
    pipeline = build_pipeline(config)
    warm_up(pipeline, config.fusion)
    after_warm_up = compiled_signatures()
    images = rendered(pipeline, config.camera.mount, config.corridor)
    if lens == "yud":
        assert yud_dir is not None
        images += [cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) for path in sorted((yud_dir / "images").glob("*.jpg"))]
    sweep(pipeline, Localiser(Estimator(config.fusion)), images)
    print(json.dumps({"frames": len(images), "late_kernels": new_kernels(after_warm_up)}))


if __name__ == "__main__":
    main()

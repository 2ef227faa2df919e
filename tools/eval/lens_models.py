"""Accuracy of the vision pipeline through each of ROS's lens models, on rendered corridors.

    python -m robotd.tools.eval.lens_models [--poses N] [--seed S]

For a wide plumb_bob lens, a wide 8-term rational_polynomial lens and a ~120 deg equidistant
(fisheye) lens with a small skew in K, all 640x480 and given to the pipeline as camera_info
mappings, renders N seeded poses (lateral -0.5..0.5 m, yaw -20..20 deg, along the first 35 m of a
2.0 x 2.5 m corridor; camera 0.32 m high, pitched 4 deg down) through the renderer's own copy of
the model and measures each frame. Prints, per lens: the share of frames accepted, and the median
and maximum |yaw error| and |lateral error| of the accepted ones; then whether the reported
covariance covers those errors: the NEES of [yaw, lateral] (2 when honest), the |z| statistics of
the yaw and the lateral position (error over reported std) and the confidently wrong frames
(:mod:`robotd.tools.eval.consistency`; its last line says which error sources a render's
covariance leaves out). Seeded: the same arguments print the same figures.
"""

from __future__ import annotations

import argparse
import math
import statistics

import numpy as np

from robotd.drivers.sim.render import CorridorRenderer
from robotd.drivers.sim.world import CorridorWorld
from robotd.tools.eval.consistency import RENDER_COVARIANCE_NOTE, confidently_wrong, rendered_pipeline, z_stats
from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import CameraMount, Corridor

CORRIDOR = Corridor(width_m=2.0, height_m=2.5)
MOUNT = CameraMount(height_m=0.32, pitch_rad=math.radians(4.0), forward_m=0.12, left_m=-0.02)
# (model, K row-major, coefficients): horizontal fields of view of about 90, 105 and 120 deg
LENSES = {
    "plumb_bob": ("plumb_bob", [380.0, 0.0, 318.2, 0.0, 379.1, 243.6, 0.0, 0.0, 1.0],
                  [-0.28, 0.09, 0.0008, -0.0005, 0.0]),
    "rational_polynomial": ("rational_polynomial", [380.0, 0.0, 318.7, 0.0, 379.0, 241.4, 0.0, 0.0, 1.0],
                            [0.9, 0.15, 0.0006, -0.0004, 0.002, 1.25, 0.35, 0.01]),
    "equidistant": ("equidistant", [300.0, 0.4, 321.3, 0.0, 301.0, 238.2, 0.0, 0.0, 1.0],
                    [0.03, -0.012, 0.004, -0.0008]),
}


def camera(name: str) -> CameraModel:
    model, K, coefficients = LENSES[name]
    return CameraModel.from_dict({"image_width": 640, "image_height": 480, "distortion_model": model,
                                  "camera_matrix": {"rows": 3, "cols": 3, "data": K},
                                  "distortion_coefficients": {"rows": 1, "cols": len(coefficients),
                                                              "data": coefficients}}, source=name)


def measure_lens(name: str, poses: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Errors [yaw_rad, lateral_m] (K, 2) and covariances (K, 2, 2) of the accepted frames of one lens."""
    rng = np.random.default_rng(seed)
    lens = camera(name)
    renderer = CorridorRenderer(CorridorWorld.generate(CORRIDOR, length_m=60.0, seed=seed), lens)
    pipeline = rendered_pipeline(lens, MOUNT, CORRIDOR)
    errors, covs = [], []
    for _ in range(poses):
        x_m, y_m = float(rng.uniform(2.0, 35.0)), float(rng.uniform(-0.5, 0.5))
        yaw_rad = math.radians(float(rng.uniform(-20.0, 20.0)))
        measurement = pipeline.measure(renderer.render(x_m, y_m, yaw_rad, MOUNT))
        if measurement.ok and measurement.lateral_m is not None and measurement.cov is not None:
            errors.append([measurement.yaw_rad - yaw_rad, measurement.lateral_m - y_m])
            covs.append(measurement.cov)
    return np.array(errors).reshape(-1, 2), np.array(covs).reshape(-1, 2, 2)


def mean_nees(errors: np.ndarray, covs: np.ndarray) -> float:
    """Mean of e^T C^-1 e over the frames (2 for an honest 2x2 covariance)."""
    return float(np.mean([e @ np.linalg.solve(c, e) for e, c in zip(errors, covs)])) if len(errors) else math.nan


def evaluate(name: str, poses: int, seed: int) -> str:
    """The figures of one lens: one line of accuracy, then NEES, yaw and lateral |z|, confidently wrong."""
    errors, covs = measure_lens(name, poses, seed)
    if not len(errors):
        return f"{name:20s} accepted 0/{poses}"
    yaw_deg, lateral_m = np.degrees(np.abs(errors[:, 0])), np.abs(errors[:, 1])
    std = np.sqrt(np.stack([covs[:, 0, 0], covs[:, 1, 1]], axis=1))
    wrong = int(confidently_wrong(errors[:, 0], std[:, 0]).sum())
    return (f"{name:20s} accepted {len(errors)}/{poses}  |yaw error| median {statistics.median(yaw_deg):.3f} "
            f"max {yaw_deg.max():.3f} deg  |lateral error| median {100 * statistics.median(lateral_m):.2f} "
            f"max {100 * lateral_m.max():.2f} cm\n"
            f"{'':20s} NEES {mean_nees(errors, covs):.2f}  confidently wrong {wrong}\n"
            f"{'':20s} yaw z {z_stats(errors[:, 0] / std[:, 0]).row()}\n"
            f"{'':20s} lateral z {z_stats(errors[:, 1] / std[:, 1]).row()}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="lens_models", description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=40, help="poses per lens (default 40)")
    parser.add_argument("--seed", type=int, default=1, help="seeds the world and the poses (default 1)")
    args = parser.parse_args(argv)
    if args.poses < 1:
        parser.error("--poses must be >= 1")
    for name in LENSES:
        print(evaluate(name, args.poses, args.seed), flush=True)
    print(RENDER_COVARIANCE_NOTE)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Benchmark the simulated corridor camera: frames/s of CorridorRenderer (+ sensor noise), one thread.

Usage::

    python -m robotd.tools.bench.render [--frames N] [--seed S]

Renders a detailed generated corridor along a drive down the corridor (lateral offset and yaw
varying) at 640x480 and 320x240, supersample 1 and 2, through a camera with lens distortion. For
each case it prints the time per frame of the render alone, of the sensor noise that the
simulated camera adds (``degrade(noise_std=...)``) and of both, as thread CPU time (what one core
spends, robust to other load on the machine) and as wall time, with the frames/s of the total.
The first line gives the time of the first render, which includes loading (or, on a fresh
machine, compiling) the numba kernel.
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np

from robotd.drivers.sim.render import CorridorRenderer, degrade
from robotd.drivers.sim.world import CorridorWorld
from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import CameraMount, Corridor

NOISE_STD = 2.0


def bench_camera() -> CameraModel:
    """A 640x480 USB camera with about 70 deg horizontal field of view and mild barrel distortion."""
    K = np.array([[460.0, 0.0, 322.0], [0.0, 460.0, 238.0], [0.0, 0.0, 1.0]])
    return CameraModel(640, 480, K, np.array([-0.12, 0.03, 0.0005, -0.0003, 0.0]), name="bench")


def drive(frames: int) -> list[tuple[float, float, float]]:
    """Poses along the corridor, weaving across it."""
    return [(0.2 * i, 0.4 * math.sin(0.3 * i), 0.3 * math.sin(0.17 * i)) for i in range(frames)]


def time_case(renderer: CorridorRenderer, mount: CameraMount, poses, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    render_cpu = noise_cpu = 0.0
    wall_start = time.perf_counter()
    for pose in poses:
        t0 = time.thread_time()
        x_m, y_m, yaw_rad = pose
        image = renderer.render(x_m, y_m, yaw_rad, mount)
        t1 = time.thread_time()
        degrade(image, rng, noise_std=NOISE_STD)
        t2 = time.thread_time()
        render_cpu += t1 - t0
        noise_cpu += t2 - t1
    wall = time.perf_counter() - wall_start
    n = len(poses)
    return {"render_ms": 1e3 * render_cpu / n, "noise_ms": 1e3 * noise_cpu / n,
            "total_ms": 1e3 * (render_cpu + noise_cpu) / n, "wall_ms": 1e3 * wall / n}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40, help="frames per case (default 40)")
    parser.add_argument("--seed", type=int, default=0, help="world and noise seed (default 0)")
    args = parser.parse_args(argv)
    if args.frames < 1:
        parser.error("--frames must be >= 1")
    cv2.setNumThreads(1)
    world = CorridorWorld.generate(Corridor(width_m=2.0, height_m=2.6), length_m=60.0, seed=args.seed)
    mount = CameraMount(height_m=0.35, pitch_rad=math.radians(3.0), forward_m=0.1)
    camera = bench_camera()
    poses = drive(args.frames)

    t0 = time.perf_counter()
    CorridorRenderer(world, camera.scaled(320, 240), 1).render(*poses[0], mount)
    print(f"first render (numba kernel load or compile included): {time.perf_counter() - t0:.2f} s")
    print(f"world: {len(world.doors)} doors, {len(world.posters)} posters, {len(world.lights)} lights; "
          f"{args.frames} frames per case; noise_std {NOISE_STD:g}; times per frame, one thread")
    print(f"{'size':>8} {'k':>2} {'render ms':>10} {'noise ms':>9} {'total ms':>9} "
          f"{'fps (cpu)':>10} {'wall ms':>8}")
    for width, height in ((640, 480), (320, 240)):
        for k in (1, 2):
            t_setup = time.perf_counter()
            renderer = CorridorRenderer(world, camera.scaled(width, height), k)
            setup_s = time.perf_counter() - t_setup
            result = time_case(renderer, mount, poses, args.seed)
            print(f"{width}x{height:<4} {k:>2} {result['render_ms']:>10.1f} {result['noise_ms']:>9.1f} "
                  f"{result['total_ms']:>9.1f} {1e3 / result['total_ms']:>10.1f} {result['wall_ms']:>8.1f}"
                  f"   (ray set-up {setup_s:.2f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

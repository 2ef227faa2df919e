"""Benchmark the simulated camera on one core while the simulated MCU runs beside it.

1. Throughput: frames/s of the sim camera's render + degrade (noise, motion blur) at the given size,
   back to back, while the MCU firmware thread streams 200 Hz encoder samples over its pty to a
   real link that decodes them (so a daemon's serial load is on the same core too).
2. Real time: the whole simulator at ``--fps`` for ``--seconds``: frames/s it delivers and skips
   (rendering lagging), and what a ``sim:`` camera source in the same process, on the same core,
   receives, with the exposure-to-arrival latency. A daemon runs in its own process, so on a
   2-core robot the received rate is the pessimistic one.

The process is pinned to one CPU (``os.sched_setaffinity``) and OpenCV to one thread.

    python -m robotd.tools.bench.sim [--width-px 640 --height-px 480 --seconds 5 --fps 30]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time

import cv2
import numpy as np

from robotd.drivers.camera.capture import CaptureSettings
from robotd.drivers.camera.source import open_camera
from robotd.drivers.mcu.link import LinkState, McuLink
from robotd.drivers.samples import EncoderSample
from robotd.drivers.sim.camera import SimCamera, SimCameraParams
from robotd.drivers.sim.mcu import SimMcuConfig, SimulatedMcu
from robotd.drivers.sim.plant import DiffDrivePlant
from robotd.drivers.sim.render import CorridorRenderer
from robotd.drivers.sim.simulator import Simulator, SimulatorConfig, default_camera_model
from robotd.drivers.sim.world import CorridorWorld


def pin_to_one_core() -> str:
    try:
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return f"pinned to CPU {core}"
    except (AttributeError, OSError) as exc:
        return f"not pinned ({exc})"


def throughput(config: SimulatorConfig, seconds: float) -> tuple[float, float]:
    """(frames/s, encoder samples/s received) with the MCU firmware streaming at 200 Hz to a link
    that reads it, all in this process."""
    x_min_m, length_m = config.world_extent_m()
    renderer = CorridorRenderer(CorridorWorld.generate(config.corridor, length_m, seed=0, x_min_m=x_min_m),
                                config.camera_model, config.supersample)
    plant = DiffDrivePlant(config.plant)
    t0_s = time.monotonic()
    # a turning robot, so motion blur is on as when driving
    camera = SimCamera(renderer, config.mount, lambda t: (0.3 * (t - t0_s), 0.0, 0.4 * (t - t0_s)),
                       lambda *frame: None, config.camera, np.random.default_rng(0))
    camera.image_at(time.monotonic())            # compile or load the kernel first
    samples: list[EncoderSample] = []
    with SimulatedMcu(plant, SimMcuConfig(sample_rate_hz=200.0)) as mcu, \
            McuLink(str(mcu.path), on_sample=samples.append) as link:
        mcu.start()
        deadline_s = time.monotonic() + 10.0
        while link.state is not LinkState.UP and time.monotonic() < deadline_s:
            time.sleep(0.01)
        first_sample = len(samples)
        start_s = time.monotonic()
        frames = 0
        while time.monotonic() - start_s < seconds:
            camera.image_at(time.monotonic() - 0.01)
            frames += 1
        elapsed_s = time.monotonic() - start_s
        received = len(samples) - first_sample
    return frames / elapsed_s, received / elapsed_s


def real_time(config: SimulatorConfig, seconds: float) -> dict[str, float]:
    """Frames/s the running simulator delivers, skips, and what a subscriber on the same core gets."""
    with Simulator(config) as sim:
        assert sim.camera is not None, "the benchmark runs the simulator with its camera"
        model = config.camera_model
        camera = open_camera(f"sim:{sim.camera_endpoint}", width_px=model.width_px,
                             height_px=model.height_px, fps=config.camera.fps,
                             settings=CaptureSettings(stall_periods=30))
        latencies_s = []
        with camera:
            camera.get(10.0)
            before = sim.camera.counters
            start_s = time.monotonic()
            while time.monotonic() - start_s < seconds:
                frame = camera.get(1.0)
                if frame is not None:
                    latencies_s.append(frame.t_received_s - frame.t_capture_s)
            elapsed_s = time.monotonic() - start_s
            after = sim.camera.counters
    latencies_ms = sorted(1e3 * t for t in latencies_s) or [math.nan]
    return {"delivered_fps": (after["delivered"] - before["delivered"]) / elapsed_s,
            "received_fps": len(latencies_s) / elapsed_s,
            "overruns": after["overruns"] - before["overruns"],
            "latency_median_ms": statistics.median(latencies_ms),
            "latency_p95_ms": latencies_ms[int(0.95 * (len(latencies_ms) - 1))]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width-px", type=int, default=640)
    parser.add_argument("--height-px", type=int, default=480)
    parser.add_argument("--supersample", type=int, default=1)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    print(pin_to_one_core())
    cv2.setNumThreads(1)
    config = SimulatorConfig(camera_model=default_camera_model(args.width_px, args.height_px),
                             camera=SimCameraParams(fps=args.fps), supersample=args.supersample,
                             camera_endpoint="tcp://127.0.0.1:*")
    size = f"{args.width_px}x{args.height_px} supersample {args.supersample}"
    fps, rate_hz = throughput(config, args.seconds)
    print(f"render+degrade {size}: {fps:.1f} frames/s ({1e3 / fps:.1f} ms/frame) "
          f"with the sim MCU streaming {rate_hz:.0f} samples/s")
    result = real_time(config, args.seconds)
    print(f"simulator at {args.fps:g} fps, {size}: delivered {result['delivered_fps']:.1f} frames/s, "
          f"{result['overruns']} frames skipped (render lagging); a sim: camera on the same core "
          f"received {result['received_fps']:.1f} frames/s, exposure-to-arrival latency median "
          f"{result['latency_median_ms']:.1f} ms, p95 {result['latency_p95_ms']:.1f} ms")


if __name__ == "__main__":
    main()

"""``robotd-sim``: a simulated robot a daemon can open like real hardware.

Prints where to connect (one ``key: value`` line each, the keys as in the robot config):

    mcu.url: /tmp/robotd-sim-a1b2c3/mcu     (a new temporary directory each run)
    mcu.pty: /dev/pts/3
    camera.source: sim:tcp://127.0.0.1:5560
    truth: tcp://127.0.0.1:5560
    ready

then runs until SIGINT or SIGTERM (exit 0). Faults: ``--fault KIND[:ARG][@SECONDS]`` (repeatable)
schedules them; while running, a line ``KIND[:ARG]`` on stdin injects one at once (see
:mod:`drivers.sim.faults` for the kinds).
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
from dataclasses import dataclass, replace
from pathlib import Path

from robotd.drivers.camera.source import DEFAULT_SIM_ENDPOINT
from robotd.drivers.sim.camera import SimCameraParams
from robotd.drivers.sim.faults import FAULT_KINDS, FaultSpecError, parse_fault
from robotd.drivers.sim.mcu import SimMcuConfig
from robotd.drivers.sim.plant import PlantParams
from robotd.drivers.sim.simulator import Simulator, SimulatorConfig, default_camera_model
from robotd.errors import RobotdError
from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import CameraMount, Corridor


class UsageError(RobotdError):
    """Bad flags or config: printed as one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="robotd-sim", description="Simulated robot: MCU protocol on a pty, rendered camera on "
        "ZeroMQ, ground truth for evaluation.",
        epilog=f"fault kinds: {', '.join(FAULT_KINDS)}")
    parser.add_argument("--config", type=Path, help="robot config YAML: nominal wheel radius/base, "
                        "camera calibration and mount, corridor, initial pose")
    parser.add_argument("--camera-endpoint", default=DEFAULT_SIM_ENDPOINT,
                        help="ZeroMQ endpoint to publish frames, truth and events on (default "
                        "%(default)s; tcp://127.0.0.1:* picks a free port)")
    parser.add_argument("--mcu-link", help="where to create the MCU device symlink (default: a new "
                        "temporary directory)")
    parser.add_argument("--rate", type=float, default=200.0, metavar="HZ",
                        help="encoder sample rate (default %(default)s)")
    parser.add_argument("--fps", type=float, help="camera frame rate (default: camera.fps of --config, "
                        "else 30)")
    parser.add_argument("--width-px", type=int, help="image width without --config (default 640)")
    parser.add_argument("--height-px", type=int, help="image height without --config (default 480)")
    parser.add_argument("--latency-ms", type=float, default=30.0,
                        help="exposure-to-delivery latency of frames (default %(default)s)")
    parser.add_argument("--noise-std", type=float, default=2.0, help="sensor noise, grey levels")
    parser.add_argument("--jpeg-quality", type=int, help="compress frames like an MJPG camera "
                        "(1-100; default: no compression artefacts)")
    parser.add_argument("--supersample", type=int, default=1, help="renderer anti-aliasing factor")
    parser.add_argument("--drift-ppm", type=float, default=50.0, help="MCU crystal drift")
    parser.add_argument("--left-radius-scale", type=float, default=1.02,
                        help="true / nominal left wheel radius (default %(default)s)")
    parser.add_argument("--right-radius-scale", type=float, default=0.98,
                        help="true / nominal right wheel radius (default %(default)s)")
    parser.add_argument("--wheel-base-scale", type=float, default=1.03,
                        help="true / nominal wheel base (default %(default)s)")
    parser.add_argument("--slip-std", type=float, default=0.002, help="fractional wheel slip per step")
    parser.add_argument("--seed", type=int, default=0, help="seeds world, slip, noise (default 0)")
    parser.add_argument("--no-camera", action="store_true", help="simulate the MCU only")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND[:ARG][@S]",
                        help="schedule a fault, e.g. 'unplug:1.5@10' or 'no-frames:2@5' (repeatable)")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    return parser


@dataclass(frozen=True)
class _Robot:
    """What the simulator takes from a robot config (or its defaults)."""

    wheel_radius_m: float = 0.05
    wheel_base_m: float = 0.30
    ticks_per_rev: int = 2048
    max_wheel_speed_mps: float = 1.0
    camera_model: CameraModel | None = None
    mount: CameraMount = CameraMount(height_m=0.30, pitch_rad=math.radians(3.0))
    corridor: Corridor = Corridor(2.0, 2.6)
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fps: float = 30.0


def _robot(args: argparse.Namespace) -> _Robot:
    """Nominal robot, camera and corridor from ``--config``, or the defaults without one."""
    if args.config is None:
        return _Robot(camera_model=default_camera_model(args.width_px or 640, args.height_px or 480))
    try:
        from robotd.config import ConfigError, load_config
    except ImportError as exc:
        raise UsageError(f"--config needs robotd.config, which cannot be imported here: {exc}") from None
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    model = config.camera.calibration
    width_px = args.width_px or config.camera.width_px or model.width_px
    height_px = args.height_px or config.camera.height_px or model.height_px
    if (width_px, height_px) != (model.width_px, model.height_px):
        model = model.scaled(width_px, height_px)
    pose = config.initial_pose
    return _Robot(config.robot.wheel_radius_m, config.robot.wheel_base_m, config.robot.ticks_per_rev,
                  config.robot.max_wheel_speed_mps, model, config.camera.mount, config.corridor,
                  (pose.x_m, pose.y_m, pose.yaw_rad), config.camera.fps)


def build_config(args: argparse.Namespace) -> SimulatorConfig:
    """Simulator configuration from the flags (and the robot config, if given)."""
    robot = _robot(args)
    radius_m = robot.wheel_radius_m
    fps = args.fps or robot.fps
    try:
        plant = PlantParams(nominal_wheel_radius_m=radius_m,
                            left_wheel_radius_m=radius_m * args.left_radius_scale,
                            right_wheel_radius_m=radius_m * args.right_radius_scale,
                            wheel_base_m=robot.wheel_base_m * args.wheel_base_scale,
                            ticks_per_rev=robot.ticks_per_rev, slip_std=args.slip_std,
                            max_wheel_speed_mps=robot.max_wheel_speed_mps)
        mcu = SimMcuConfig(sample_rate_hz=args.rate, clock_drift_ppm=args.drift_ppm)
        camera = SimCameraParams(fps=fps, latency_s=args.latency_ms / 1000.0,
                                 noise_std=args.noise_std, exposure_s=min(0.010, 0.5 / fps),
                                 jpeg_quality=args.jpeg_quality)
        if args.supersample < 1:
            raise ValueError(f"--supersample must be >= 1, got {args.supersample}")
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return SimulatorConfig(plant=plant, mcu=mcu, camera_model=robot.camera_model, mount=robot.mount,
                           corridor=robot.corridor, camera=camera, supersample=args.supersample,
                           initial_pose=robot.initial_pose,
                           camera_endpoint=args.camera_endpoint, mcu_path=args.mcu_link,
                           seed=args.seed, camera_enabled=not args.no_camera)


def _read_stdin_faults(simulator: Simulator, stop: threading.Event) -> None:
    """Inject a fault for each line typed on stdin; EOF ends this (not the simulator)."""
    for line in sys.stdin:
        if stop.is_set():
            return
        text = line.strip()
        if not text:
            continue
        try:
            fault = parse_fault(text)
            simulator.apply(replace(fault, at_s=None))
            print(f"fault: {fault}", flush=True)
        except (FaultSpecError, ValueError) as exc:
            print(f"robotd-sim: {exc}", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="robotd-sim: %(levelname)s %(name)s: %(message)s")
    try:
        faults = [parse_fault(spec) for spec in args.fault]
        config = build_config(args)
    except (FaultSpecError, UsageError) as exc:
        print(f"robotd-sim: {exc}", file=sys.stderr)
        return 2
    if args.mcu_link and not Path(args.mcu_link).parent.is_dir():
        print(f"robotd-sim: --mcu-link {args.mcu_link}: directory does not exist", file=sys.stderr)
        return 2
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        simulator = Simulator(config)
    except OSError as exc:          # the endpoint is taken or cannot be bound
        print(f"robotd-sim: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:       # a world or camera the renderer refuses
        print(f"robotd-sim: {exc}", file=sys.stderr)
        return 2
    with simulator:
        simulator.schedule(faults)
        print(f"mcu.url: {simulator.mcu_path}", flush=True)
        print(f"mcu.pty: {simulator.pty_path}", flush=True)
        if config.camera_enabled:
            print(f"camera.source: sim:{simulator.camera_endpoint}", flush=True)
        print(f"truth: {simulator.camera_endpoint}", flush=True)
        print("ready", flush=True)
        threading.Thread(target=_read_stdin_faults, args=(simulator, stop), daemon=True).start()
        while not stop.wait(0.5):
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())

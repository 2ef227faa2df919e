"""``robotd-sim``: a simulated robot a daemon can open like real hardware.

Prints where to connect (one ``key: value`` line each, the keys as in the robot config):

    mcu.url: /tmp/robotd-sim-a1b2c3/mcu     (a new temporary directory each run)
    mcu.pty: /dev/pts/3
    camera.source: sim:tcp://127.0.0.1:5560
    truth: tcp://127.0.0.1:5560
    truth_params: {"k_r": 0.98, "k_l": 1.02, "k_b": 1.03}
    ready

(``truth_params``: the true / nominal right and left wheel radii and wheel base, JSON, what a
recording of the run keeps as the estimator's true odometry parameters.)

then runs until SIGINT or SIGTERM (exit 0). Faults: ``--fault KIND[:ARG][@SECONDS]`` (repeatable)
schedules them; while running, a line ``KIND[:ARG]`` on stdin injects one at once (see
:mod:`drivers.sim.faults` for the kinds and the accepted ranges). ``--start-pose X_M,Y_M,YAW_DEG``
puts the robot elsewhere than the config's ``initial_pose`` (a pose whose footprint crosses a wall
is refused); the config's ``robot.width_m`` is the footprint's diameter and its
``corridor.start_x_m``/``end_x_m`` the end walls (see :mod:`drivers.sim.simulator`).

Every flag is checked before anything is created (:data:`FLAG_RANGES`; a bad one is one line on
stderr and exit status 2, as is a fault that cannot be carried out or a bad config); ``0`` is a
value like any other (``--fps 0`` is refused, not replaced by the default). ``--width-px``,
``--height-px`` and ``--fps`` with ``--config`` override its ``camera`` keys and pass the config's
own checks, so a size that changes the calibration's aspect ratio is refused as the config refuses
it. Whatever way the simulator stops (a signal, a failed start-up, a thread that fails: exit status
1), its temporary directory and the pty symlink are removed.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from robotd.drivers.camera.image_codec import MAX_IMAGE_SIDE_PX
from robotd.drivers.camera.source import DEFAULT_SIM_ENDPOINT
from robotd.drivers.sim.camera import SimCameraParams
from robotd.drivers.sim.faults import FAULT_KINDS, parse_fault
from robotd.drivers.sim.mcu import SimMcuConfig
from robotd.drivers.sim.plant import PlantParams
from robotd.drivers.sim.simulator import Simulator, SimulatorConfig, StartOutsideCorridor, default_camera_model
from robotd.tools.cli import EXIT_FAILURE, EXIT_OK, ArgumentParser, CliError, finite_float, regular_input, run_main
from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import CameraMount, Corridor
from robotd.wire import endpoint_problem

# Flag -> (lowest, highest) accepted value, both included: what the simulator can run, refused at
# start-up rather than when a thread meets it. Sizes stop at the largest image a camera source takes.
FLAG_RANGES: dict[str, tuple[float, float]] = {
    "rate": (1.0, 1000.0),
    "fps": (0.1, 240.0),
    "width_px": (16, MAX_IMAGE_SIDE_PX),
    "height_px": (16, MAX_IMAGE_SIDE_PX),
    "latency_ms": (0.0, 1000.0),
    "noise_std": (0.0, 100.0),
    "jpeg_quality": (1, 100),
    "supersample": (1, 4),
    "drift_ppm": (-10_000.0, 10_000.0),     # 1 %: an uncalibrated RC oscillator
    "left_radius_scale": (0.5, 2.0),
    "right_radius_scale": (0.5, 2.0),
    "wheel_base_scale": (0.5, 2.0),
    "slip_std": (0.0, 0.5),
    "seed": (0, 2**63 - 1),
}


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="robotd-sim", description="Simulated robot: MCU protocol on a pty, rendered camera on "
        "ZeroMQ, ground truth for evaluation.",
        epilog=f"fault kinds: {', '.join(FAULT_KINDS)}. Exit status: 0 after SIGINT/SIGTERM, 1 when the "
        "simulator fails while running, 2 for a bad flag, fault or config.")
    parser.add_argument("--config", type=Path, help="robot config YAML: nominal wheel radius/base, "
                        "camera calibration and mount, corridor, initial pose")
    parser.add_argument("--camera-endpoint", default=DEFAULT_SIM_ENDPOINT,
                        help="ZeroMQ endpoint to publish frames, truth and events on (default "
                        "%(default)s; tcp://127.0.0.1:* picks a free port)")
    parser.add_argument("--mcu-link", help="where to create the MCU device symlink (default: a new "
                        "temporary directory); an existing file there that is not a symlink is refused")
    parser.add_argument("--rate", type=finite_float, default=200.0, metavar="HZ",
                        help="encoder sample rate (default %(default)s)")
    parser.add_argument("--fps", type=finite_float, help="camera frame rate (default: camera.fps of "
                        "--config, else 30)")
    parser.add_argument("--width-px", type=int, help="image width (default: camera.width_px of --config, "
                        "else 640); with --config, the calibration's aspect ratio must be kept")
    parser.add_argument("--height-px", type=int, help="image height (default: camera.height_px of "
                        "--config, else 480)")
    parser.add_argument("--latency-ms", type=finite_float, default=30.0,
                        help="exposure-to-delivery latency of frames (default %(default)s)")
    parser.add_argument("--noise-std", type=finite_float, default=2.0, help="sensor noise, grey levels")
    parser.add_argument("--jpeg-quality", type=int, help="compress frames like an MJPG camera "
                        "(1-100; default: no compression artefacts)")
    parser.add_argument("--supersample", type=int, default=1, help="renderer anti-aliasing factor (1-4)")
    parser.add_argument("--drift-ppm", type=finite_float, default=50.0, help="MCU crystal drift")
    parser.add_argument("--left-radius-scale", type=finite_float, default=1.02,
                        help="true / nominal left wheel radius (default %(default)s)")
    parser.add_argument("--right-radius-scale", type=finite_float, default=0.98,
                        help="true / nominal right wheel radius (default %(default)s)")
    parser.add_argument("--wheel-base-scale", type=finite_float, default=1.03,
                        help="true / nominal wheel base (default %(default)s)")
    parser.add_argument("--slip-std", type=finite_float, default=0.002, help="fractional wheel slip per step")
    parser.add_argument("--seed", type=int, default=0, help="seeds world, slip, noise (default 0)")
    parser.add_argument("--start-pose", type=start_pose, metavar="X_M,Y_M,YAW_DEG",
                        help="where the robot starts (default: initial_pose of --config, else 0,0,0); "
                        "a negative first number needs the = form: --start-pose=-1,0,0")
    parser.add_argument("--no-camera", action="store_true", help="simulate the MCU only")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND[:ARG][@S]",
                        help="schedule a fault, e.g. 'unplug:1.5@10', 'no-frames:2@5' or 'vision-outliers:3@5' "
                        "(frames rendered 10 deg off in yaw for 3 s) (repeatable)")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    return parser


def start_pose(text: str) -> tuple[float, float, float]:
    """argparse ``type`` of ``--start-pose``: ``X_M,Y_M,YAW_DEG`` -> (x_m, y_m, yaw_rad)."""
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected X_M,Y_M,YAW_DEG (three numbers), got {text!r}")
    values = []
    for name, part in zip(("X_M", "Y_M", "YAW_DEG"), parts):
        try:
            values.append(finite_float(part.strip()))
        except argparse.ArgumentTypeError as exc:
            raise argparse.ArgumentTypeError(f"{name} of {text!r}: {exc}") from None
    return values[0], values[1], math.radians(values[2])


def check_flags(args: argparse.Namespace) -> None:
    """Refuse (:class:`CliError`) a flag value outside :data:`FLAG_RANGES`, a malformed
    ``--camera-endpoint`` or an unusable ``--mcu-link``."""
    for name, (low, high) in FLAG_RANGES.items():
        value = getattr(args, name)
        if value is not None and not low <= value <= high:
            raise CliError(f"--{name.replace('_', '-')} must be from {low:g} to {high:g}, got {value!r}")
    endpoint = args.camera_endpoint
    # tcp: the daemon's rule (ZeroMQ would bind port 99999 as 34463); ipc: any path, relative ones
    # too (the daemon wants absolute ones, the simulator is often run in a scratch directory)
    problem = endpoint_problem(endpoint) if not endpoint.startswith("ipc://") else (
        "names no path" if endpoint == "ipc://" else None)
    if problem is not None:
        raise CliError(f"--camera-endpoint {args.camera_endpoint}: {problem}")
    if args.mcu_link is not None:
        link = Path(args.mcu_link)
        if not link.parent.is_dir():
            raise CliError(f"--mcu-link {link}: directory {link.parent} does not exist")
        if (link.exists() or link.is_symlink()) and not link.is_symlink():
            raise CliError(f"--mcu-link {link}: exists and is not a symlink; refusing to replace it")


@dataclass(frozen=True)
class _Robot:
    """What the simulator takes from a robot config (or its defaults)."""

    wheel_radius_m: float = 0.05
    wheel_base_m: float = 0.30
    ticks_per_rev: int = 2048
    max_wheel_speed_mps: float = 1.0
    width_m: float = 0.36
    camera_model: CameraModel = field(default_factory=default_camera_model)
    mount: CameraMount = CameraMount(height_m=0.30, pitch_rad=math.radians(3.0))
    corridor: Corridor = Corridor(2.0, 2.6)
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fps: float = 30.0
    x_range_m: tuple[float, float] | None = None


def _robot(args: argparse.Namespace) -> _Robot:
    """Nominal robot, camera and corridor from ``--config``, or the defaults without one.

    ``--width-px``, ``--height-px`` and ``--fps`` override the config's ``camera`` keys and are
    checked by the config's own rules (a size must keep the calibration's aspect ratio).
    """
    fps = 30.0 if args.fps is None else args.fps
    if args.config is None:
        width_px = 640 if args.width_px is None else args.width_px
        height_px = 480 if args.height_px is None else args.height_px
        return _Robot(camera_model=default_camera_model(width_px, height_px), fps=fps)
    from robotd.config import config_from_dict, load_config

    config = load_config(regular_input(args.config, "the config"))
    overrides = {key: value for key, value in (("width_px", args.width_px), ("height_px", args.height_px),
                                                ("fps", args.fps)) if value is not None}
    if overrides:
        data = config.to_dict()
        data["camera"].update(overrides)
        flags = " ".join(f"--{key.replace('_', '-')} {value:g}" for key, value in overrides.items())
        config = config_from_dict(data, source=f"{args.config} with {flags}", base_dir=args.config.parent)
    pose = config.initial_pose
    return _Robot(config.robot.wheel_radius_m, config.robot.wheel_base_m, config.robot.ticks_per_rev,
                  config.robot.max_wheel_speed_mps, config.robot.width_m, config.camera.calibration,
                  config.camera.mount, config.corridor, (pose.x_m, pose.y_m, pose.yaw_rad), config.camera.fps,
                  config.navigation.x_range_m)


def build_config(args: argparse.Namespace) -> SimulatorConfig:
    """Simulator configuration from the flags (and the robot config, if given)."""
    robot = _robot(args)
    radius_m = robot.wheel_radius_m
    fps = robot.fps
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
        pose = robot.initial_pose if args.start_pose is None else args.start_pose
        return SimulatorConfig(plant=plant, mcu=mcu, camera_model=robot.camera_model, mount=robot.mount,
                               corridor=robot.corridor, x_range_m=robot.x_range_m,
                               footprint_radius_m=robot.width_m / 2.0, camera=camera,
                               supersample=args.supersample, initial_pose=pose,
                               camera_endpoint=args.camera_endpoint, mcu_path=args.mcu_link,
                               seed=args.seed, camera_enabled=not args.no_camera)
    except StartOutsideCorridor as exc:
        where = ("--start-pose" if args.start_pose is not None
                 else f"initial_pose of {args.config}" if args.config is not None else "the default start pose")
        raise CliError(f"{where}: {exc}") from None
    except ValueError as exc:
        raise CliError(str(exc)) from None

def truth_params(args: argparse.Namespace) -> dict[str, float]:
    """The true odometry parameters as the estimator defines them (true / nominal): k_r, k_l, k_b."""
    return {"k_r": args.right_radius_scale, "k_l": args.left_radius_scale, "k_b": args.wheel_base_scale}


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
        except Exception as exc:     # a bad line, or a fault that failed: say so, keep reading
            print(f"robotd-sim: {exc}", file=sys.stderr, flush=True)


def run(argv: list[str] | None) -> int:
    """Parse the flags, start the simulator, print where to connect, run until a signal."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="robotd-sim: %(levelname)s %(name)s: %(message)s")
    check_flags(args)
    faults = [parse_fault(spec) for spec in args.fault]
    config = build_config(args)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        simulator = Simulator(config)
    except OSError as exc:          # the endpoint is taken or cannot be bound
        raise CliError(str(exc), status=EXIT_FAILURE) from None
    except ValueError as exc:       # a world or camera the renderer refuses
        raise CliError(str(exc)) from None
    try:                            # from here on, every way out removes the pty link and its directory
        simulator.schedule(faults)
        simulator.start()
        print(f"mcu.url: {simulator.mcu_path}", flush=True)
        print(f"mcu.pty: {simulator.pty_path}", flush=True)
        if config.camera_enabled:
            print(f"camera.source: sim:{simulator.camera_endpoint}", flush=True)
        print(f"truth: {simulator.camera_endpoint}", flush=True)
        print(f"truth_params: {json.dumps(truth_params(args))}", flush=True)
        print("ready", flush=True)
        threading.Thread(target=_read_stdin_faults, args=(simulator, stop), daemon=True).start()
        # not stop.wait(): a signal handled while wait() holds the Event's lock would deadlock in
        # the handler's stop.set() (seen: a SIGTERM at a daemon's SIGKILL left robotd-sim running)
        while not stop.is_set():
            time.sleep(0.1)
            if simulator.failure is not None:
                raise CliError(simulator.failure, status=EXIT_FAILURE)
    finally:
        simulator.stop()
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``robotd-sim``; returns the exit status (see ``--help``)."""
    return run_main("robotd-sim", lambda: run(argv))


if __name__ == "__main__":
    sys.exit(main())

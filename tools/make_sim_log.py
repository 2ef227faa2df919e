"""Make a simulated run: a robot driving a mission in a rendered corridor, written as a robotd log
or as JSON Lines + PNG frames (the replay tool's import format).

    python -m robotd.tools.make_sim_log run.log   [--duration-s 60] [--encoder-hz 1000] [--fps 30] ...
    python -m robotd.tools.make_sim_log run.jsonl [...]          # frames go to run_frames/*.png

The truth is :class:`drivers.sim.plant.DiffDrivePlant` with wheel radii and wheel base that differ
from the configuration's nominal values (defaults: right wheel +2 %, left -2 %, wheel base +3 %).
The mission, closed around the true pose, weaves between lanes and turns around on the spot at the
end of each leg, so it runs for any duration (legs alternate direction). Encoder samples arrive at
``--encoder-hz``; frames are rendered with :class:`drivers.sim.render.CorridorRenderer` at the
true pose at their exposure time, and each frame's record is placed after the encoder samples that
arrive during the simulated processing latency (``--latency-s``), as the daemon records them.
Output is a deterministic function of the arguments.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np
import yaml

import robotd
from robotd import records
from robotd.config import ConfigError, config_from_dict
from robotd.drivers.sim.plant import DiffDrivePlant, PlantParams
from robotd.drivers.sim.render import CorridorRenderer, degrade
from robotd.drivers.sim.world import CorridorWorld
from robotd.logfile import LogWriter
from robotd.simchild import default_config

ENCODER_TRANSPORT_S = 0.0005
"""Serial transport delay from an encoder sample to the host receiving it."""
CONTROL_HZ = 50.0
"""Rate at which the mission recomputes wheel commands."""
CRUISE_MPS = 0.4
LOOKAHEAD_M = 1.0
"""Pure-pursuit look-ahead along the corridor when steering to a lane."""
HEADING_GAIN_PER_S = 2.5
MAX_TURN_RATE_RAD_S = 0.8
TURNED_TOLERANCE_RAD = 0.01
LEG_LANES = ((0.0, 4.0), (0.4, 7.0), (-0.35, 8.0), (0.0, 7.0))
"""One leg of the mission: (lane y_m as seen facing the direction of travel, duration_s) in turn;
after the last the robot turns around on the spot and drives the next leg the other way."""


def wrap(angle_rad: float) -> float:
    return math.remainder(angle_rad, 2.0 * math.pi)


class Mission:
    """Weave between lanes along the corridor and turn around at the end of each leg.

    Parameters
    ----------
    wheel_base_m : float
        Nominal wheel base used to turn a turn rate into wheel speeds (the controller only knows
        the nominal value, like real firmware).
    """

    def __init__(self, wheel_base_m: float) -> None:
        self.wheel_base_m = wheel_base_m
        self.direction = 1.0          # +1 drives towards +x, -1 back towards -x
        self.lane_index = 0
        self.lane_started_s = 0.0
        self.turning = False

    def command(self, t_s: float, x_m: float, y_m: float, yaw_rad: float) -> tuple[float, float]:
        """(left_mps, right_mps) for the true pose at time ``t_s``."""
        if self.turning:
            target = 0.0 if self.direction > 0 else math.pi
            error = wrap(target - yaw_rad)
            if abs(error) < TURNED_TOLERANCE_RAD:
                self.turning = False
                self.lane_index, self.lane_started_s = 0, t_s
            else:
                rate = float(np.clip(HEADING_GAIN_PER_S * error, -MAX_TURN_RATE_RAD_S, MAX_TURN_RATE_RAD_S))
                return self._wheels(0.0, rate)
        lane_y_m, duration_s = LEG_LANES[self.lane_index]
        if t_s - self.lane_started_s >= duration_s:
            self.lane_index += 1
            self.lane_started_s = t_s
            if self.lane_index == len(LEG_LANES):
                self.direction = -self.direction
                self.turning = True
                return self._wheels(0.0, 0.0)
            lane_y_m, duration_s = LEG_LANES[self.lane_index]
        # lanes are given as seen facing the direction of travel, so "left" stays left
        target_y = self.direction * lane_y_m
        heading = math.atan2(target_y - y_m, self.direction * LOOKAHEAD_M)
        error = wrap(heading - yaw_rad)
        rate = float(np.clip(HEADING_GAIN_PER_S * error, -MAX_TURN_RATE_RAD_S, MAX_TURN_RATE_RAD_S))
        return self._wheels(CRUISE_MPS * max(0.0, math.cos(error)), rate)

    def _wheels(self, speed_mps: float, rate_rad_s: float) -> tuple[float, float]:
        half = 0.5 * rate_rad_s * self.wheel_base_m
        return speed_mps - half, speed_mps + half


@dataclasses.dataclass(frozen=True)
class SimSettings:
    """Everything that defines a simulated run (see the command-line help for each)."""

    duration_s: float = 60.0
    encoder_hz: float = 1000.0
    fps: float = 30.0
    render_hz: float | None = None
    truth_hz: float = 100.0
    latency_s: float = 0.06
    width_px: int = 640
    height_px: int = 480
    right_radius_error: float = 0.02
    left_radius_error: float = -0.02
    wheel_base_error: float = 0.03
    slip_std: float = 0.0
    noise_std: float = 2.0
    seed: int = 0
    frame_encoding: str = "mono8"


class NativeSink:
    """Writes the run as a robotd log."""

    def __init__(self, path: Path, config: dict, metadata: dict, encoding: str) -> None:
        self.log = LogWriter(path, config, robotd.__version__, metadata=metadata, flush_each_record=False)
        self.encoding = encoding

    def encoder(self, t_host_s: float, t_s: float, left: int, right: int) -> None:
        self.log.write("encoder", t_host_s, records.encoder_body(left, right), t_sensor_s=t_s)

    def frame(self, t_host_s: float, t_capture_s: float, image: np.ndarray, seq: int) -> None:
        self.log.write("frame", t_host_s, records.frame_body(image, self.encoding, source_seq=seq),
                       t_sensor_s=t_capture_s)

    def truth(self, t_s: float, x_m: float, y_m: float, yaw_rad: float) -> None:
        self.log.write("truth", t_s, records.planar_pose_body(x_m, y_m, yaw_rad), t_sensor_s=t_s)

    def command(self, t_s: float, left_mps: float, right_mps: float, seq: int) -> None:
        self.log.write("command", t_s, records.command_body(left_mps, right_mps, seq))

    def close(self) -> None:
        self.log.close()


class JsonlSink:
    """Writes the run as JSON Lines (header, encoder, frame, truth) with frames as PNG files."""

    def __init__(self, path: Path, config: dict, metadata: dict) -> None:
        self.path = path
        self.frames_dir = path.with_name(path.stem + "_frames")
        self.frames_dir.mkdir(parents=True, exist_ok=True)
        self.out = open(path, "w")
        self._line({"topic": "header", "config": config, **metadata})

    def _line(self, item: dict) -> None:
        self.out.write(json.dumps(item) + "\n")

    def encoder(self, t_host_s: float, t_s: float, left: int, right: int) -> None:
        self._line({"topic": "encoder", "t": t_s, "left": left, "right": right})

    def frame(self, t_host_s: float, t_capture_s: float, image: np.ndarray, seq: int) -> None:
        name = f"frame_{seq:06d}.png"
        if not cv2.imwrite(str(self.frames_dir / name), image):
            raise OSError(f"{self.frames_dir / name}: cannot write frame")
        self._line({"topic": "frame", "t": t_host_s, "t_capture": t_capture_s,
                    "path": f"{self.frames_dir.name}/{name}"})

    def truth(self, t_s: float, x_m: float, y_m: float, yaw_rad: float) -> None:
        self._line({"topic": "truth", "t": t_s, "x": x_m, "y": y_m, "yaw": yaw_rad})

    def command(self, t_s: float, left_mps: float, right_mps: float, seq: int) -> None:
        """Commands are not part of the JSON Lines import format."""

    def close(self) -> None:
        self.out.close()


def truth_params(settings: SimSettings) -> dict:
    """The true odometry parameters as the estimator's state defines them (k = true / nominal)."""
    return {"k_r": 1.0 + settings.right_radius_error, "k_l": 1.0 + settings.left_radius_error,
            "k_b": 1.0 + settings.wheel_base_error}


def simulate(settings: SimSettings, sink, config: dict) -> dict:
    """Run the mission and feed every record to ``sink``; returns counts by kind."""
    robot_config = config_from_dict(config, source="simulation config")
    nominal = robot_config.robot
    plant = DiffDrivePlant(PlantParams(
        nominal_wheel_radius_m=nominal.wheel_radius_m,
        left_wheel_radius_m=nominal.wheel_radius_m * (1.0 + settings.left_radius_error),
        right_wheel_radius_m=nominal.wheel_radius_m * (1.0 + settings.right_radius_error),
        wheel_base_m=nominal.wheel_base_m * (1.0 + settings.wheel_base_error),
        ticks_per_rev=nominal.ticks_per_rev, slip_std=settings.slip_std,
        max_wheel_speed_mps=nominal.max_wheel_speed_mps),
        x_m=robot_config.initial_pose.x_m, y_m=robot_config.initial_pose.y_m,
        yaw_rad=robot_config.initial_pose.yaw_rad, rng=np.random.default_rng(settings.seed))
    world = CorridorWorld.generate(robot_config.corridor, length_m=40.0, seed=settings.seed)
    renderer = CorridorRenderer(world, robot_config.camera.calibration) if settings.fps > 0 else None
    mount = robot_config.camera.mount
    noise_rng = np.random.default_rng([settings.seed, 1])
    mission = Mission(nominal.wheel_base_m)
    dt_s = 1.0 / settings.encoder_hz
    n_steps = int(round(settings.duration_s * settings.encoder_hz))
    render_hz = settings.render_hz or settings.fps
    counts = {"encoder": 0, "frame": 0, "truth": 0, "command": 0, "rendered": 0}
    pending: list[tuple[float, float, np.ndarray, int]] = []   # frames still being "processed"
    image, image_slot = None, -1
    left_cmd = right_cmd = 0.0
    for step in range(n_steps + 1):
        t_s = step * dt_s
        x, y, yaw = plant.pose
        if step % max(1, round(settings.encoder_hz / CONTROL_HZ)) == 0:
            left_cmd, right_cmd = mission.command(t_s, x, y, yaw)
            sink.command(t_s, left_cmd, right_cmd, counts["command"])
            counts["command"] += 1
        if step % max(1, round(settings.encoder_hz / settings.truth_hz)) == 0:
            sink.truth(t_s, x, y, yaw)
            counts["truth"] += 1
        # a frame is exposed at the first encoder step at or after each 1/fps tick
        if renderer is not None and math.floor(t_s * settings.fps + 1e-9) >= counts["frame"] + len(pending):
            seq = counts["frame"] + len(pending)
            slot = math.floor(t_s * render_hz + 1e-9)
            if slot != image_slot:
                image_slot = slot
                image = degrade(renderer.render(x, y, yaw, mount), noise_rng, noise_std=settings.noise_std)
                counts["rendered"] += 1
            pending.append((t_s + settings.latency_s, t_s, image, seq))
        t_host_s = t_s + ENCODER_TRANSPORT_S
        while pending and pending[0][0] <= t_host_s:
            received, captured, frame_image, seq = pending.pop(0)
            sink.frame(received, captured, frame_image, seq)
            counts["frame"] += 1
        left, right = plant.ticks
        sink.encoder(t_host_s, t_s, left, right)
        counts["encoder"] += 1
        plant.step(dt_s, left_cmd, right_cmd)
    return counts


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="make_sim_log", description=__doc__.split("\n\n")[0])
    parser.add_argument("output", type=Path, help="OUT.log (native) or OUT.jsonl (+ OUT_frames/)")
    d = SimSettings()
    parser.add_argument("--duration-s", type=float, default=d.duration_s)
    parser.add_argument("--encoder-hz", type=float, default=d.encoder_hz)
    parser.add_argument("--fps", type=float, default=d.fps, help="camera frame rate (0: no frames)")
    parser.add_argument("--render-hz", type=float, default=None,
                        help="render a new image at most this often and repeat it for the frames in "
                             "between (default: every frame); only for speed benchmarks")
    parser.add_argument("--truth-hz", type=float, default=d.truth_hz)
    parser.add_argument("--latency-s", type=float, default=d.latency_s,
                        help="vision processing latency: a frame's record follows the encoder samples of this span")
    parser.add_argument("--width-px", type=int, default=d.width_px)
    parser.add_argument("--height-px", type=int, default=d.height_px)
    parser.add_argument("--right-radius-error", type=float, default=d.right_radius_error,
                        help="true right wheel radius / nominal - 1")
    parser.add_argument("--left-radius-error", type=float, default=d.left_radius_error)
    parser.add_argument("--wheel-base-error", type=float, default=d.wheel_base_error,
                        help="true wheel base / nominal - 1")
    parser.add_argument("--slip-std", type=float, default=d.slip_std)
    parser.add_argument("--noise-std", type=float, default=d.noise_std, help="image sensor noise, grey levels")
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--frame-encoding", choices=records.FRAME_ENCODINGS, default=d.frame_encoding,
                        help="native log only: how frames are stored")
    parser.add_argument("--config-out", type=Path,
                        help="also write the nominal config here as YAML (with the calibration inline)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    settings = SimSettings(**{k: v for k, v in vars(args).items() if k not in ("output", "config_out")})
    for name in ("duration_s", "encoder_hz", "truth_hz", "width_px", "height_px"):
        if not getattr(settings, name) > 0:
            print(f"make_sim_log: --{name.replace('_', '-')} must be > 0", file=sys.stderr)
            return 2
    if settings.fps < 0 or settings.latency_s < 0:
        print("make_sim_log: --fps and --latency-s must be >= 0", file=sys.stderr)
        return 2
    config = default_config(settings.width_px, settings.height_px)
    metadata = {"source": "robotd.tools.make_sim_log", "sim": dataclasses.asdict(settings),
                "truth_params": truth_params(settings)}
    try:
        if args.output.suffix == ".jsonl":
            sink = JsonlSink(args.output, config, metadata)
        else:
            sink = NativeSink(args.output, config, metadata, settings.frame_encoding)
        try:
            counts = simulate(settings, sink, config)
        finally:
            sink.close()
        if args.config_out is not None:
            args.config_out.write_text(yaml.safe_dump(config, sort_keys=False))
    except (OSError, ConfigError, ValueError) as exc:
        print(f"make_sim_log: {exc}", file=sys.stderr)
        return 2
    print(f"make_sim_log: wrote {args.output}: " + ", ".join(f"{v} {k}" for k, v in counts.items()),
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

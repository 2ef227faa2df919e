"""A simulated run written as a robotd log or as JSON Lines + PNG frames (the replay's import format).

The truth is :class:`robotd.drivers.sim.plant.DiffDrivePlant` with wheel radii and wheel base that
differ from the configuration's nominal values (defaults: right wheel +2 %, left -2 %, wheel base
+3 %), driven by :class:`robotd.drivers.sim.mission.WeavingMission` (lane changes and turn-arounds,
for any duration). Encoder samples arrive at ``encoder_hz``; frames are rendered with
:class:`robotd.drivers.sim.render.CorridorRenderer` at the true pose at their exposure time, and each
frame's record is placed after the encoder samples that arrive during the simulated processing
latency (``latency_s``), as the daemon records them. Output is a deterministic function of the
settings and the config. ``python -m robotd.tools.make_sim_log`` is the command line.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

import robotd
from robotd import records
from robotd.config import config_from_dict
from robotd.drivers.sim.mission import WeavingMission
from robotd.drivers.sim.plant import DiffDrivePlant, PlantParams
from robotd.drivers.sim.render import CorridorRenderer, degrade
from robotd.drivers.sim.world import CorridorWorld
from robotd.logfile import LogWriter

ENCODER_TRANSPORT_S = 0.0005
"""Serial transport delay from an encoder sample to the host receiving it."""
CONTROL_HZ = 50.0
"""Rate at which the mission recomputes wheel commands."""


@dataclass(frozen=True)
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
    """Writes the run as a robotd log (through a buffer: a simulated run has no crash to survive)."""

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
    """Writes the run as JSON Lines (header, encoder, frame, truth) with frames as PNG files.

    ``frames_dir`` (default: beside ``path``, named after it with ``_frames``) holds the PNG files;
    the JSON Lines refer to them relative to the directory of the run's final name.
    """

    def __init__(self, path: Path, config: dict, metadata: dict, frames_dir: Path | None = None) -> None:
        self.path = path
        self.frames_dir = frames_dir or path.with_name(path.stem + "_frames")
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


def true_scales(settings: SimSettings) -> dict:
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
    mission = WeavingMission(nominal.wheel_base_m)
    dt_s = 1.0 / settings.encoder_hz
    n_steps = int(round(settings.duration_s * settings.encoder_hz))
    render_hz = settings.render_hz or settings.fps
    counts = {"encoder": 0, "frame": 0, "truth": 0, "command": 0, "rendered": 0}
    pending: list[tuple[float, float, np.ndarray, int]] = []   # frames still being "processed"
    image, image_slot = np.zeros((0, 0), np.uint8), -1    # the first frame's slot always renders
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


def write_run(path: Path, settings: SimSettings, config: dict, frames_dir: Path | None = None,
              metadata: dict | None = None) -> dict:
    """Simulate a run and write it to ``path``: JSON Lines with PNG frames for a ``.jsonl`` name
    (``frames_dir``: see :class:`JsonlSink`), else a robotd log; returns counts by kind.

    The header's metadata holds the settings and the true odometry scales (``truth_params``), plus
    ``metadata``.
    """
    metadata = {**(metadata or {}), "sim": asdict(settings), "truth_params": true_scales(settings)}
    path = Path(path)
    if path.suffix == ".jsonl":
        sink: JsonlSink | NativeSink = JsonlSink(path, config, metadata, frames_dir)
    else:
        sink = NativeSink(path, config, metadata, settings.frame_encoding)
    try:
        return simulate(settings, sink, config)
    finally:
        sink.close()

"""The simulated robot: plant + MCU firmware on a pty + rendered camera on a ZeroMQ socket.

A daemon talks to it exactly as to hardware: the serial link opens :attr:`Simulator.mcu_path` (a
stable symlink to the current pty, re-pointed on replug), and the camera source
``sim:<Simulator.camera_endpoint>`` subscribes to its frames. Ground truth (the plant's pose) and
the faults it injects are published on the same socket (topics ``truth`` and ``event``, see
:mod:`drivers.sim.truth`) for evaluation.

The corridor has walls (:class:`~drivers.sim.plant.Walls`): the side walls, and end walls at
``SimulatorConfig.x_range_m`` (the config's ``corridor.start_x_m``/``end_x_m``) or, without one, at
the far ends of the rendered world (5 m behind x = 0 and ``world_length_m`` on). The robot's
footprint, a disc of radius ``footprint_radius_m`` (half the config's ``robot.width_m``), stops
at them; each contact is published as an event ``collision`` and counted in the truth.

Threads: the MCU firmware steps the plant in real time on its own thread; the camera renders on
another (the renderer releases the GIL); a third publishes truth and runs scheduled faults. A fault
that fails when applied is logged with its specification and published as a ``fault-failed``
event, and the thread goes on; anything else that stops the thread is kept in
:attr:`Simulator.failure` (``robotd-sim`` then exits with status 1) instead of dying unseen.
"""

from __future__ import annotations

import bisect
import logging
import math
import shutil
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from robotd.angles import wrap_angle_exact
from robotd.drivers.camera.image_codec import MAX_IMAGE_SIDE_PX
from robotd.drivers.camera.source import DEFAULT_SIM_ENDPOINT
from robotd.drivers.camera.stream import FramePublisher
from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import CameraMount, Corridor, camera_position

from .camera import SimCamera, SimCameraParams
from .faults import CAMERA_FAULTS, Fault, FaultSpecError, check_fault
from .mcu import SimMcuConfig, SimulatedMcu
from .plant import Contact, DiffDrivePlant, PlantParams, Walls
from .render import CorridorRenderer
from .truth import EVENT_TOPIC, TRUTH_TOPIC, TruthSample, encode_event, encode_truth
from .world import CorridorWorld


def default_camera_model(width_px: int = 640, height_px: int = 480, hfov_deg: float = 70.0) -> CameraModel:
    """An ideal pinhole camera of the given size and horizontal field of view (no distortion).

    Raises
    ------
    ValueError
        A side outside 1 .. :data:`~drivers.camera.image_codec.MAX_IMAGE_SIDE_PX` pixels (the most a
        camera source accepts), or a field of view outside (0, 180) degrees.
    """
    for name, value in (("width_px", width_px), ("height_px", height_px)):
        if not 1 <= value <= MAX_IMAGE_SIDE_PX:
            raise ValueError(f"camera {name} must be 1 .. {MAX_IMAGE_SIDE_PX}, got {value!r}")
    if not 0 < hfov_deg < 180:
        raise ValueError(f"camera horizontal field of view must be in (0, 180) degrees, got {hfov_deg!r}")
    fx = (width_px / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    K = np.array([[fx, 0.0, (width_px - 1) / 2.0], [0.0, fx, (height_px - 1) / 2.0], [0.0, 0.0, 1.0]])
    return CameraModel(width_px, height_px, K, np.zeros(5), name=f"sim pinhole {width_px}x{height_px}")


MAX_RENDER_SUBPIXELS = 4096 * 2048
"""Most sub-pixels (width x height x supersample**2) the simulated camera renders: 1920 x 1080 at
supersample 2 fits. The renderer keeps about 60 bytes of ray tables per sub-pixel (0.5 GB at the
bound), built at start-up, and renders every frame in real time."""


class StartOutsideCorridor(ValueError):
    """The initial pose puts the robot's footprint through a wall (the message says which)."""


@dataclass(frozen=True)
class SimulatorConfig:
    """Everything the simulated robot is made of.

    Attributes
    ----------
    plant : PlantParams
        True robot (default: wheel radii +2 % / -2 % and wheel base +3 % off the nominal 0.05 m /
        0.30 m, a little slip), the error the estimator has to learn.
    mcu : SimMcuConfig
        Firmware: sample rate, clock drift, command timeout.
    camera_model : CameraModel
        Rendered image size, intrinsics and distortion.
    mount : CameraMount
        Camera position on the robot.
    corridor : Corridor
        Cross-section; the world adds doors, lights, baseboards along ``world_length_m``.
    world_length_m : float
        Length of the world from x = -5 m when ``x_range_m`` is None (an open corridor: its end
        walls are far away).
    x_range_m : (start_x_m, end_x_m) or None
        End walls at these x (the world spans exactly this range), or None.
    footprint_radius_m : float
        Radius of the robot's footprint, a disc around the wheel-axle midpoint that the walls stop
        (half of ``robot.width_m``); the camera must sit inside it.
    camera : SimCameraParams
        Frame rate, latency, exposure, noise.
    supersample : int
        Renderer anti-aliasing (1 keeps 30 fps at 640x480 on one core).
    initial_pose : (x_m, y_m, yaw_rad)
        Where the robot starts.
    camera_endpoint : str
        ZeroMQ endpoint the frames, truth and events are published on (``tcp://127.0.0.1:*``
        picks a free port).
    mcu_path : str or None
        Where to put the stable device symlink (None: a fresh temporary directory).
    seed : int
        Seeds the world, slip, sensor noise and garbage bytes.
    truth_rate_hz : float
        How often the true pose is published.
    camera_enabled : bool
        False runs the MCU side only.
    """

    plant: PlantParams = PlantParams(left_wheel_radius_m=0.051, right_wheel_radius_m=0.049,
                                     wheel_base_m=0.309, slip_std=0.002)
    mcu: SimMcuConfig = SimMcuConfig(sample_rate_hz=200.0, clock_drift_ppm=50.0)
    camera_model: CameraModel = field(default_factory=default_camera_model)
    mount: CameraMount = CameraMount(height_m=0.30, pitch_rad=math.radians(3.0))
    corridor: Corridor = Corridor(width_m=2.0, height_m=2.6)
    world_length_m: float = 60.0
    x_range_m: tuple[float, float] | None = None
    footprint_radius_m: float = 0.18
    camera: SimCameraParams = SimCameraParams()
    supersample: int = 1
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    camera_endpoint: str = DEFAULT_SIM_ENDPOINT
    mcu_path: str | None = None
    seed: int = 0
    truth_rate_hz: float = 50.0
    camera_enabled: bool = True

    def __post_init__(self) -> None:
        # What the parts' own checks leave open and would only fail once threads run.
        if not math.isfinite(self.mcu.clock_drift_ppm):
            raise ValueError(f"MCU clock drift must be finite, got {self.mcu.clock_drift_ppm!r} ppm")
        if not (math.isfinite(self.truth_rate_hz) and self.truth_rate_hz > 0):
            raise ValueError(f"truth_rate_hz must be finite and > 0, got {self.truth_rate_hz!r}")
        if not self.supersample >= 1:
            raise ValueError(f"supersample must be >= 1, got {self.supersample!r}")
        subpixels = self.camera_model.width_px * self.camera_model.height_px * self.supersample**2
        if self.camera_enabled and subpixels > MAX_RENDER_SUBPIXELS:
            raise ValueError(f"camera {self.camera_model.width_px}x{self.camera_model.height_px} px at "
                             f"supersample {self.supersample} is {subpixels / 1e6:.1f} M sub-pixels to render, "
                             f"more than the {MAX_RENDER_SUBPIXELS / 1e6:.1f} M the simulator renders")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed!r}")
        if not all(math.isfinite(value) for value in self.initial_pose):
            raise ValueError(f"initial pose must be finite, got {self.initial_pose!r}")
        x_m, y_m, yaw_rad = self.initial_pose
        if (problem := self.walls().problem(x_m, y_m)) is not None:
            raise StartOutsideCorridor(f"start pose {x_m:g},{y_m:g},{math.degrees(yaw_rad):g} (x_m,y_m,yaw_deg) "
                                       f"is outside the corridor: {problem}")
        offset_m = math.hypot(self.mount.forward_m, self.mount.left_m)
        if self.camera_enabled and not offset_m < self.footprint_radius_m:
            raise ValueError(f"the camera mount ({offset_m:g} m from the wheel axle's midpoint) is outside the "
                             f"robot's footprint (radius {self.footprint_radius_m:g} m): it would pass "
                             f"through a wall the robot touches")

    def world_extent_m(self) -> tuple[float, float]:
        """(x_min_m, length_m) of the world: ``x_range_m``, else ``world_length_m`` from x = -5 m."""
        if self.x_range_m is not None:
            start_m, end_m = self.x_range_m
            return start_m, end_m - start_m
        return _OPEN_CORRIDOR_X_MIN_M, self.world_length_m

    def walls(self) -> Walls:
        """The walls the robot's footprint stops at: the side walls and the world's end walls.

        Raises
        ------
        ValueError
            A corridor too narrow or too short for the footprint.
        """
        x_min_m, length_m = self.world_extent_m()
        return Walls(self.corridor.width_m / 2.0, x_min_m, x_min_m + length_m, self.footprint_radius_m)


# Where the world starts when the config gives no corridor ends: 5 m behind the usual start at x = 0.
_OPEN_CORRIDOR_X_MIN_M = -5.0


log = logging.getLogger(__name__)

# How long a reflashed MCU is gone from the USB bus before it re-enumerates, seconds.
_REFLASH_REPLUG_S = 0.2


class PoseHistory:
    """Recent true poses with their host times; interpolates the pose at any recent time.

    Parameters
    ----------
    span_s : float
        How much history to keep, seconds.
    rate_hz : float
        Expected append rate, sizes the buffer.
    """

    def __init__(self, span_s: float = 2.0, rate_hz: float = 1000.0) -> None:
        size = max(16, int(span_s * rate_hz))
        self._times: deque[float] = deque(maxlen=size)
        self._poses: deque[tuple[float, float, float]] = deque(maxlen=size)
        self._lock = threading.Condition()

    def append(self, t_s: float, pose: tuple[float, float, float]) -> None:
        with self._lock:
            if self._times and t_s <= self._times[-1]:
                return
            self._times.append(t_s)
            self._poses.append(pose)
            self._lock.notify_all()

    def wait_for(self, t_s: float, timeout_s: float) -> bool:
        """Wait until a pose at or after ``t_s`` is recorded (so :meth:`at` interpolates rather than
        holding the last one); False if none came within ``timeout_s``."""
        with self._lock:
            return self._lock.wait_for(lambda: bool(self._times) and self._times[-1] >= t_s, timeout_s)

    def at(self, t_s: float) -> tuple[float, float, float]:
        """Pose at ``t_s``, linear between samples (yaw along the short way), clamped at the ends.

        Raises
        ------
        LookupError
            If no pose was recorded yet.
        """
        with self._lock:
            if not self._times:
                raise LookupError("no true pose recorded yet")
            i = bisect.bisect_left(self._times, t_s)
            if i == 0:
                return self._poses[0]
            if i == len(self._times):
                return self._poses[-1]
            t0, t1 = self._times[i - 1], self._times[i]
            (x0, y0, a0), (x1, y1, a1) = self._poses[i - 1], self._poses[i]
        w = (t_s - t0) / (t1 - t0)
        return (x0 + w * (x1 - x0), y0 + w * (y1 - y0),
                wrap_angle_exact(a0 + w * wrap_angle_exact(a1 - a0)))


class _RecordingPlant(DiffDrivePlant):
    """The plant, recording its pose with the host time after every step the firmware makes, and
    handing each new contact with a wall to ``on_contact(t_host_s, contact)``."""

    def __init__(self, params: PlantParams, history: PoseHistory, pose: tuple[float, float, float],
                 rng: np.random.Generator, walls: Walls,
                 on_contact: Callable[[float, Contact], None]) -> None:
        super().__init__(params, *pose, rng=rng, walls=walls)
        self._history = history
        self._on_contact = on_contact
        history.append(time.monotonic(), self.pose)

    def step(self, dt_s: float, left_cmd_mps: float, right_cmd_mps: float) -> None:
        super().step(dt_s, left_cmd_mps, right_cmd_mps)
        t_s = time.monotonic()
        self._history.append(t_s, self.pose)
        for contact in self.take_contacts():
            self._on_contact(t_s, contact)


class Simulator:
    """Plant, MCU firmware and camera, composed and run in real time.

    Use as a context manager or call :meth:`start` / :meth:`stop`. Faults: :meth:`apply` (now)
    and :meth:`schedule` (at times after start).
    """

    def __init__(self, config: SimulatorConfig = SimulatorConfig()) -> None:
        self.config = config
        self._history = PoseHistory(rate_hz=config.mcu.sample_rate_hz * 2.0)
        seeds = np.random.SeedSequence(config.seed).spawn(2)
        self._publisher: FramePublisher | None = None
        self._publish_lock = threading.Lock()     # one ZeroMQ socket, used from three threads
        self._endpoint = ""
        self.camera: SimCamera | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # The temporary directory of the device symlink is this object's, so that whatever fails
        # from here on (here, in start(), or at stop) removes it with the link.
        self._own_dir: Path | None = None
        self.plant = _RecordingPlant(config.plant, self._history, config.initial_pose,
                                     np.random.default_rng(seeds[0]), config.walls(), self._publish_contact)
        if config.mcu_path is None:
            self._own_dir = Path(tempfile.mkdtemp(prefix="robotd-sim-"))
        mcu_path = self._own_dir / "mcu" if self._own_dir is not None else Path(str(config.mcu_path))
        try:
            self.mcu = SimulatedMcu(self.plant, config.mcu, path=mcu_path, seed=config.seed)
        except BaseException:
            self._remove_link(mcu_path)    # the MCU may have failed after linking its pty
            raise
        try:
            self._publisher = FramePublisher(config.camera_endpoint)
            self._endpoint = self._publisher.endpoint
            if config.camera_enabled:
                x_min_m, length_m = config.world_extent_m()
                world = CorridorWorld.generate(config.corridor, length_m, seed=config.seed, x_min_m=x_min_m)
                if not world.contains(camera_position(*config.initial_pose, config.mount)):
                    raise ValueError(f"initial pose {config.initial_pose} puts the camera outside the "
                                     f"{config.corridor.width_m} x {config.corridor.height_m} m corridor")
                renderer = CorridorRenderer(world, config.camera_model, config.supersample)
                self.camera = SimCamera(renderer, config.mount, self._history.at, self._publish_frame,
                                        config.camera, np.random.default_rng(seeds[1]),
                                        wait_for_pose=self._history.wait_for)
        except BaseException:
            self.close()
            raise
        self._pending: list[Fault] = []
        self._pending_lock = threading.Lock()
        self._t_start_s = math.nan
        self._failure: str | None = None
        self.faults_applied: list[str] = []

    # --- what a daemon connects to ---------------------------------------------------------------
    @property
    def mcu_path(self) -> str:
        """Stable path of the MCU's serial device (a symlink to the current pty)."""
        return str(self.mcu.path)

    @property
    def pty_path(self) -> str | None:
        """The pty behind :attr:`mcu_path` right now (None while unplugged)."""
        return self.mcu.pty_path

    @property
    def camera_endpoint(self) -> str:
        """The ZeroMQ endpoint of frames, truth and events (with the port actually bound)."""
        return self._endpoint

    def pose_at(self, t_s: float) -> tuple[float, float, float]:
        """True pose (x_m, y_m, yaw_rad) at host time ``t_s`` within the last two seconds."""
        return self._history.at(t_s)

    def truth(self) -> TruthSample:
        """The latest true pose of the plant, with the motor targets and speeds and the collisions so far.

        The motors are read first, so ``t_s`` is never older than the motor state it is sent with.
        """
        targets_mps = self.mcu.motor_targets_mps
        speeds_mps = self.mcu.plant.wheel_speeds_mps
        collisions = self.plant.collisions
        t_s, (x_m, y_m, yaw_rad) = self.mcu.truth()
        return TruthSample(t_s, x_m, y_m, yaw_rad, *targets_mps, *speeds_mps, collisions=collisions)

    # --- lifecycle -----------------------------------------------------------------------------
    def start(self) -> Simulator:
        """Start the firmware, camera and truth threads (the first start compiles the renderer).

        If starting fails, everything is stopped and released (as by :meth:`stop`) before the
        exception propagates.
        """
        if self._thread is not None:
            return self
        try:
            if self.camera is not None:
                self.camera.image_at(time.monotonic())   # compile / load the kernel before real time starts
            self._t_start_s = time.monotonic()
            self.mcu.start()
            if self.camera is not None:
                self.camera.start()
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="sim truth+faults", daemon=True)
            self._thread.start()
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        """Stop every thread and release the pty and the socket; safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self.camera is not None:
            self.camera.stop()
        self.close()

    def close(self) -> None:
        """Release the pty, the device symlink (and its temporary directory) and the socket (after
        :meth:`stop`; threads still running publish nothing); safe to call twice."""
        self.mcu.close()
        self._remove_link(self.mcu.path)
        with self._publish_lock:
            if self._publisher is not None:
                self._publisher.close()
                self._publisher = None

    def _remove_link(self, path: Path) -> None:
        if path.is_symlink():
            path.unlink()
        if self._own_dir is not None:
            shutil.rmtree(self._own_dir, ignore_errors=True)
            self._own_dir = None

    def __enter__(self) -> Simulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- faults --------------------------------------------------------------------------------
    def schedule(self, faults: list[Fault]) -> None:
        """Queue faults; each runs at its ``at_s`` after start (or at once if it has none).

        Raises
        ------
        FaultSpecError
            A fault the simulator cannot carry out (:func:`~drivers.sim.faults.check_fault`, or
            a camera fault without a camera); nothing is queued then.
        """
        checked = [check_fault(fault) for fault in faults]
        if self.camera is None:
            for fault in checked:
                if fault.kind in CAMERA_FAULTS:
                    raise FaultSpecError(f"fault {str(fault)!r}: the simulator runs without a camera")
        with self._pending_lock:
            self._pending.extend(checked)
            self._pending.sort(key=lambda f: -1.0 if f.at_s is None else f.at_s)

    def apply(self, fault: Fault) -> None:
        """Inject one fault now (``fault.at_s`` is ignored).

        Raises
        ------
        FaultSpecError
            A fault the simulator cannot carry out (:func:`~drivers.sim.faults.check_fault`).
        """
        kind, arg = fault.kind, check_fault(replace(fault, at_s=None)).arg
        number = float(arg) if isinstance(arg, (int, float)) else math.nan   # the numeric ARG kinds
        if kind == "garbage":
            self.mcu.send_garbage(int(number))
        elif kind == "bad-crc":
            self.mcu.send_bad_crc()
        elif kind == "oversize":
            self.mcu.send_oversize(int(number))
        elif kind == "truncated":
            self.mcu.send_truncated()
        elif kind == "unknown-type":
            self.mcu.send_unknown_type()
        elif kind == "protocol-version":
            major, minor = (int(part) for part in str(arg).split("."))
            self.mcu.set_protocol_version(major, minor)
            # Flashing re-enumerates the USB device: the host sees an unplug, then the new firmware.
            self.mcu.unplug()
            self._replug_after(_REFLASH_REPLUG_S)
        elif kind == "unplug":
            self.mcu.unplug()
            self._replug_after(number)
        elif kind == "mcu-reset":
            self.mcu.reset(str(arg))
        elif kind == "clock-jump":
            self.mcu.jump_clock(number)
        elif self.camera is None:
            raise FaultSpecError(f"fault {fault}: the simulator runs without a camera")
        elif kind == "drop":
            self.camera.faults.drop(int(number))
        elif kind == "freeze":
            self.camera.faults.freeze("repeat", number)
        elif kind == "no-frames":
            self.camera.faults.freeze("stop", number)
        elif kind == "wrong-size":
            self.camera.faults.wrong_size(int(number))
        elif kind == "vision-outliers":
            self.camera.faults.lie(number)
        else:
            raise FaultSpecError(f"fault {fault}: unknown kind")
        self.faults_applied.append(str(fault))
        self._publish_event(kind, str(fault))

    def _replug_after(self, delay_s: float) -> None:
        timer = threading.Timer(delay_s, self._replug)
        timer.daemon = True
        timer.start()

    def _replug(self) -> None:
        if not self._stop.is_set():
            self.mcu.replug()
            self._publish_event("replug", self.mcu.pty_path or "")

    # --- publishing ----------------------------------------------------------------------------
    def _publish_frame(self, seq: int, t_capture_s: float, image: np.ndarray) -> None:
        with self._publish_lock:
            if self._publisher is not None:
                self._publisher.publish_frame(seq, t_capture_s, image)

    def _publish_event(self, kind: str, detail: str) -> None:
        self._send(EVENT_TOPIC, encode_event(time.monotonic(), kind, detail))

    def _publish_contact(self, t_s: float, contact: Contact) -> None:
        """The ``collision`` event of a new contact with a wall (on the firmware's thread)."""
        log.warning("collision with the %s", contact.describe())
        fields = {"wall": contact.wall, "x_m": contact.x_m, "y_m": contact.y_m,
                  "collisions": self.plant.collisions}
        self._send(EVENT_TOPIC, encode_event(t_s, "collision", contact.describe(), fields))

    def _send(self, topic: bytes, body: bytes) -> None:
        with self._publish_lock:
            if self._publisher is not None:
                self._publisher.send(topic, body)

    @property
    def failure(self) -> str | None:
        """Why the truth-and-faults thread stopped on its own (None while it runs or after stop)."""
        return self._failure

    def _run(self) -> None:
        try:
            self._publish_loop()
        except Exception as exc:    # keep the reason: a dead thread must not look like a quiet one
            self._failure = f"the truth and fault thread stopped: {type(exc).__name__}: {exc}"
            log.error("%s", self._failure)
            log.debug("where it stopped", exc_info=True)

    def _publish_loop(self) -> None:
        period_s = 1.0 / self.config.truth_rate_hz
        while not self._stop.wait(period_s):
            self._send(TRUTH_TOPIC, encode_truth(self.truth()))
            elapsed_s = time.monotonic() - self._t_start_s
            due: list[Fault] = []
            with self._pending_lock:
                while self._pending and (self._pending[0].at_s or 0.0) <= elapsed_s:
                    due.append(self._pending.pop(0))
            for fault in due:
                try:
                    self.apply(fault)
                except Exception as exc:   # one fault that cannot be applied must not stop the rest
                    log.error("fault %s failed: %s: %s", fault, type(exc).__name__, exc)
                    self._publish_event("fault-failed", f"{fault}: {exc}")

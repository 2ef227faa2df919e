"""The simulated camera: renders the corridor from the true pose at each exposure, in real time.

Timing, as a USB camera has it: exposures start on a fixed grid at ``fps``; frame ``k`` is exposed
around ``t_k`` (its stamp, the exposure midpoint, host monotonic seconds), rendered from the plant's
true pose at ``t_k``, blurred by the rotation during the exposure, given sensor noise, and handed
over ``latency_s`` after ``t_k`` (readout, transfer and driver time; later if rendering takes
longer). If rendering falls behind, whole frames are skipped (counted as ``overruns``), as a real
camera drops frames rather than stamping them late.

Faults on demand (:class:`CameraFaults`): dropped frames, a frozen camera that repeats its last
frame (same image, sequence number and stamp, as a wedged driver re-delivers one buffer) or stops
delivering altogether, wrong-sized frames, and a camera that lies: frames rendered from a false
pose (:meth:`CameraFaults.lie`), which vision measures as a well-formed but wrong estimate.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from robotd.angles import wrap_angle_exact
from robotd.vision.geometry import CameraMount

from .render import CorridorRenderer, degrade

log = logging.getLogger(__name__)

Pose = tuple[float, float, float]   # x_m, y_m, yaw_rad
# Longest a frame waits for the plant to step past its exposure; the firmware steps every few ms,
# so only a starved process waits this long.
_POSE_WAIT_MAX_S = 1.0
OUTLIER_YAW_RAD = math.radians(10.0)
"""How far a lying camera is turned: the vanishing point moves ~90 px in a 640 px image, far outside
the yaw the filter predicts for a robot whose heading it tracks, yet the corridor stays in view, so
vision still measures a well-formed pose. (A camera shifted sideways by 0.3 m instead was mostly
refused by vision itself, "no lateral estimate", and never reached the filter's test.)"""


@dataclass(frozen=True)
class SimCameraParams:
    """Sensor and timing of the simulated camera.

    Attributes
    ----------
    fps : float
        Frame rate, frames per second.
    latency_s : float
        Time from the exposure midpoint to delivery, seconds.
    exposure_s : float
        Exposure time, seconds; rotation during it becomes motion blur.
    noise_std : float
        Sensor noise, grey levels (standard deviation).
    exposure_gain : float
        Brightness factor passed to the renderer.
    jpeg_quality : int or None
        Compress like an MJPG camera at this quality; None for none.
    """

    fps: float = 30.0
    latency_s: float = 0.030
    exposure_s: float = 0.010
    noise_std: float = 2.0
    exposure_gain: float = 1.0
    jpeg_quality: int | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"sim camera fps must be > 0, got {self.fps!r}")
        for name in ("latency_s", "exposure_s", "noise_std"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"sim camera {name} must be finite and >= 0, got {value!r}")
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"sim camera jpeg_quality must be 1..100, got {self.jpeg_quality!r}")
        if not self.exposure_s < 1.0 / self.fps:
            raise ValueError(f"sim camera exposure_s {self.exposure_s} must be shorter than the frame "
                             f"period {1.0 / self.fps:.4f} s")


class CameraFaults:
    """Faults the next frames suffer; thread-safe, set from anywhere, consumed by the camera."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._drop_frames = 0
        self._wrong_size_frames = 0
        self._frozen_mode: str | None = None
        self._frozen_until_s = math.inf
        self._lie_s = (math.inf, -math.inf)    # (from, until): exposures in it are rendered off

    def drop(self, frames: int) -> None:
        """Do not deliver the next ``frames`` frames."""
        with self._lock:
            self._drop_frames += int(frames)

    def wrong_size(self, frames: int) -> None:
        """Deliver the next ``frames`` frames at half the calibrated width and height."""
        with self._lock:
            self._wrong_size_frames += int(frames)

    def freeze(self, mode: str, duration_s: float = math.inf, now_s: float | None = None) -> None:
        """Freeze the camera for ``duration_s``: ``"repeat"`` re-delivers the last frame unchanged,
        ``"stop"`` delivers nothing (a camera that returns no frames)."""
        if mode not in ("repeat", "stop"):
            raise ValueError(f"freeze mode must be 'repeat' or 'stop', got {mode!r}")
        now_s = time.monotonic() if now_s is None else now_s
        with self._lock:
            self._frozen_mode = mode
            self._frozen_until_s = now_s + duration_s

    def lie(self, duration_s: float, now_s: float | None = None) -> None:
        """Render the frames exposed in the next ``duration_s`` from a false pose (see :meth:`yaw_error_rad`)."""
        now_s = time.monotonic() if now_s is None else now_s
        with self._lock:
            self._lie_s = (now_s, now_s + duration_s)

    def yaw_error_rad(self, now_s: float) -> float:
        """Radians to add to the true yaw of a frame exposed at ``now_s``: :data:`OUTLIER_YAW_RAD`
        if it was exposed while the camera lies, else 0."""
        with self._lock:
            from_s, until_s = self._lie_s
        return OUTLIER_YAW_RAD if from_s <= now_s < until_s else 0.0

    def clear(self) -> None:
        """End every fault now."""
        with self._lock:
            self._drop_frames = self._wrong_size_frames = 0
            self._frozen_mode = None
            self._lie_s = (math.inf, -math.inf)

    def take(self, now_s: float) -> str:
        """The fault for the frame due now: ``ok``, ``drop``, ``repeat``, ``stop`` or ``wrong_size``."""
        with self._lock:
            if self._frozen_mode is not None:
                if now_s < self._frozen_until_s:
                    return self._frozen_mode
                self._frozen_mode = None
            if self._drop_frames > 0:
                self._drop_frames -= 1
                return "drop"
            if self._wrong_size_frames > 0:
                self._wrong_size_frames -= 1
                return "wrong_size"
            return "ok"


FrameSink = Callable[[int, float, np.ndarray], None]   # (seq, t_capture_s, image)


class SimCamera:
    """Renders frames from the true pose and delivers them in real time to a sink.

    Parameters
    ----------
    renderer : CorridorRenderer
        World and camera model (size, intrinsics, distortion) to render with.
    mount : CameraMount
        Where the camera sits on the robot.
    pose_at : callable (t_s) -> (x_m, y_m, yaw_rad)
        The plant's true pose at a host monotonic time (at most one frame period in the past).
    sink : callable (seq, t_capture_s, image) -> None
        Receives each delivered frame (e.g. :meth:`FramePublisher.publish_frame`).
    params : SimCameraParams
    rng : numpy.random.Generator, optional
        Sensor noise source (seeded 0 when omitted).
    wait_for_pose : callable (t_s, timeout_s) -> bool, optional
        Blocks until ``pose_at`` knows the pose at ``t_s`` (the plant has stepped past it), so a
        frame never shows the pose of the step before its exposure. None: ``pose_at`` always knows.
    """

    def __init__(self, renderer: CorridorRenderer, mount: CameraMount, pose_at: Callable[[float], Pose],
                 sink: FrameSink, params: SimCameraParams = SimCameraParams(),
                 rng: np.random.Generator | None = None,
                 wait_for_pose: Callable[[float, float], bool] | None = None) -> None:
        self.renderer = renderer
        self.mount = mount
        self.params = params
        self.faults = CameraFaults()
        self._pose_at = pose_at
        self._wait_for_pose = wait_for_pose
        self._sink = sink
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._counters = {"rendered": 0, "delivered": 0, "dropped": 0, "repeated": 0,
                          "withheld": 0, "wrong_size": 0, "overruns": 0, "render_errors": 0}

    @property
    def counters(self) -> dict[str, int]:
        """Frames ``rendered``, ``delivered``, and by fault: ``dropped``, ``repeated``, ``withheld``
        (frozen, stopped), ``wrong_size``; ``overruns`` = frames skipped because rendering lagged;
        ``render_errors`` = poses the renderer refused (camera outside the corridor)."""
        with self._lock:
            return dict(self._counters)

    def _count(self, key: str) -> None:
        with self._lock:
            self._counters[key] += 1

    def image_at(self, t_capture_s: float) -> np.ndarray:
        """The degraded image exposed around ``t_capture_s``, shape (H, W) uint8 (from a false pose
        while the camera lies, :meth:`CameraFaults.lie`)."""
        p = self.params
        x_m, y_m, yaw_rad = self._pose_at(t_capture_s)
        yaw_error_rad = self.faults.yaw_error_rad(t_capture_s)
        if yaw_error_rad:       # only then: a truthful frame keeps its yaw bit for bit (-0.0 + 0.0 is 0.0)
            yaw_rad += yaw_error_rad
        image = self.renderer.render(x_m, y_m, yaw_rad, self.mount, p.exposure_gain)
        blur_px = 0.0
        if p.exposure_s > 0:
            # Rotation during the exposure sweeps the image sideways by about fx * dyaw.
            yaw_start = self._pose_at(t_capture_s - p.exposure_s / 2.0)[2]
            yaw_end = self._pose_at(t_capture_s + p.exposure_s / 2.0)[2]
            blur_px = self.renderer.camera.fx * abs(wrap_angle_exact(yaw_end - yaw_start))
        # Below half a pixel a streak changes nothing visible; skip the filter.
        return degrade(image, self._rng, motion_blur_px=blur_px if blur_px >= 0.5 else 0.0,
                       noise_std=p.noise_std, jpeg_quality=p.jpeg_quality)

    def start(self) -> SimCamera:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="sim camera", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def _sleep_until(self, t_s: float) -> bool:
        """Wait until host time ``t_s``; False if stopped meanwhile."""
        return not self._stop.wait(max(0.0, t_s - time.monotonic()))

    def _run(self) -> None:
        p = self.params
        period_s = 1.0 / p.fps
        seq = 0
        last: tuple[int, float, np.ndarray] | None = None
        t_next_s = time.monotonic() + period_s
        while self._sleep_until(t_next_s + p.exposure_s / 2.0):
            t_capture_s = t_next_s
            t_next_s += period_s
            behind_s = time.monotonic() - t_capture_s
            if behind_s > 2.0 * period_s:
                # Rendering lagged: skip the exposures that are already history.
                skipped = int(behind_s / period_s)
                with self._lock:
                    self._counters["overruns"] += skipped
                t_next_s += skipped * period_s
                seq += skipped      # as a camera's frame counter, which counts exposures
                continue
            seq += 1
            if self._wait_for_pose is not None:
                # Bounded: a stalled plant must not stop the camera (the frame then shows the last
                # known pose, and the lag makes the next exposures be skipped).
                self._wait_for_pose(t_capture_s + p.exposure_s / 2.0, _POSE_WAIT_MAX_S)
            fault = self.faults.take(t_capture_s)
            if fault == "stop":
                self._count("withheld")
                continue
            if fault == "drop":     # exposed but lost on the way: nothing to render
                self._count("dropped")
                continue
            if fault == "repeat":
                if last is not None and self._sleep_until(t_capture_s + p.latency_s):
                    self._sink(*last)
                    self._count("repeated")
                continue
            try:
                image = self.image_at(t_capture_s)
            except ValueError as exc:
                # The plant has no walls: a robot driven through one leaves the corridor, and the
                # renderer refuses a camera outside it. A camera against a wall delivers nothing.
                if self.counters["render_errors"] == 0:
                    log.warning("sim camera: no frame: %s", exc)
                self._count("render_errors")
                continue
            self._count("rendered")
            if fault == "wrong_size":
                height, width = image.shape
                image = cv2.resize(image, (width // 2, height // 2), interpolation=cv2.INTER_AREA)
                self._count("wrong_size")
            if not self._sleep_until(t_capture_s + p.latency_s):
                break
            self._sink(seq, t_capture_s, image)
            self._count("delivered")
            last = (seq, t_capture_s, image)

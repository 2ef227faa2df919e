"""Vision on one worker thread: take the newest frame, get its prior from the loop, measure, hand back.

The camera keeps only its newest frame, so when a measurement takes longer than a frame period
the frames in between are skipped (the camera counts them as ``superseded``): newest frame wins.
The Estimator belongs to the event loop, so the prior is taken there (``take_frame`` runs on the
loop and returns it); the measurement then runs here (the kernels release the GIL) and the result
goes back to the loop (``on_result``), which applies it as a delayed update at the exposure time.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from robotd.localiser import measure
from robotd.metrics import lower_thread_priority

if TYPE_CHECKING:
    from robotd.drivers.camera.capture import Camera
    from robotd.drivers.samples import Frame
    from robotd.vision.pipeline import Prior, VisionMeasurement, VisionPipeline

log = logging.getLogger(__name__)

VISION_NICENESS = 10
"""The vision thread runs this much nicer than the loop: short of CPU, encoders and commands go first."""
FRAME_WAIT_S = 0.25
"""Longest the worker waits for a frame before looking at its stop flag again."""


def warm_up_image(width_px: int, height_px: int, vp_px: tuple[int, int] | None = None) -> np.ndarray:
    """A synthetic corridor view (four corner lines to the vanishing point ``vp_px``, default the
    centre, and door edges), so the first measurement compiles or loads every kernel the live ones
    use. The VP must be where the calibrated pitch puts it: else vision stops at the pitch check
    and the corner-matching kernels compiled on the first real frame, after READY (31 s in the
    demo on a cold cache)."""
    import cv2

    image = np.full((height_px, width_px), 90, dtype=np.uint8)
    vp = (width_px // 2, height_px // 2) if vp_px is None else vp_px
    for corner in ((0, 0), (width_px - 1, 0), (0, height_px - 1), (width_px - 1, height_px - 1)):
        cv2.line(image, corner, vp, 230, 3)
    for x in (width_px // 5, width_px // 3, 2 * width_px // 3, 4 * width_px // 5):
        cv2.line(image, (x, height_px // 5), (x, 4 * height_px // 5), 30, 2)
    return image


class VisionWorker:
    """The vision thread of the daemon.

    Parameters
    ----------
    loop : asyncio.AbstractEventLoop
        The loop that owns the Estimator.
    camera : Camera
        Started by the caller.
    pipeline : VisionPipeline
    take_frame : callable (Frame) -> Prior
        Runs on the loop: records the frame and returns the filter's prior at its exposure time.
    on_result : callable (VisionMeasurement) -> None
        Runs on the loop with each measurement.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, camera: Camera, pipeline: VisionPipeline,
                 take_frame: Callable[[Frame], Prior], on_result: Callable[[VisionMeasurement], None]) -> None:
        self._loop = loop
        self._camera = camera
        self._pipeline = pipeline
        self._take_frame = take_frame
        self._on_result = on_result
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.busy_s = 0.0           # time spent measuring (for the CPU share in status)
        self.measured = 0

    def warm_up(self) -> float:
        """Measure a synthetic image once (compiles or loads the kernels); returns the seconds it took.

        Call on the worker's thread or an executor: a cold compile takes ~20 s.
        """
        from robotd.vision.geometry import vanishing_point

        camera = self._pipeline.camera
        vp_px = None
        if self._pipeline.expected_pitch_rad is not None:
            u_px, v_px = vanishing_point(camera, 0.0, self._pipeline.expected_pitch_rad)
            vp_px = (int(round(u_px)), int(round(v_px)))
        started = time.perf_counter()
        self._pipeline.measure(warm_up_image(camera.width_px, camera.height_px, vp_px))
        return time.perf_counter() - started

    def start(self) -> VisionWorker:
        self._thread = threading.Thread(target=self._run, name="vision", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def _run(self) -> None:
        lower_thread_priority(VISION_NICENESS)
        try:
            self._measure_frames()
        except Exception:       # a bug here must show, and must not take the daemon down silently
            log.exception("vision worker stopped")

    def _measure_frames(self) -> None:
        while not self._stop.is_set():
            frame = self._camera.get(FRAME_WAIT_S)
            if frame is None:
                continue
            prior = self._prior_from_loop(frame)
            if prior is None:
                return
            started = time.perf_counter()
            result = measure(self._pipeline, frame.image, prior, frame.t_capture_s)
            self.busy_s += time.perf_counter() - started
            self.measured += 1
            try:
                self._loop.call_soon_threadsafe(self._on_result, result)
            except RuntimeError:        # the loop closed: the daemon is gone
                return

    def _prior_from_loop(self, frame: Frame) -> Prior | None:
        """The prior, taken on the loop; None when the loop is gone or the worker stops."""
        future: concurrent.futures.Future[Prior] = concurrent.futures.Future()

        def take() -> None:
            try:
                future.set_result(self._take_frame(frame))
            except Exception as exc:    # handed to the worker thread, which raises it there
                future.set_exception(exc)
        try:
            self._loop.call_soon_threadsafe(take)
        except RuntimeError:
            return None
        while not self._stop.is_set():
            try:
                return future.result(timeout=FRAME_WAIT_S)
            except concurrent.futures.TimeoutError:
                continue
        return None


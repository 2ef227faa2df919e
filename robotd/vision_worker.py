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


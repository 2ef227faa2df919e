"""The capture thread every live frame source shares: newest frame only, stall detection, reopen.

A *reader* knows one kind of device (a V4L2 camera, a paced file, the simulator's frame stream): it
opens, returns the next frame with its exposure stamp, and closes. :class:`Camera` owns a reader on
its own thread and turns it into a robust source:

- only the newest frame is kept; a consumer that falls behind skips frames instead of queueing them
  (the vision worker wants the freshest image, and an unbounded queue would grow latency forever);
- every frame is checked (size against the calibration, stamp strictly increasing, stamp not from
  another clock) and rejected with a counted reason rather than passed on;
- no accepted frame within ``stall_periods`` frame periods is a stall: the reader is closed and
  reopened, as is any read error (an unplugged USB camera), with capped exponential backoff;
- state changes (connecting / up / stalled / down with the reason) go to a callback and to
  :attr:`Camera.status`, so the daemon can report why there are no frames.

Taking frames: :meth:`Camera.get` waits (a worker thread's loop); :meth:`Camera.latest` never does
(it returns the newest frame not yet taken, or None), and the ``on_frame`` callback, called on the
capture thread with each accepted frame, tells an event loop when to call it, without polling::

    loop = asyncio.get_running_loop()
    camera = open_camera(source, on_frame=lambda _frame: loop.call_soon_threadsafe(frame_ready.set))
    ...
    await frame_ready.wait(); frame_ready.clear()
    frame = camera.latest()          # None if a get() elsewhere took it first

Both ways take from the same cursor: a frame is handed out once, and frames replaced before
anyone took them are counted as ``superseded``.

Times are host monotonic seconds (``time.monotonic()``, CLOCK_MONOTONIC on Linux, the clock V4L2
stamps its buffers with).
"""

from __future__ import annotations

import enum
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from robotd.drivers.samples import Frame
from robotd.errors import RobotdError
from robotd.vision.pipeline import to_grey

log = logging.getLogger(__name__)

# The config key every source string comes from; named in messages so a user knows what to fix.
SOURCE_KEY = "camera.source"


class CameraError(RobotdError):
    """A reader cannot open or read its device; the message names the device and the reason."""


class BadFrame(RobotdError):
    """One frame arrived but cannot be used (corrupt JPEG, malformed message); the device is fine."""


@dataclass(frozen=True, slots=True)
class RawFrame:
    """What a reader returns: an image as the device delivered it and its exposure stamp.

    The fields are those of :class:`~drivers.samples.Frame`, in the same order, without the receive
    time (which :class:`Camera` adds).

    Attributes
    ----------
    t_capture_s : float
        Exposure time on the host monotonic clock, seconds.
    image : ndarray, shape (H, W) or (H, W, 3), uint8
        Grey or BGR image; :class:`Camera` converts BGR to grey.
    seq : int
        The device's own frame counter.
    """

    t_capture_s: float
    image: np.ndarray
    seq: int


class FrameReader(Protocol):
    """One open device. Methods are called from the capture thread only."""

    def read(self, timeout_s: float) -> RawFrame | None:
        """The next frame, or None when none arrived within ``timeout_s``.

        Raises
        ------
        CameraError
            The device failed (unplugged, closed, unreadable); the camera will reopen it.
        BadFrame
            This one frame is unusable; it is counted and capture goes on.
        """

    def close(self) -> None:
        """Release the device; must not raise."""


class CameraState(enum.Enum):
    CONNECTING = "connecting"
    UP = "up"
    STALLED = "stalled"
    DOWN = "down"
    STOPPED = "stopped"


@dataclass(frozen=True, slots=True)
class CameraStatus:
    """Where the camera is and, unless it is up, why."""

    state: CameraState
    reason: str = ""


@dataclass(frozen=True)
class CaptureSettings:
    """Timing limits of the capture thread.

    Attributes
    ----------
    frame_period_s : float
        Nominal time between frames (1 / fps).
    stall_periods : float
        A stall is declared when no frame is accepted for this many frame periods.
    backoff_initial_s, backoff_max_s : float
        Wait before the first reopen attempt, doubled per failure up to the cap. The cap bounds how
        long a replugged camera waits to be noticed.
    expected_size_px : (width, height) or None
        Frames of any other size are rejected (the calibration belongs to one resolution).
    max_stamp_error_s : float
        A device stamp further than this from the receive time is not on the host monotonic clock
        (e.g. a driver stamping with wall-clock time); the receive time is used instead, counted
        as ``stamp_fallback``.
    """

    frame_period_s: float = 1.0 / 30.0
    stall_periods: float = 10.0
    backoff_initial_s: float = 0.05
    backoff_max_s: float = 1.0
    expected_size_px: tuple[int, int] | None = None
    max_stamp_error_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.frame_period_s > 0:
            raise ValueError(f"frame_period_s must be > 0, got {self.frame_period_s}")
        if not self.stall_periods >= 1:
            raise ValueError(f"stall_periods must be >= 1, got {self.stall_periods}")
        if not 0 < self.backoff_initial_s <= self.backoff_max_s:
            raise ValueError("need 0 < backoff_initial_s <= backoff_max_s")

    @property
    def stall_timeout_s(self) -> float:
        return self.frame_period_s * self.stall_periods


def _describe(exc: Exception, name: str) -> str:
    """A reader's failure as one line: its own message for a CameraError, else type and text."""
    if isinstance(exc, CameraError):
        return str(exc)
    return f"{name}: unexpected {type(exc).__name__}: {exc}"


class Camera:
    """A frame source on its own thread that keeps only the newest good frame.

    Parameters
    ----------
    open_reader : callable () -> FrameReader
        Opens the device; raises :class:`CameraError` with a clear message when it cannot.
    name : str
        The source string (e.g. ``v4l2:/dev/video0``), used in messages and status.
    settings : CaptureSettings
        Timing and validation limits.
    on_status : callable (CameraStatus) -> None, optional
        Called from the capture thread on every state change.
    on_frame : callable (Frame) -> None, optional
        Called from the capture thread with each accepted frame, after :meth:`latest` can return
        it. It must not block (it delays the next read); an exception is logged and capture goes
        on. Frames passed here are still taken through :meth:`latest` / :meth:`get`.
    """

    def __init__(self, open_reader: Callable[[], FrameReader], name: str,
                 settings: CaptureSettings = CaptureSettings(),
                 on_status: Callable[[CameraStatus], None] | None = None,
                 on_frame: Callable[[Frame], None] | None = None) -> None:
        self._open_reader = open_reader
        self.name = name
        self.settings = settings
        self._on_status = on_status
        self._on_frame = on_frame
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._delivered = 0          # frames accepted so far; the consumer's cursor compares to it
        self._taken = 0
        self._counters: Counter[str] = Counter()
        self._status = CameraStatus(CameraState.STOPPED)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_stamp_s = -math.inf
        self._last_rejection = ""
        self._failures_in_row = 0

    # --- consumer side -------------------------------------------------------------------------
    def start(self) -> Camera:
        """Start the capture thread (idempotent); returns self."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name=f"camera {self.name}", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the thread and close the device."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def __enter__(self) -> Camera:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def get(self, timeout_s: float) -> Frame | None:
        """The newest frame not yet taken, waiting up to ``timeout_s``; None if none came.

        Blocks the calling thread: an asyncio loop uses :meth:`latest` and ``on_frame`` instead.
        Frames that arrived and were replaced before this call are skipped (counted as
        ``superseded``).
        """
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._delivered == self._taken:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._stop.is_set():
                    return None
                self._cond.wait(remaining)
            return self._take()

    def latest(self) -> Frame | None:
        """The newest frame not yet taken (by :meth:`get` or :meth:`latest`), or None; never waits.

        Safe to call from any thread, e.g. from an asyncio callback scheduled by ``on_frame``.
        """
        with self._cond:
            return None if self._delivered == self._taken else self._take()

    def _take(self) -> Frame | None:
        # under self._cond, with at least one frame not yet taken
        self._counters["superseded"] += self._delivered - self._taken - 1
        self._taken = self._delivered
        return self._latest

    @property
    def status(self) -> CameraStatus:
        """The current state and, unless up, the reason."""
        with self._cond:
            return self._status

    @property
    def counters(self) -> dict[str, int]:
        """Counts: ``frames`` accepted; rejected by reason (``rejected_size``, ``rejected_format``,
        ``rejected_stamp``, ``rejected_corrupt``); ``stamp_fallback``; ``stalls``,
        ``read_errors``, ``open_failures``, ``opens``; ``superseded`` (replaced before taken)."""
        with self._cond:
            return dict(self._counters)

    # --- capture thread ------------------------------------------------------------------------
    def _set_status(self, state: CameraState, reason: str = "") -> None:
        status = CameraStatus(state, reason)
        with self._cond:
            if status == self._status:
                return
            self._status = status
        self._call(self._on_status, status, "on_status")

    def _call(self, callback: Callable[[Any], None] | None, argument: object, what: str) -> None:
        if callback is not None:
            try:
                callback(argument)
            except Exception:   # the owner's bug must not stop the capture thread
                log.exception("%s: %s callback failed", self.name, what)

    def _count(self, key: str) -> int:
        with self._cond:
            self._counters[key] += 1
            return self._counters[key]

    def _warn(self, message: str) -> None:
        # Warn on the first failure of a streak, then stay quiet until frames flow again: a missing
        # or dead camera must not flood the log.
        (log.warning if self._failures_in_row == 0 else log.debug)(message)
        self._failures_in_row += 1

    def _run(self) -> None:
        backoff_s = self.settings.backoff_initial_s
        self._failures_in_row = 0
        self._set_status(CameraState.CONNECTING)
        while not self._stop.is_set():
            try:
                reader = self._open_reader()
            except Exception as exc:   # any failure to open is retried, never fatal to the daemon
                reason = f"{_describe(exc, self.name)} (config key {SOURCE_KEY})"
                self._count("open_failures")
                self._warn(f"{reason}; retrying")
                self._set_status(CameraState.DOWN, reason)
            else:
                self._count("opens")
                try:
                    if self._capture(reader):
                        backoff_s = self.settings.backoff_initial_s
                finally:
                    reader.close()
            if self._stop.wait(backoff_s):
                break
            backoff_s = min(backoff_s * 2.0, self.settings.backoff_max_s)
        self._set_status(CameraState.STOPPED)

    def _capture(self, reader: FrameReader) -> bool:
        """Read until a stall, an error or stop; True if at least one frame was accepted."""
        settings = self.settings
        last_good_s = time.monotonic()
        accepted_any = False
        poll_s = min(settings.frame_period_s, settings.stall_timeout_s / 4.0)
        while not self._stop.is_set():
            try:
                raw = reader.read(poll_s)
            except BadFrame as exc:
                self._reject("rejected_corrupt", f"{self.name}: {exc}")
                raw = None
            except Exception as exc:   # CameraError, or anything else the device throws: reopen
                reason = _describe(exc, self.name)
                self._count("read_errors")
                self._warn(f"{reason}; reopening")
                self._set_status(CameraState.DOWN, reason)
                return accepted_any
            now_s = time.monotonic()
            if raw is not None:
                frame = self._check(raw, now_s)
                if frame is not None:
                    last_good_s = now_s
                    if not accepted_any:
                        accepted_any = True
                        self._failures_in_row = 0
                        self._set_status(CameraState.UP)
                    with self._cond:
                        self._latest = frame
                        self._delivered += 1
                        self._counters["frames"] += 1
                        self._cond.notify_all()
                    self._call(self._on_frame, frame, "on_frame")
            if now_s - last_good_s > settings.stall_timeout_s:
                self._count("stalls")
                reason = (f"{self.name}: no good frame within {settings.stall_timeout_s:.2f} s "
                          f"({settings.stall_periods:g} frame periods); reopening")
                self._warn(reason)
                self._set_status(CameraState.STALLED, reason)
                return accepted_any
        return accepted_any

    def _check(self, raw: RawFrame, now_s: float) -> Frame | None:
        image = to_grey(raw.image)
        expected = self.settings.expected_size_px
        if isinstance(image, str):
            self._reject("rejected_format", f"{self.name}: frame {raw.seq}: {image}")
            return None
        if expected is not None and (image.shape[1], image.shape[0]) != tuple(expected):
            self._reject("rejected_size", f"{self.name}: frame {raw.seq} is {image.shape[1]}x"
                                          f"{image.shape[0]} px but the calibration is "
                                          f"{expected[0]}x{expected[1]} px")
            return None
        t_capture_s = raw.t_capture_s
        if not np.isfinite(t_capture_s) or abs(now_s - t_capture_s) > self.settings.max_stamp_error_s:
            self._count("stamp_fallback")
            t_capture_s = now_s
        if t_capture_s <= self._last_stamp_s:
            # A frozen driver re-delivers the same buffer; passing it on would feed the filter an
            # old image as new.
            self._reject("rejected_stamp", f"{self.name}: frame {raw.seq} stamp {t_capture_s:.6f} s "
                                           f"is not after the previous {self._last_stamp_s:.6f} s")
            return None
        self._last_stamp_s = t_capture_s
        return Frame(t_capture_s=t_capture_s, image=image, seq=raw.seq,
                     t_received_s=max(now_s, t_capture_s))

    def _reject(self, key: str, reason: str) -> None:
        first = self._count(key) == 1
        with self._cond:
            self._last_rejection = reason
        (log.warning if first else log.debug)(reason)

    @property
    def last_rejection(self) -> str:
        """Why the most recent frame was rejected ('' if none was)."""
        with self._cond:
            return self._last_rejection

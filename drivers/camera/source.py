"""Open a live frame source from a ``camera.source`` string.

============================  =========================================================
``v4l2:/dev/video0``          a V4L2 camera by path (``v4l2:0`` means ``/dev/video0``)
``files:DIR``                 an image directory with ``times.csv`` / ``times.json``
``files:video.mp4``           a video file (times from ``video.mp4.times.csv`` or the container)
``sim:tcp://127.0.0.1:5560``  frames published by ``robotd-sim`` (``sim`` alone: that default)
============================  =========================================================

Every kind becomes the same :class:`~drivers.camera.capture.Camera`: capture thread, newest frame
only, size and stamp checks, stall detection and reopen with capped backoff.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

from robotd.drivers.samples import Frame
from robotd.errors import RobotdError

from .capture import SOURCE_KEY, Camera, CameraStatus, CaptureSettings, FrameReader
from .files import FileSource, FileSourceError, PacedFileReader
from .stream import StreamReader
from .v4l2 import V4L2Settings, open_v4l2

DEFAULT_SIM_ENDPOINT = "tcp://127.0.0.1:5560"
KINDS = ("v4l2", "files", "sim")


class SourceError(RobotdError, ValueError):
    """A ``camera.source`` string or its target that cannot be used; the message names the key."""


def parse_source(source: str) -> tuple[str, str]:
    """Split a source string into (kind, target).

    Raises
    ------
    SourceError
        Unknown kind or empty target.
    """
    kind, _, target = str(source).partition(":")
    kind = kind.strip().lower()
    target = target.strip()
    if kind == "sim" and not target:
        target = DEFAULT_SIM_ENDPOINT
    if kind not in KINDS:
        raise SourceError(f"{SOURCE_KEY}: {source!r} is not one of v4l2:/dev/videoN, files:PATH, "
                          f"sim:ENDPOINT")
    if not target:
        raise SourceError(f"{SOURCE_KEY}: {source!r} names no device, path or endpoint after '{kind}:'")
    if kind == "v4l2" and target.isdigit():
        target = f"/dev/video{target}"
    return kind, target


def open_camera(source: str, *, width_px: int = 640, height_px: int = 480, fps: float = 30.0,
                pixel_format: str = "MJPG", exposure: str | float | None = "auto",
                settings: CaptureSettings | None = None,
                on_status: Callable[[CameraStatus], None] | None = None,
                on_frame: Callable[[Frame], None] | None = None) -> Camera:
    """A (not yet started) :class:`Camera` for ``source``.

    Parameters
    ----------
    source : str
        The ``camera.source`` string.
    width_px, height_px : int
        The calibration's resolution; frames of any other size are rejected.
    fps : float
        Nominal frame rate, frames per second; sets the stall timeout.
    pixel_format, exposure
        V4L2 only: FOURCC, and ``"auto"`` (or None, as ``camera.exposure_ms`` of the config has it)
        or milliseconds (see :class:`V4L2Settings`).
    settings : CaptureSettings, optional
        Capture timing; its ``frame_period_s`` and ``expected_size_px`` are set from fps and size.
    on_status : callable, optional
        Called on each state change of the camera.
    on_frame : callable, optional
        Called on the capture thread with each accepted frame (see :class:`Camera`).

    Raises
    ------
    SourceError
        The string is malformed, or a files: target is unusable (files do not appear later, so
        this is a configuration error, not something to retry). Missing V4L2 devices and an absent
        simulator are retried by the camera instead.
    """
    kind, target = parse_source(source)
    settings = replace(settings or CaptureSettings(), frame_period_s=1.0 / fps,
                       expected_size_px=(width_px, height_px))
    open_reader: Callable[[], FrameReader]
    if kind == "v4l2":
        try:
            v4l2 = V4L2Settings(target, width_px, height_px, fps, pixel_format,
                                "auto" if exposure is None else exposure)
        except ValueError as exc:
            raise SourceError(str(exc)) from None

        def open_reader() -> FrameReader:
            return open_v4l2(v4l2)
    elif kind == "files":
        try:
            files = FileSource(target)
        except FileSourceError as exc:
            raise SourceError(f"{SOURCE_KEY}: {exc}") from None

        def open_reader() -> FrameReader:
            return PacedFileReader(files)
    else:
        def open_reader() -> FrameReader:
            return StreamReader(target)
    return Camera(open_reader, name=f"{kind}:{target}", settings=settings, on_status=on_status,
                  on_frame=on_frame)

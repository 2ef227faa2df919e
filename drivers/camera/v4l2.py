"""USB / CSI cameras through OpenCV's V4L2 backend, stamped with the V4L2 buffer time.

Exposure stamps
---------------
OpenCV's V4L2 backend (``modules/videoio/src/cap_v4l.cpp``) keeps the ``timestamp`` field of the
last ``VIDIOC_DQBUF`` buffer and returns it from ``get(cv2.CAP_PROP_POS_MSEC)`` as
``1000 * tv_sec + tv_usec / 1000`` milliseconds (0 before the first grab). V4L2 drivers stamp buffers
with CLOCK_MONOTONIC (``V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC``), which is the clock behind Python's
``time.monotonic()`` on Linux; uvcvideo declares ``V4L2_BUF_FLAG_TSTAMP_SRC_SOE``: the stamp is the
start of exposure, derived from the camera's own clock. So ``POS_MSEC / 1000`` read right after
``grab()`` is the frame's time on the host monotonic clock, independent of how long the frame then
took to reach Python. With a manual exposure, half of it is added so the stamp is the exposure
midpoint (the instant the image best represents, as the simulator stamps); with auto exposure the
exposure time is unknown and the start-of-exposure stamp is used (a bias of at most half the
exposure, a few ms).
A driver that stamps with another clock is caught by :class:`~drivers.camera.capture.Camera`
(stamp more than ``max_stamp_error_s`` from the receive time: receive time used, counted).

Pixel formats
-------------
With ``CAP_PROP_CONVERT_RGB`` off the backend hands over the raw buffer, which saves a colour
conversion per frame on a Raspberry Pi: YUYV → the Y (luma) bytes are the grey image; MJPG → the
JPEG is decoded straight to grey. Any other format is converted to BGR by OpenCV and then to grey.

Exposure: ``"auto"`` selects V4L2 aperture-priority auto exposure; a number of milliseconds selects
manual exposure (``V4L2_CID_EXPOSURE_ABSOLUTE`` counts 100 µs units).
"""

from __future__ import annotations

import functools
import os
import re
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from .capture import BadFrame, CameraError, RawFrame
from .image_codec import ImageError, decode_compressed_grey

# OpenCV's V4L2 backend waits this long (seconds) in select() for a buffer before grab() fails; its
# default of 10 s would hide a stall for 10 s. Read once by OpenCV, so set before the first grab.
os.environ.setdefault("OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT", "1")

# V4L2 exposure menu values (linux/v4l2-controls.h), passed through unchanged by OpenCV.
_V4L2_EXPOSURE_MANUAL = 1
_V4L2_EXPOSURE_APERTURE_PRIORITY = 3
_EXPOSURE_UNITS_PER_MS = 10.0  # V4L2_CID_EXPOSURE_ABSOLUTE is in 100 us units


@dataclass(frozen=True)
class V4L2Settings:
    """What to ask the camera for.

    Attributes
    ----------
    device : str
        Device path, e.g. ``/dev/video0`` or a udev symlink such as ``/dev/robot-camera``.
    width_px, height_px : int
        Requested resolution; the driver may pick another, then frames are rejected by size.
    fps : float
        Requested frame rate, frames per second.
    pixel_format : str
        FOURCC, e.g. ``MJPG`` or ``YUYV``.
    exposure : str or float
        ``"auto"`` or a manual exposure time in milliseconds.
    """

    device: str = "/dev/video0"
    width_px: int = 640
    height_px: int = 480
    fps: float = 30.0
    pixel_format: str = "MJPG"
    exposure: str | float = "auto"

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[A-Z0-9 ]{4}", self.pixel_format):
            raise ValueError(f"camera.pixel_format must be a 4-character FOURCC such as MJPG or YUYV, "
                             f"got {self.pixel_format!r}")
        if self.exposure != "auto" and not (isinstance(self.exposure, (int, float)) and self.exposure > 0):
            raise ValueError(f"camera.exposure must be 'auto' or a positive number of ms, "
                             f"got {self.exposure!r}")
        if self.width_px <= 0 or self.height_px <= 0 or not self.fps > 0:
            raise ValueError("camera.width_px, camera.height_px and camera.fps must be > 0")


def decode_yuyv_luma(raw: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
    """The Y plane of a packed YUYV 4:2:2 buffer (Y0 U Y1 V ...), shape (height_px, width_px).

    Raises
    ------
    BadFrame
        If the buffer does not hold ``width_px * height_px * 2`` bytes.
    """
    flat = np.asarray(raw, dtype=np.uint8).reshape(-1)
    if flat.size != width_px * height_px * 2:
        raise BadFrame(f"YUYV buffer of {flat.size} bytes does not fit {width_px}x{height_px} px")
    return flat.reshape(height_px, width_px * 2)[:, 0::2]


def decode_mjpeg_grey(raw: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
    """Decode one MJPG buffer of the negotiated size straight to grey, shape (height_px, width_px).

    Raises
    ------
    BadFrame
        The JPEG is corrupt (e.g. a torn USB transfer) or declares another size (checked before
        decoding, :func:`~drivers.camera.image_codec.decode_compressed_grey`).
    """
    data = np.asarray(raw, dtype=np.uint8).reshape(-1).tobytes()
    try:
        return decode_compressed_grey(data, "jpeg", width_px, height_px)
    except ImageError as exc:
        raise BadFrame(f"MJPG buffer of {len(data)} bytes: {exc}") from None


class V4L2Reader:
    """A :class:`~drivers.camera.capture.FrameReader` over an opened ``cv2.VideoCapture``.

    Parameters
    ----------
    capture : cv2.VideoCapture
        Opened capture; the reader owns and releases it.
    name : str
        Device name for messages.
    decode : callable (ndarray) -> ndarray, optional
        Turns what ``retrieve()`` returns into a grey or BGR image; raises
        :class:`~drivers.camera.capture.BadFrame` for a corrupt one. Default: the image as retrieved.
    stamp_offset_s : float
        Added to each buffer stamp (half the exposure time: start of exposure -> midpoint).
    """

    def __init__(self, capture: cv2.VideoCapture, name: str,
                 decode: Callable[[np.ndarray], np.ndarray] | None = None,
                 stamp_offset_s: float = 0.0) -> None:
        self._capture = capture
        self.name = name
        self._decode = decode
        self._stamp_offset_s = stamp_offset_s
        self._seq = 0

    def read(self, timeout_s: float) -> RawFrame | None:
        # grab() blocks until a buffer is dequeued (or the backend's select timeout); the stamp is
        # read at once so it belongs to this buffer.
        if not self._capture.grab():
            raise CameraError(f"{self.name}: no frame from the device (unplugged, or no buffer within "
                              f"{os.environ['OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT']} s)")
        t_capture_s = self._capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0 + self._stamp_offset_s
        ok, image = self._capture.retrieve()
        if not ok or image is None:
            raise CameraError(f"{self.name}: retrieve() failed after a successful grab")
        self._seq += 1
        if self._decode is not None:
            image = self._decode(image)
        return RawFrame(t_capture_s=t_capture_s, image=image, seq=self._seq)

    def close(self) -> None:
        self._capture.release()


def _fourcc_text(code: float) -> str:
    value = int(code)
    return "".join(chr((value >> (8 * i)) & 0xFF) for i in range(4))


def open_v4l2(settings: V4L2Settings) -> V4L2Reader:
    """Open and configure a V4L2 camera.

    Raises
    ------
    CameraError
        The device does not exist, is not accessible (permissions: the ``video`` group), or OpenCV
        cannot open it; the message names the device.
    """
    device = settings.device
    if not os.path.exists(device):
        raise CameraError(f"camera {device}: no such device (is the camera plugged in?)")
    if not os.access(device, os.R_OK | os.W_OK):
        raise CameraError(f"camera {device}: permission denied (add the user to the 'video' group)")
    capture = cv2.VideoCapture(device, cv2.CAP_V4L2)
    if not capture.isOpened():
        capture.release()
        raise CameraError(f"camera {device}: OpenCV's V4L2 backend cannot open it (not a capture device?)")
    fourcc = cv2.VideoWriter.fourcc(*settings.pixel_format)
    # Format first: each set re-initialises the stream, and the size list depends on the format.
    capture.set(cv2.CAP_PROP_FOURCC, fourcc)
    capture.set(cv2.CAP_PROP_FRAME_WIDTH, settings.width_px)
    capture.set(cv2.CAP_PROP_FRAME_HEIGHT, settings.height_px)
    capture.set(cv2.CAP_PROP_FPS, settings.fps)
    # Two buffers: one being filled while we hold the other; more only adds latency.
    capture.set(cv2.CAP_PROP_BUFFERSIZE, 2)
    if settings.exposure == "auto":
        capture.set(cv2.CAP_PROP_AUTO_EXPOSURE, _V4L2_EXPOSURE_APERTURE_PRIORITY)
    else:
        capture.set(cv2.CAP_PROP_AUTO_EXPOSURE, _V4L2_EXPOSURE_MANUAL)
        capture.set(cv2.CAP_PROP_EXPOSURE, float(settings.exposure) * _EXPOSURE_UNITS_PER_MS)
    width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
    height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
    actual_format = _fourcc_text(capture.get(cv2.CAP_PROP_FOURCC))
    decode: Callable[[np.ndarray], np.ndarray] | None = None
    if actual_format == "YUYV" and capture.set(cv2.CAP_PROP_CONVERT_RGB, 0):
        decode = functools.partial(decode_yuyv_luma, width_px=width, height_px=height)
    elif actual_format == "MJPG" and capture.set(cv2.CAP_PROP_CONVERT_RGB, 0):
        decode = functools.partial(decode_mjpeg_grey, width_px=width, height_px=height)
    stamp_offset_s = 0.0 if settings.exposure == "auto" else float(settings.exposure) / 2000.0
    return V4L2Reader(capture, f"v4l2:{device} ({width}x{height} {actual_format})", decode, stamp_offset_s)

"""Frames between processes: the simulator publishes, the daemon's ``sim:`` camera subscribes.

Transport: a ZeroMQ PUB socket (the simulator binds, on loopback or ``ipc://`` by default) carrying
two-part messages ``[topic, msgpack body]``:

``frame``  ``{"v": 1, "seq": int, "t_capture_s": float, "width": int, "height": int,
"encoding": "mono8" | "jpeg" | "png", "data": bytes}`` — ``mono8`` (the ROS / Foxglove name) is
``width * height`` bytes, row-major; ``t_capture_s`` is the exposure time on the host monotonic
clock (CLOCK_MONOTONIC is shared by every process on the machine). A compressed frame must declare
the message's size in its own header, which is checked before it is decoded
(:func:`~drivers.camera.image_codec.decode_compressed_grey`); sides are at most 8192 px.

The same socket carries the simulator's ground truth and fault events on other topics
(:mod:`drivers.sim.truth`); a camera subscribes to ``frame`` only.

PUB never blocks: at its high-water mark it drops messages for a slow subscriber, which for a
camera is the right thing (the newest frame is the one that matters).
"""

from __future__ import annotations

from typing import TypeVar

import msgpack
import numpy as np
import zmq

from .capture import BadFrame, CameraError, RawFrame
from .image_codec import MAX_IMAGE_PIXELS, ImageError, check_size, decode_compressed_grey, decode_raw_grey, encode_grey

WIRE_VERSION = 1
T = TypeVar("T")
FRAME_TOPIC = b"frame"
ENCODINGS = ("mono8", "jpeg", "png")
# A few frames of buffering each side: enough to ride out a scheduling hiccup, little enough that
# a subscriber that falls behind sees fresh frames, not a backlog.
_HWM_MESSAGES = 4
MAX_MESSAGE_BYTES = MAX_IMAGE_PIXELS + (1 << 20)
"""Largest message a subscriber takes: a mono8 frame at the pixel bound plus headroom, bytes."""


def encode_frame(seq: int, t_capture_s: float, image: np.ndarray, encoding: str = "mono8",
                 jpeg_quality: int = 90) -> bytes:
    """msgpack body of one frame message; ``image`` is (H, W) uint8."""
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    image = np.ascontiguousarray(image, dtype=np.uint8)
    if image.ndim != 2:
        raise ValueError(f"frames are grey (H, W) images, got shape {image.shape}")
    data = encode_grey(image, None if encoding == "mono8" else encoding, jpeg_quality)
    return msgpack.packb({"v": WIRE_VERSION, "seq": int(seq), "t_capture_s": float(t_capture_s),
                          "width": int(image.shape[1]), "height": int(image.shape[0]),
                          "encoding": encoding, "data": data}, use_bin_type=True)


def _field(body: dict, key: str, kind: type[T]) -> T:
    value = body.get(key)
    if isinstance(value, bool) or not isinstance(value, kind):
        raise BadFrame(f"frame message field '{key}' is {value!r:.40}, expected {kind.__name__}")
    return value


def decode_frame(payload: bytes) -> RawFrame:
    """Inverse of :func:`encode_frame`.

    Raises
    ------
    BadFrame
        Not msgpack, another wire version, a missing or mistyped field, or data that does not
        match width x height; the message names the field.
    """
    try:
        body = msgpack.unpackb(payload, raw=False)
    except (ValueError, msgpack.UnpackException) as exc:
        raise BadFrame(f"frame message is not msgpack ({exc})") from None
    if not isinstance(body, dict):
        raise BadFrame(f"frame message is a {type(body).__name__}, expected a map")
    if body.get("v") != WIRE_VERSION:
        raise BadFrame(f"frame message wire version {body.get('v')!r}, expected {WIRE_VERSION}")
    seq = _field(body, "seq", int)
    t_value = body.get("t_capture_s")
    if isinstance(t_value, bool) or not isinstance(t_value, (int, float)):
        raise BadFrame(f"frame message field 't_capture_s' is {t_value!r:.40}, expected a number")
    t_capture_s = float(t_value)
    width = _field(body, "width", int)
    height = _field(body, "height", int)
    encoding = _field(body, "encoding", str)
    data = _field(body, "data", bytes)
    try:
        check_size(width, height, "size")
        if encoding not in ENCODINGS:
            raise BadFrame(f"frame message 'encoding' {encoding!r} is not one of {ENCODINGS}")
        if encoding == "mono8":
            image = decode_raw_grey(data, width, height)
            if image is None:
                raise BadFrame(f"frame message 'data' has {len(data)} bytes for {width}x{height} mono8")
        else:
            image = decode_compressed_grey(data, encoding, width, height)
    except ImageError as exc:
        raise BadFrame(f"frame message {exc}") from None
    return RawFrame(t_capture_s=t_capture_s, image=image, seq=seq)


class FramePublisher:
    """The simulator's side: binds a PUB socket and publishes frames (and, through :meth:`send`,
    the simulator's other topics).

    Parameters
    ----------
    endpoint : str
        ZeroMQ endpoint to bind, e.g. ``tcp://127.0.0.1:5560``, ``tcp://127.0.0.1:*`` (any free port)
        or ``ipc:///run/user/1000/robotd-sim.camera``.
    """

    def __init__(self, endpoint: str, context: zmq.Context | None = None) -> None:
        self._context = context or zmq.Context.instance()
        self._socket = self._context.socket(zmq.PUB)
        self._socket.setsockopt(zmq.SNDHWM, _HWM_MESSAGES)
        self._socket.setsockopt(zmq.LINGER, 0)
        try:
            self._socket.bind(endpoint)
        except zmq.ZMQError as exc:
            self._socket.close()
            raise OSError(f"cannot bind the camera endpoint {endpoint}: {exc}") from None
        self.endpoint: str = self._socket.getsockopt_string(zmq.LAST_ENDPOINT)

    def publish_frame(self, seq: int, t_capture_s: float, image: np.ndarray,
                      encoding: str = "mono8") -> None:
        self.send(FRAME_TOPIC, encode_frame(seq, t_capture_s, image, encoding))

    def send(self, topic: bytes, body: bytes) -> None:
        """Publish one ``[topic, body]`` message; dropped, never waited for, at the high-water mark."""
        try:
            self._socket.send_multipart([topic, body], flags=zmq.NOBLOCK)
        except zmq.Again:
            pass  # no room at the high-water mark: drop, never block the simulator

    def close(self) -> None:
        self._socket.close(linger=0)


def subscribe(endpoint: str, topics: tuple[bytes, ...], context: zmq.Context | None = None,
              hwm_messages: int = _HWM_MESSAGES) -> zmq.Socket:
    """A SUB socket connected to ``endpoint`` for ``topics``, buffering at most ``hwm_messages``."""
    socket = (context or zmq.Context.instance()).socket(zmq.SUB)
    socket.setsockopt(zmq.RCVHWM, hwm_messages)
    # A peer that sends more than the largest frame accepted is disconnected before it is buffered.
    socket.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES)
    socket.setsockopt(zmq.LINGER, 0)
    for topic in topics:
        socket.setsockopt(zmq.SUBSCRIBE, topic)
    try:
        socket.connect(endpoint)
    except zmq.ZMQError as exc:
        socket.close()
        raise CameraError(f"camera sim:{endpoint}: cannot connect: {exc}") from None
    return socket


class StreamReader:
    """The daemon's side: a :class:`~drivers.camera.capture.FrameReader` over ``frame`` messages.

    Each read drains what has arrived and returns the newest frame, so a late reader never works
    through a backlog.
    """

    def __init__(self, endpoint: str, context: zmq.Context | None = None) -> None:
        self.name = f"sim:{endpoint}"
        self._socket = subscribe(endpoint, (FRAME_TOPIC,), context)
        self._poller = zmq.Poller()
        self._poller.register(self._socket, zmq.POLLIN)

    def read(self, timeout_s: float) -> RawFrame | None:
        if not self._poller.poll(max(0, int(timeout_s * 1000))):
            return None
        payload = None
        while True:
            try:
                _, payload = self._socket.recv_multipart(flags=zmq.NOBLOCK)
            except zmq.Again:
                break
            except ValueError:
                raise BadFrame("frame message does not have two parts [topic, body]") from None
        return decode_frame(payload) if payload is not None else None

    def close(self) -> None:
        self._socket.close(linger=0)

"""Frames between processes: the simulator publishes, the daemon's ``sim:`` camera subscribes.

Transport: a ZeroMQ PUB socket (the simulator binds, on loopback or ``ipc://`` by default) carrying
two-part messages ``[topic, msgpack body]``:

``frame``  ``{"v": 1, "seq": int, "t_capture_s": float, "width": int, "height": int,
"encoding": "gray8" | "jpeg" | "png", "data": bytes}`` — ``gray8`` is ``width * height`` bytes,
row-major; ``t_capture_s`` is the exposure time on the host monotonic clock (CLOCK_MONOTONIC is
shared by every process on the machine).

``truth``  ``{"v": 1, "t_s": float, "x_m": float, "y_m": float, "yaw_rad": float}`` — the plant's
true pose, for evaluation only.

``event``  ``{"v": 1, "t_s": float, "kind": str, "detail": str}`` — faults the simulator injected.

PUB never blocks: at its high-water mark it drops messages for a slow subscriber, which for a
camera is the right thing (the newest frame is the one that matters).
"""

from __future__ import annotations

from dataclasses import dataclass

import msgpack
import numpy as np
import zmq

from .capture import BadFrame, CameraError, RawFrame
from .image_codec import COMPRESSIONS, decode_compressed_grey, decode_raw_grey, encode_grey

WIRE_VERSION = 1
FRAME_TOPIC = b"frame"
TRUTH_TOPIC = b"truth"
EVENT_TOPIC = b"event"
ENCODINGS = ("gray8", "jpeg", "png")
# A few frames of buffering each side: enough to ride out a scheduling hiccup, little enough that
# a subscriber that falls behind sees fresh frames, not a backlog.
_HWM_MESSAGES = 4
_MAX_SIDE_PX = 8192
TRUTH_BUFFER_MESSAGES = 10_000   # 200 s of truth at 50 Hz


@dataclass(frozen=True, slots=True)
class TruthSample:
    """The simulated robot's true pose at ``t_s`` (host monotonic seconds)."""

    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float


def encode_frame(seq: int, t_capture_s: float, image: np.ndarray, encoding: str = "gray8",
                 jpeg_quality: int = 90) -> bytes:
    """msgpack body of one frame message; ``image`` is (H, W) uint8."""
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    image = np.ascontiguousarray(image, dtype=np.uint8)
    if image.ndim != 2:
        raise ValueError(f"frames are grey (H, W) images, got shape {image.shape}")
    data = encode_grey(image, None if encoding == "gray8" else encoding, jpeg_quality)
    return msgpack.packb({"v": WIRE_VERSION, "seq": int(seq), "t_capture_s": float(t_capture_s),
                          "width": int(image.shape[1]), "height": int(image.shape[0]),
                          "encoding": encoding, "data": data}, use_bin_type=True)


def _field(body: dict, key: str, kind: type | tuple[type, ...]) -> object:
    value = body.get(key)
    if isinstance(value, bool) or not isinstance(value, kind):
        raise BadFrame(f"frame message field '{key}' is {value!r:.40}, expected {kind}")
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
    t_capture_s = float(_field(body, "t_capture_s", (int, float)))
    width = _field(body, "width", int)
    height = _field(body, "height", int)
    encoding = _field(body, "encoding", str)
    data = _field(body, "data", bytes)
    if not (0 < width <= _MAX_SIDE_PX and 0 < height <= _MAX_SIDE_PX):
        raise BadFrame(f"frame message size {width}x{height} px is out of range")
    if encoding == "gray8":
        image = decode_raw_grey(data, width, height)
        if image is None:
            raise BadFrame(f"frame message 'data' has {len(data)} bytes for {width}x{height} gray8")
    elif encoding in COMPRESSIONS:
        image = decode_compressed_grey(data)
        if image is None:
            raise BadFrame(f"frame message 'data' is not a decodable {encoding}")
        if image.shape != (height, width):
            raise BadFrame(f"frame message {encoding} is {image.shape[1]}x{image.shape[0]} px, "
                           f"header says {width}x{height}")
    else:
        raise BadFrame(f"frame message 'encoding' {encoding!r} is not one of {ENCODINGS}")
    return RawFrame(image=image, t_capture_s=t_capture_s, seq=seq)


def decode_truth(payload: bytes) -> TruthSample:
    """Body of a ``truth`` message; raises ValueError naming the missing field."""
    body = msgpack.unpackb(payload, raw=False)
    try:
        return TruthSample(float(body["t_s"]), float(body["x_m"]), float(body["y_m"]),
                           float(body["yaw_rad"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"truth message lacks or mangles field {exc}") from None


class FramePublisher:
    """The simulator's side: binds a PUB socket and publishes frames, truth and events.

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
                      encoding: str = "gray8") -> None:
        self._send(FRAME_TOPIC, encode_frame(seq, t_capture_s, image, encoding))

    def publish_truth(self, truth: TruthSample) -> None:
        self._send(TRUTH_TOPIC, msgpack.packb({"v": WIRE_VERSION, "t_s": truth.t_s, "x_m": truth.x_m,
                                               "y_m": truth.y_m, "yaw_rad": truth.yaw_rad}))

    def publish_event(self, t_s: float, kind: str, detail: str = "") -> None:
        self._send(EVENT_TOPIC, msgpack.packb({"v": WIRE_VERSION, "t_s": t_s, "kind": kind,
                                               "detail": detail}))

    def _send(self, topic: bytes, body: bytes) -> None:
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


class TruthSubscriber:
    """Receives the simulator's ``truth`` samples (for evaluation tools and tests), in order.

    Unlike frames, every truth sample matters to an evaluation, so the receive buffer holds
    minutes of them (:data:`TRUTH_BUFFER_MESSAGES`).
    """

    def __init__(self, endpoint: str, context: zmq.Context | None = None) -> None:
        self._socket = subscribe(endpoint, (TRUTH_TOPIC,), context, hwm_messages=TRUTH_BUFFER_MESSAGES)

    def receive(self, timeout_s: float) -> TruthSample | None:
        """The next truth sample, or None if none arrives within ``timeout_s``."""
        if not self._socket.poll(int(timeout_s * 1000)):
            return None
        _, payload = self._socket.recv_multipart()
        return decode_truth(payload)

    def close(self) -> None:
        self._socket.close(linger=0)


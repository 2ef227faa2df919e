"""What only the simulator knows: the true pose and the faults it injected, on the frame socket.

The simulator publishes these beside its frames (:mod:`drivers.camera.stream`), on the same ZeroMQ
PUB socket, as two-part messages ``[topic, msgpack body]``:

``truth``  ``{"v": 1, "t_s": float, "x_m": float, "y_m": float, "yaw_rad": float, "left_cmd_mps":
float, "right_cmd_mps": float, "left_mps": float, "right_mps": float, "collisions": int}`` — the
plant's true pose at host monotonic time ``t_s``, the wheel speeds the firmware drives toward (zero
once it stopped the motors: command timeout, e-stop, fault) and the motors' actual speeds, both in
the firmware's nominal surface speed, and how many times the robot has hit a wall so far; for
evaluation only (e.g. how soon the wheels stop when a teleop client dies,
``tools/bench/daemon.py``). Bodies from before walls (no ``collisions``) decode with 0.

``event``  ``{"v": 1, "t_s": float, "kind": str, "detail": str}`` — a fault the simulator injected
(``kind`` as in :mod:`drivers.sim.faults`, ``detail`` the whole specification), ``replug``, or
``collision``: the robot's footprint met a wall, once per contact, with ``detail`` a readable line
and the extra keys ``wall`` ("left", "right", "start" or "end"), ``x_m``, ``y_m`` (where the
robot's centre stopped) and ``collisions`` (the count including this one).

A camera never subscribes to them; evaluation tools and tests do, with :class:`TruthSubscriber`.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgpack
import zmq

from robotd.drivers.camera.stream import WIRE_VERSION, subscribe

TRUTH_TOPIC = b"truth"
EVENT_TOPIC = b"event"
TRUTH_BUFFER_MESSAGES = 10_000   # 200 s of truth at 50 Hz


@dataclass(frozen=True, slots=True)
class TruthSample:
    """The simulated robot's true pose at ``t_s`` (host monotonic seconds), its motor targets and speeds."""

    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    left_cmd_mps: float
    right_cmd_mps: float
    left_mps: float
    right_mps: float
    collisions: int = 0


def encode_truth(truth: TruthSample) -> bytes:
    """msgpack body of a ``truth`` message."""
    return msgpack.packb({"v": WIRE_VERSION, "t_s": truth.t_s, "x_m": truth.x_m, "y_m": truth.y_m,
                          "yaw_rad": truth.yaw_rad, "left_cmd_mps": truth.left_cmd_mps,
                          "right_cmd_mps": truth.right_cmd_mps, "left_mps": truth.left_mps,
                          "right_mps": truth.right_mps, "collisions": truth.collisions})


def encode_event(t_s: float, kind: str, detail: str = "", fields: dict | None = None) -> bytes:
    """msgpack body of an ``event`` message; ``fields`` (plain values) are added to the body."""
    return msgpack.packb({**(fields or {}), "v": WIRE_VERSION, "t_s": t_s, "kind": kind, "detail": detail})


def decode_truth(payload: bytes) -> TruthSample:
    """Body of a ``truth`` message; raises ValueError naming the missing field."""
    try:
        body = msgpack.unpackb(payload, raw=False)
    except (ValueError, msgpack.UnpackException) as exc:
        raise ValueError(f"truth message is not msgpack ({exc})") from None
    try:
        return TruthSample(float(body["t_s"]), float(body["x_m"]), float(body["y_m"]), float(body["yaw_rad"]),
                           float(body["left_cmd_mps"]), float(body["right_cmd_mps"]), float(body["left_mps"]),
                           float(body["right_mps"]), int(body.get("collisions", 0)))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"truth message lacks or mangles field {exc}") from None


class TruthSubscriber:
    """Receives the simulator's ``truth`` samples (for evaluation tools and tests), in order.

    Unlike frames, every truth sample matters to an evaluation, so the receive buffer holds
    minutes of them (:data:`TRUTH_BUFFER_MESSAGES`).
    """

    def __init__(self, endpoint: str, context: zmq.Context | None = None) -> None:
        self._socket = subscribe(endpoint, (TRUTH_TOPIC,), context, hwm_messages=TRUTH_BUFFER_MESSAGES)

    def receive(self, timeout_s: float) -> TruthSample | None:
        """The next truth sample, or None if none arrives within ``timeout_s``; ValueError for a
        malformed message."""
        if not self._socket.poll(int(timeout_s * 1000)):
            return None
        parts = self._socket.recv_multipart()
        if len(parts) != 2:
            raise ValueError(f"truth message has {len(parts)} parts, expected [topic, body]")
        return decode_truth(parts[1])

    def close(self) -> None:
        self._socket.close(linger=0)

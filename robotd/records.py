"""Bodies of the log topics: how each message becomes a msgpack map, and back.

Every record also carries ``t_host_s`` (host monotonic receive time) and, where there is one,
``t_sensor_s`` (see :class:`robotd.logfile.Record`). The bodies hold plain msgpack types only, so a
reader in any language needs nothing but msgpack; ``docs/log-format.md`` lists them field by field.

=========  ====================  ===============================================================
topic      t_sensor_s            body
=========  ====================  ===============================================================
encoder    sample time           left_ticks, right_ticks (cumulative uint32), mcu_seq, mcu_time_us
frame      exposure time         width_px, height_px, encoding (mono8/png/jpeg), data, source_seq
vision     exposure time         ok, yaw_rad, pitch_rad, lateral_m, cov, vp_px, corners, error,
                                 n_lines, timings_s, decision
pose       estimate time         x_m, y_m, yaw_rad, k_r, k_l, k_b, cov (6x6)
odom       estimate time         x_m, y_m, yaw_rad
command    (none)                left_mps, right_mps, cmd_seq
event      (none)                kind, message, and any further fields
truth      simulation time       x_m, y_m, yaw_rad
=========  ====================  ===============================================================
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from robotd.drivers.camera.image_codec import ImageError, decode_compressed_grey, decode_raw_grey, encode_grey
from robotd.errors import RobotdError

if TYPE_CHECKING:  # only for annotations: reading a log must not import the vision or fusion stack
    from robotd.fusion.estimator import Estimate, VisionDecision
    from robotd.vision.pipeline import VisionMeasurement

TOPICS = ("encoder", "frame", "vision", "pose", "odom", "command", "event", "truth")
INTEGER_RANGE = (-2**63, 2**64)
"""Integers a body may hold: what msgpack, and so a log, can store (``[low, high)``)."""
FRAME_ENCODINGS = ("mono8", "png", "jpeg")


class RecordError(RobotdError, ValueError):
    """A record body that lacks a key or holds a wrong value; the message names topic and key."""


def field(body: dict, key: str, topic: str, kind: str = "number") -> Any:
    """Fetch and check one body entry.

    Parameters
    ----------
    body : dict
        A record body.
    key : str
        Entry name.
    topic : str
        Record topic, for the error message.
    kind : {"number", "integer", "string", "bytes", "bool"}
        What the entry must hold. Numbers must be finite (NaN and infinities are refused) and come
        back as float; integers must lie in :data:`INTEGER_RANGE` and come back as int.

    Raises
    ------
    RecordError
        If the key is missing or holds something else.
    """
    try:
        value = body[key]
    except KeyError:
        raise RecordError(f"{topic} record lacks key '{key}'") from None
    # exact type checks: bool is an int subclass but never a valid number here
    kind_type = type(value)
    if kind == "number":
        ok = kind_type is float or kind_type is int
    elif kind == "integer":
        ok = kind_type is int
    elif kind == "string":
        ok = kind_type is str
    elif kind == "bytes":
        ok = kind_type is bytes or kind_type is bytearray
    else:
        ok = kind_type is bool
    if not ok:
        raise RecordError(f"{topic} record key '{key}' must be a {kind}, got {value!r:.60}")
    if kind == "number" or kind == "integer":
        check_number(value, f"{topic} record key '{key}'")
    return float(value) if kind == "number" else value


def check_number(value: float | int, what: str) -> None:
    """:class:`RecordError` naming ``what`` unless ``value`` is a finite float or an integer in
    :data:`INTEGER_RANGE` (a number anything downstream can compute with)."""
    if isinstance(value, float):
        if not math.isfinite(value):
            raise RecordError(f"{what} must be a finite number, got {value!r}")
    elif not INTEGER_RANGE[0] <= value < INTEGER_RANGE[1]:
        shown = str(value) if value.bit_length() <= 100 else f"an integer of {value.bit_length()} bits"
        raise RecordError(f"{what} is out of range (at most 64 bits), got {shown}")


def _matrix(value: Any, shape: tuple[int, int], topic: str, key: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        array = None
    if array is None or array.shape != shape:
        raise RecordError(f"{topic} record key '{key}' must be a {shape[0]}x{shape[1]} matrix, "
                          f"got {value!r:.60}")
    if np.isnan(array).any():   # an infinite variance is meaningful (unknown), NaN is not
        raise RecordError(f"{topic} record key '{key}' holds NaN")
    return array


# --- encoder -------------------------------------------------------------------------------------

def encoder_body(left_ticks: int, right_ticks: int, mcu_seq: int = 0, mcu_time_us: int = 0) -> dict:
    """Body of an ``encoder`` record: cumulative wrapping uint32 tick counts and MCU stamps."""
    return {"left_ticks": int(left_ticks), "right_ticks": int(right_ticks),
            "mcu_seq": int(mcu_seq), "mcu_time_us": int(mcu_time_us)}


def parse_encoder(body: dict) -> tuple[int, int]:
    """(left_ticks, right_ticks) of an ``encoder`` body."""
    return field(body, "left_ticks", "encoder", "integer"), field(body, "right_ticks", "encoder", "integer")


# --- frame ---------------------------------------------------------------------------------------

def frame_body(image: np.ndarray, encoding: str = "mono8", jpeg_quality: int = 90,
               source_seq: int = 0) -> dict:
    """Body of a ``frame`` record.

    Parameters
    ----------
    image : ndarray, shape (height_px, width_px), uint8
        Grey image.
    encoding : {"mono8", "png", "jpeg"}
        ``mono8`` stores the rows as they are (row-major, no padding); ``png`` is lossless;
        ``jpeg`` is lossy (vision results then differ slightly from the raw image's).
    jpeg_quality : int
        JPEG quality, 1-100.
    source_seq : int
        The camera source's frame counter.
    """
    if image.dtype != np.uint8 or image.ndim != 2:
        raise ValueError(f"frame image must be a 2-D uint8 array, got {image.dtype} {image.shape}")
    if encoding not in FRAME_ENCODINGS:
        raise ValueError(f"frame encoding must be one of {FRAME_ENCODINGS}, got {encoding!r}")
    data = encode_grey(image, None if encoding == "mono8" else encoding, jpeg_quality)
    return {"width_px": int(image.shape[1]), "height_px": int(image.shape[0]), "encoding": encoding,
            "data": data, "source_seq": int(source_seq)}


def decode_frame(body: dict) -> np.ndarray:
    """The grey image of a ``frame`` body, shape (height_px, width_px), uint8.

    Raises
    ------
    RecordError
        If a key is missing, the encoding is unknown, or the data does not decode to the stated size.
    """
    width = field(body, "width_px", "frame", "integer")
    height = field(body, "height_px", "frame", "integer")
    encoding = field(body, "encoding", "frame", "string")
    data = field(body, "data", "frame", "bytes")
    if encoding == "mono8":
        image = decode_raw_grey(data, width, height)
        if image is None:
            raise RecordError(f"frame record holds {len(data)} bytes of mono8 data, "
                              f"expected {width}x{height} = {width * height}")
        return image
    if encoding not in FRAME_ENCODINGS:
        raise RecordError(f"frame record key 'encoding' is {encoding!r}; expected one of {FRAME_ENCODINGS}")
    try:
        return decode_compressed_grey(data, encoding, width, height)
    except ImageError as exc:
        raise RecordError(f"frame record's {encoding} data is undecodable: {exc}") from None


# --- vision --------------------------------------------------------------------------------------

def _list_or_none(value: np.ndarray | None) -> list | None:
    return None if value is None else np.asarray(value, dtype=np.float64).tolist()


def decision_body(decision: VisionDecision) -> dict:
    """The ``decision`` entry of a ``vision`` body: the Bayesian test's outcome."""
    return {"accepted": bool(decision.accepted), "probability": float(decision.probability),
            "reason": str(decision.reason), "innovation": _list_or_none(decision.innovation)}


def vision_body(measurement: VisionMeasurement, decision: VisionDecision | None,
                include_timings: bool = True) -> dict:
    """Body of a ``vision`` record: the measurement and, when it reached the filter, its decision.

    ``include_timings=False`` leaves ``timings_s`` empty: stage times are wall-clock durations, which
    a reproducible output (robotd-replay) must not contain.
    """
    return {
        "ok": bool(measurement.ok),
        "yaw_rad": float(measurement.yaw_rad),
        "pitch_rad": float(measurement.pitch_rad),
        "lateral_m": None if measurement.lateral_m is None else float(measurement.lateral_m),
        "cov": _list_or_none(measurement.cov),
        "vp_px": _list_or_none(measurement.vp_px),
        "corners": [str(name) for name in measurement.corners],
        "error": None if measurement.error is None else str(measurement.error),
        "n_lines": int(len(measurement.lines_px)),
        "timings_s": ({str(k): float(v) for k, v in measurement.timings_s.items()}
                      if include_timings else {}),
        "decision": None if decision is None else decision_body(decision),
    }


def parse_vision(body: dict) -> tuple[float, float | None, np.ndarray] | None:
    """(yaw_rad, lateral_m, cov 2x2) of a usable ``vision`` body, or None when it holds no fix.

    ``lateral_m`` is None for a yaw-only measurement (no lateral value, or an infinite lateral
    variance in ``cov``).
    """
    if not field(body, "ok", "vision", "bool") or body.get("cov") is None:
        return None
    yaw = field(body, "yaw_rad", "vision")
    cov = _matrix(body["cov"], (2, 2), "vision", "cov")
    if body.get("lateral_m") is None or not math.isfinite(cov[1, 1]):
        return yaw, None, cov
    return yaw, field(body, "lateral_m", "vision"), cov


# --- pose, odom, truth ---------------------------------------------------------------------------

def pose_body(estimate: Estimate) -> dict:
    """Body of a ``pose`` record: fused state [x, y, yaw, k_r, k_l, k_b] and its 6x6 covariance."""
    return state_pose_body(np.asarray(estimate.state, dtype=np.float64).tolist(),
                           np.asarray(estimate.cov, dtype=np.float64).tolist())


def state_pose_body(state: list[float], cov: list[list[float]]) -> dict:
    """Body of a ``pose`` record from plain floats: ``state`` [x, y, yaw, k_r, k_l, k_b], ``cov`` 6x6
    nested lists (the replay's batch path builds them for a whole run with one ``tolist``)."""
    x, y, yaw, k_r, k_l, k_b = state
    return {"x_m": x, "y_m": y, "yaw_rad": yaw, "k_r": k_r, "k_l": k_l, "k_b": k_b, "cov": cov}


def odom_body(estimate: Estimate) -> dict:
    """Body of an ``odom`` record: the odometry-only pose (nominal parameters)."""
    return planar_pose_body(*estimate.odom_pose)


def planar_pose_body(x_m: float, y_m: float, yaw_rad: float) -> dict:
    """Body of an ``odom`` or ``truth`` record."""
    return {"x_m": float(x_m), "y_m": float(y_m), "yaw_rad": float(yaw_rad)}


def parse_planar_pose(body: dict, topic: str) -> tuple[float, float, float]:
    """(x_m, y_m, yaw_rad) of a ``pose``, ``odom`` or ``truth`` body."""
    return field(body, "x_m", topic), field(body, "y_m", topic), field(body, "yaw_rad", topic)


def parse_pose(body: dict) -> tuple[np.ndarray, np.ndarray]:
    """(state (6,), cov (6, 6)) of a ``pose`` body."""
    keys = ("x_m", "y_m", "yaw_rad", "k_r", "k_l", "k_b")
    state = np.array([field(body, key, "pose") for key in keys])
    return state, _matrix(body.get("cov"), (6, 6), "pose", "cov")


# --- command, event ------------------------------------------------------------------------------

def command_body(left_mps: float, right_mps: float, cmd_seq: int = 0) -> dict:
    """Body of a ``command`` record: wheel surface speeds sent to the MCU, m/s."""
    return {"left_mps": float(left_mps), "right_mps": float(right_mps), "cmd_seq": int(cmd_seq)}


def event_body(kind: str, message: str, **fields: Any) -> dict:
    """Body of an ``event`` record: a machine-readable ``kind`` (e.g. ``"mcu_reconnected"``), a
    human-readable message, and any further plain-typed fields."""
    return {"kind": str(kind), "message": str(message), **fields}


def json_safe(value: Any) -> Any:
    """A body value as JSON can hold it: NaN/Inf become None, bytes a length note."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (bytes, bytearray)):
        return f"<{len(value)} bytes>"
    return value

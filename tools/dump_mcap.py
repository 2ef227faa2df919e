"""Convert a robotd log to MCAP with JSON-encoded, JSON-schema channels that Foxglove opens.

Each topic becomes channel ``/<topic>`` with the schema ``robotd.<topic>`` (the body's fields, plus
``t_sensor_s``); frames go to one channel per encoding, each with the one Foxglove schema that
fits it: ``/camera/image`` as ``foxglove.RawImage`` (mono8), ``/camera/image/png`` and
``/camera/image/jpeg`` as ``foxglove.CompressedImage`` (so a log whose frames change encoding
never puts a PNG on a RawImage channel); the fused, odometry-only and true poses also go to
``/pose/frame``, ``/odom/frame`` and ``/truth/frame`` as ``foxglove.PoseInFrame`` for the 3-D panel.
Message log time is the record's host time, publish time its sensor time (or host time), both in
nanoseconds. The ``mcap`` package is an optional extra (``pip install 'robotd[mcap]'``).

Every message conforms to its channel's schema: JSON has no NaN or infinity, so a value that is
not finite is ``null``, and the schemas say where that can happen (``cov`` of a yaw-only vision
measurement has an infinite lateral variance: ``null``). A record that cannot be converted so (a
frame whose data is not of its encoding or size, a body whose value has the wrong type) raises
:class:`~robotd.records.RecordError`, or is handed to ``on_bad`` and left out, and the export goes on.
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from robotd.drivers.camera.image_codec import ImageError, check_size, read_header
from robotd.logfile import LogReader, Record
from robotd.records import FRAME_ENCODINGS, RecordError, field, json_safe
from robotd.tools.dump_plot import MissingExtra

_TIME_SCHEMA = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                 "nsec": {"type": "integer", "minimum": 0}}}
_NUMBER = {"type": "number"}
_NULLABLE_NUMBER = {"type": ["number", "null"], "description": "null when not finite (JSON has no NaN or infinity)"}
_MATRIX = {"type": ["array", "null"], "items": {"type": "array", "items": _NULLABLE_NUMBER},
           "description": "rows of a covariance; an entry is null when infinite (no information)"}

# JSON schemas of the robotd topics (frames are exported through the Foxglove image schemas)
TOPIC_SCHEMAS: dict[str, dict] = {
    "encoder": {"left_ticks": {"type": "integer"}, "right_ticks": {"type": "integer"},
                "mcu_seq": {"type": "integer"}, "mcu_time_us": {"type": "integer"}},
    "vision": {"ok": {"type": "boolean"}, "yaw_rad": _NULLABLE_NUMBER, "pitch_rad": _NULLABLE_NUMBER,
               "lateral_m": _NULLABLE_NUMBER, "cov": _MATRIX,
               "vp_px": {"type": ["array", "null"], "items": _NUMBER},
               "corners": {"type": "array", "items": {"type": "string"}},
               "error": {"type": ["string", "null"]}, "n_lines": {"type": "integer"},
               "timings_s": {"type": "object", "additionalProperties": _NUMBER},
               "decision": {"type": ["object", "null"], "properties": {
                   "accepted": {"type": "boolean"}, "probability": _NULLABLE_NUMBER,
                   "reason": {"type": "string"},
                   "innovation": {"type": ["array", "null"], "items": _NULLABLE_NUMBER}}}},
    "pose": {"x_m": _NUMBER, "y_m": _NUMBER, "yaw_rad": _NUMBER, "k_r": _NUMBER, "k_l": _NUMBER,
             "k_b": _NUMBER, "cov": _MATRIX},
    "odom": {"x_m": _NUMBER, "y_m": _NUMBER, "yaw_rad": _NUMBER},
    "truth": {"x_m": _NUMBER, "y_m": _NUMBER, "yaw_rad": _NUMBER},
    "command": {"left_mps": _NUMBER, "right_mps": _NUMBER, "cmd_seq": {"type": "integer"}},
    "event": {"kind": {"type": "string"}, "message": {"type": "string"}},
}

RAW_IMAGE_SCHEMA = {
    "title": "foxglove.RawImage", "type": "object",
    "properties": {"timestamp": _TIME_SCHEMA, "frame_id": {"type": "string"},
                   "width": {"type": "integer"}, "height": {"type": "integer"},
                   "encoding": {"type": "string"}, "step": {"type": "integer"},
                   "data": {"type": "string", "contentEncoding": "base64"}}}
COMPRESSED_IMAGE_SCHEMA = {
    "title": "foxglove.CompressedImage", "type": "object",
    "properties": {"timestamp": _TIME_SCHEMA, "frame_id": {"type": "string"},
                   "data": {"type": "string", "contentEncoding": "base64"},
                   "format": {"type": "string"}}}
_VECTOR3 = {"type": "object", "properties": {k: _NUMBER for k in "xyz"}}
POSE_IN_FRAME_SCHEMA = {
    "title": "foxglove.PoseInFrame", "type": "object",
    "properties": {"timestamp": _TIME_SCHEMA, "frame_id": {"type": "string"},
                   "pose": {"type": "object", "properties": {
                       "position": _VECTOR3,
                       "orientation": {"type": "object", "properties": {k: _NUMBER for k in "xyzw"}}}}}}

CORRIDOR_FRAME_ID = "corridor"
CAMERA_FRAME_ID = "camera"
IMAGE_CHANNELS = {"mono8": "/camera/image", "png": "/camera/image/png", "jpeg": "/camera/image/jpeg"}
"""The MCAP channel of each frame encoding."""


def _topic_schema(topic: str) -> dict:
    properties = {"t_sensor_s": _NULLABLE_NUMBER, **TOPIC_SCHEMAS.get(topic, {})}
    return {"title": f"robotd.{topic}", "type": "object", "properties": properties,
            "additionalProperties": True}


def _nanoseconds(t_s: float) -> int:
    return max(0, round(t_s * 1e9))


def _stamp(t_s: float) -> dict:
    ns = _nanoseconds(t_s)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


class _Channels:
    """Registers schemas and channels on first use."""

    def __init__(self, writer) -> None:
        self._writer = writer
        self._ids: dict[str, int] = {}

    def get(self, topic: str, schema: dict) -> int:
        if topic not in self._ids:
            schema_id = self._writer.register_schema(schema["title"], "jsonschema",
                                                     json.dumps(schema).encode())
            self._ids[topic] = self._writer.register_channel(topic, "json", schema_id)
        return self._ids[topic]


def _image_message(record: Record) -> tuple[str, dict, dict]:
    """The Foxglove image message of a frame record, on the channel of its encoding.

    Raises
    ------
    RecordError
        A key is missing or mistyped, the encoding is not one of the log's, mono8 data of the
        wrong length, or compressed data whose header is not of its encoding and size.
    """
    body = record.body
    width = field(body, "width_px", "frame", "integer")
    height = field(body, "height_px", "frame", "integer")
    encoding = field(body, "encoding", "frame", "string")
    data = field(body, "data", "frame", "bytes")
    if encoding not in FRAME_ENCODINGS:
        raise RecordError(f"frame record key 'encoding' is {encoding!r:.40}; expected one of {FRAME_ENCODINGS}")
    try:
        check_size(width, height, "frame record size")
        if encoding == "mono8" and len(data) != width * height:
            raise ImageError(f"frame record holds {len(data)} bytes of mono8 data, expected {width * height}")
        header = read_header(data) if encoding != "mono8" else None
    except ImageError as exc:
        raise RecordError(str(exc)) from None
    if header is not None and (header.format.lower(), header.width_px, header.height_px) != (encoding, width, height):
        raise RecordError(f"frame record's {encoding} data is a {header.width_px}x{header.height_px} "
                          f"{header.format}, expected a {width}x{height} {encoding}")
    t = record.t_host_s if record.t_sensor_s is None else record.t_sensor_s
    message = {"timestamp": _stamp(t), "frame_id": CAMERA_FRAME_ID,
               "data": base64.b64encode(data).decode("ascii")}
    if encoding == "mono8":
        return IMAGE_CHANNELS[encoding], RAW_IMAGE_SCHEMA, {
            **message, "width": width, "height": height, "encoding": "mono8", "step": width}
    return IMAGE_CHANNELS[encoding], COMPRESSED_IMAGE_SCHEMA, {**message, "format": encoding}


def _pose_in_frame(record: Record) -> dict:
    x_m, y_m, yaw_rad = (field(record.body, key, record.topic) for key in ("x_m", "y_m", "yaw_rad"))
    t = record.t_host_s if record.t_sensor_s is None else record.t_sensor_s
    return {"timestamp": _stamp(t), "frame_id": CORRIDOR_FRAME_ID,
            "pose": {"position": {"x": x_m, "y": y_m, "z": 0.0},
                     "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw_rad), "w": math.cos(0.5 * yaw_rad)}}}


_JSON_TYPES: dict[str, tuple[type, ...]] = {"number": (int, float), "integer": (int,), "string": (str,),
                                           "boolean": (bool,), "array": (list,), "object": (dict,),
                                           "null": (type(None),)}


def schema_mismatch(value: Any, schema: dict, where: str) -> str | None:
    """Where and how ``value`` breaks ``schema``, or None (the ``type``, ``items``, ``properties``
    and ``additionalProperties`` keywords, all that :data:`TOPIC_SCHEMAS` uses)."""
    types = schema.get("type")
    if types is not None:
        names = [types] if isinstance(types, str) else types
        ok = any(isinstance(value, _JSON_TYPES[name]) and not (isinstance(value, bool) and name != "boolean")
                 for name in names)
        if not ok:
            return f"{where} is {json.dumps(value)[:40]}, expected {' or '.join(names)}"
    if isinstance(value, list) and "items" in schema:
        return next((m for i, item in enumerate(value)
                     if (m := schema_mismatch(item, schema["items"], f"{where}[{i}]"))), None)
    if isinstance(value, dict):
        properties = schema.get("properties", {})
        extra = schema.get("additionalProperties")
        for key, item in value.items():
            sub = properties.get(key, extra if isinstance(extra, dict) else None)
            if sub is not None and (mismatch := schema_mismatch(item, sub, f"{where}.{key}")):
                return mismatch
    return None


def _messages(record: Record) -> list[tuple[str, dict, dict]]:
    """(channel, schema, message) of each MCAP message of a record; RecordError if it cannot be."""
    if record.topic == "frame":
        return [_image_message(record)]
    schema = _topic_schema(record.topic)
    body = {"t_sensor_s": json_safe(record.t_sensor_s), **json_safe(record.body)}
    mismatch = schema_mismatch(body, schema, f"{record.topic} record")
    if mismatch is not None:
        raise RecordError(mismatch)
    messages = [(f"/{record.topic}", schema, body)]
    if record.topic in ("pose", "odom", "truth"):
        messages.append((f"/{record.topic}/frame", POSE_IN_FRAME_SCHEMA, _pose_in_frame(record)))
    return messages


def write_mcap(log: LogReader, output: Path, records: Iterable[Record] | None = None,
               on_bad: Callable[[Record, RecordError], None] | None = None) -> int:
    """Write the log's records to an MCAP file; returns the number of messages written.

    Parameters
    ----------
    log : LogReader
        The source; its header goes into an MCAP metadata record named ``robotd``.
    output : Path
        MCAP file to create.
    records : iterable of Record, optional
        The records to convert (default: all of ``log``), e.g. wrapped in a progress bar.
    on_bad : callable (Record, RecordError) -> None, optional
        Called with each record that cannot be converted (see the module docstring), which is
        then left out; without it, such a record raises.

    Raises
    ------
    MissingExtra
        If the ``mcap`` package is not installed.
    RecordError
        A record that cannot be converted, when there is no ``on_bad``.
    """
    try:
        from mcap.writer import CompressionType, Writer
    except ImportError:
        raise MissingExtra("MCAP export needs the mcap package: pip install 'robotd[mcap]'") from None
    try:
        import zstandard  # noqa: F401  (mcap compresses chunks with it when present)
        compression = CompressionType.ZSTD
    except ImportError:
        compression = CompressionType.NONE
    count = 0
    with open(output, "wb") as stream:
        writer = Writer(stream, compression=compression)
        writer.start(profile="", library="robotd-dump")
        header = log.header or {}
        writer.add_metadata("robotd", {
            "format": str(header.get("format", "unknown (damaged header)")),
            "schema_version": str(header.get("schema_version", "")),
            "software_version": str(header.get("software_version", "")),
            "config": json.dumps(json_safe(header.get("config", {})))})
        channels = _Channels(writer)
        for record in (log.records() if records is None else records):
            try:
                messages = _messages(record)
                encoded = [json.dumps(message, allow_nan=False).encode() for _, _, message in messages]
            except RecursionError:
                if on_bad is None:
                    raise RecordError(f"{record.topic} record body is nested too deeply") from None
                on_bad(record, RecordError(f"{record.topic} record body is nested too deeply"))
                continue
            except RecordError as exc:
                if on_bad is None:
                    raise
                on_bad(record, exc)
                continue
            log_ns = _nanoseconds(record.t_host_s)
            publish_ns = log_ns if record.t_sensor_s is None else _nanoseconds(record.t_sensor_s)
            for (topic, schema, _), data in zip(messages, encoded):
                writer.add_message(channels.get(topic, schema), log_time=log_ns, data=data,
                                   publish_time=publish_ns, sequence=record.seq & 0xFFFFFFFF)
                count += 1
        writer.finish()
    return count

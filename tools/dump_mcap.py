"""Convert a robotd log to MCAP with JSON-encoded, JSON-schema channels that Foxglove opens.

Each topic becomes channel ``/<topic>`` with the schema ``robotd.<topic>`` (the body's fields, plus
``t_sensor_s``); frames go to ``/camera/image`` as ``foxglove.RawImage`` (mono8) or
``foxglove.CompressedImage`` (png, jpeg), and the fused, odometry-only and true poses also go to
``/pose/frame``, ``/odom/frame`` and ``/truth/frame`` as ``foxglove.PoseInFrame`` for the 3-D panel.
Message log time is the record's host time, publish time its sensor time (or host time), both in
nanoseconds. The ``mcap`` package is an optional extra (``pip install 'robotd[mcap]'``).
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Iterable
from pathlib import Path

from robotd.logfile import LogReader, Record
from robotd.records import json_safe
from robotd.tools.dump_plot import MissingExtra

_TIME_SCHEMA = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                 "nsec": {"type": "integer", "minimum": 0}}}
_NUMBER = {"type": "number"}
_NULLABLE_NUMBER = {"type": ["number", "null"]}
_MATRIX = {"type": ["array", "null"], "items": {"type": "array", "items": _NUMBER}}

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
    body = record.body
    t = record.t_host_s if record.t_sensor_s is None else record.t_sensor_s
    data = base64.b64encode(body.get("data", b"")).decode("ascii")
    if body.get("encoding") == "mono8":
        width = int(body.get("width_px", 0))
        return "/camera/image", RAW_IMAGE_SCHEMA, {
            "timestamp": _stamp(t), "frame_id": CAMERA_FRAME_ID, "width": width,
            "height": int(body.get("height_px", 0)), "encoding": "mono8", "step": width, "data": data}
    return "/camera/image", COMPRESSED_IMAGE_SCHEMA, {
        "timestamp": _stamp(t), "frame_id": CAMERA_FRAME_ID, "data": data,
        "format": str(body.get("encoding"))}


def _pose_in_frame(record: Record) -> dict:
    body = record.body
    half_yaw = 0.5 * float(body.get("yaw_rad", 0.0))
    t = record.t_host_s if record.t_sensor_s is None else record.t_sensor_s
    return {"timestamp": _stamp(t), "frame_id": CORRIDOR_FRAME_ID,
            "pose": {"position": {"x": float(body.get("x_m", 0.0)), "y": float(body.get("y_m", 0.0)), "z": 0.0},
                     "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(half_yaw), "w": math.cos(half_yaw)}}}


def write_mcap(log: LogReader, output: Path, records: Iterable[Record] | None = None) -> int:
    """Write the log's records to an MCAP file; returns the number of messages written.

    Parameters
    ----------
    log : LogReader
        The source; its header goes into an MCAP metadata record named ``robotd``.
    output : Path
        MCAP file to create.
    records : iterable of Record, optional
        The records to convert (default: all of ``log``), e.g. wrapped in a progress bar.

    Raises
    ------
    MissingExtra
        If the ``mcap`` package is not installed.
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
            log_ns = _nanoseconds(record.t_host_s)
            publish_ns = log_ns if record.t_sensor_s is None else _nanoseconds(record.t_sensor_s)
            messages = []
            if record.topic == "frame":
                messages.append(_image_message(record))
            else:
                body = {"t_sensor_s": record.t_sensor_s, **json_safe(record.body)}
                messages.append((f"/{record.topic}", _topic_schema(record.topic), body))
                if record.topic in ("pose", "odom", "truth"):
                    messages.append((f"/{record.topic}/frame", POSE_IN_FRAME_SCHEMA, _pose_in_frame(record)))
            for topic, schema, message in messages:
                writer.add_message(channels.get(topic, schema), log_time=log_ns,
                                   data=json.dumps(message, allow_nan=False).encode(),
                                   publish_time=publish_ns, sequence=record.seq & 0xFFFFFFFF)
                count += 1
        writer.finish()
    return count

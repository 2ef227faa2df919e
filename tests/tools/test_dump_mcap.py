"""robotd-dump mcap: every exported message valid against its channel's schema and, for Foxglove's
own types, against Foxglove's schema; one channel per frame encoding; malformed records skipped.

The Foxglove schemas below are written from the field tables of Foxglove's message-schema
documentation (RawImage, CompressedImage, PoseInFrame): every field listed there is required,
with its type (``uint32`` -> integer >= 0, ``bytes`` -> base64 string, ``time`` -> sec / nsec),
and no other field; ``step`` must be at least ``width`` for ``mono8``.
"""

from __future__ import annotations

import base64
import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from robotd import records
from robotd.logfile import LogWriter

jsonschema = pytest.importorskip("jsonschema")
mcap_reader = pytest.importorskip("mcap.reader")

_TIME = {"type": "object", "required": ["sec", "nsec"], "additionalProperties": False,
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
_UINT32 = {"type": "integer", "minimum": 0, "maximum": 2**32 - 1}
_BYTES = {"type": "string", "contentEncoding": "base64"}
_XYZ = {"type": "object", "required": ["x", "y", "z"], "properties": {k: {"type": "number"} for k in "xyz"}}
FOXGLOVE = {
    "foxglove.RawImage": {
        "type": "object", "additionalProperties": False,
        "required": ["timestamp", "frame_id", "width", "height", "encoding", "step", "data"],
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "width": _UINT32, "height": _UINT32,
                       "encoding": {"type": "string"}, "step": _UINT32, "data": _BYTES}},
    "foxglove.CompressedImage": {
        "type": "object", "additionalProperties": False, "required": ["timestamp", "frame_id", "data", "format"],
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "data": _BYTES,
                       "format": {"enum": ["jpeg", "png", "webp", "avif"]}}},
    "foxglove.PoseInFrame": {
        "type": "object", "additionalProperties": False, "required": ["timestamp", "frame_id", "pose"],
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                       "pose": {"type": "object", "required": ["position", "orientation"], "properties": {
                           "position": _XYZ,
                           "orientation": {"type": "object", "required": ["x", "y", "z", "w"],
                                           "properties": {k: {"type": "number"} for k in "xyzw"}}}}}},
}


def _vision_body(lateral: bool) -> dict:
    """A vision body as the localiser writes it; yaw-only: no lateral value, infinite variance."""
    return {"ok": True, "yaw_rad": 0.05, "pitch_rad": 0.052, "lateral_m": 0.3 if lateral else None,
            "cov": [[1e-4, 0.0], [0.0, 4e-4 if lateral else math.inf]], "vp_px": [330.0, 230.0],
            "corners": ["floor_left"] if lateral else [], "error": None, "n_lines": 12,
            "timings_s": {"total": 0.003}, "decision": {"accepted": True, "probability": 0.97,
                                                      "reason": "", "innovation": [0.01, math.nan]}}


def write_log(path: Path) -> dict[str, int]:
    """A log with frames in all three encodings, vision, poses and three malformed records; returns
    the seq of each malformed record."""
    image = (np.arange(48 * 64) % 251).astype(np.uint8).reshape(48, 64)
    bad = {}
    with LogWriter(path, {"note": "test"}) as log:
        for i, encoding in enumerate(("mono8", "png", "jpeg", "png", "mono8")):
            log.write("frame", 1.0 + i, records.frame_body(image, encoding, source_seq=i), t_sensor_s=0.99 + i)
        log.write("vision", 1.5, _vision_body(lateral=False), t_sensor_s=1.4)
        log.write("vision", 2.5, _vision_body(lateral=True), t_sensor_s=2.4)
        for i in range(3):
            log.write("pose", 3.0 + i, {"x_m": 0.1 * i, "y_m": 0.0, "yaw_rad": 0.01 * i, "k_r": 1.0, "k_l": 1.0,
                                        "k_b": 1.0, "cov": np.eye(6).tolist()}, t_sensor_s=3.0 + i)
        bad["bgr8 frame"] = log.write("frame", 6.0, {**records.frame_body(image), "encoding": "bgr8"})
        ok, png = cv2.imencode(".png", image[:24, :32])
        bad["png of another size"] = log.write("frame", 6.1, {**records.frame_body(image, "png"),
                                                              "data": png.tobytes()})
        bad["pose with a string"] = log.write("pose", 6.2, {"x_m": "far", "y_m": 0.0, "yaw_rad": 0.0})
        log.write("odom", 7.0, {"x_m": 1.0, "y_m": 0.0, "yaw_rad": 0.0}, t_sensor_s=7.0)
    return bad


def run_dump(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "robotd.tools.dump_cli", *args], capture_output=True,
                          text=True, timeout=300)


def read_mcap(path: Path) -> list[tuple[str, str, dict, dict]]:
    """(channel topic, schema name, schema, message) of every message."""
    with open(path, "rb") as stream:
        reader = mcap_reader.make_reader(stream)
        return [(channel.topic, schema.name, json.loads(schema.data), json.loads(message.data))
                for schema, channel, message in reader.iter_messages()]


def test_mcap_messages_match_their_schemas_and_bad_records_are_skipped(tmp_path):
    log_path, out = tmp_path / "mixed.log", tmp_path / "mixed.mcap"
    bad = write_log(log_path)
    before = log_path.read_bytes()
    result = run_dump(str(log_path), "mcap", "-o", str(out))
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    for seq in bad.values():
        assert f"record seq {seq} at offset" in result.stderr
    assert "3 malformed records skipped" in result.stderr
    assert log_path.read_bytes() == before

    messages = read_mcap(out)
    by_channel: dict[str, set[str]] = {}
    for topic, schema_name, schema, message in messages:
        by_channel.setdefault(topic, set()).add(schema_name)
        jsonschema.validate(message, schema)                    # the schema the channel declares
        if schema_name.startswith("foxglove."):
            jsonschema.validate(message, FOXGLOVE[schema_name])  # Foxglove's own
    assert all(len(names) == 1 for names in by_channel.values()), by_channel
    assert by_channel["/camera/image"] == {"foxglove.RawImage"}
    assert by_channel["/camera/image/png"] == by_channel["/camera/image/jpeg"] == {"foxglove.CompressedImage"}
    formats = [(t, m.get("format", m.get("encoding"))) for t, _, _, m in messages if t.startswith("/camera")]
    assert formats == [("/camera/image", "mono8"), ("/camera/image/png", "png"), ("/camera/image/jpeg", "jpeg"),
                       ("/camera/image/png", "png"), ("/camera/image", "mono8")]
    raw = next(m for t, _, _, m in messages if t == "/camera/image")
    assert raw["step"] >= raw["width"] and len(base64.b64decode(raw["data"])) == raw["step"] * raw["height"]

    vision = [m for t, _, _, m in messages if t == "/vision"]
    assert vision[0]["cov"] == [[1e-4, 0.0], [0.0, None]], "yaw-only: infinite lateral variance is null"
    assert vision[1]["cov"] == [[1e-4, 0.0], [0.0, 4e-4]]
    assert len([t for t, *_ in messages if t == "/pose/frame"]) == 3
    assert [t for t, *_ in messages].count("/odom/frame") == 1, "records after the bad ones still come"


def test_the_exporter_refuses_what_its_schema_would_not_hold(tmp_path):
    """write_mcap itself, without on_bad: the first malformed record raises RecordError naming it."""
    from robotd.logfile import LogReader
    from robotd.tools.dump_mcap import schema_mismatch, write_mcap

    log_path = tmp_path / "mixed.log"
    write_log(log_path)
    with LogReader(log_path) as log, pytest.raises(records.RecordError, match="'encoding' is 'bgr8'"):
        write_mcap(log, tmp_path / "out.mcap")
    assert schema_mismatch({"x_m": "far"}, {"properties": {"x_m": {"type": "number"}}}, "pose record") == \
        'pose record.x_m is "far", expected number'
    assert schema_mismatch({"ok": 1}, {"properties": {"ok": {"type": "boolean"}}}, "v") == "v.ok is 1, expected boolean"
    assert schema_mismatch({"n": True}, {"properties": {"n": {"type": "integer"}}}, "v") == "v.n is true, expected integer"

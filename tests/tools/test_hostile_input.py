"""The offline tools against hostile input (issue 8, section 2), through the real commands.

Every case runs the tool as a user does (``python -m robotd.tools.NAME`` in a child process) and
checks: the documented exit status (robotd.tools.cli: 0 done, 1 an output could not be written, 2
cannot start), no traceback, a one-line message naming the file, key or record at fault, the inputs
byte-identical afterwards and nothing left behind (no temporary files), in bounded time (a generous
timeout: a hang fails the test instead of blocking the suite).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import msgpack
import numpy as np
import pytest
import yaml

from robotd.logfile import MAGIC, LogReader, LogWriter, encode_frame
from robotd.simchild import default_config
from robotd.simlog import SimSettings, write_run

TIMEOUT_S = 300     # generous: a loaded 2-core machine compiles numba kernels on a cold cache
SIZE = (80, 60)
HEADER = {"format": "robotd-log", "schema_version": 1, "software_version": "0", "config": {}}


def tool(module: str, *args: object, cwd: Path, stdin: str | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", f"robotd.tools.{module}", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=TIMEOUT_S, input=stdin)


def refused(result: subprocess.CompletedProcess, status: int, *words: str) -> str:
    """The one line of stderr, after checking the status, the words and that nothing else was said."""
    assert result.returncode == status, result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


def snapshot(directory: Path) -> dict[str, bytes | None]:
    """Every entry under ``directory`` (regular files with their bytes), to compare before/after."""
    return {str(p.relative_to(directory)): p.read_bytes() if p.is_file() and not p.is_symlink() else None
            for p in sorted(directory.rglob("*"))}


def crafted_log(path: Path, records: list, header: dict | None = None) -> Path:
    """A log written frame by frame, so that it can hold what LogWriter refuses (NaN times...)."""
    with open(path, "wb") as out:
        out.write(MAGIC + encode_frame(msgpack.packb(HEADER if header is None else header)))
        for record in records:
            out.write(encode_frame(msgpack.packb(record, use_bin_type=True)))
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """A 1 s simulated run as a robotd log (run.log) and as JSON Lines (run.jsonl, run_frames/), and
    its config (robot.yaml) and calibration (camera.yaml)."""
    root = tmp_path_factory.mktemp("runs")
    settings = SimSettings(duration_s=1.0, encoder_hz=50, fps=4, truth_hz=20, width_px=SIZE[0], height_px=SIZE[1],
                           frame_encoding="png")
    config = default_config(*SIZE)
    write_run(root / "run.log", settings, config)
    write_run(root / "run.jsonl", settings, config)
    (root / "robot.yaml").write_text(yaml.safe_dump(config))
    (root / "camera.yaml").write_text(yaml.safe_dump(config["camera"]["calibration"]))
    return root


@pytest.fixture
def work(runs, tmp_path) -> Path:
    """A fresh copy of the runs to attack."""
    shutil.copytree(runs, tmp_path, dirs_exist_ok=True)
    return tmp_path


# --- class 1: an output that is an input, or two outputs that are one file ---------------------------

@pytest.mark.parametrize("module,args,named", [
    ("replay_cli", ["run.log", "-o", "run.log"], "run.log"),
    ("replay_cli", ["run.log", "--csv", "run.log"], "run.log"),
    ("replay_cli", ["run.log", "--csv", "out.x", "-o", "out.x"], "out.x"),
    ("replay_cli", ["run.jsonl", "-o", "run.jsonl"], "run.jsonl"),
    ("replay_cli", ["run.log", "--config", "robot.yaml", "--csv", "robot.yaml"], "robot.yaml"),
    ("replay_cli", ["run.log", "-o", "run_frames/../run.log"], "run.log"),
    ("replay_cli", ["run.log", "-o", "hardlink.log"], "hardlink.log"),
    ("dump_cli", ["run.log", "export", "-o", "run.log"], "run.log"),
    ("dump_cli", ["run.log", "export", "-o", "hardlink.log"], "hardlink.log"),
    ("dump_cli", ["run.log", "mcap", "-o", "run.log"], "run.log"),
    ("dump_cli", ["run.log", "plot", "-o", "./run.log"], "run.log"),
    ("dump_cli", ["run.png", "plot"], "run.png"),                   # the default output is LOG.png
    ("vision_cli", ["run_frames/frame_000000.png", "--camera", "camera.yaml", "--overlay", "run_frames"],
     "frame_000000.png"),
    ("make_sim_log", ["new.log", "--config-out", "new.log", "--duration-s", "1"], "new.log"),
])
def test_an_output_that_is_an_input_is_refused(work, module, args, named):
    os.link(work / "run.log", work / "hardlink.log")
    shutil.copy(work / "run.log", work / "run.png")
    before = snapshot(work)
    line = refused(tool(module, *args, cwd=work), 2, named, "same file")
    assert "refusing to overwrite" in line
    assert snapshot(work) == before


@pytest.mark.parametrize("module,args", [
    ("replay_cli", ["run.log", "--csv", "run_frames"]),
    ("replay_cli", ["run.log", "-o", "."]),
    ("dump_cli", ["run.log", "export", "-o", "run_frames"]),
    ("dump_cli", ["run.log", "mcap", "-o", "."]),
])
def test_an_output_that_is_a_directory_is_refused(work, module, args):
    before = snapshot(work)
    refused(tool(module, *args, cwd=work), 2, "is a directory", "must be a file")
    assert snapshot(work) == before


def test_a_jsonl_frame_image_named_as_output_is_refused_and_nothing_is_written(work):
    """The frame files are only known while reading: the run stops there, the outputs are not made
    and an output file that existed before keeps its bytes."""
    (work / "old.csv").write_text("kept\n")
    before = snapshot(work)
    frame = "run_frames/frame_000001.png"
    line = refused(tool("replay_cli", "run.jsonl", "--csv", "old.csv", "-o", frame, cwd=work), 2, frame)
    assert "also an output" in line
    assert snapshot(work) == before


def test_an_output_that_is_the_calibration_the_config_names_is_refused(work):
    config = yaml.safe_load((work / "robot.yaml").read_text())
    config["camera"]["calibration"] = "camera.yaml"
    (work / "robot.yaml").write_text(yaml.safe_dump(config))
    before = snapshot(work)
    refused(tool("replay_cli", "run.log", "--config", "robot.yaml", "-o", "camera.yaml", cwd=work), 2,
            "camera.yaml", "camera calibration")
    assert snapshot(work) == before


def test_outputs_appear_only_complete(work):
    """A replay writes into hidden temporary files and renames them at the end: afterwards there are
    exactly the outputs, and a replay that fails midway leaves none of them (previous test)."""
    result = tool("replay_cli", "run.log", "--csv", "poses.csv", "-o", "out.log", cwd=work)
    assert result.returncode == 0, result.stderr
    names = {p.name for p in work.iterdir()}
    assert {"poses.csv", "out.log"} <= names and not [n for n in names if ".tmp" in n]
    with LogReader(work / "out.log") as log:
        assert sum(1 for _ in log) > 0 and log.damage == []
    assert (work / "poses.csv").read_text().startswith("t,x,y,yaw")


# --- class 6: write errors and closed pipes -----------------------------------------------------------

@pytest.mark.parametrize("module,args", [
    ("replay_cli", ["run.log", "-o", "/dev/full"]),
    ("replay_cli", ["run.log", "--csv", "/dev/full"]),
    ("dump_cli", ["run.log", "export", "-o", "/dev/full"]),
    ("dump_cli", ["run.log", "export", "--topics", "pose", "--format", "csv", "-o", "/dev/full"]),
    ("dump_cli", ["run.log", "mcap", "-o", "/dev/full"]),
    ("dump_cli", ["run.log", "plot", "-o", "/dev/full"]),
])
def test_a_full_disk_is_one_line_naming_the_file(work, module, args):
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full on this system")
    before = snapshot(work)
    refused(tool(module, *args, cwd=work), 1, "/dev/full", "cannot write", "No space left")
    assert snapshot(work) == before


def test_standard_output_on_a_full_disk_is_one_line(work):
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full on this system")
    with open("/dev/full", "w") as full:
        result = subprocess.run([sys.executable, "-m", "robotd.tools.dump_cli", "run.log", "export"], cwd=work,
                                stdout=full, stderr=subprocess.PIPE, text=True, timeout=TIMEOUT_S)
    refused(result, 1, "standard output", "No space left")


@pytest.mark.parametrize("module,args", [
    ("dump_cli", ["long.log", "export"]),
    ("vision_cli", ["--camera", "camera.yaml"] + [f"run_frames/frame_{i:06d}.png" for i in range(4)] * 5),
])
def test_a_closed_pipe_ends_the_tool_quietly(work, module, args):
    """``robotd-vision ... | head -1``: the reader went away; the tool stops with status 0 and no message
    (the export's output, megabytes, cannot all fit in the pipe before the reader closes it)."""
    with LogWriter(work / "long.log", {}, flush_each_record=False) as log:
        for i in range(30_000):
            log.write("encoder", 0.001 * i, {"left_ticks": i, "right_ticks": i}, 0.001 * i)
    process = subprocess.Popen([sys.executable, "-m", f"robotd.tools.{module}", *args], cwd=work,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert process.stdout.readline()
        process.stdout.close()              # as `head -1` does after its line
        _, err = process.communicate(timeout=TIMEOUT_S)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, err
    assert err.decode().strip() == ""


# --- class 7: non-finite and huge numbers ----------------------------------------------------------

BAD_JSONL_LINES = [
    ('{"topic": "encoder", "t": NaN, "left": 0, "right": 0}', "encoder key 't' must be a finite number"),
    ('{"topic": "encoder", "t": Infinity, "left": 0, "right": 0}', "encoder key 't' must be a finite number"),
    ('{"topic": "encoder", "t": -Infinity, "left": 0, "right": 0}', "encoder key 't' must be a finite number"),
    ('{"topic": "encoder", "t": 1e308, "left": 0, "right": 0}', "encoder key 't' must be a time within"),
    ('{"topic": "encoder", "t": 0.5, "left": 1180591620717411303424, "right": 0}',
     "encoder key 'left' is out of range"),
    ('{"topic": "encoder", "t": 0.5, "left": 0, "right": ' + "9" * 5000 + "}", "not valid JSON"),
    ('{"topic": "frame", "t": 0.5, "t_capture": NaN, "path": "run_frames/frame_000000.png"}',
     "frame key 't_capture' must be a finite number"),
    ('{"topic": "truth", "t": 0.5, "x": NaN, "y": 0, "yaw": 0}', "truth key 'x' must be a finite number"),
    ('{"topic": "truth", "t": 0.5, "x": 0, "y": 1e999, "yaw": 0}', "truth key 'y' must be a finite number"),
    ("[" * 100_000 + "]" * 100_000, "JSON nested too deeply"),
]


def test_non_finite_and_huge_numbers_are_bad_records_with_their_line(work):
    lines = (work / "run.jsonl").read_text().splitlines()
    good = len(lines) - 1                                   # every line but the header
    hostile = lines[:1] + [line for line, _ in BAD_JSONL_LINES] + lines[1:]
    (work / "hostile.jsonl").write_text("\n".join(hostile) + "\n")
    before = snapshot(work)
    result = tool("replay_cli", "hostile.jsonl", "-o", "out.log", "--csv", "out.csv", cwd=work)
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    for number, (_, message) in enumerate(BAD_JSONL_LINES, start=2):
        assert f"hostile.jsonl:{number}: {message}" in result.stderr
    assert f"{len(BAD_JSONL_LINES)} bad input records skipped" in result.stderr
    assert "nan" not in result.stderr.split("errors vs truth")[-1]
    after = snapshot(work)
    assert {k: v for k, v in after.items() if k in before} == before
    with LogReader(work / "out.log") as log:
        copied = [r for r in log if r.topic in ("encoder", "frame", "truth")]
        assert log.damage == []
    assert len(copied) == good
    assert all(math.isfinite(r.t_host_s) and (r.t_sensor_s is None or math.isfinite(r.t_sensor_s)) for r in copied)
    exported = tool("dump_cli", "out.log", "mcap", "-o", "out.mcap", cwd=work)
    assert exported.returncode == 0, exported.stderr


def test_non_finite_times_and_bodies_in_a_native_log_are_counted_not_copied(work):
    body = {"left_ticks": 0, "right_ticks": 0, "mcu_seq": 0, "mcu_time_us": 0}
    crafted_log(work / "bad.log", [
        ["encoder", 0, 0.00, 0.00, body],
        ["encoder", 1, float("nan"), 0.01, body],
        ["encoder", 2, 0.02, float("inf"), body],
        ["encoder", 3, 0.03, 1e308, body],
        ["truth", 4, 0.04, 0.04, {"x_m": float("nan"), "y_m": 0.0, "yaw_rad": 0.0}],
        ["encoder", 5, 0.05, 0.05, {**body, "left_ticks": 8}],
        ["truth", 6, 0.06, 0.06, {"x_m": 0.0, "y_m": 0.0, "yaw_rad": 0.0}],
    ])
    before = snapshot(work)
    result = tool("replay_cli", "bad.log", "--config", "robot.yaml", "-o", "out.log", cwd=work)
    assert result.returncode == 0, result.stderr
    assert "record seq 4 at offset" in result.stderr and "truth record key 'x_m' must be a finite number" in result.stderr
    assert "1 bad input records skipped; 1 damaged log ranges" in result.stderr
    with LogReader(work / "out.log") as log:
        seqs = [(r.topic, r.t_host_s) for r in log if r.topic in ("encoder", "truth")]
    assert seqs == [("encoder", 0.0), ("encoder", 0.05), ("truth", 0.06)]
    info = tool("dump_cli", "bad.log", "info", cwd=work)
    assert info.returncode == 0 and "time out of range" in info.stdout
    after = snapshot(work)
    assert {k: v for k, v in after.items() if k in before} == before


# --- class 9: logs that are not logs -------------------------------------------------------------

def not_a_log(kind: str, directory: Path) -> Path:
    """A file of the given kind that a tool is asked to read as a log."""
    path = directory / f"{kind}.log"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "devnull":
        return Path(os.devnull)
    elif kind == "fifo":
        os.mkfifo(path)                 # no writer: opening it for reading would block forever
    elif kind == "directory":
        path.mkdir()
    elif kind == "text":
        path.write_text("hello\n")
    elif kind == "config5":
        crafted_log(path, [], {**HEADER, "config": 5})
    elif kind == "version":
        crafted_log(path, [], {**HEADER, "software_version": [1]})
    return path


@pytest.mark.parametrize("kind,words", [
    ("empty", ["empty.log", "empty file"]),
    ("devnull", ["/dev/null", "not a regular file"]),
    ("fifo", ["fifo.log", "not a regular file"]),
    ("directory", ["directory.log", "directory"]),
    ("text", ["text.log", "not a robotd log"]),
    ("config5", ["config5.log", "'config' must be a map"]),
    ("version", ["version.log", "'software_version' must be a string"]),
])
@pytest.mark.parametrize("command", [["replay_cli"], ["dump_cli", "info"], ["dump_cli", "export"]])
def test_a_file_that_is_not_a_log_is_refused_without_hanging(work, kind, words, command):
    path = not_a_log(kind, work)
    before = snapshot(work)
    module, *rest = command
    args = [path, *rest] if module == "dump_cli" else [path, "--config", "robot.yaml"]
    refused(tool(module, *args, cwd=work), 2, *words)
    assert snapshot(work) == before


def test_an_empty_jsonl_file_is_refused(work):
    (work / "empty.jsonl").write_bytes(b"")
    refused(tool("replay_cli", "empty.jsonl", "--config", "robot.yaml", cwd=work), 2, "empty.jsonl", "empty file")


@pytest.fixture
def malformed(work) -> Path:
    """run.log with one frame, one pose and one truth record broken (valid msgpack, wrong body)."""
    with LogReader(work / "run.log") as log:
        records = [[r.topic, r.seq, r.t_host_s, r.t_sensor_s, r.body] for r in log]
    broken = {"frame": {"width_px": 80, "height_px": 60, "encoding": "png", "data": b"not a png"},
              "truth": {"x_m": "zero", "y_m": 0.0, "yaw_rad": 0.0},
              "pose": {"x_m": 0.0, "y_m": 0.0, "yaw_rad": 0.0, "k_r": 1, "k_l": 1, "k_b": 1, "cov": [[0.0]]}}
    records.append(["pose", len(records), 0.5, 0.5, broken["pose"]])
    for topic in ("frame", "truth"):
        index = next(i for i, r in enumerate(records) if r[0] == topic)
        records[index][4] = broken[topic]
    with LogReader(work / "run.log") as log:
        header = log.header
    return crafted_log(work / "malformed.log", records, header)


@pytest.mark.parametrize("args,output", [
    (["export", "--frames-dir", "frames", "-o", "out.jsonl"], "out.jsonl"),
    (["plot", "-o", "out.png"], "out.png"),
    (["mcap", "-o", "out.mcap"], "out.mcap"),
])
def test_one_malformed_record_is_skipped_and_counted_not_fatal(malformed, work, args, output):
    before = snapshot(work)
    result = tool("dump_cli", "malformed.log", *args, cwd=work)
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr and "malformed records skipped" in result.stderr
    assert "record seq" in result.stderr
    assert (work / output).stat().st_size > 0
    after = snapshot(work)
    assert {k: v for k, v in after.items() if k in before} == before
    assert not [name for name in after if ".tmp" in name]
    if output == "out.jsonl":
        frames = [json.loads(line) for line in (work / output).read_text().splitlines()]
        pngs = sorted((work / "frames").glob("*.png"))
        assert pngs and len(pngs) == sum(1 for f in frames if f["topic"] == "frame")


@pytest.mark.parametrize("args,words", [
    (["--topics", "enocder"], ["--topics", "'enocder'", "did you mean 'encoder'"]),
    (["--start-s", "nan"], ["--start-s", "finite"]),
    (["--end-s", "inf"], ["--end-s", "finite"]),
    (["--start-s", "2", "--end-s", "1"], ["--start-s 2 is after --end-s 1"]),
    (["--format", "csv", "--topics", "pose,odom"], ["exactly one topic"]),
    (["--topics", ",,"], ["--topics ',,' names no topic"]),
    (["--frames-dir", "run.log"], ["--frames-dir run.log", "not a directory"]),
])
def test_export_flags_that_would_export_nothing_are_usage_errors(work, args, words):
    refused(tool("dump_cli", "run.log", "export", *args, "-o", "out.jsonl", cwd=work), 2, *words)
    assert not (work / "out.jsonl").exists()


def test_a_custom_topic_in_the_log_is_exported(work):
    crafted_log(work / "custom.log", [["status", 0, 0.0, None, {"ok": True}]])
    result = tool("dump_cli", "custom.log", "export", "--topics", "status", cwd=work)
    assert result.returncode == 0 and json.loads(result.stdout)["topic"] == "status"


# --- class 10: flags outside the world they describe; messages that show their numbers ----------------

def test_a_prior_outside_the_corridor_is_refused(work):
    frame = "run_frames/frame_000000.png"
    refused(tool("vision_cli", frame, "--config", "robot.yaml", "--prior-yaw-deg", "0", "--prior-lateral-m", "1.5",
                 cwd=work), 2, "--prior-lateral-m 1.5", "2 m wide corridor")
    inside = tool("vision_cli", frame, "--config", "robot.yaml", "--prior-yaw-deg", "0", "--prior-lateral-m", "0.5",
                  cwd=work)
    assert inside.returncode == 0, inside.stderr


def test_the_replay_summary_shows_the_numbers_of_vision_errors(work):
    """Frames of the wrong size: the summary says which sizes, not 'image is #x# but ...'."""
    for png in (work / "run_frames").glob("*.png"):
        cv2.imwrite(str(png), np.full((SIZE[1] // 2, SIZE[0] // 2), 128, np.uint8))
    result = tool("replay_cli", "run.jsonl", cwd=work)
    assert result.returncode == 0, result.stderr
    vision_line = next(line for line in result.stderr.splitlines() if line.startswith("vision:"))
    assert f"image is {SIZE[0] // 2}x{SIZE[1] // 2} but" in vision_line and "#" not in vision_line

"""Decompression bombs and formats whose size is not checked, through the real tools as subprocesses.

A PNG whose header declares 60000 x 60000 pixels (OpenCV raises ``cv2.error``) and a complete,
valid 30000 x 30000 one (0.9 Gpx, under OpenCV's own limit: it would be decoded in full) must each
give ``ok: false`` naming the size, with no traceback, the other images still processed, and the
tool's peak memory far below what decoding would take.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from image_bombs import grey_png

REPO = Path(__file__).resolve().parents[2]
# robotd-vision imports OpenCV, numba and the vision kernels (~300 MB); a decoded 30000 x 30000
# grey image alone is 900 MB.
MAX_RSS_BYTES = 700 * 2**20


def test_the_bomb_helper_makes_real_pngs():
    image = cv2.imdecode(np.frombuffer(grey_png(300, 200), np.uint8), cv2.IMREAD_GRAYSCALE)
    assert image.shape == (200, 300) and not image.any()


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    root = tmp_path_factory.mktemp("bombs")
    (root / "claims_60000.png").write_bytes(grey_png(60000, 60000, rows=20))
    (root / "full_30000.png").write_bytes(grey_png(30000, 30000))
    cv2.imwrite(str(root / "blank.png"), np.full((48, 64), 90, np.uint8))
    cv2.imwrite(str(root / "scene.tiff"), np.full((48, 64), 90, np.uint8))
    return root


def run_measured(args: list[str], cwd: Path, stdin: str | None = None) -> tuple[int, str, str, int]:
    """(exit status, stdout, stderr, peak resident memory in bytes) of a tool run."""
    process = subprocess.Popen([sys.executable, "-m", *args], cwd=cwd, stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = process.communicate(stdin, timeout=300)
    # the child is reaped by communicate(); its rusage is the maximum over reaped children
    import resource
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
    return process.returncode, out, err, peak


def test_robotd_vision_refuses_bombs_and_goes_on(images, tmp_path):
    names = ["claims_60000.png", "full_30000.png", "blank.png", "scene.tiff"]
    config = write_config(tmp_path / "robot.yaml", 64, 48)
    status, out, err, peak = run_measured(["robotd.tools.vision_cli", *names, "--config", str(config)], images)
    assert status == 0, err
    assert "Traceback" not in err and "cv2.error" not in err
    rows = [json.loads(line) for line in out.splitlines()]
    assert [row["image"] for row in rows] == names
    claims, full, blank, tiff = rows
    assert not claims["ok"] and "PNG header says 60000x60000 px" in claims["error"]
    assert not full["ok"] and "PNG header says 30000x30000 px" in full["error"]
    assert not blank["ok"] and "blank image" in blank["error"], "the image after the bombs is processed"
    assert not tiff["ok"] and "TIFF images are not accepted" in tiff["error"]
    assert peak < MAX_RSS_BYTES, f"peak memory {peak / 2**20:.0f} MiB: was a bomb decoded?"


def write_config(path: Path, width_px: int, height_px: int) -> Path:
    """The example config with an inline pinhole calibration of the given size."""
    config = yaml.safe_load((REPO / "robotd.example.yaml").read_text())
    config["camera"].update(width_px=width_px, height_px=height_px, source="sim", calibration={
        "image_width": width_px, "image_height": height_px, "camera_name": "test",
        "camera_matrix": {"rows": 3, "cols": 3, "data": [0.8 * width_px, 0, (width_px - 1) / 2,
                                                         0, 0.8 * width_px, (height_px - 1) / 2, 0, 0, 1]},
        "distortion_model": "plumb_bob", "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.0] * 5}})
    path.write_text(yaml.safe_dump(config))
    return path


def test_robotd_replay_counts_a_bomb_frame_as_bad_input(images, tmp_path):
    run = tmp_path / "run.jsonl"
    lines = [{"topic": "encoder", "t": 0.00, "left": 0, "right": 0},
             {"topic": "frame", "t": 0.01, "t_capture": 0.005, "path": str(images / "full_30000.png")},
             {"topic": "frame", "t": 0.02, "t_capture": 0.015, "path": str(images / "claims_60000.png")},
             {"topic": "encoder", "t": 0.03, "left": 40, "right": 41},
             {"topic": "frame", "t": 0.04, "t_capture": 0.035, "path": str(images / "blank.png")},
             {"topic": "encoder", "t": 0.05, "left": 80, "right": 82}]
    run.write_text("".join(json.dumps(line) + "\n" for line in lines))
    before = run.read_bytes()
    config = write_config(tmp_path / "robot.yaml", 64, 48)
    status, out, err, peak = run_measured(["robotd.tools.replay_cli", str(run), "--config", str(config),
                                           "--csv", str(tmp_path / "out.csv")], tmp_path)
    assert status == 0, err
    assert "Traceback" not in err and "cv2.error" not in err
    assert f"{run}:2: cannot read frame image" in err and "30000x30000 px" in err
    assert f"{run}:3: cannot read frame image" in err and "60000x60000 px" in err
    assert "2 bad input records skipped" in err
    assert "1 frames" in err, "the frame after the bombs went through vision"
    assert len((tmp_path / "out.csv").read_text().splitlines()) == 1 + 3, "every encoder sample replayed"
    assert run.read_bytes() == before
    assert peak < MAX_RSS_BYTES, f"peak memory {peak / 2**20:.0f} MiB"
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".")], "no temporary file left behind"


def write_log_with_a_bomb_frame(path: Path) -> int:
    """A log: encoder samples, a good frame, a PNG frame record declaring (and holding the header
    of) 30000 x 30000, another good frame; returns the bomb record's seq."""
    from robotd import records
    from robotd.logfile import LogWriter

    image = np.full((48, 64), 90, np.uint8)
    with LogWriter(path, {"note": "bomb"}) as log:
        log.write("encoder", 0.0, records.encoder_body(0, 0), t_sensor_s=0.0)
        log.write("frame", 0.01, records.frame_body(image, "png"), t_sensor_s=0.005)
        bomb = log.write("frame", 0.02, {"width_px": 30000, "height_px": 30000, "encoding": "png",
                                         "data": grey_png(30000, 30000, rows=4), "source_seq": 1},
                         t_sensor_s=0.015)
        log.write("frame", 0.03, records.frame_body(image, "png"), t_sensor_s=0.025)
        log.write("encoder", 0.04, records.encoder_body(40, 41), t_sensor_s=0.04)
    return bomb


def test_robotd_dump_export_counts_a_bomb_frame_and_exports_the_rest(tmp_path):
    log_path = tmp_path / "bomb.log"
    bomb = write_log_with_a_bomb_frame(log_path)
    out, frames = tmp_path / "out.jsonl", tmp_path / "frames"
    status, _, err, peak = run_measured(["robotd.tools.dump_cli", str(log_path), "export", "--format", "jsonl",
                                         "--frames-dir", str(frames), "-o", str(out)], tmp_path)
    assert status == 0, err
    assert "Traceback" not in err and "cv2.error" not in err
    assert f"record seq {bomb} at offset" in err and "30000x30000 px" in err
    assert "1 malformed records skipped" in err
    exported = [json.loads(line) for line in out.read_text().splitlines()]
    assert [row["topic"] for row in exported] == ["encoder", "frame", "frame", "encoder"]
    assert len(list(frames.iterdir())) == 2
    assert peak < MAX_RSS_BYTES


def test_robotd_replay_counts_a_bomb_frame_record_of_a_log(tmp_path):
    log_path = tmp_path / "bomb.log"
    bomb = write_log_with_a_bomb_frame(log_path)
    config = write_config(tmp_path / "robot.yaml", 64, 48)
    status, _, err, peak = run_measured(["robotd.tools.replay_cli", str(log_path), "--config", str(config),
                                         "--csv", str(tmp_path / "out.csv")], tmp_path)
    assert status == 0, err
    assert "Traceback" not in err and "cv2.error" not in err
    assert f"{log_path}: record seq {bomb} at offset" in err and "30000x30000 px" in err
    assert "1 bad input records skipped" in err
    assert "2 frames" in err, "both good frames went through vision"
    assert peak < MAX_RSS_BYTES


def test_robotd_vision_does_not_wait_on_a_fifo_or_read_a_device(images, tmp_path):
    fifo = tmp_path / "camera.png"
    os.mkfifo(fifo)
    config = write_config(tmp_path / "robot.yaml", 64, 48)
    status, out, err, _ = run_measured(["robotd.tools.vision_cli", str(fifo), "/dev/zero", str(images / "blank.png"),
                                        "--config", str(config)], tmp_path)
    assert status == 0, err
    rows = [json.loads(line) for line in out.splitlines()]
    assert [row["error"] for row in rows[:2]] == ["cannot read image: not a regular file"] * 2
    assert "blank image" in rows[2]["error"]

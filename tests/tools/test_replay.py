"""robotd-replay: a simulated run (fused beats odometry), determinism, JSONL import and bad input."""

import csv
import json

import cv2
import numpy as np
import pytest
import yaml

from robotd.logfile import LogReader, copy_log
from robotd.simchild import default_config
from robotd.simlog import SimSettings, write_run
from robotd.tools import replay_cli
from robotd.truth import pose_errors

SIM = {"encoder_hz": 100, "fps": 2, "width_px": 320, "height_px": 240}


def sim_run(path, **settings):
    """A simulated run written to ``path`` (robotd.simlog, as make_sim_log writes it)."""
    chosen = SimSettings(**{**SIM, **settings})
    return write_run(path, chosen, default_config(chosen.width_px, chosen.height_px))


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    """20 s of the mission with the default wheel errors (+2 % / -2 % radii, +3 % wheel base)."""
    path = tmp_path_factory.mktemp("replay") / "sim.log"
    sim_run(path, duration_s=20)
    return path


@pytest.fixture(scope="module")
def replayed(sim_log):
    """One replay of the simulated run: (csv path, output log path, stderr summary)."""
    out_csv, out_log = sim_log.with_name("poses.csv"), sim_log.with_name("out.log")
    assert replay_cli.main([str(sim_log), "--csv", str(out_csv), "-o", str(out_log)]) == 0
    return out_csv, out_log


def read_csv(path):
    with open(path) as stream:
        rows = list(csv.DictReader(stream))
    return {key: np.array([float(row[key]) for row in rows]) for key in rows[0]}


def truth_of(log_path):
    with LogReader(log_path) as log:
        truth = [(r.t_sensor_s, r.body["x_m"], r.body["y_m"], r.body["yaw_rad"]) for r in log.records({"truth"})]
    truth = np.array(truth)
    return truth[:, 0], truth[:, 1:]


def test_fused_beats_odometry_against_truth(sim_log, replayed):
    out_csv, out_log = replayed
    columns = read_csv(out_csv)
    assert list(columns) == list(replay_cli.CSV_COLUMNS)
    t_truth, truth = truth_of(sim_log)
    fused = pose_errors(columns["t"], np.column_stack([columns["x"], columns["y"], columns["yaw"]]),
                        t_truth, truth).summary()
    odom = pose_errors(columns["t"], np.column_stack([columns["odom_x"], columns["odom_y"], columns["odom_yaw"]]),
                       t_truth, truth).summary()
    # the +-2 % wheel radii make odometry turn ~7 deg per metre; vision holds yaw and lateral
    assert odom["rms_yaw_deg"] > 10.0 and odom["rms_lateral_m"] > 0.3
    assert fused["rms_yaw_deg"] < odom["rms_yaw_deg"] / 5
    assert fused["rms_lateral_m"] < odom["rms_lateral_m"] / 5
    with LogReader(out_log) as log:
        decisions = [r.body["decision"] for r in log.records({"vision"}) if r.body["decision"]]
        assert log.header["source"] == "robotd-replay" and log.header["truth_params"]["k_b"] == 1.03
    assert sum(d["accepted"] for d in decisions) > len(decisions) / 2


def test_output_log_holds_inputs_and_results(sim_log, replayed):
    _, out_log = replayed
    with LogReader(sim_log) as log:
        inputs = [(r.topic, r.t_host_s, r.t_sensor_s, r.body) for r in log]
    with LogReader(out_log) as log:
        outputs = list(log)
    copied = [(r.topic, r.t_host_s, r.t_sensor_s, r.body) for r in outputs if r.topic not in ("vision", "pose", "odom")]
    assert copied == inputs
    counts = {topic: sum(r.topic == topic for r in outputs) for topic in ("encoder", "pose", "odom", "frame", "vision")}
    assert counts["pose"] == counts["odom"] == counts["encoder"]
    assert counts["vision"] == counts["frame"]
    assert all(r.body["timings_s"] == {} for r in outputs if r.topic == "vision")


def test_replay_is_deterministic(sim_log, replayed, tmp_path):
    first_csv, first_log = replayed
    again_csv, again_log = tmp_path / "again.csv", tmp_path / "again.log"
    assert replay_cli.main([str(sim_log), "--csv", str(again_csv), "-o", str(again_log)]) == 0
    assert again_csv.read_bytes() == first_csv.read_bytes()
    assert again_log.read_bytes() == first_log.read_bytes()


def test_logged_vision_results_replace_frames(replayed, tmp_path, capsys):
    """A log of vision results (no frames) replays through the estimator alone, to the same poses."""
    first_csv, first_log = replayed
    results = tmp_path / "results.log"
    copy_log(first_log, results, {"encoder", "vision", "truth"})
    out_csv = tmp_path / "results.csv"
    assert replay_cli.main([str(results), "--csv", str(out_csv)]) == 0
    assert out_csv.read_bytes() == first_csv.read_bytes()
    assert "0 frames" in capsys.readouterr().err


def test_jsonl_run_gives_the_same_estimates_as_the_native_log(tmp_path):
    native, jsonl = tmp_path / "short.log", tmp_path / "short.jsonl"
    for path in (native, jsonl):
        sim_run(path, duration_s=2, fps=4)
    assert (tmp_path / "short_frames").is_dir()
    csvs = []
    for path in (native, jsonl):
        out = tmp_path / (path.stem + path.suffix.replace(".", "_") + ".csv")
        assert replay_cli.main([str(path), "--csv", str(out)]) == 0
        csvs.append(out.read_bytes())
    assert csvs[0] == csvs[1]


def write_config(tmp_path):
    config = default_config(64, 48)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def test_jsonl_bad_input_is_reported_with_file_and_line(tmp_path, capsys):
    cv2.imwrite(str(tmp_path / "ok.png"), np.full((48, 64), 128, np.uint8))
    (tmp_path / "broken.png").write_bytes(b"not an image")
    lines = [
        {"topic": "encoder", "t": 0.00, "left": 0, "right": 0},
        {"topic": "encoder", "t": 0.01, "left": 40, "right": 41},
        "{this is not json",
        {"topic": "encoder", "t": 0.02, "right": 80},
        {"topic": "encoder", "t": 0.03, "left": 120.5, "right": 120},
        {"topic": "odometer", "t": 0.035},
        {"topic": "frame", "t": 0.04, "t_capture": 0.01, "path": "missing.png"},
        {"topic": "frame", "t": 0.04, "t_capture": 0.01, "path": "broken.png"},
        {"topic": "frame", "t": 0.04, "t_capture": 0.01, "path": "ok.png"},
        {"topic": "truth", "t": 0.04, "x": 0.0, "y": 0.0},
        {"topic": "encoder", "t": 0.04, "left": 160, "right": 161},
        {"topic": "header", "config": {}},
    ]
    run = tmp_path / "bad.jsonl"
    run.write_text("\n".join(line if isinstance(line, str) else json.dumps(line) for line in lines) + "\n")
    out_csv = tmp_path / "bad.csv"
    assert replay_cli.main([str(run), "--config", str(write_config(tmp_path)), "--csv", str(out_csv)]) == 0
    err = capsys.readouterr().err
    assert f"{run}:3: not valid JSON" in err
    assert f"{run}:4: encoder record lacks key 'left'" in err
    assert f"{run}:5: encoder key 'left' must be an integer, got 120.5" in err
    assert f"{run}:6: unknown topic 'odometer'" in err
    assert f"{run}:7: cannot read frame image" in err and "missing.png" in err
    assert f"{run}:8: cannot read frame image" in err and "broken.png" in err
    assert f"{run}:10: truth record lacks key 'yaw'" in err
    assert f"{run}:12: a header line is only allowed as the first line" in err
    assert "8 bad input records skipped" in err and "Traceback" not in err
    assert len(read_csv(out_csv)["t"]) == 3   # the three good encoder samples
    assert "1 frames" in err                  # the readable (blank) frame went through vision


def test_fatal_input_problems_exit_2_with_a_message(tmp_path, capsys):
    assert replay_cli.main([str(tmp_path / "absent.log")]) == 2
    assert "absent.log: cannot read input: No such file" in capsys.readouterr().err
    run = tmp_path / "noheader.jsonl"
    run.write_text(json.dumps({"topic": "encoder", "t": 0.0, "left": 0, "right": 0}) + "\n")
    assert replay_cli.main([str(run)]) == 2
    assert "no config in its header" in capsys.readouterr().err
    config = write_config(tmp_path)
    config.write_text(config.read_text().replace("wheel_base_m: 0.3", "wheel_base_m: -0.3"))
    assert replay_cli.main([str(run), "--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert "robot.yaml" in err and "robot.wheel_base_m" in err and len(err.splitlines()) == 1
    text = tmp_path / "text.log"
    text.write_text("hello\n")
    assert replay_cli.main([str(text)]) == 2
    assert "not a robotd log" in capsys.readouterr().err


def test_damaged_native_log_still_replays(sim_log, tmp_path, capsys):
    data = bytearray(sim_log.read_bytes())
    data[len(data) // 2] ^= 0xFF
    cut = tmp_path / "damaged.log"
    cut.write_bytes(bytes(data[:len(data) - 100]))
    out_csv = tmp_path / "damaged.csv"
    assert replay_cli.main([str(cut), "--csv", str(out_csv), "--logged-vision"]) == 0
    err = capsys.readouterr().err
    assert "2 damaged log ranges" in err
    assert len(read_csv(out_csv)["t"]) > 1000


def test_simulated_frames_follow_the_encoder_samples_of_their_latency(sim_log):
    with LogReader(sim_log) as log:
        stream = [(r.topic, r.t_host_s, r.t_sensor_s) for r in log.records({"encoder", "frame"})]
    frames = [i for i, (topic, _, _) in enumerate(stream) if topic == "frame"]
    assert len(frames) == 40   # 2 fps for 20 s: 0.0 .. 19.5 s (the one exposed at 20.0 s is in processing)
    for i in frames:
        _, t_received, t_capture = stream[i]
        assert t_received - t_capture == pytest.approx(0.06)
        assert stream[i - 1][1] <= t_received < stream[i + 1][1]


def test_simulation_is_deterministic_per_seed(tmp_path):
    outputs = []
    for name, seed in (("a.log", 3), ("b.log", 3), ("c.log", 4)):
        path = tmp_path / name
        sim_run(path, duration_s=1, width_px=96, height_px=72, slip_std=0.01, seed=seed)
        outputs.append(path.read_bytes())
    assert outputs[0] == outputs[1] and outputs[0] != outputs[2]

"""robotd-sim with hostile flags and faults, as a real subprocess: one-line errors, exit statuses,
no temporary directory or pty symlink left behind, a truth thread that survives a refused fault."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from polling import wait_until

from robotd.drivers.sim.simulator import Simulator, SimulatorConfig
from robotd.drivers.sim.truth import TruthSubscriber

REPO = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 120.0    # the renderer may compile on a cold cache


def sim(tmp_path: Path, *args: str, stdin=subprocess.DEVNULL) -> subprocess.Popen:
    """robotd-sim with its own TMPDIR, so that what it leaves behind can be seen."""
    temp = tmp_path / "tmp"
    temp.mkdir(exist_ok=True)
    return subprocess.Popen([sys.executable, "-m", "robotd.tools.sim_cli", "--camera-endpoint", "tcp://127.0.0.1:*",
                             *args], env={**os.environ, "TMPDIR": str(temp)}, stdin=stdin,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)


def refused(tmp_path: Path, *args: str) -> str:
    """Run a start-up that must fail; returns its one-line error after checking nothing is left."""
    process = sim(tmp_path, *args)
    out, err = process.communicate(timeout=START_TIMEOUT_S)
    assert process.returncode == 2, (out, err)
    assert "Traceback" not in err and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("robotd-sim: "), err
    assert list((tmp_path / "tmp").iterdir()) == [], "a temporary directory was left behind"
    return lines[0]


@pytest.mark.parametrize("args, message", [
    (["--drift-ppm", "nan"], "--drift-ppm: must be a finite number"),
    (["--width-px", "-640"], "--width-px must be from 16 to 8192, got -640"),
    (["--width-px", "0"], "--width-px must be from 16 to 8192, got 0"),
    (["--fps", "0"], "--fps must be from 0.1 to 240, got 0.0"),
    (["--rate", "inf"], "--rate: must be a finite number"),
    (["--rate", "0"], "--rate must be from 1 to 1000"),
    (["--latency-ms", "-5"], "--latency-ms must be from 0"),
    (["--jpeg-quality", "0"], "--jpeg-quality must be from 1 to 100"),
    (["--supersample", "100"], "--supersample must be from 1 to 4"),
    (["--left-radius-scale", "0"], "--left-radius-scale must be from 0.5 to 2"),
    (["--slip-std", "nan"], "--slip-std: must be a finite number"),
    (["--seed", "-1"], "--seed must be from 0"),
    (["--fault", "clock-jump:1e308@1"], "fault 'clock-jump:1e308@1': argument must be a finite number"),
    (["--fault", "unplug:1e308"], "fault 'unplug:1e308'"),
    (["--fault", "protocol-version:300.0"], "each 0-255"),
    (["--no-camera", "--fault", "drop:3@1"], "fault 'drop:3@1': the simulator runs without a camera"),
    (["--mcu-link", "/nonexistent-dir/mcu"], "--mcu-link /nonexistent-dir/mcu: directory /nonexistent-dir does not exist"),
    # ZeroMQ itself would bind port 99999 as 34463
    (["--no-camera", "--camera-endpoint", "tcp://127.0.0.1:99999"], "--camera-endpoint tcp://127.0.0.1:99999: must be"),
    (["--camera-endpoint", "bogus"], "--camera-endpoint bogus: must be tcp://HOST:PORT or ipc://PATH"),
    (["--camera-endpoint", "ipc://"], "--camera-endpoint ipc://: names no path"),
    # each within its range, together more than the renderer is given
    (["--width-px", "8192", "--height-px", "6144"], "50.3 M sub-pixels to render, more than the 8.4 M"),
    (["--width-px", "1920", "--height-px", "1080", "--supersample", "4"], "33.2 M sub-pixels"),
])
def test_bad_flags_are_refused_before_anything_is_created(tmp_path, args, message):
    assert message in refused(tmp_path, *args)


def test_an_existing_file_is_not_replaced_by_the_mcu_link(tmp_path):
    precious = tmp_path / "notes.txt"
    precious.write_text("keep me")
    assert "exists and is not a symlink" in refused(tmp_path, "--no-camera", "--mcu-link", str(precious))
    assert precious.read_text() == "keep me"


def write_config(path: Path) -> Path:
    config = yaml.safe_load((REPO / "robotd.example.yaml").read_text())
    config["camera"].update(width_px=320, height_px=240, source="sim", calibration={
        "image_width": 320, "image_height": 240, "camera_name": "test",
        "camera_matrix": {"rows": 3, "cols": 3, "data": [250.0, 0, 159.5, 0, 250.0, 119.5, 0, 0, 1]},
        "distortion_model": "plumb_bob", "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.0] * 5}})
    path.write_text(yaml.safe_dump(config))
    return path


@pytest.mark.parametrize("args, message", [
    (["--width-px", "800"], "800x240 does not have the aspect ratio of the calibration (320x240)"),
    (["--width-px", "640", "--height-px", "360"], "640x360 does not have the aspect ratio"),
    (["--width-px", "0", "--height-px", "0"], "--width-px must be from 16"),
])
def test_flags_that_change_the_calibrations_aspect_ratio_are_refused_as_the_config_refuses_them(
        tmp_path, args, message):
    line = refused(tmp_path, "--config", str(write_config(tmp_path / "robot.yaml")), *args)
    assert message in line
    if "aspect" in line:
        assert "robot.yaml with --width-px" in line and "camera.width_px" in line


def test_a_start_up_that_fails_after_the_pty_is_made_removes_it(tmp_path):
    """The camera endpoint is taken: the simulator has made its directory and pty link by then."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        process = sim(tmp_path, "--no-camera", "--camera-endpoint", f"tcp://127.0.0.1:{port}")
        out, err = process.communicate(timeout=START_TIMEOUT_S)
    assert process.returncode == 1, err
    assert f"cannot bind the camera endpoint tcp://127.0.0.1:{port}" in err and "Traceback" not in err
    assert list((tmp_path / "tmp").iterdir()) == []


def read_ready(process: subprocess.Popen) -> dict[str, str]:
    info = {}
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        line = process.stdout.readline().strip()
        if line == "ready" or not line:
            break
        key, _, value = line.partition(": ")
        info[key] = value
    assert "mcu.url" in info, process.stderr.read() if process.poll() is not None else info
    return info


@contextlib.contextmanager
def running(process: subprocess.Popen):
    """The simulator process, killed on the way out if a failed assertion left it running."""
    try:
        yield process
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def terminate(process: subprocess.Popen) -> str:
    """SIGTERM, as systemd or a shell stops it; the standard error of the exited process."""
    process.send_signal(signal.SIGTERM)
    return process.communicate(timeout=60)[1]


def receive_truth(endpoint: str, count: int) -> list:
    """The next ``count`` truth samples published on ``endpoint`` (None for one that did not come in 30 s)."""
    truth = TruthSubscriber(endpoint)
    try:
        return [truth.receive(30.0) for _ in range(count)]
    finally:
        truth.close()


def test_a_refused_fault_while_running_leaves_truth_and_later_faults_going(tmp_path):
    with running(sim(tmp_path, "--no-camera", "--fault", "clock-jump:100@0.5", stdin=subprocess.PIPE)) as process:
        info = read_ready(process)
        link, pty = Path(info["mcu.url"]), info["mcu.pty"]
        assert link.is_symlink() and os.readlink(link) == pty
        process.stdin.write("clock-jump:1e308\n")
        process.stdin.flush()
        process.stdin.write("garbage:10\n")
        process.stdin.flush()
        assert process.stdout.readline().strip() == "fault: garbage:10", "the fault after the refused one ran"
        first, *later = receive_truth(info["truth"], 6)
        assert first is not None and all(s is not None and s.t_s > first.t_s for s in later), \
            "the truth thread still publishes"
        err = terminate(process)
    assert process.returncode == 0, err
    assert "fault 'clock-jump:1e308': argument must be a finite number" in err and "Traceback" not in err
    assert not link.exists() and not link.is_symlink() and not link.parent.exists(), "link and directory removed"
    assert list((tmp_path / "tmp").iterdir()) == []


class _BrokenFaults(Simulator):
    """A simulator whose MCU cannot carry out a garbage fault, and whose truth fails when told."""

    fail_truth = False

    def apply(self, fault):
        if fault.kind == "garbage":
            raise OSError(5, "Input/output error")
        super().apply(fault)

    def truth(self):
        if self.fail_truth:
            raise RuntimeError("plant state lost")
        return super().truth()


def test_a_fault_that_fails_is_reported_and_a_dead_thread_is_not_quiet(caplog):
    from robotd.drivers.sim.faults import parse_fault

    config = SimulatorConfig(camera_enabled=False, camera_endpoint="tcp://127.0.0.1:*")
    with _BrokenFaults(config) as simulator:
        simulator.schedule([parse_fault("garbage:5@0"), parse_fault("clock-jump:0.5@0")])
        assert wait_until(lambda: simulator.faults_applied == ["clock-jump:0.5@0"])
        assert "fault garbage:5@0 failed: OSError" in caplog.text
        assert simulator.failure is None
        simulator.fail_truth = True
        assert wait_until(lambda: simulator.failure is not None)
        assert "RuntimeError: plant state lost" in simulator.failure


# --- where the robot starts, and what it is really like -------------------------------------------------
def walled_config(tmp_path: Path, **initial_pose) -> Path:
    """The example config with end walls at x = -1 and 8 m, a 0.4 m wide robot in a 2 m corridor."""
    path = write_config(tmp_path / "robot.yaml")
    config = yaml.safe_load(path.read_text())
    config["robot"]["width_m"] = 0.4
    config["corridor"].update(width_m=2.0, start_x_m=-1.0, end_x_m=8.0)
    config["initial_pose"].update(initial_pose)
    path.write_text(yaml.safe_dump(config))
    return path


def test_start_pose_places_the_robot_and_truth_params_come_before_ready(tmp_path):
    config = walled_config(tmp_path)
    with running(sim(tmp_path, "--no-camera", "--config", str(config), "--start-pose", "6.5,-0.3,90",
                     "--right-radius-scale", "0.97", "--left-radius-scale", "1.01",
                     "--wheel-base-scale", "1.04")) as process:
        info = read_ready(process)       # every line before 'ready'
        (first,) = receive_truth(info["truth"], 1)
        err = terminate(process)
    assert process.returncode == 0, err
    assert json.loads(info["truth_params"]) == {"k_r": 0.97, "k_l": 1.01, "k_b": 1.04}
    assert list(info) == ["mcu.url", "mcu.pty", "truth", "truth_params"]   # the old lines kept
    assert first is not None and first.collisions == 0
    assert (first.x_m, first.y_m, first.yaw_rad) == pytest.approx((6.5, -0.3, math.pi / 2), abs=1e-3)


@pytest.mark.parametrize("args, message", [
    (["--start-pose", "0,0.9,0"], "--start-pose: start pose 0,0.9,0 (x_m,y_m,yaw_deg) is outside the corridor: "
     "the robot's footprint (a disc of radius 0.2 m) would cross the left wall at y = 1 m: y_m must be <= 0.8"),
    (["--start-pose", "7.9,0,180"], "cross the end wall at x = 8 m: x_m must be <= 7.8, got 7.9"),
    (["--start-pose=-0.9,0,0"], "cross the start wall at x = -1 m: x_m must be >= -0.8, got -0.9"),
    (["--start-pose", "1,2"], "argument --start-pose: expected X_M,Y_M,YAW_DEG (three numbers), got '1,2'"),
    (["--start-pose", "1,nan,0"], "argument --start-pose: Y_M of '1,nan,0': must be a finite number"),
    (["--start-pose", "1,0,deg"], "argument --start-pose: YAW_DEG of '1,0,deg': invalid number: 'deg'"),
])
def test_a_start_pose_outside_the_corridor_or_malformed_is_one_clear_error(tmp_path, args, message):
    assert message in refused(tmp_path, "--no-camera", "--config", str(walled_config(tmp_path)), *args)


def test_a_config_start_through_a_wall_names_the_config(tmp_path):
    config = walled_config(tmp_path, y_m=-0.85)      # inside the corridor, but the robot is 0.4 m wide
    line = refused(tmp_path, "--no-camera", "--config", str(config))
    assert f"initial_pose of {config}: start pose 0,-0.85,0" in line and "right wall at y = -1 m" in line


def test_the_simulated_world_ends_at_the_configs_end_walls_and_is_open_without_them(tmp_path):
    from robotd.drivers.sim.plant import Walls
    from robotd.drivers.sim.simulator import default_camera_model
    from robotd.tools.sim_cli import build_config, build_parser

    config = build_config(build_parser().parse_args(["--config", str(walled_config(tmp_path))]))
    assert config.x_range_m == (-1.0, 8.0) and config.footprint_radius_m == 0.2
    assert config.walls() == Walls(1.0, -1.0, 8.0, 0.2)
    small = default_camera_model(64, 48)
    for x_range_m, extent_m in (((-1.0, 8.0), (-1.0, 8.0)), (None, (-5.0, 55.0))):
        sim = Simulator(SimulatorConfig(camera_model=small, x_range_m=x_range_m, camera_endpoint="tcp://127.0.0.1:*"))
        try:
            assert sim.camera is not None
            world = sim.camera.renderer.world
            assert (world.x_min_m, world.x_max_m) == extent_m
            assert (sim.plant.walls.x_min_m, sim.plant.walls.x_max_m) == extent_m
        finally:
            sim.close()

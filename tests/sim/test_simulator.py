"""The simulated camera and the composed simulator, in-process, on real sockets and a real pty."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import replace

import numpy as np
import pytest
from polling import wait_until

from robotd.drivers.camera.capture import CameraState, CaptureSettings
from robotd.drivers.camera.source import open_camera
from robotd.drivers.mcu.link import LinkConfig, LinkState, McuLink
from robotd.drivers.sim.camera import OUTLIER_YAW_RAD, SimCamera, SimCameraParams
from robotd.drivers.sim.faults import Fault, FaultSpecError, parse_fault
from robotd.drivers.sim.render import CorridorRenderer
from robotd.drivers.sim.simulator import (
    PoseHistory,
    Simulator,
    SimulatorConfig,
    StartOutsideCorridor,
    default_camera_model,
)
from robotd.drivers.sim.truth import TruthSubscriber
from robotd.drivers.sim.world import CorridorWorld
from robotd.vision.geometry import CameraMount, Corridor

WAIT_S = 15.0   # generous: two cores shared by seven engineers' tests
SMALL = default_camera_model(160, 120)
MOUNT = CameraMount(height_m=0.3, pitch_rad=math.radians(3.0))


@pytest.fixture(scope="module")
def renderer():
    return CorridorRenderer(CorridorWorld.generate(Corridor(2.0, 2.6), 30.0, seed=3), SMALL)


# --- fault specs ------------------------------------------------------------------------------------
def test_fault_specs_parse_with_defaults_and_times():
    assert parse_fault("drop:10@5") == Fault("drop", 10, 5.0)
    assert parse_fault("unplug") == Fault("unplug", 1.0, None)
    assert parse_fault("clock-jump:-0.5") == Fault("clock-jump", -0.5, None)
    assert parse_fault("mcu-reset:brownout@2.5") == Fault("mcu-reset", "brownout", 2.5)
    assert parse_fault("protocol-version:2.1") == Fault("protocol-version", "2.1", None)
    assert str(parse_fault("no-frames:2@3")) == "no-frames:2.0@3"
    assert parse_fault("vision-outliers") == Fault("vision-outliers", 2.0, None)
    assert parse_fault("vision-outliers:0.5@7") == Fault("vision-outliers", 0.5, 7.0)


@pytest.mark.parametrize("spec, message", [
    ("explode", "unknown kind 'explode'"),
    ("drop:many", "'many' is not an integer"),
    ("drop:0", "from 1 to 1e"),
    ("bad-crc:3", "takes no argument"),
    ("mcu-reset:meteor", "reset cause must be one of"),
    ("freeze:1@soon", "'soon' is not a number"),
    ("unplug:1@-2", "time must be 0 .. 1e"),
    ("protocol-version:two", "must be MAJOR.MINOR"),
    # numbers the simulator cannot carry out: refused when parsed, not when their time comes
    ("clock-jump:1e308@1", "from -2147.48 to 2147.48, got 1e[+]308"),
    ("clock-jump:nan", "finite"),
    ("unplug:1e308", "from 0.001 to 3600"),
    ("garbage:100000000000", "from 1 to 65536"),
    ("freeze:inf", "finite"),
    ("protocol-version:999.0", "each 0-255"),
    ("drop:5@1e300", "time must be 0 .. 1e"),
    ("vision-outliers:nan", "finite"),
    ("vision-outliers:inf", "finite"),
    ("vision-outliers:0", "from 0.001 to 3600"),
    ("vision-outliers:-1", "from 0.001 to 3600"),
    ("vision-outliers:3601", "from 0.001 to 3600"),
    ("vision-outliers:long", "'long' is not a number"),
])
def test_bad_fault_specs_say_why(spec, message):
    with pytest.raises(FaultSpecError, match=message) as info:
        parse_fault(spec)
    assert repr(spec) in str(info.value)


# --- pose history -----------------------------------------------------------------------------------
def test_pose_history_interpolates_and_takes_the_short_way_round():
    history = PoseHistory()
    with pytest.raises(LookupError):
        history.at(0.0)
    history.append(1.0, (0.0, 0.0, math.pi - 0.1))
    history.append(2.0, (1.0, -2.0, -math.pi + 0.1))
    x, y, yaw = history.at(1.25)
    assert (x, y) == pytest.approx((0.25, -0.5))
    assert yaw == pytest.approx(math.pi - 0.05)
    assert history.at(0.5) == (0.0, 0.0, math.pi - 0.1)      # clamped before the first
    assert history.at(9.0) == (1.0, -2.0, -math.pi + 0.1)    # and after the last


def test_pose_history_wait_for_returns_when_the_plant_steps_past():
    history = PoseHistory()
    history.append(1.0, (0.0, 0.0, 0.0))
    assert history.wait_for(1.0, 0.0) and not history.wait_for(1.5, 0.01)
    timer = threading.Timer(0.05, history.append, args=(2.0, (1.0, 0.0, 0.0)))
    timer.start()
    assert history.wait_for(1.5, WAIT_S)
    timer.join()
    assert history.at(1.5) == pytest.approx((0.5, 0.0, 0.0))


# --- the simulated camera ---------------------------------------------------------------------------
class Collector:
    def __init__(self):
        self.frames = []
        self.received_s = []
        self.lock = threading.Lock()

    def __call__(self, seq, t_capture_s, image):
        with self.lock:
            self.frames.append((seq, t_capture_s, image))
            self.received_s.append(time.monotonic())

    def count(self):
        with self.lock:
            return len(self.frames)


def driving(t0_s: float):
    """A robot driving forward at 0.5 m/s while turning slowly; a pure function of time."""
    return lambda t_s: (0.5 * (t_s - t0_s), 0.1, 0.05 * (t_s - t0_s))


def test_sim_camera_renders_the_true_pose_at_the_exposure_time(renderer):
    collector = Collector()
    pose_at = driving(time.monotonic())
    params = SimCameraParams(fps=20.0, latency_s=0.02, exposure_s=0.0, noise_std=0.0)
    camera = SimCamera(renderer, MOUNT, pose_at, collector, params)
    with_start = camera.start()
    assert wait_until(lambda: collector.count() >= 4)
    with_start.stop()
    seqs = [f[0] for f in collector.frames]
    stamps = np.array([f[1] for f in collector.frames])
    assert seqs[:4] == [1, 2, 3, 4] or camera.counters["overruns"] > 0
    # exposures on the 20 Hz grid (whole periods apart even when frames were skipped)
    periods = np.diff(stamps) * params.fps
    np.testing.assert_allclose(periods, np.round(periods), atol=1e-6)
    # each delivered at least the latency after its exposure
    assert all(rx - t >= params.latency_s for rx, t in zip(collector.received_s, stamps))
    # and the image is exactly what the renderer shows at the true pose of that instant
    for _, t_capture_s, image in collector.frames[:3]:
        np.testing.assert_array_equal(image, renderer.render(*pose_at(t_capture_s), MOUNT))


def test_sim_camera_faults_drop_freeze_stop_wrong_size(renderer):
    collector = Collector()
    params = SimCameraParams(fps=25.0, latency_s=0.0, exposure_s=0.0, noise_std=0.0)
    camera = SimCamera(renderer, MOUNT, lambda t: (0.0, 0.0, 0.0), collector, params)
    camera.start()
    try:
        assert wait_until(lambda: collector.count() >= 2)
        camera.faults.wrong_size(2)
        assert wait_until(lambda: camera.counters["wrong_size"] == 2)
        camera.faults.freeze("repeat", 0.3)
        assert wait_until(lambda: camera.counters["repeated"] >= 2)
        camera.faults.freeze("stop", 0.3)
        assert wait_until(lambda: camera.counters["withheld"] >= 2)
        camera.faults.drop(3)
        assert wait_until(lambda: camera.counters["dropped"] == 3)
        n = collector.count()
        assert wait_until(lambda: collector.count() >= n + 2)
    finally:
        camera.stop()
    shapes = [image.shape for image in {seq: image for seq, _, image in collector.frames}.values()]
    assert shapes.count((60, 80)) == 2 and shapes.count((120, 160)) == len(shapes) - 2
    # a frozen camera re-delivers the same frame: same sequence number, stamp and image
    keys = [(f[0], f[1]) for f in collector.frames]
    repeats = [i for i in range(1, len(keys)) if keys[i] == keys[i - 1]]
    assert len(repeats) >= 2
    # dropped frames leave gaps in the sequence numbers
    seqs = sorted(set(f[0] for f in collector.frames))
    gaps = sum(b - a - 1 for a, b in zip(seqs, seqs[1:]))
    counters = camera.counters
    assert gaps >= counters["dropped"] + counters["withheld"]


def test_lying_sim_camera_renders_turned_for_its_burst_only(renderer):
    params = SimCameraParams(exposure_s=0.0, noise_std=0.0)
    camera = SimCamera(renderer, MOUNT, lambda t: (1.0, 0.2, 0.05), lambda *a: None, params)
    camera.faults.lie(2.0, now_s=100.0)
    truthful, turned = (renderer.render(1.0, 0.2, 0.05 + error, MOUNT) for error in (0.0, OUTLIER_YAW_RAD))
    assert OUTLIER_YAW_RAD == pytest.approx(math.radians(10.0))
    for t_s, expected in ((99.9, truthful), (100.0, turned), (101.9, turned), (102.0, truthful)):
        np.testing.assert_array_equal(camera.image_at(t_s), expected, err_msg=f"exposed at {t_s} s")
    camera.faults.lie(2.0, now_s=200.0)
    camera.faults.clear()
    np.testing.assert_array_equal(camera.image_at(201.0), truthful)


def test_sim_camera_motion_blur_follows_the_rotation(renderer):
    still = SimCamera(renderer, MOUNT, lambda t: (0.0, 0.0, 0.0), lambda *a: None,
                      SimCameraParams(exposure_s=0.02, noise_std=0.0))
    turning = SimCamera(renderer, MOUNT, lambda t: (0.0, 0.0, 1.0 * t), lambda *a: None,
                        SimCameraParams(exposure_s=0.02, noise_std=0.0))
    sharp = renderer.render(0.0, 0.0, 0.0, MOUNT)
    np.testing.assert_array_equal(still.image_at(0.0), sharp)
    blurred = turning.image_at(0.0)     # 1 rad/s for 20 ms: fx * 0.02 ~ 2.3 px streak
    def horizontal_detail(im):
        return np.abs(np.diff(im.astype(int), axis=1)).sum()
    assert horizontal_detail(blurred) < 0.9 * horizontal_detail(sharp)


# --- the composed simulator, in-process ---------------------------------------------------------------
@pytest.fixture(scope="module")
def simulator():
    config = SimulatorConfig(camera_model=SMALL, camera=SimCameraParams(fps=15.0, latency_s=0.02),
                             mcu=replace(SimulatorConfig().mcu, sample_rate_hz=100.0),
                             camera_endpoint="tcp://127.0.0.1:*", seed=5)
    with Simulator(config) as sim:
        yield sim


def test_simulator_drives_streams_and_recovers_from_faults(simulator):
    events = []
    samples = []
    link = McuLink(simulator.mcu_path, LinkConfig(backoff_max_s=0.2), on_sample=samples.append,
                   on_event=events.append)
    camera = open_camera(f"sim:{simulator.camera_endpoint}", width_px=160, height_px=120, fps=15.0,
                         settings=CaptureSettings(stall_periods=8, backoff_max_s=0.2))
    truth = TruthSubscriber(simulator.camera_endpoint)
    with link, camera:
        assert wait_until(lambda: link.state is LinkState.UP), link.reason
        assert camera.get(WAIT_S) is not None, camera.status
        start_x_m = simulator.truth().x_m
        link.set_velocity(0.3, 0.3)
        assert wait_until(lambda: simulator.truth().x_m > start_x_m + 0.05)
        link.set_velocity(0.0, 0.0)   # the plant has no walls: do not drive into one
        received = truth.receive(WAIT_S)
        assert received is not None and abs(received.t_s - time.monotonic()) < 1.0

        # unplug: the link goes down and comes back on the replugged pty
        simulator.apply(Fault("unplug", 0.3))
        assert wait_until(lambda: link.state is not LinkState.UP)
        assert wait_until(lambda: link.state is LinkState.UP), link.reason
        # MCU reset: reported so odometry can re-baseline
        simulator.apply(Fault("mcu-reset", "watchdog"))
        assert wait_until(lambda: any(e.kind == "mcu_reset" for e in events))
        assert wait_until(lambda: link.state is LinkState.UP), link.reason
        # garbage on the line: counted by the decoder, link stays up
        simulator.apply(Fault("garbage", 200))
        line_errors = ("crc", "framing", "oversize", "length", "unknown_type")
        assert wait_until(lambda: sum(link.counters[k] for k in line_errors) > 0), link.counters
        assert wait_until(lambda: link.state is LinkState.UP), link.reason
        # a camera that delivers nothing: stall detected, reopened, frames again afterwards
        simulator.apply(Fault("no-frames", 1.5))
        assert wait_until(lambda: camera.status.state is CameraState.STALLED)
        assert wait_until(lambda: camera.status.state is CameraState.UP)
        frame = camera.get(WAIT_S)
    truth.close()
    assert frame is not None and frame.image.shape == (120, 160)
    assert camera.counters["stalls"] >= 1 and camera.counters["opens"] >= 2
    assert samples and all(b.t_s >= a.t_s for a, b in zip(samples, samples[1:]))
    assert simulator.faults_applied == ["unplug:0.3", "mcu-reset:watchdog", "garbage:200", "no-frames:1.5"]


def test_scheduled_faults_run_at_their_time(simulator):
    applied = len(simulator.faults_applied)
    simulator.schedule([Fault("drop", 2, 0.0), Fault("clock-jump", 0.25, 0.0)])
    assert wait_until(lambda: len(simulator.faults_applied) == applied + 2)
    assert simulator.faults_applied[-2:] == ["drop:2@0", "clock-jump:0.25@0"]


def test_sim_camera_noise_has_the_configured_std_and_repeats_per_seed(renderer):
    params = SimCameraParams(exposure_s=0.0, noise_std=3.0)
    clean = renderer.render(0.0, 0.0, 0.0, MOUNT).astype(float)
    def make(seed):
        return SimCamera(renderer, MOUNT, lambda t: (0.0, 0.0, 0.0), lambda *a: None, params,
                                      np.random.default_rng(seed))
    first, again, other = make(1).image_at(0.0), make(1).image_at(0.0), make(2).image_at(0.0)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    unclipped = (clean > 15) & (clean < 240)
    assert (first.astype(float) - clean)[unclipped].std() == pytest.approx(3.0, rel=0.1)


# --- robotd-sim configuration ---------------------------------------------------------------------
CAMERA_INFO = """image_width: 640
image_height: 480
camera_matrix: {rows: 3, cols: 3, data: [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [-0.1, 0.01, 0.0, 0.0, 0.0]}
"""
ROBOT_YAML = """robot: {wheel_radius_m: 0.04, wheel_base_m: 0.25, ticks_per_rev: 1024}
camera: {calibration: cam.yaml, height_m: 0.4, pitch_deg: 5.0, width_px: 320, height_px: 240, fps: 12}
corridor: {width_m: 1.8, height_m: 2.4}
initial_pose: {x_m: 1.0, y_m: 0.2, yaw_deg: 10.0}
"""


def test_sim_cli_builds_the_simulator_from_a_robot_config(tmp_path):
    from robotd.tools.sim_cli import build_config, build_parser

    (tmp_path / "cam.yaml").write_text(CAMERA_INFO)
    (tmp_path / "robot.yaml").write_text(ROBOT_YAML)
    args = build_parser().parse_args(["--config", str(tmp_path / "robot.yaml"), "--wheel-base-scale", "1.1"])
    config = build_config(args)
    assert config.plant.nominal_wheel_radius_m == 0.04
    assert config.plant.left_wheel_radius_m == pytest.approx(0.04 * 1.02)
    assert config.plant.right_wheel_radius_m == pytest.approx(0.04 * 0.98)
    assert config.plant.wheel_base_m == pytest.approx(0.25 * 1.1)
    assert config.plant.ticks_per_rev == 1024
    assert (config.camera_model.width_px, config.camera_model.height_px) == (320, 240)
    assert config.camera_model.fx == pytest.approx(250.0)
    assert config.camera_model.dist[0] == -0.1      # the lens distortion is rendered too
    assert config.camera.fps == 12.0
    assert config.mount.height_m == 0.4 and config.mount.pitch_rad == pytest.approx(math.radians(5.0))
    assert config.corridor == Corridor(1.8, 2.4)
    assert config.initial_pose == pytest.approx((1.0, 0.2, math.radians(10.0)))


def test_sim_cli_reports_a_bad_config_key_without_traceback(tmp_path, capsys):
    from robotd.tools.sim_cli import main

    (tmp_path / "cam.yaml").write_text(CAMERA_INFO)
    (tmp_path / "robot.yaml").write_text(ROBOT_YAML.replace("wheel_base_m: 0.25", "wheel_base_m: -0.25"))
    assert main(["--config", str(tmp_path / "robot.yaml")]) == 2
    err = capsys.readouterr().err
    assert "robot.wheel_base_m" in err and "robot.yaml" in err and "Traceback" not in err


def test_simulator_refuses_a_start_outside_the_corridor():
    with pytest.raises(StartOutsideCorridor, match=r"start pose 0,1.5,0 .* the robot's footprint \(a disc of "
                       r"radius 0.18 m\) would cross the left wall at y = 1 m: y_m must be <= 0.82"):
        SimulatorConfig(camera_model=SMALL, initial_pose=(0.0, 1.5, 0.0))
    with pytest.raises(StartOutsideCorridor, match=r"end wall at x = 8 m: x_m must be <= 7.75, got 7.9"):
        SimulatorConfig(camera_model=SMALL, initial_pose=(7.9, 0.0, 0.0), x_range_m=(-1.0, 8.0),
                        footprint_radius_m=0.25)
    with pytest.raises(ValueError, match=r"camera mount \(0.2 m from the wheel axle's midpoint\) is outside the "
                       r"robot's footprint \(radius 0.18 m\)"):
        SimulatorConfig(camera_model=SMALL, mount=CameraMount(0.3, 0.0, forward_m=0.2))
    config = SimulatorConfig(camera_model=SMALL, mount=CameraMount(height_m=2.7, pitch_rad=0.0),
                             camera_endpoint="tcp://127.0.0.1:*")
    with pytest.raises(ValueError, match=r"puts the camera outside the 2.0 x 2.6 m corridor"):
        Simulator(config)


def test_injected_faults_are_announced_on_the_event_topic(simulator):
    import msgpack

    from robotd.drivers.camera.stream import subscribe
    from robotd.drivers.sim.truth import EVENT_TOPIC

    socket = subscribe(simulator.camera_endpoint, (EVENT_TOPIC,), hwm_messages=100)
    try:
        received = []
        deadline = time.monotonic() + WAIT_S
        # a SUB socket misses what is published before its subscription reaches the publisher
        while not received and time.monotonic() < deadline:
            simulator.apply(Fault("wrong-size", 1))
            if socket.poll(200):
                topic, body = socket.recv_multipart()
                received.append((topic, msgpack.unpackb(body)))
    finally:
        socket.close(linger=0)
    topic, event = received[0]
    assert topic == b"event" and event["kind"] == "wrong-size" and event["detail"] == "wrong-size:1"
    assert abs(event["t_s"] - time.monotonic()) < WAIT_S


def test_frames_through_the_socket_show_the_true_pose_at_their_stamp():
    """End to end: plant steps -> pose history -> render at the exposure stamp -> ZeroMQ -> sim:
    source. While the robot turns on the spot, each received image must equal a fresh render of
    the true pose at that frame's ``t_capture_s``; a stamp off by a few ms would change it."""
    config = SimulatorConfig(camera_model=SMALL, camera_endpoint="tcp://127.0.0.1:*", seed=9,
                             camera=SimCameraParams(fps=10.0, latency_s=0.01, exposure_s=0.0, noise_std=0.0))
    with Simulator(config) as sim, \
            McuLink(sim.mcu_path, LinkConfig(backoff_max_s=0.2)) as link, \
            open_camera(f"sim:{sim.camera_endpoint}", width_px=160, height_px=120, fps=10.0) as camera:
        assert wait_until(lambda: link.state is LinkState.UP), link.reason
        link.set_velocity(-0.15, 0.15)
        assert wait_until(lambda: abs(sim.truth().yaw_rad) > 0.05)
        frames = [camera.get(WAIT_S) for _ in range(3)]
        link.set_velocity(0.0, 0.0)
        poses = [sim.pose_at(f.t_capture_s) for f in frames]
        renders = [sim.camera.renderer.render(*pose, config.mount) for pose in poses]
        shifted = sim.camera.renderer.render(*sim.pose_at(frames[0].t_capture_s - 0.02), config.mount)
    for frame, render in zip(frames, renders):
        np.testing.assert_array_equal(frame.image, render)
    assert len({round(p[2], 4) for p in poses}) == 3, "the robot was turning between frames"
    assert not np.array_equal(frames[0].image, shifted), "20 ms earlier looks different"


@pytest.mark.parametrize("spec", ["oversize", "truncated", "unknown-type"])
def test_malformed_frame_faults_are_counted_by_the_link(spec):
    config = SimulatorConfig(camera_enabled=False, camera_endpoint="tcp://127.0.0.1:*",
                             mcu=replace(SimulatorConfig().mcu, sample_rate_hz=100.0))
    counter = {"oversize": "oversize", "truncated": None, "unknown-type": "unknown_type"}[spec]
    with Simulator(config) as sim, McuLink(sim.mcu_path, LinkConfig(backoff_max_s=0.2)) as link:
        assert wait_until(lambda: link.state is LinkState.UP), link.reason
        def errors():
            return sum(link.counters[k] for k in ("crc", "framing", "oversize", "length",
                                                                "unknown_type"))
        sim.apply(parse_fault(spec))
        assert wait_until(lambda: errors() > 0), link.counters
        if counter is not None:
            assert link.counters[counter] >= 1
        assert link.state is LinkState.UP


def test_reflashed_firmware_with_another_major_version_is_refused():
    config = SimulatorConfig(camera_enabled=False, camera_endpoint="tcp://127.0.0.1:*")
    with Simulator(config) as sim, McuLink(sim.mcu_path, LinkConfig(backoff_max_s=0.2)) as link:
        assert wait_until(lambda: link.state is LinkState.UP), link.reason
        sim.apply(parse_fault("protocol-version:9.0"))
        # first the unplug of the re-enumerating device, then the refusal of the new firmware
        assert wait_until(lambda: "speaks protocol 9.0" in link.reason), link.reason
        assert link.state is LinkState.DOWN

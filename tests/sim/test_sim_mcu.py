"""The simulated MCU firmware, stepped by hand, spoken to through its real pty with the codec."""

import math
import os
import time

import pytest
import serial

from robotd.drivers.mcu.protocol import (
    FLAG_ESTOP,
    FLAG_MOTOR_FAULT,
    FLAG_MOTOR_TIMEOUT,
    FLAG_RESET_BROWNOUT,
    FLAG_RESET_POWER_ON,
    FLAG_RESET_WATCHDOG,
    FLAG_RX_ERRORS,
    PROTOCOL_MINOR,
    Decoder,
    EmergencyStop,
    EncoderReport,
    Heartbeat,
    HostHello,
    McuHello,
    Status,
    VelocityCommand,
    encode,
    encode_payload,
)
from robotd.drivers.samples import tick_delta
from robotd.drivers.sim.mcu import SimMcuConfig, SimulatedMcu
from robotd.drivers.sim.plant import DiffDrivePlant, PlantParams

DT_S = 0.005
WAIT_S = 10.0     # generous: the machine is shared


class Host:
    """The host end of the pty, with the real codec and no link logic."""

    def __init__(self, path):
        self.port = serial.serial_for_url(str(path), timeout=0.05)
        self.decoder = Decoder()
        self.received = []

    def send(self, *messages):
        self.port.write(b"".join(encode(m) for m in messages))
        self.port.flush()

    def collect(self, predicate, timeout_s=WAIT_S):
        """Read until a received message satisfies ``predicate``; return the latest that does."""
        deadline = time.monotonic() + timeout_s
        while not any(predicate(m) for m in self.received):
            assert time.monotonic() < deadline, f"timed out; received {self.received[-5:]}"
            self.received += self.decoder.feed(self.port.read(self.port.in_waiting or 1))
        return [m for m in self.received if predicate(m)][-1]

    def of(self, cls):
        return [m for m in self.received if isinstance(m, cls)]


@pytest.fixture
def sim():
    mcu = SimulatedMcu(DiffDrivePlant(PlantParams(max_wheel_accel_mps2=1e3)),
                       SimMcuConfig(clock_drift_ppm=100.0, clock_start_us=2**32 - 20_000))
    yield mcu
    mcu.close()


@pytest.fixture
def host(sim):
    h = Host(sim.path)
    yield h
    h.port.close()


def open_session(sim, host, cmd_timeout_ms=100, minor=PROTOCOL_MINOR):
    host.send(HostHello(1, minor, cmd_timeout_ms))
    sim.step(DT_S, wait_input_s=WAIT_S)
    host.collect(lambda m: isinstance(m, McuHello))


def step_with(sim, host, n_steps, *messages):
    """Send ``messages`` before each of ``n_steps`` steps (as a host at the sample rate would)."""
    for _ in range(n_steps):
        if messages:
            host.send(*messages)
        sim.step(DT_S, wait_input_s=WAIT_S if messages else 0.0)


def test_path_is_a_symlink_to_the_current_pty(sim):
    assert os.path.islink(sim.path)
    assert os.path.realpath(sim.path) == os.path.realpath(sim.pty_path)


def test_handshake_reports_versions_timeout_period_boot_id_and_reset_cause(sim, host):
    open_session(sim, host, cmd_timeout_ms=120)
    hello = host.of(McuHello)[-1]
    assert hello == McuHello(1, 1, 1, 0, 0, 120, 5000, sim.boot_id, FLAG_RESET_POWER_ON)
    assert sim.cmd_timeout_s == pytest.approx(0.120)
    assert not sim.flags & FLAG_RESET_POWER_ON           # acknowledged by the HostHello
    host.received.clear()
    open_session(sim, host, cmd_timeout_ms=120)          # the reset cause stays in the McuHello
    assert host.of(McuHello)[-1].reset_cause == FLAG_RESET_POWER_ON


def test_a_protocol_1_0_host_gets_the_1_0_hello_and_so_does_everyone_at_boot(sim, host):
    open_session(sim, host, minor=0)
    assert host.of(McuHello)[-1] == McuHello(1, 1, 1, 0, 0, 100, 5000)      # 11-byte body
    host.received.clear()
    sim.reset("watchdog")
    boot_hello = host.collect(lambda m: isinstance(m, McuHello))
    assert boot_hello.boot_id is None and host.decoder.errors["length"] == 0


def test_every_boot_gets_a_new_boot_id_and_reports_its_reset_cause(sim, host):
    boot_ids = {sim.boot_id}
    for _ in range(5):
        sim.reset("watchdog")
        boot_ids.add(sim.boot_id)
    assert len(boot_ids) == 6
    host.send(HostHello(1, PROTOCOL_MINOR, 100))
    sim.step(DT_S, wait_input_s=WAIT_S)
    hello = host.collect(lambda m: isinstance(m, McuHello) and m.boot_id is not None)
    assert hello.boot_id == sim.boot_id and hello.reset_cause == FLAG_RESET_WATCHDOG
    assert len([m for m in host.of(McuHello) if m.boot_id is None]) == 5     # the boot announcements


def test_a_1_0_firmware_never_sends_a_boot_id():
    with SimulatedMcu(DiffDrivePlant(PlantParams()), SimMcuConfig(protocol_minor=0)) as mcu:
        h = Host(mcu.path)
        h.send(HostHello(1, 1, 100))
        mcu.step(DT_S, wait_input_s=WAIT_S)
        assert h.collect(lambda m: isinstance(m, McuHello)) == McuHello(1, 0, 1, 0, 0, 100, 5000)
        h.port.close()


def test_timeout_from_the_host_is_clamped_to_the_firmware_range(sim, host):
    open_session(sim, host, cmd_timeout_ms=60_000)
    assert host.of(McuHello)[-1].cmd_timeout_ms == 10_000


def test_encoder_reports_carry_seq_drifting_clock_across_the_wrap_and_plant_ticks(sim, host):
    for _ in range(10):
        sim.step(DT_S)
    host.collect(lambda m: isinstance(m, EncoderReport) and m.seq == 9)
    reports = host.of(EncoderReport)
    assert [r.seq for r in reports] == list(range(10))
    steps_us = [(b.mcu_time_us - a.mcu_time_us) % 2**32 for a, b in zip(reports, reports[1:])]
    assert all(s in (5000, 5001) for s in steps_us)      # 5 ms at +100 ppm
    assert reports[-1].mcu_time_us < reports[0].mcu_time_us   # the u32 counter wrapped
    assert (reports[-1].left_ticks, reports[-1].right_ticks) == sim.plant.ticks


def test_velocity_commands_move_the_plant_and_are_ignored_before_the_handshake(sim, host):
    step_with(sim, host, 20, VelocityCommand(1, 0.5, 0.5))
    assert sim.commands_received == 0 and sim.plant.pose[0] == 0.0
    open_session(sim, host)
    step_with(sim, host, 200, VelocityCommand(2, 0.5, 0.5))
    assert sim.commands_received == 200
    assert sim.plant.pose[0] == pytest.approx(0.5 * 200 * DT_S, rel=0.02)
    assert sim.command_log[-1][1] == VelocityCommand(2, 0.5, 0.5)
    host.collect(lambda m: isinstance(m, EncoderReport) and m.left_ticks > 0)
    revs = sim.plant.pose[0] / (2 * math.pi * 0.05)
    assert sim.plant.ticks[0] == pytest.approx(revs * 2048, abs=2)


def test_motor_timeout_stops_the_motors_when_the_host_goes_quiet(sim, host):
    open_session(sim, host, cmd_timeout_ms=100)
    step_with(sim, host, 40, VelocityCommand(3, 0.375, 0.375))
    assert sim.motor_targets_mps == (0.375, 0.375) and not sim.flags & FLAG_MOTOR_TIMEOUT
    step_with(sim, host, 20)                   # 100 ms of silence: at the limit, not past it
    assert sim.motor_targets_mps == (0.375, 0.375)
    step_with(sim, host, 2)
    assert sim.flags & FLAG_MOTOR_TIMEOUT and sim.motor_targets_mps == (0.0, 0.0)
    step_with(sim, host, 10)
    assert sim.plant.wheel_speeds_mps == (0.0, 0.0)
    host.collect(lambda m: isinstance(m, Status) and m.flags & FLAG_MOTOR_TIMEOUT)
    stopped_x_m = sim.plant.pose[0]
    step_with(sim, host, 20)
    assert sim.plant.pose[0] == stopped_x_m
    step_with(sim, host, 1, VelocityCommand(4, 0.1, 0.1))   # a new command clears the flag
    assert not sim.flags & FLAG_MOTOR_TIMEOUT


def test_a_clock_jump_does_not_trip_the_motor_timeout(sim, host):
    open_session(sim, host, cmd_timeout_ms=100)
    step_with(sim, host, 5, VelocityCommand(3, 0.375, 0.375))
    sim.jump_clock(5.0)
    step_with(sim, host, 5, VelocityCommand(3, 0.375, 0.375))
    assert not sim.flags & FLAG_MOTOR_TIMEOUT


def test_heartbeat_is_answered_with_status(sim, host):
    open_session(sim, host)
    host.send(Heartbeat(42))
    sim.step(DT_S, wait_input_s=WAIT_S)
    status = host.collect(lambda m: isinstance(m, Status) and m.heartbeat_seq == 42)
    assert status.flags & FLAG_MOTOR_TIMEOUT             # no command yet: motors held stopped


def test_emergency_stop_latches_until_released(sim, host):
    open_session(sim, host, cmd_timeout_ms=1000)
    step_with(sim, host, 10, VelocityCommand(5, 0.3, 0.3))
    step_with(sim, host, 1, EmergencyStop(1))
    applied = sim.commands_received
    step_with(sim, host, 10, VelocityCommand(6, 0.3, 0.3))   # commands do not release it
    assert sim.flags & FLAG_ESTOP and sim.motor_targets_mps == (0.0, 0.0)
    assert sim.commands_received == applied                  # ignored, and so no deadman food
    host.collect(lambda m: isinstance(m, Status) and m.flags & FLAG_ESTOP)
    step_with(sim, host, 1, EmergencyStop(0))
    assert not sim.flags & FLAG_ESTOP
    assert sim.motor_targets_mps == (0.0, 0.0)               # release alone does not move
    step_with(sim, host, 1, VelocityCommand(7, 0.25, 0.25))
    assert sim.motor_targets_mps == (0.25, 0.25)


def test_every_emergency_stop_is_answered_with_a_status_and_any_non_zero_value_engages(sim, host):
    open_session(sim, host)
    step_with(sim, host, 1, Heartbeat(99))             # read everything sent so far
    host.collect(lambda m: isinstance(m, Status) and m.heartbeat_seq == 99)
    for engaged in (7, 1, 1, 0):
        before = len(host.of(Status))
        step_with(sim, host, 1, EmergencyStop(engaged))
        status = host.collect(lambda m, n=before: isinstance(m, Status) and len(host.of(Status)) > n)
        assert bool(status.flags & FLAG_ESTOP) == bool(engaged)


def test_before_a_session_emergency_stop_and_heartbeat_are_honoured_commands_are_not(sim, host):
    step_with(sim, host, 1, EmergencyStop(1), Heartbeat(9), VelocityCommand(1, 0.2, 0.2))
    status = host.collect(lambda m: isinstance(m, Status) and m.heartbeat_seq == 9)
    assert status.flags & FLAG_ESTOP and sim.commands_received == 0


def test_motor_fault_stops_the_motors_ignores_commands_and_needs_a_new_command_after_it_clears(sim, host):
    open_session(sim, host, cmd_timeout_ms=1000)
    step_with(sim, host, 5, VelocityCommand(1, 0.3, 0.3))
    sim.set_motor_fault(True)
    host.collect(lambda m: isinstance(m, Status) and m.flags & FLAG_MOTOR_FAULT)
    step_with(sim, host, 5, VelocityCommand(2, 0.3, 0.3))
    assert sim.motor_targets_mps == (0.0, 0.0) and sim.command_log[-1][1].seq == 1
    sim.set_motor_fault(False)
    step_with(sim, host, 1)
    assert sim.motor_targets_mps == (0.0, 0.0)               # still stopped until a command
    step_with(sim, host, 1, VelocityCommand(3, 0.25, 0.25))
    assert sim.motor_targets_mps == (0.25, 0.25)


def test_a_full_transmit_buffer_drops_whole_frames_never_torn_ones():
    with SimulatedMcu(DiffDrivePlant(PlantParams()), SimMcuConfig(tx_buffer_bytes=200)) as mcu:
        h = Host(mcu.path)
        for _ in range(3000):                    # the host does not read: far more than the pty holds
            mcu.step(DT_S)
        assert mcu.bytes_dropped > 0
        for _ in range(20):
            mcu.step(DT_S)
            h.received += h.decoder.feed(h.port.read(h.port.in_waiting or 1))
        h.collect(lambda m: isinstance(m, EncoderReport) and m.seq == 3019)
        seqs = [m.seq for m in h.of(EncoderReport)]
        assert len(seqs) < 3020 and seqs == sorted(seqs)     # some dropped, whole
        assert sum(h.decoder.errors.values()) == 0          # every frame that left was whole
        h.port.close()


def test_bridge_latency_delivers_in_batches():
    with SimulatedMcu(DiffDrivePlant(PlantParams()), SimMcuConfig(bridge_latency_s=0.016)) as mcu:
        h = Host(mcu.path)
        for _ in range(3):
            mcu.step(DT_S)
        assert h.port.in_waiting == 0                        # 15 ms: the bridge still holds them
        mcu.step(DT_S)                                       # 20 ms >= 16 ms: the batch goes out
        h.collect(lambda m: isinstance(m, EncoderReport) and m.seq == 3)
        assert [m.seq for m in h.of(EncoderReport)] == [0, 1, 2, 3]
        assert isinstance(h.received[0], McuHello) and isinstance(h.received[1], Status)
        h.port.close()


def test_reset_restarts_clock_seq_and_ticks_and_announces_itself(sim, host):
    open_session(sim, host)
    step_with(sim, host, 50, VelocityCommand(1, 0.5, 0.5))
    plant_ticks = sim.plant.ticks
    last_seq = host.collect(lambda m: isinstance(m, EncoderReport) and m.seq == 50).seq
    host.received.clear()                      # the last frame sent before the reset is in
    sim.reset("brownout")
    sim.step(DT_S)
    host.collect(lambda m: isinstance(m, EncoderReport))
    hello, status, report = host.received[:3]
    assert last_seq == 50
    assert isinstance(hello, McuHello) and hello.cmd_timeout_ms == 250     # firmware default again
    assert isinstance(status, Status) and status.flags & FLAG_RESET_BROWNOUT
    assert report.seq == 0 and report.mcu_time_us == 5000
    assert tick_delta(report.left_ticks, 0) == tick_delta(sim.plant.ticks[0], plant_ticks[0])
    assert sim.motor_targets_mps == (0.0, 0.0)


def test_non_finite_command_is_dropped_and_flagged(sim, host):
    open_session(sim, host, cmd_timeout_ms=1000)
    step_with(sim, host, 1, VelocityCommand(1, 0.25, 0.25))
    step_with(sim, host, 1, VelocityCommand(2, float("nan"), 0.25))
    assert sim.motor_targets_mps == (0.25, 0.25) and sim.commands_received == 1
    host.collect(lambda m: isinstance(m, Status) and m.flags & FLAG_RX_ERRORS)


def test_bad_frames_from_the_host_are_flagged_in_status(sim, host):
    open_session(sim, host)
    host.port.write(b"\x00\x05garbage\x00")
    sim.step(DT_S, wait_input_s=WAIT_S)
    host.collect(lambda m: isinstance(m, Status) and m.flags & FLAG_RX_ERRORS)
    assert sim._decoder.errors["crc"] + sim._decoder.errors["framing"] == 1


def test_injected_faults_reach_the_host_decoder_as_their_error_kinds(sim, host):
    sim.send_garbage(40)
    sim.send_bad_crc()
    sim.send_oversize()
    sim.send_truncated()
    sim.send_unknown_type(0x7E)
    sim.step(DT_S)
    report = host.collect(lambda m: isinstance(m, EncoderReport))
    assert report.seq == 2                                  # bad-CRC and torn frames used seq 0 and 1
    errors = host.decoder.errors
    assert errors["unknown_type"] == 1 and errors["oversize"] == 1
    assert errors["crc"] + errors["framing"] >= 2


def test_unplug_closes_the_hosts_port_and_replug_points_the_symlink_at_a_new_pty(sim, host):
    old_pty = sim.pty_path
    sim.unplug()
    assert not os.path.lexists(sim.path)
    with pytest.raises(serial.SerialException):
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            host.port.read(1)
    sim.step(DT_S)                                  # the firmware keeps running unplugged
    sim.replug()
    assert os.path.realpath(sim.path) == os.path.realpath(sim.pty_path)
    fresh = Host(sim.path)
    try:
        sim.step(DT_S)
        assert fresh.collect(lambda m: isinstance(m, EncoderReport)).seq == 1
    finally:
        fresh.port.close()
    assert old_pty is not None


def test_wrong_protocol_version_is_reported_in_the_hello():
    with SimulatedMcu(DiffDrivePlant(PlantParams()), SimMcuConfig(protocol_major=2, protocol_minor=3)) as mcu:
        h = Host(mcu.path)
        h.send(HostHello(1, 0, 100), VelocityCommand(1, 0.2, 0.2))
        mcu.step(DT_S, wait_input_s=WAIT_S)
        assert h.collect(lambda m: isinstance(m, McuHello))[:2] == (2, 3)
        assert mcu.commands_received == 0          # no session with another major version
        h.port.close()


def test_reflashed_protocol_version_answers_the_next_hello(sim, host):
    open_session(sim, host)
    sim.set_protocol_version(3, 0)
    host.received.clear()
    open_session(sim, host)
    assert host.of(McuHello)[-1][:2] == (3, 0)


def test_real_time_mode_streams_at_the_sample_rate_and_reports_truth():
    truths = []
    with SimulatedMcu(DiffDrivePlant(PlantParams()), on_step=lambda t, pose: truths.append((t, pose))) as mcu:
        h = Host(mcu.path)
        mcu.start()
        h.collect(lambda m: isinstance(m, EncoderReport) and m.seq >= 20)
        h.port.close()
    seqs = [r.seq for r in h.of(EncoderReport)]
    assert seqs == list(range(seqs[0], seqs[-1] + 1))
    assert len(truths) >= 20 and all(b[0] >= a[0] for a, b in zip(truths, truths[1:]))


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="sample_rate_hz"):
        SimMcuConfig(sample_rate_hz=0)
    with SimulatedMcu(DiffDrivePlant(PlantParams())) as mcu, pytest.raises(ValueError, match="reset cause"):
        mcu.reset("lightning")


def test_heartbeats_do_not_feed_the_deadman(sim, host):
    open_session(sim, host, cmd_timeout_ms=100)
    step_with(sim, host, 5, VelocityCommand(1, 0.3, 0.3))
    step_with(sim, host, 25, Heartbeat(2))             # 125 ms of heartbeats only
    assert sim.flags & FLAG_MOTOR_TIMEOUT and sim.motor_targets_mps == (0.0, 0.0)


def test_an_unknown_message_type_from_the_host_is_a_bad_frame(sim, host):
    open_session(sim, host)
    host.port.write(encode_payload(0x7E, b"\x01\x02"))
    sim.step(DT_S, wait_input_s=WAIT_S)
    host.collect(lambda m: isinstance(m, Status) and m.flags & FLAG_RX_ERRORS)
    assert sim._decoder.errors["unknown_type"] == 1


def test_a_reset_clears_the_emergency_stop_latch_and_holds_the_motors_until_a_command(sim, host):
    open_session(sim, host)
    step_with(sim, host, 1, EmergencyStop(1))
    host.collect(lambda m: isinstance(m, Status) and m.flags & FLAG_ESTOP)
    host.received.clear()
    sim.reset("watchdog")
    status = host.collect(lambda m: isinstance(m, Status) and m.flags & FLAG_RESET_WATCHDOG)     # the boot Status
    assert not status.flags & FLAG_ESTOP
    assert status.flags & FLAG_MOTOR_TIMEOUT and status.flags & FLAG_RESET_WATCHDOG

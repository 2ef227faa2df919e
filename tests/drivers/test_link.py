"""The real link against the simulated MCU over a real pty: samples, commands and every MCU fault."""

import asyncio
import logging
import select
import socket
import threading
import time

import pytest
import serial

from robotd.drivers.mcu.link import LinkConfig, LinkState, McuLink, asyncio_sink, ramp_toward
from robotd.drivers.mcu.protocol import FLAG_ESTOP, FLAG_MOTOR_TIMEOUT
from robotd.drivers.samples import EncoderSample, tick_delta
from robotd.drivers.sim.mcu import SimMcuConfig, SimulatedMcu
from robotd.drivers.sim.plant import DiffDrivePlant, PlantParams

WAIT_S = 10.0      # generous: the machine is shared; waits end on the event, not the timeout


class Recorder:
    """Collects the link's samples and events; tests wait on conditions, never on sleeps."""

    def __init__(self):
        self.samples: list[EncoderSample] = []
        self.events = []
        self._changed = threading.Condition()

    def on_sample(self, sample):
        with self._changed:
            self.samples.append(sample)
            self._changed.notify_all()

    def on_event(self, event):
        with self._changed:
            self.events.append(event)
            self._changed.notify_all()

    def wait_for(self, predicate, what, timeout_s=WAIT_S):
        """Wait until ``predicate()``; re-checked on every sample or event, and every 10 ms for
        conditions on the simulator's side."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not predicate():
                remaining_s = deadline - time.monotonic()
                assert remaining_s > 0, f"timed out waiting for {what}; events: " + \
                    "; ".join(f"{e.kind}/{e.state.value}: {e.message}" for e in self.events[-8:])
                self._changed.wait(min(remaining_s, 0.01))

    def wait_samples(self, count, what="samples"):
        start = len(self.samples)
        self.wait_for(lambda: len(self.samples) >= start + count, what)

    def wait_state(self, state, since=0):
        self.wait_for(lambda: any(e.kind == "state" and e.state is state for e in self.events[since:]),
                      f"state {state.value}")
        return next(e for e in self.events[since:] if e.kind == "state" and e.state is state)

    def wait_event(self, kind, since=0):
        self.wait_for(lambda: any(e.kind == kind for e in self.events[since:]), f"event {kind}")
        return next(e for e in self.events[since:] if e.kind == kind)

    def kinds(self, since=0):
        return [(e.kind, e.state) for e in self.events[since:]]


def assert_connection_kept(link, rec, since):
    """The port stayed open: no reconnect. (STALE may flicker on a loaded machine: that is fine.)"""
    assert link.counters["reconnects"] == 0
    assert not [e for e in rec.events[since:] if e.kind == "state" and e.state not in (LinkState.UP, LinkState.STALE)]


def make_sim(**config):
    return SimulatedMcu(DiffDrivePlant(PlantParams()), SimMcuConfig(**config))


@pytest.fixture
def sim():
    mcu = make_sim(clock_drift_ppm=100.0).start()
    yield mcu
    mcu.close()


@pytest.fixture
def rec():
    return Recorder()


@pytest.fixture
def link(sim, rec):
    with McuLink(str(sim.path), LinkConfig(cmd_timeout_s=0.3), on_sample=rec.on_sample,
                 on_event=rec.on_event) as mcu_link:
        rec.wait_state(LinkState.UP)
        rec.wait_samples(5)
        yield mcu_link


def test_samples_flow_with_host_times_consecutive_seq_and_the_plants_ticks(sim, link, rec):
    rec.wait_samples(40)
    samples = list(rec.samples)
    assert [s.seq for s in samples] == list(range(samples[0].seq, samples[0].seq + len(samples)))
    assert all(b.t_s > a.t_s for a, b in zip(samples, samples[1:]))
    assert link.mcu_hello.sample_period_us == 5000
    assert sim.cmd_timeout_s == pytest.approx(0.3)           # the link configured the firmware
    assert link.counters["samples_lost"] == 0 and link.counters["crc"] == 0


def test_ramp_moves_each_wheel_at_most_the_allowed_change():
    assert ramp_toward((0.0, 0.0), (0.5, -0.5), 0.04) == (0.04, -0.04)
    assert ramp_toward((0.48, -0.1), (0.5, -0.5), 0.04) == (0.5, pytest.approx(-0.14))
    assert ramp_toward((0.3, 0.3), (0.3, 0.3), 0.04) == (0.3, 0.3)


def test_velocity_commands_ramp_up_and_move_the_plant(sim, link, rec):
    link.set_velocity(0.5, 0.5)
    rec.wait_for(lambda: sim.command_log and sim.command_log[-1][1].left_mps == 0.5, "the target speed")
    speeds = [c.left_mps for _, c in sim.command_log]
    assert speeds[0] < 0.5 and speeds == sorted(speeds)   # ramped up, never down, never past
    seqs = [c.seq for _, c in sim.command_log]
    assert seqs == sorted(seqs)
    rec.wait_for(lambda: sim.plant.pose[0] > 0.1, "the plant to move 0.1 m")
    rec.wait_samples(10)
    assert tick_delta(rec.samples[-1].left_ticks, rec.samples[0].left_ticks) > 0


def test_non_finite_velocity_is_refused_and_changes_nothing(link):
    link.set_velocity(0.1, 0.1)
    with pytest.raises(ValueError, match="finite"):
        link.set_velocity(float("nan"), 0.0)
    assert link._target_mps == (0.1, 0.1)


@pytest.mark.parametrize("fault", ["send_garbage", "send_bad_crc", "send_oversize", "send_truncated"])
def test_line_faults_are_counted_and_the_stream_continues(sim, link, rec, fault):
    since = len(rec.events)
    for _ in range(5):
        getattr(sim, fault)()
    rec.wait_samples(20, "samples after the fault")
    assert_connection_kept(link, rec, since)
    counters = link.counters
    assert counters["crc"] + counters["framing"] + counters["oversize"] >= (1 if fault == "send_garbage" else 5)
    if fault == "send_oversize":
        assert counters["oversize"] == 5
    if fault in ("send_bad_crc", "send_truncated"):
        assert counters["samples_lost"] == 5


def test_unknown_message_type_is_reported_and_ignored(sim, link, rec):
    since = len(rec.events)
    sim.send_unknown_type(0x7E)
    event = rec.wait_event("protocol_error")
    assert "0x7e" in event.message
    rec.wait_samples(10)
    assert_connection_kept(link, rec, since)
    assert link.counters["unknown_type"] == 1


def test_wrong_protocol_version_gives_a_clear_reason_and_retries(rec):
    with make_sim(protocol_major=2, protocol_minor=1).start() as mcu, \
            McuLink(str(mcu.path), on_sample=rec.on_sample, on_event=rec.on_event) as mcu_link:
        down = rec.wait_state(LinkState.DOWN)
        assert "protocol 2.1" in down.message and "1.0" in down.message
        assert "update the firmware" in mcu_link.reason
        rec.wait_for(lambda: mcu_link.counters["reconnects"] >= 2, "a retry")
        assert rec.samples == [] and mcu.commands_received == 0


def test_firmware_rebooting_with_another_protocol_major_while_up_is_refused(sim, link, rec):
    since = len(rec.events)
    sim.set_protocol_version(2, 0)
    sim.reset("power_on")              # the boot Hello announces the new version on the open port
    down = rec.wait_state(LinkState.DOWN, since)
    assert "protocol 2.0" in down.message and "update the firmware" in down.message


def test_unplug_and_replug_mid_stream(sim, link, rec):
    link.set_velocity(0.2, 0.2)
    since = len(rec.events)
    sim.unplug()
    down = rec.wait_state(LinkState.DOWN, since)
    assert str(sim.path) in down.message and "mcu.url" in down.message
    count = len(rec.samples)
    sim.replug()
    rec.wait_state(LinkState.UP, since)
    rec.wait_samples(10, "samples after the replug")
    assert not any(e.kind == "mcu_reset" for e in rec.events[since:])
    # the firmware kept counting while unplugged: ticks continue, no reset
    assert tick_delta(rec.samples[-1].left_ticks, rec.samples[count - 1].left_ticks) >= 0
    assert rec.samples[-1].seq != rec.samples[count].seq


def test_mcu_reset_while_unplugged_is_reported_after_the_replug(sim, link, rec):
    rec.wait_samples(50)
    since = len(rec.events)
    sim.unplug()
    rec.wait_state(LinkState.DOWN, since)
    sim.reset("power_on")              # its boot messages go nowhere
    sim.replug()
    event = rec.wait_event("mcu_reset", since)
    assert "restarted" in event.message
    assert link.counters["mcu_resets"] == 1


def test_mcu_reset_is_reported_and_the_link_reconfigures_the_firmware(sim, link, rec):
    link.set_velocity(0.3, 0.3)
    rec.wait_for(lambda: sim.plant.pose[0] > 0.05, "the plant to move")
    since = len(rec.events)
    sim.reset("watchdog")
    event = rec.wait_event("mcu_reset", since)
    assert "re-baseline" in event.message
    rec.wait_for(lambda: rec.samples[-1].seq < 50 and sim.cmd_timeout_s == pytest.approx(0.3),
                 "post-reset samples and the command timeout sent again")
    rec.wait_for(lambda: sim.plant.pose[0] > 0.0 and sim.commands_received > 0, "commands again")
    assert link.counters["mcu_resets"] == 1


def test_mcu_reset_without_its_boot_message_is_caught_from_the_timestamps(sim, link, rec):
    rec.wait_samples(100)
    since = len(rec.events)
    sim.reset("power_on", announce=False)
    event = rec.wait_event("mcu_reset", since)
    assert "restarted" in event.message
    rec.wait_for(lambda: sim.cmd_timeout_s == pytest.approx(0.3), "the command timeout sent again")


def test_answers_to_repeated_hellos_from_a_slow_mcu_are_not_taken_for_a_reboot(rec):
    with make_sim() as mcu, McuLink(str(mcu.path), on_sample=rec.on_sample, on_event=rec.on_event):
        time.sleep(0.35)          # the stepped firmware is silent: the link resends its HostHello
        rec.wait_for(lambda: (mcu.step(0.005, wait_input_s=0.005), len(rec.samples) >= 40)[1], "samples")
        assert not [e for e in rec.events if e.kind == "mcu_reset"]


def test_clock_jump_restarts_the_mapping_without_a_reset(sim, link, rec):
    rec.wait_samples(50)
    since = len(rec.events)
    sim.jump_clock(30.0)
    rec.wait_event("clock_jump", since)
    rec.wait_samples(10)
    assert link.counters["mcu_resets"] == 0 and link.counters["clock_jumps"] == 1
    seqs = [s.seq for s in rec.samples[-10:]]
    assert seqs == list(range(seqs[0], seqs[0] + 10))


def test_missing_device_at_start_names_device_and_key_then_connects_when_it_appears(tmp_path, rec, caplog):
    path = tmp_path / "robot-mcu"
    with caplog.at_level(logging.DEBUG, logger="robotd.drivers.mcu.link"), \
            McuLink(str(path), on_sample=rec.on_sample, on_event=rec.on_event) as mcu_link:
        down = rec.wait_state(LinkState.DOWN)
        assert str(path) in down.message and "mcu.url" in down.message
        rec.wait_for(lambda: mcu_link.counters["reconnects"] >= 3, "retries")
        warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
        assert len(warnings) == 1 and str(path) in warnings[0].getMessage()     # quiet while it persists
        with SimulatedMcu(DiffDrivePlant(PlantParams()), path=path).start():
            rec.wait_state(LinkState.UP)
            rec.wait_samples(5)


def test_malformed_url_is_a_clear_reason_not_a_traceback(rec):
    with McuLink("nonsense://robot", on_sample=rec.on_sample, on_event=rec.on_event) as mcu_link:
        down = rec.wait_state(LinkState.DOWN)
        assert "'nonsense://robot'" in down.message and "mcu.url" in down.message
        rec.wait_for(lambda: mcu_link.counters["reconnects"] >= 2, "a retry")
        assert all(thread.is_alive() for thread in mcu_link._threads)


@pytest.mark.parametrize("config, threshold_s", [(LinkConfig(), 2.0 * 0.005),
                                                 (LinkConfig(stale_after_s=0.05), 0.05)])
def test_stale_odometry_when_samples_stop_and_recovery_when_they_resume(rec, config, threshold_s):
    with make_sim() as mcu, McuLink(str(mcu.path), config, on_sample=rec.on_sample,
                                    on_event=rec.on_event) as mcu_link:
        # stepped firmware: samples flow only while the test steps it
        def step_until(condition):
            return lambda: (mcu.step(0.005, wait_input_s=0.005), condition())[1]

        rec.wait_for(step_until(lambda: mcu_link.state is LinkState.UP), "handshake")
        rec.wait_for(step_until(lambda: len(rec.samples) > 3 and mcu_link.state is LinkState.UP), "samples")
        since = len(rec.events)
        stale = rec.wait_state(LinkState.STALE, since)
        quiet_s = float(stale.message.removeprefix("no encoder sample for ").removesuffix(" s"))
        assert quiet_s >= threshold_s - 0.0005          # never early (the message rounds to 1 ms)
        since = len(rec.events)
        rec.wait_for(step_until(lambda: mcu_link.state is LinkState.UP), "samples resumed")
        assert rec.wait_state(LinkState.UP, since).message == "encoder samples resumed"


def test_firmware_stops_the_motors_when_the_host_dies(sim, rec):
    with McuLink(str(sim.path), on_sample=rec.on_sample, on_event=rec.on_event) as mcu_link:
        rec.wait_state(LinkState.UP)
        mcu_link.set_velocity(0.3, 0.3)
        rec.wait_for(lambda: sim.plant.wheel_speeds_mps[0] > 0.2, "the wheels to turn")
    # the link is gone without a word: the firmware times out on its own
    rec.wait_for(lambda: sim.flags & FLAG_MOTOR_TIMEOUT and sim.plant.wheel_speeds_mps == (0.0, 0.0),
                 "the motors to stop")


def test_emergency_stop_latches_on_the_mcu_and_release_leaves_the_robot_still(sim, link, rec):
    link.set_velocity(0.3, 0.3)
    rec.wait_for(lambda: sim.plant.wheel_speeds_mps[0] > 0.2, "the wheels to turn")
    link.emergency_stop()
    rec.wait_for(lambda: link.mcu_flags & FLAG_ESTOP, "the MCU to report the e-stop")
    link.set_velocity(0.3, 0.3)                     # ignored while engaged
    rec.wait_for(lambda: sim.plant.wheel_speeds_mps == (0.0, 0.0), "the wheels to stop")
    link.emergency_stop(False)
    rec.wait_for(lambda: not link.mcu_flags & FLAG_ESTOP and not sim.flags & FLAG_MOTOR_TIMEOUT,
                 "release and commands again")
    assert sim.motor_targets_mps == (0.0, 0.0)


def test_samples_can_be_delivered_to_an_asyncio_queue(sim):
    async def main():
        queue = asyncio.Queue(maxsize=100)
        with McuLink(str(sim.path), on_sample=asyncio_sink(asyncio.get_running_loop(), queue)):
            return [await asyncio.wait_for(queue.get(), WAIT_S) for _ in range(5)]

    samples = asyncio.run(main())
    assert [s.seq for s in samples] == list(range(samples[0].seq, samples[0].seq + 5))


def test_a_socket_url_works_like_a_device_path(sim, rec):
    # A TCP bridge to the simulator's pty stands in for a networked serial server (ser2net).
    server = socket.create_server(("127.0.0.1", 0))
    device = serial.serial_for_url(str(sim.path), timeout=0)
    done = threading.Event()

    def bridge():
        conn, _ = server.accept()
        with conn:
            while not done.is_set():
                readable, _, _ = select.select([conn, device.fileno()], [], [], 0.05)
                try:
                    if device.fileno() in readable:
                        conn.sendall(device.read(device.in_waiting or 1))
                    if conn in readable:
                        data = conn.recv(4096)
                        if not data:
                            return
                        device.write(data)
                except OSError:         # the link closed its end first
                    return

    thread = threading.Thread(target=bridge, daemon=True)
    thread.start()
    try:
        url = f"socket://127.0.0.1:{server.getsockname()[1]}"
        with McuLink(url, on_sample=rec.on_sample, on_event=rec.on_event) as mcu_link:
            rec.wait_state(LinkState.UP)
            rec.wait_samples(20)
            mcu_link.set_velocity(0.2, 0.2)
            rec.wait_for(lambda: sim.plant.pose[0] > 0.02, "commands over the socket to move the plant")
    finally:
        done.set()
        thread.join(5.0)
        server.close()
        device.close()


def test_bad_link_config_names_the_field():
    with pytest.raises(ValueError, match="command_period_s"):
        LinkConfig(cmd_timeout_s=0.02, command_period_s=0.05)
    with pytest.raises(ValueError, match="stale_after_periods"):
        LinkConfig(stale_after_periods=0)
    with pytest.raises(ValueError, match="stale_after_s"):
        LinkConfig(stale_after_s=float("inf"))

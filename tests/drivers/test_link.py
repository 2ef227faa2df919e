"""The real link against the simulated MCU over a real pty: samples, commands and every MCU fault."""

import asyncio
import logging
import math
import os
import select
import socket
import threading
import time
import tty

import pytest
import serial

from robotd.drivers.mcu.link import (
    LinkConfig,
    LinkEventKind,
    LinkState,
    McuLink,
    asyncio_sink,
    ramp_toward,
)
from robotd.drivers.mcu.protocol import (
    FLAG_ESTOP,
    FLAG_MOTOR_FAULT,
    FLAG_MOTOR_TIMEOUT,
    FLAG_RESET_POWER_ON,
    FLAG_RESET_WATCHDOG,
    Decoder,
    EncoderReport,
    HostHello,
    McuHello,
    Status,
    encode,
)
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

    def states(self, since=0):
        return [e.state for e in self.events[since:] if e.kind == "state"]

    def count(self, kind, since=0):
        return sum(e.kind == kind for e in self.events[since:])


def step_until(mcu, condition):
    """A wait_for predicate that steps a hand-driven firmware one period first."""
    return lambda: (mcu.step(0.005, wait_input_s=0.005), condition())[1]


def assert_every_report_accounted_for(link, samples):
    """Between the first and the last sample delivered, each report was delivered once or counted lost.

    Closes the link first: a running link counts a sample just before it delivers it.
    """
    link.close()
    seqs = [s.seq for s in samples]
    assert len(set(seqs)) == len(seqs), "a sample was delivered twice"
    span = (seqs[-1] - seqs[0]) % 2**16 + 1
    assert link.counters["samples"] == len(seqs)
    assert len(seqs) + link.counters["samples_lost"] == span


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
    assert all(b.t_received_s >= a.t_received_s for a, b in zip(samples, samples[1:]))
    assert all(math.isfinite(s.t_received_s) and s.t_received_s - s.t_s < 1.0 for s in samples)
    assert link.mcu_hello.sample_period_us == 5000 and link.mcu_hello.boot_id == sim.boot_id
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


def test_a_persisting_unknown_type_is_one_event_and_counted_every_time(sim, link, rec):
    since = len(rec.events)
    for _ in range(6):
        sim.send_unknown_type(0x7E)
        rec.wait_samples(40)                    # 0.2 s apart: over a second in all
    rec.wait_for(lambda: link.counters["unknown_type"] == 6, "all six counted")
    assert rec.count("protocol_error", since) == 1


def test_bad_frames_the_mcu_reports_are_counted_not_announced_each_time(sim, link, rec):
    since = len(rec.events)
    for _ in range(3):
        with link._write_lock:                  # line noise on the way to the MCU
            link._port.write(b"\x00\x05junk\x00")
        rec.wait_for(lambda: sim._decoder.errors["crc"] + sim._decoder.errors["framing"] >= 1, "the MCU to see it")
        rec.wait_samples(30)
    rec.wait_for(lambda: link.counters["mcu_rx_errors"] >= 1, "the MCU's report")
    assert not [e for e in rec.events[since:] if e.kind == "mcu_status" and "rx_errors" in e.message]
    assert_connection_kept(link, rec, since)


def test_wrong_protocol_version_gives_a_clear_reason_and_retries_with_one_down_event(rec):
    with make_sim(protocol_major=2, protocol_minor=1).start() as mcu, \
            McuLink(str(mcu.path), on_sample=rec.on_sample, on_event=rec.on_event) as mcu_link:
        down = rec.wait_state(LinkState.DOWN)
        assert "protocol 2.1" in down.message and "1.1" in down.message
        assert "update the firmware" in mcu_link.reason
        rec.wait_for(lambda: mcu_link.counters["reconnects"] >= 4, "retries")
        assert rec.samples == [] and mcu.commands_received == 0
        # one event while the same failure persists: no connecting/handshaking/down per retry
        assert rec.states() == [LinkState.CONNECTING, LinkState.HANDSHAKING, LinkState.DOWN]


def test_an_mcu_that_never_answers_gives_one_down_event_however_often_it_is_retried(rec):
    with make_sim() as mcu, McuLink(str(mcu.path), LinkConfig(handshake_timeout_s=0.1, backoff_max_s=0.05),
                                    on_sample=rec.on_sample, on_event=rec.on_event) as mcu_link:
        down = rec.wait_state(LinkState.DOWN)         # the hand-stepped firmware stays silent
        assert "did not answer the handshake" in down.message
        rec.wait_for(lambda: mcu_link.counters["reconnects"] >= 5, "retries")
        assert rec.count("state") == 3
        rec.wait_for(step_until(mcu, lambda: LinkState.UP in rec.states()), "the MCU to answer at last")
        assert rec.states()[2:4] == [LinkState.DOWN, LinkState.UP]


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


def test_a_reboot_while_unplugged_whose_uptime_passes_the_old_one_is_caught_by_the_boot_id(sim, link, rec):
    rec.wait_samples(50)
    before = rec.samples[-1]
    lost_before = link.counters["samples_lost"]
    since = len(rec.events)
    sim.unplug()
    rec.wait_state(LinkState.DOWN, since)
    sim.reset("watchdog")              # self-powered: the firmware reboots and keeps running unplugged
    rec.wait_for(lambda: sim.mcu_time_us > before.mcu_time_us + 200_000, "the new uptime to pass the old")
    count = len(rec.samples)
    replugged_s = time.monotonic()
    sim.replug()
    event = rec.wait_event("mcu_reset", since)
    assert "boot id" in event.message and "reset_watchdog" in event.message
    assert event.kind is LinkEventKind.MCU_RESET
    rec.wait_samples(20, "samples after the replug")
    after = rec.samples[count:]
    # the clock mapping started over: no sample stamped before it was taken, no clock jump later
    assert min(s.t_s for s in after) >= replugged_s
    assert after[0].mcu_time_us > before.mcu_time_us            # the case timestamps alone cannot tell
    assert link.counters["samples_lost"] == lost_before      # a restart is not a gap
    assert link.counters["mcu_resets"] == 1 and link.counters["clock_jumps"] == 0
    assert [s.seq for s in after] == list(range(after[0].seq, after[0].seq + len(after)))


def test_a_protocol_1_0_firmware_is_still_accepted_and_its_live_reboots_caught(rec):
    with make_sim(protocol_minor=0).start() as mcu, \
            McuLink(str(mcu.path), LinkConfig(cmd_timeout_s=0.3), on_sample=rec.on_sample,
                    on_event=rec.on_event) as mcu_link:
        rec.wait_state(LinkState.UP)
        rec.wait_samples(50)
        assert mcu_link.mcu_hello.protocol_minor == 0 and mcu_link.mcu_hello.boot_id is None
        since = len(rec.events)
        mcu.reset("brownout")
        rec.wait_event("mcu_reset", since)
        rec.wait_for(lambda: mcu.cmd_timeout_s == pytest.approx(0.3), "the command timeout sent again")
        assert mcu_link.counters["mcu_resets"] == 1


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


def test_a_silent_reset_that_keeps_the_clock_running_is_caught_from_the_sequence(sim, link, rec):
    rec.wait_samples(100)
    since = len(rec.events)
    count = len(rec.samples)
    sim.reset("watchdog", announce=False, clock_continues=True)
    event = rec.wait_event("mcu_reset", since)
    # from the sequence, or from the heartbeat's Status showing a reset cause, whichever comes first
    assert "sequence restarted" in event.message or "reset cause again (reset_watchdog)" in event.message
    rec.wait_samples(20)
    counters = link.counters
    assert counters["mcu_resets"] == 1 and counters["samples_lost"] == 0      # not 65000 lost
    after = [s.seq for s in rec.samples[count:]]
    assert after[after.index(0):] == list(range(len(after) - after.index(0)))
    rec.wait_for(lambda: sim.cmd_timeout_s == pytest.approx(0.3), "the command timeout sent again")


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


def test_the_default_stale_threshold_outlasts_a_16_ms_bridge_latency_timer():
    period_us = 5000
    assert LinkConfig().stale_threshold_s(period_us) >= 0.016 + 2 * period_us * 1e-6
    assert LinkConfig(transport_latency_s=0.0, stale_after_periods=3).stale_threshold_s(period_us) == 0.015
    assert LinkConfig(stale_after_s=0.2).stale_threshold_s(period_us) == 0.2


@pytest.mark.parametrize("config, threshold_s", [(LinkConfig(), 0.03 + 2.0 * 0.005),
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


def _block_the_loop_until(condition, what):
    """Hold the event loop's thread (as a slow handler would) until ``condition()``."""
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.005)


def test_the_asyncio_sink_delivers_everything_since_the_last_wake_up_in_one(sim):
    async def main():
        queue = asyncio.Queue()
        sink = asyncio_sink(asyncio.get_running_loop(), queue)
        with McuLink(str(sim.path), on_sample=sink, on_event=sink) as mcu_link:
            _block_the_loop_until(lambda: len(sink._pending) >= 30, "30 samples to wait")
            wakeups = sink.wakeups
            await asyncio.sleep(0)                 # one turn of the loop
            assert sink.wakeups == wakeups + 1 and queue.qsize() >= 30
            items = [queue.get_nowait() for _ in range(queue.qsize())]
            return items, sink, mcu_link.counters

    items, sink, counters = asyncio.run(main())
    samples = [item for item in items if not hasattr(item, "kind")]
    events = [item for item in items if hasattr(item, "kind")]
    assert events and events[0].kind == "state"       # events and samples share the sink, in order
    assert [s.seq for s in samples] == list(range(samples[0].seq, samples[0].seq + len(samples)))
    assert sink.wakeups < sink.delivered and sink.dropped == 0 and counters["sink_dropped"] == 0


def test_the_asyncio_sink_counts_what_it_drops_and_never_drops_events(sim):
    async def main():
        queue = asyncio.Queue()
        sink = asyncio_sink(asyncio.get_running_loop(), queue, max_items=10)
        with McuLink(str(sim.path), on_sample=sink, on_event=sink) as mcu_link:
            _block_the_loop_until(lambda: sink.dropped >= 20, "the consumer to fall behind")
            sim.send_unknown_type()                # an event while the sink is full
            _block_the_loop_until(lambda: any(getattr(i, "kind", "") == "protocol_error" for i in sink._pending),
                                  "the protocol_error event")
            await asyncio.sleep(0)
            items = [queue.get_nowait() for _ in range(queue.qsize())]
            return items, sink.dropped, mcu_link.counters

    items, dropped, counters = asyncio.run(main())
    samples = [item for item in items if not hasattr(item, "kind")]
    assert len(items) >= 10 and len(samples) <= 10 and dropped >= 20
    assert counters["sink_dropped"] >= 20 and counters["samples"] >= len(samples) + 20
    assert any(getattr(item, "kind", None) == "protocol_error" for item in items)


def test_samples_in_the_same_read_as_the_mcu_hello_are_kept(rec):
    # A bridge with a 16 ms latency timer hands over the McuHello together with the samples
    # around it, in one read.
    with make_sim(bridge_latency_s=0.016) as mcu, McuLink(str(mcu.path), on_sample=rec.on_sample,
                                                         on_event=rec.on_event) as mcu_link:
        rec.wait_state(LinkState.HANDSHAKING)         # the port is open: nothing sent from here is lost
        rec.wait_for(step_until(mcu, lambda: len(rec.samples) >= 40), "samples")
        seqs = [s.seq for s in rec.samples]
        assert seqs == list(range(len(seqs)))         # from the firmware's first report on, none missing
        assert mcu_link.counters["samples_lost"] == 0 and mcu_link.counters["samples"] == len(seqs)


def test_replugs_through_a_batching_bridge_lose_nothing_uncounted(rec):
    with make_sim(bridge_latency_s=0.016).start() as mcu, \
            McuLink(str(mcu.path), LinkConfig(backoff_max_s=0.1), on_sample=rec.on_sample,
                    on_event=rec.on_event) as mcu_link:
        rec.wait_state(LinkState.UP)
        for _ in range(3):
            rec.wait_samples(20)
            since = len(rec.events)
            mcu.unplug()
            rec.wait_state(LinkState.DOWN, since)
            mcu.replug()
            rec.wait_state(LinkState.UP, since)
        rec.wait_samples(20)
        assert_every_report_accounted_for(mcu_link, rec.samples)
        assert mcu_link.counters["samples_duplicate"] == mcu_link.counters["mcu_resets"] == 0


def test_duplicated_reports_are_dropped_and_counted_not_taken_for_a_wrap(sim, link, rec):
    for back in (0, 0, 3, 10, 0):
        sim.send_duplicate(back)
        rec.wait_samples(2)
    rec.wait_samples(10)
    counters = link.counters
    assert counters["samples_duplicate"] == 5
    assert counters["samples_lost"] == 0 and counters["samples_out_of_order"] == 0
    assert counters["mcu_resets"] == counters["clock_jumps"] == 0
    assert all(b.t_s > a.t_s and b.seq == (a.seq + 1) % 2**16 for a, b in zip(rec.samples, rec.samples[1:]))


def test_a_late_report_is_dropped_and_counted_out_of_order_after_its_gap_was_counted_lost(sim, link, rec):
    sim.hold_next_report(3)
    rec.wait_samples(10)
    sim.hold_next_report(1)
    rec.wait_samples(10)
    counters = link.counters
    assert counters["samples_lost"] == 2 and counters["samples_out_of_order"] == 2
    assert counters["samples_duplicate"] == 0 and counters["mcu_resets"] == 0
    assert all(b.t_s > a.t_s for a, b in zip(rec.samples, rec.samples[1:]))
    assert_every_report_accounted_for(link, rec.samples)


def test_commands_never_write_on_the_callers_thread(sim, link, rec):
    link.set_velocity(0.3, 0.3)
    rec.wait_for(lambda: sim.plant.wheel_speeds_mps[0] > 0.1, "the wheels to turn")
    with link._write_lock:                  # as if a write to a stuck port were in progress
        caller = threading.Thread(target=lambda: (link.set_velocity(0.1, 0.1), link.emergency_stop()))
        caller.start()
        caller.join(WAIT_S)
        assert not caller.is_alive()        # returned although the port is busy
        assert not sim.flags & FLAG_ESTOP
    rec.wait_for(lambda: sim.flags & FLAG_ESTOP and link.mcu_flags & FLAG_ESTOP, "the e-stop to reach the MCU")
    rec.wait_for(lambda: link.counters["estops_sent"] >= 1, "the ticker to count it")   # counted after the write


def test_after_the_mcu_stops_the_motors_by_itself_commands_ramp_up_from_rest(sim, link, rec):
    link.set_velocity(0.5, 0.5)
    rec.wait_for(lambda: sim.command_log and sim.command_log[-1][1].left_mps == 0.5, "full speed")
    sim.set_motor_fault(True)
    rec.wait_for(lambda: link.mcu_flags & FLAG_MOTOR_FAULT, "the fault reported")
    applied = sim.commands_received
    sim.set_motor_fault(False)
    rec.wait_for(lambda: sim.commands_received > applied, "commands applied again")
    first = [command for _, command in sim.command_log][applied - sim.commands_received]
    assert 0.0 <= first.left_mps < 0.2                 # the ramp restarted, no step to 0.5 m/s


def test_event_kinds_are_an_enum_equal_to_their_old_strings(link, rec):
    event = rec.events[0]
    assert isinstance(event.kind, LinkEventKind) and event.kind is LinkEventKind.STATE
    assert event.kind == "state" and f"{event.kind}" == "state"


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


class ScriptedMcu:
    """The MCU end of a real pty, played by the test frame by frame (for sequences the simulated
    firmware cannot produce, such as a reset cause reappearing while the sequence runs on)."""

    def __init__(self):
        self.master_fd, slave_fd = os.openpty()
        tty.setraw(slave_fd)
        self.path = os.ttyname(slave_fd)
        self._slave_fd = slave_fd            # kept open, so the master never reads EIO
        self.decoder = Decoder()
        self.seq = 0

    def wait_for(self, cls):
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            if select.select([self.master_fd], [], [], 0.05)[0]:
                found = [m for m in self.decoder.feed(os.read(self.master_fd, 4096)) if isinstance(m, cls)]
                if found:
                    return found[-1]
        raise AssertionError(f"the link never sent a {cls.__name__}")

    def send(self, *messages):
        os.write(self.master_fd, b"".join(encode(m) for m in messages))

    def reports(self, count):
        for _ in range(count):
            self.send(EncoderReport(self.seq, 1000 + 5000 * self.seq, 0, 0))
            self.seq += 1
            time.sleep(0.005)

    def close(self):
        os.close(self.master_fd)
        os.close(self._slave_fd)


def test_a_reset_cause_reappearing_after_the_host_cleared_it_is_a_reboot(rec):
    mcu = ScriptedMcu()
    try:
        with McuLink(mcu.path, on_sample=rec.on_sample, on_event=rec.on_event) as mcu_link:
            hello = mcu.wait_for(HostHello)
            mcu.send(McuHello(1, 1, 1, 0, 0, hello.cmd_timeout_ms, 5000, 7, FLAG_RESET_POWER_ON),
                     Status(0, FLAG_MOTOR_TIMEOUT, 0, 0))          # reset cause cleared by the HostHello
            rec.wait_state(LinkState.UP)
            mcu.reports(10)
            mcu.send(Status(60_000, FLAG_MOTOR_TIMEOUT | FLAG_RESET_WATCHDOG, 0, 0))
            event = rec.wait_event("mcu_reset")
            assert "reset cause again (reset_watchdog)" in event.message
            mcu.wait_for(HostHello)                                # the link reconfigures the MCU
            mcu.send(Status(65_000, FLAG_MOTOR_TIMEOUT | FLAG_RESET_WATCHDOG, 0, 0))   # before it took it
            mcu.reports(5)
            rec.wait_for(lambda: len(rec.samples) == 15, "all 15 samples")
            assert mcu_link.counters["mcu_resets"] == 1                # the stale Status is no second one
    finally:
        mcu.close()


def test_reports_lost_over_longer_than_the_stale_allowance_are_announced_before_the_next_sample(rec):
    # a stalled host lets the MCU's transmit buffer overflow: reports vanish, and when the host runs
    # again the next report comes with the ticks that ran on; the event tells odometry to bridge
    # the gap (whether or not the link saw the silence as stale: a stalled host does not)
    mcu = ScriptedMcu()
    order = []
    rec_event, rec_sample = rec.on_event, rec.on_sample

    def on_event(event):
        order.append(("event", event.kind))
        rec_event(event)

    def on_sample(sample):
        order.append(("sample", sample.seq))
        rec_sample(sample)
    try:
        with McuLink(mcu.path, on_sample=on_sample, on_event=on_event) as mcu_link:
            hello = mcu.wait_for(HostHello)
            mcu.send(McuHello(1, 1, 1, 0, 0, hello.cmd_timeout_ms, 5000, 7, 0))
            rec.wait_state(LinkState.UP)
            mcu.reports(10)
            mcu.seq += 2                     # 15 ms of reports lost: within the allowance, only counted
            mcu.reports(5)
            mcu.seq += 200                   # 1 s of reports lost
            time.sleep(1.0)                  # (the host's clock runs on with the MCU's)
            mcu.reports(5)
            rec.wait_for(lambda: len(rec.samples) == 20, "all 20 samples")
            assert mcu_link.counters["samples_lost"] == 202
    finally:
        mcu.close()
    lost = [i for i, item in enumerate(order) if item == ("event", LinkEventKind.SAMPLES_LOST)]
    assert len(lost) == 1
    assert next(item for item in order[lost[0]:] if item[0] == "sample") == ("sample", 217)   # before the gap's end
    event = next(e for e in rec.events if e.kind == LinkEventKind.SAMPLES_LOST)
    assert "200 encoder report(s) lost over 1.005 s" in event.message


def test_a_turn_whose_reports_were_lost_keeps_its_angle_through_the_localiser():
    # the daemon and robotd-replay apply a samples_lost event through Localiser.apply_event
    from robotd.fusion.estimator import Estimator, FusionConfig
    from robotd.localiser import Localiser

    config = FusionConfig()
    m_per_tick = 2 * math.pi * config.wheel_radius_m / config.ticks_per_rev
    per_sample = 6                              # 200 Hz: each wheel 0.18 m/s, opposite ways
    yaw_per_sample = 2 * per_sample * m_per_tick / config.wheel_base_m

    base = 1_000_000                            # tick counters are unsigned: the left one counts down from here

    def turn(localiser, t0_s, ticks0, n, gap_samples=0, event=None):
        t_s = [t0_s + 0.005 * (i + 1 + (gap_samples if i else 0)) for i in range(n)]
        ticks = [ticks0 + per_sample * (i + 1 + (gap_samples if i else 0)) for i in range(n)]
        if event:
            localiser.add_encoders(t_s[:1], [base - ticks[0]], [base + ticks[0]])    # the sample before the gap
            localiser.apply_event(event, {})
            t_s, ticks = t_s[1:], ticks[1:]
        localiser.add_encoders(t_s, [base - k for k in ticks], [base + k for k in ticks])
        return localiser.estimator.estimate.state[2]

    turned = {}
    for event in ("link_stale", "samples_lost"):          # an event that changes nothing, and the one that bridges
        localiser = Localiser(Estimator(config))
        localiser.add_encoders([0.0], [base], [base])
        assert turn(localiser, 0.0, 0, 100) == pytest.approx(100 * yaw_per_sample, rel=1e-6)
        turned[event] = turn(localiser, 0.5, 600, 100, gap_samples=160, event=event)     # 0.8 s lost
    true_yaw = math.remainder(360 * yaw_per_sample, 2 * math.pi)
    assert turned["samples_lost"] == pytest.approx(true_yaw, abs=1e-6)
    assert abs(math.remainder(true_yaw - turned["link_stale"], 2 * math.pi)) > 150 * yaw_per_sample   # the angle lost

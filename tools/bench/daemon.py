"""Benchmark of the daemon against ``robotd --sim``: pose latency, CPU, flood, teleop kill, SIGKILL.

One ``robotd --sim`` (200 Hz encoders, 30 fps 640x480 frames from the simulator child, recording
into a temporary directory) is measured, from ``--settle-s`` after its ``ready``, in four phases,
each against the targets of issue 9:

1. **latency and CPU**: a local subscriber takes every ``pose`` for ``--duration-s`` and computes,
   per pose, ``time.monotonic()`` at receipt minus the pose's ``t_s`` (the newest encoder sample it
   includes, host monotonic: the same clock); p50 and p99. The daemon's CPU share is the growth of
   ``utime + stime`` in ``/proc/PID/stat`` of the daemon process alone (the simulator is a child,
   whose time is not in those fields) over the wall time. Targets: p50 <= 2 ms, p99 <= 10 ms, CPU
   <= 60 % of one core.
2. **flood**: the same, while another process keeps a subscriber to every topic that never reads
   and sends ``status`` requests from a DEALER at ``--flood-rate-hz`` (10 000/s). Target: p99
   within 2x of phase 1.
3. **teleop kill**: ``--trials`` times, a client process drives with ``velocity`` requests (renewed
   at 5x the TTL's rate) and is SIGKILLed while driving; the time from its last request to the
   simulated MCU's motor targets at zero (the simulator's ``truth`` stream carries them) is
   measured. Target: max <= TTL + 0.1 s. The truth stream comes at 50 Hz, so each figure may be
   up to 20 ms late.
4. **SIGKILL while recording**: the daemon is SIGKILLed; ``robotd-dump LOG info`` runs on its logs,
   and every record received more than 1 s before the kill must be there and intact (no sequence
   hole, damage only in the torn tail). Also checks that the simulator child died with it.

    .venv/bin/python -m robotd.tools.bench.daemon [--duration-s 60] [--trials 20] [--json OUT]
    .venv/bin/python -m robotd.tools.bench.daemon --robotd "nice -n -5 .venv/bin/robotd"   # as the unit runs it

The figures depend on the machine and on what else runs on it: the project's are from a shared
2-core machine (README), and the table ends with the machine's load average at start and end.
The teleop figures are the daemon's TTL, its 50 Hz safety tick and the link's command period, then
(for "targets at zero") the link's ramp down at its acceleration limit, then the motors' own.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zmq

from robotd.daemon_child import DaemonChild, DaemonNotReady

READY_TIMEOUT_S = 300.0        # a cold numba cache compiles the kernels first
REQUEST_TIMEOUT_S = 5.0
_CLOCK_TICKS_PER_S = os.sysconf("SC_CLK_TCK")
_SPAWN = multiprocessing.get_context("spawn")   # no fork of a process with ZeroMQ threads


class BenchError(Exception):
    """The benchmark cannot go on (the daemon did not start, a phase cannot be measured)."""


# --------------------------------------------------------------------------- the daemon process
class Daemon(DaemonChild):
    """A running ``robotd --sim`` and the endpoints it printed."""

    @property
    def pub(self) -> str:
        return self.endpoints["api.pub"]

    @property
    def cmd(self) -> str:
        return self.endpoints["api.cmd"]

    @property
    def truth(self) -> str:
        return self.endpoints["truth"]

    def cpu_s(self) -> float:
        """User + system CPU seconds of the daemon process itself (children excluded)."""
        return process_cpu_s(self.process.pid)

    def children(self) -> list[int]:
        """Process ids whose parent is the daemon."""
        return child_pids(self.process.pid)


def process_cpu_s(pid: int) -> float:
    """utime + stime of one process from ``/proc/PID/stat``, seconds."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    fields = stat[stat.rindex(")") + 2:].split()   # the command name may hold spaces
    return (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS_PER_S   # fields 14 and 15 of stat


def child_pids(pid: int) -> list[int]:
    """Living children of ``pid`` (every thread's ``children`` list in /proc)."""
    children: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            children.extend(int(text) for text in (task / "children").read_text().split())
        except OSError:
            continue   # a thread that ended meanwhile
    return children


def start_daemon(command: list[str], log_dir: Path, work_dir: Path) -> Daemon:
    """Start ``COMMAND --sim --log-dir LOG_DIR`` and wait for its endpoints and ``ready``."""
    daemon = Daemon([*command, "--sim", "--log-dir", str(log_dir)], work_dir / "robotd.stderr")
    try:
        daemon.wait_ready(READY_TIMEOUT_S, required=("api.pub", "api.cmd", "truth"))
    except DaemonNotReady as exc:
        daemon.stop()
        raise BenchError(str(exc)) from None
    return daemon


# --------------------------------------------------------------------------- phase 1 and 2: latency
@dataclass
class LatencyFigures:
    """Pose latency and daemon CPU over one window."""

    poses: int
    missed_poses: int        # pose seq numbers never received (dropped on the way)
    p50_ms: float
    p99_ms: float
    max_ms: float
    daemon_cpu_percent: float
    window_s: float
    inside_p50_ms: float     # sample -> publish inside the daemon: median of its status reports' p50
    inside_p99_ms: float     # and of their p99 (each over the daemon's last 2000 poses)


def measure_latency(daemon: Daemon, duration_s: float, context: zmq.Context) -> LatencyFigures:
    """Receive every ``pose`` for ``duration_s``; latency = receipt - ``t_s`` (both host monotonic)."""
    socket = context.socket(zmq.SUB)
    socket.setsockopt(zmq.RCVHWM, 100_000)
    socket.setsockopt(zmq.SUBSCRIBE, b"pose")
    socket.setsockopt(zmq.SUBSCRIBE, b"status")
    socket.connect(daemon.pub)
    try:
        if not socket.poll(int(REQUEST_TIMEOUT_S * 1000)):
            raise BenchError(f"no pose from {daemon.pub} within {REQUEST_TIMEOUT_S:g} s")
        socket.recv_multipart()   # the subscription is live from here on
        latencies_s: list[float] = []
        seqs: list[int] = []
        inside_ms: list[tuple[float, float]] = []
        cpu0_s, t0_s = daemon.cpu_s(), time.monotonic()
        end_s = t0_s + duration_s
        while (now_s := time.monotonic()) < end_s:
            if not socket.poll(max(1, int((end_s - now_s) * 1000))):
                continue
            topic, payload = socket.recv_multipart()
            received_s = time.monotonic()
            body = msgpack.unpackb(payload, raw=False)
            if topic == b"status":
                inside = body.get("latency") or {}
                if inside.get("p99_ms") is not None:
                    inside_ms.append((float(inside["p50_ms"]), float(inside["p99_ms"])))
                continue
            latencies_s.append(received_s - float(body["t_s"]))
            seqs.append(int(body["seq"]))
        cpu1_s, t1_s = daemon.cpu_s(), time.monotonic()
    finally:
        socket.close(linger=0)
    if not latencies_s:
        raise BenchError(f"no pose within {duration_s:g} s")
    ms = np.asarray(latencies_s) * 1e3
    missed = int(np.sum(np.clip(np.diff(seqs) - 1, 0, None))) if len(seqs) > 1 else 0
    inside = np.median(np.asarray(inside_ms), axis=0) if inside_ms else (math.nan, math.nan)
    return LatencyFigures(len(ms), missed, float(np.percentile(ms, 50)), float(np.percentile(ms, 99)),
                          float(ms.max()), 100.0 * (cpu1_s - cpu0_s) / (t1_s - t0_s), t1_s - t0_s,
                          float(inside[0]), float(inside[1]))


@dataclass
class FloodFigures:
    """What the flooding client achieved."""

    sent_per_s: float
    replies_per_s: float
    ok_replies: int
    error_replies: int
    first_error: str | None


def flood(cmd_endpoint: str, pub_endpoint: str, rate_hz: float, duration_s: float, results) -> None:
    """Child process: a subscriber to everything that never reads, and ``status`` requests at ``rate_hz``."""
    context = zmq.Context()
    idle = context.socket(zmq.SUB)
    idle.setsockopt(zmq.SUBSCRIBE, b"")
    idle.connect(pub_endpoint)              # never read: its queues fill, then the daemon must drop
    dealer = context.socket(zmq.DEALER)
    dealer.setsockopt(zmq.SNDHWM, 1_000_000)
    dealer.connect(cmd_endpoint)
    sent = ok = errors = 0
    first_error = None
    t0_s = time.monotonic()
    while (now_s := time.monotonic()) < t0_s + duration_s:
        for _ in range(int((now_s - t0_s) * rate_hz) - sent):
            dealer.send(msgpack.packb({"v": 1, "id": sent, "cmd": "status", "args": {}}))
            sent += 1
        while dealer.poll(0):
            reply = msgpack.unpackb(dealer.recv(), raw=False)
            if reply.get("ok"):
                ok += 1
            else:
                errors += 1
                first_error = first_error or str(reply.get("error"))
        time.sleep(0.001)
    elapsed_s = time.monotonic() - t0_s
    results.put(FloodFigures(sent / elapsed_s, (ok + errors) / elapsed_s, ok, errors, first_error))
    context.destroy(linger=0)


def measure_under_flood(daemon: Daemon, duration_s: float, rate_hz: float,
                        context: zmq.Context) -> tuple[LatencyFigures, FloodFigures]:
    """Phase 2: the latency window while a separate process floods and never reads."""
    results = _SPAWN.Queue()
    flooder = _SPAWN.Process(target=flood, args=(daemon.cmd, daemon.pub, rate_hz, duration_s + 4.0, results),
                             name="flood")
    flooder.start()
    try:
        time.sleep(2.0)   # the flood is running and the idle subscriber's queues have filled
        latency = measure_latency(daemon, duration_s, context)
        figures = results.get(timeout=duration_s + 60.0)
    finally:
        flooder.join(timeout=30)
        if flooder.is_alive():
            flooder.kill()
    return latency, figures


# --------------------------------------------------------------------------- phase 3: teleop kill
@dataclass(frozen=True)
class WheelState:
    """One ``truth`` message's view of the simulated MCU's motors."""

    t_s: float
    target_mps: float       # the larger magnitude of the two speeds the firmware drives toward
    speed_mps: float        # the larger magnitude of the two motors' actual speeds


class TruthWatcher:
    """Collects the simulator's ``truth`` stream (motor targets and speeds) on a thread of its own."""

    def __init__(self, endpoint: str, context: zmq.Context) -> None:
        self._socket = context.socket(zmq.SUB)
        self._socket.setsockopt(zmq.RCVHWM, 100_000)
        self._socket.setsockopt(zmq.SUBSCRIBE, b"truth")
        self._socket.connect(endpoint)
        self.states: list[WheelState] = []
        self._times_s: list[float] = []
        self._changed = threading.Condition()
        self._stop = threading.Event()
        self.problem: str | None = None
        self._thread = threading.Thread(target=self._run, name="truth", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self._socket.poll(100):
                continue
            _topic, payload = self._socket.recv_multipart()
            body = msgpack.unpackb(payload, raw=False)
            try:
                target_mps = max(abs(float(body["left_cmd_mps"])), abs(float(body["right_cmd_mps"])))
                speed_mps = max(abs(float(body["left_mps"])), abs(float(body["right_mps"])))
            except KeyError as exc:
                self.problem = f"the simulator's truth messages carry no {exc} (motor targets and speeds)"
                target_mps = speed_mps = math.nan
            state = WheelState(float(body["t_s"]), target_mps, speed_mps)
            with self._changed:
                self.states.append(state)
                self._times_s.append(state.t_s)
                self._changed.notify_all()

    def first(self, predicate: Callable[[WheelState], bool], after_s: float, timeout_s: float) -> WheelState | None:
        """The first state later than ``after_s`` that satisfies ``predicate``, waiting up to ``timeout_s``."""
        def found() -> WheelState | None:
            start = bisect.bisect_right(self._times_s, after_s)
            return next((s for s in self.states[start:] if predicate(s)), None)
        with self._changed:
            self._changed.wait_for(lambda: found() is not None or self.problem is not None, timeout_s)
            if self.problem is not None:
                raise BenchError(self.problem)
            return found()

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self._socket.close(linger=0)


def teleop(cmd_endpoint: str, linear_mps: float, ttl_s: float, last_send_s, first_reply) -> None:
    """Child process: drive with ``velocity`` requests renewed 5x per TTL until killed.

    ``last_send_s`` (shared memory, survives the SIGKILL) is set after each send, so a kill between
    a send and the update makes the measured stop time longer, never shorter.
    """
    context = zmq.Context()
    dealer = context.socket(zmq.DEALER)
    dealer.connect(cmd_endpoint)
    replied = False
    for request_id in range(10**9):
        args = {"linear_mps": linear_mps, "angular_radps": 0.0, "ttl_s": ttl_s}
        dealer.send(msgpack.packb({"v": 1, "id": request_id, "cmd": "velocity", "args": args}))
        last_send_s.value = time.monotonic()
        while dealer.poll(0):
            reply = msgpack.unpackb(dealer.recv(), raw=False)
            if not replied or not reply.get("ok"):
                first_reply.put(reply)
                replied = True
        time.sleep(ttl_s / 5)


@dataclass
class TeleopFigures:
    """Teleop client SIGKILLed while driving: seconds from its last request to three moments at the MCU."""

    trials: int
    ttl_s: float
    stop_began_s: list[float] = field(default_factory=list)   # the motor targets start to fall
    zero_s: list[float] = field(default_factory=list)         # they reach zero (after the link's ramp)
    standstill_s: list[float] = field(default_factory=list)   # the wheels are at rest


def teleop_kill_trial(daemon: Daemon, watcher: TruthWatcher, linear_mps: float, ttl_s: float) -> tuple[float, float, float]:
    """One trial: seconds from the last request to the stop beginning, the targets at zero, standstill."""
    last_send_s = _SPAWN.Value("d", math.nan)
    replies = _SPAWN.Queue()
    client = _SPAWN.Process(target=teleop, args=(daemon.cmd, linear_mps, ttl_s, last_send_s, replies), name="teleop")
    started_s = time.monotonic()
    client.start()
    try:
        driving = watcher.first(lambda s: s.target_mps >= abs(linear_mps) - 1e-9, started_s, timeout_s=30.0)
        if driving is None:
            reply = replies.get(timeout=1.0) if not replies.empty() else "no reply"
            raise BenchError(f"the teleop client never got the wheels moving; the daemon answered: {reply}")
        time.sleep(0.5)
    finally:
        client.kill()
        client.join()
    t_last_s = last_send_s.value
    began = watcher.first(lambda s: s.target_mps < abs(linear_mps) - 1e-9, t_last_s, timeout_s=ttl_s + 10.0)
    zero = watcher.first(lambda s: s.target_mps == 0.0, t_last_s, timeout_s=ttl_s + 10.0)
    rest = watcher.first(lambda s: s.speed_mps == 0.0, t_last_s, timeout_s=ttl_s + 10.0)
    if began is None or zero is None or rest is None:
        raise BenchError(f"the wheels were still driven {ttl_s + 10:g} s after the teleop client died")
    return began.t_s - t_last_s, zero.t_s - t_last_s, rest.t_s - t_last_s


def measure_teleop_kill(daemon: Daemon, trials: int, ttl_s: float, linear_mps: float,
                        context: zmq.Context) -> TeleopFigures:
    """Phase 3: ``trials`` kills, driving forward and back in turn so the robot stays put."""
    watcher = TruthWatcher(daemon.truth, context)
    figures = TeleopFigures(trials, ttl_s)
    try:
        for trial in range(trials):
            began_s, zero_s, rest_s = teleop_kill_trial(daemon, watcher, linear_mps if trial % 2 == 0 else -linear_mps, ttl_s)
            figures.stop_began_s.append(began_s)
            figures.zero_s.append(zero_s)
            figures.standstill_s.append(rest_s)
            time.sleep(0.2)
    finally:
        watcher.close()
    return figures


# --------------------------------------------------------------------------- phase 4: SIGKILL
@dataclass
class KillFigures:
    """The logs after a SIGKILL of the recording daemon."""

    files: int
    records: int
    newest_record_age_s: float     # kill time - host time of the newest intact record
    old_poses_published: int       # poses received by a subscriber more than 1 s before the kill
    old_poses_missing: int         # of those, not in the log (must be 0)
    sequence_holes: int            # records missing between intact ones (must be 0)
    damage_before_tail: int        # damaged ranges followed by intact records (must be 0)
    tail_damage_bytes: int         # the torn last record(s), if any
    dump_info_exit: int            # robotd-dump LOG info exit status per file, worst
    orphans: list[int]             # simulator processes that outlived the daemon (must be none)

    @property
    def intact(self) -> bool:
        """Every record older than 1 s at the kill is in the log and intact."""
        return (self.old_poses_published > 0 and self.old_poses_missing == 0 and self.sequence_holes == 0
                and self.damage_before_tail == 0)


@dataclass
class _LogContents:
    records: int = 0
    newest_s: float = -math.inf
    pose_times_s: set[float] = field(default_factory=set)
    holes: int = 0
    damage_before_tail: int = 0
    tail_bytes: int = 0


def _read_log(path: Path, into: _LogContents) -> None:
    """Add one log file's records, pose times, sequence holes and damage to ``into``."""
    from robotd.logfile import LogReader
    seqs, offsets = [], []
    with LogReader(path) as log:
        for record in log.records():
            seqs.append(record.seq)
            offsets.append(record.offset)
            into.newest_s = max(into.newest_s, record.t_host_s)
            if record.topic == "pose" and record.t_sensor_s is not None:
                into.pose_times_s.add(record.t_sensor_s)
        damage = log.damage
    into.records += len(seqs)
    into.holes += sum(b - a - 1 for a, b in zip(seqs, seqs[1:]) if b > a + 1)
    last_offset = offsets[-1] if offsets else -1
    into.damage_before_tail += sum(1 for d in damage if d.offset < last_offset)
    into.tail_bytes += sum(d.length for d in damage if d.offset > last_offset)


def _kill_and_reap(daemon: Daemon) -> tuple[float, list[int]]:
    """SIGKILL the daemon; (the kill time, simulator children still alive 10 s later, then killed)."""
    children = daemon.children()
    killed_s = time.monotonic()
    daemon.process.kill()
    daemon.process.wait()
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and any(Path(f"/proc/{pid}").exists() for pid in children):
        time.sleep(0.05)
    orphans = [pid for pid in children if Path(f"/proc/{pid}").exists()]
    for pid in orphans:            # clean up after a daemon that left its simulator behind
        os.kill(pid, signal.SIGKILL)
    return killed_s, orphans


def measure_sigkill(daemon: Daemon, log_dir: Path, dump_command: list[str], record_s: float,
                    context: zmq.Context) -> KillFigures:
    """Phase 4: take the poses for ``record_s``, SIGKILL the daemon, then read what it recorded.

    Each pose record carries the pose's ``t_s`` as its sensor time, so every pose a subscriber
    received more than 1 s before the kill must be found in the log by that time.
    """
    published: list[tuple[float, float]] = []      # (receipt, t_s)
    socket = context.socket(zmq.SUB)
    socket.setsockopt(zmq.RCVHWM, 100_000)
    socket.setsockopt(zmq.SUBSCRIBE, b"pose")
    socket.connect(daemon.pub)
    end_s = time.monotonic() + record_s
    while (now_s := time.monotonic()) < end_s:
        if socket.poll(max(1, int((end_s - now_s) * 1000))):
            _topic, payload = socket.recv_multipart()
            published.append((time.monotonic(), float(msgpack.unpackb(payload, raw=False)["t_s"])))
    killed_s, orphans = _kill_and_reap(daemon)
    socket.close(linger=0)
    files = sorted(log_dir.glob("robotd-*.log"))
    if not files:
        raise BenchError(f"the daemon recorded nothing in {log_dir}")
    contents = _LogContents()
    worst_exit = 0
    for path in files:
        _read_log(path, contents)
        info = subprocess.run([*dump_command, str(path), "info"], capture_output=True, text=True, timeout=300)
        worst_exit = max(worst_exit, info.returncode)
    old = [t_s for received_s, t_s in published if received_s < killed_s - 1.0]
    missing = sum(1 for t_s in old if t_s not in contents.pose_times_s)
    return KillFigures(len(files), contents.records, killed_s - contents.newest_s, len(old), missing, contents.holes,
                       contents.damage_before_tail, contents.tail_bytes, worst_exit, orphans)


# --------------------------------------------------------------------------- the report
def _row(name: str, value: str, target: str, ok: bool | None) -> str:
    verdict = "" if ok is None else ("ok" if ok else "MISSED")
    return f"| {name} | {value} | {target} | {verdict} |"


def report(results: dict[str, Any], ttl_s: float) -> str:
    """The figures as a Markdown table, each against its target."""
    rows = ["| figure | measured | target | |", "|---|---|---|---|"]
    base: LatencyFigures | None = results.get("latency")
    if base:
        rows += [_row("pose latency p50", f"{base.p50_ms:.2f} ms", "<= 2 ms", base.p50_ms <= 2.0),
                 _row("pose latency p99", f"{base.p99_ms:.2f} ms (max {base.max_ms:.1f})", "<= 10 ms", base.p99_ms <= 10.0),
                 _row("  of which inside the daemon (sample -> publish)", f"p50 {base.inside_p50_ms:.2f} ms, p99 "
                      f"{base.inside_p99_ms:.2f} ms (its status reports, medians)", "", None),
                 _row("daemon CPU", f"{base.daemon_cpu_percent:.1f} % of one core", "<= 60 %", base.daemon_cpu_percent <= 60.0),
                 _row("poses received / missed", f"{base.poses} / {base.missed_poses} in {base.window_s:.0f} s", "", None)]
    flooded: LatencyFigures | None = results.get("flood_latency")
    if flooded and base:
        rows += [_row("flood + idle subscriber: p99", f"{flooded.p99_ms:.2f} ms = {flooded.p99_ms / base.p99_ms:.2f}x "
                      f"(p50 {flooded.p50_ms:.2f} ms)", "<= 2x", flooded.p99_ms <= 2.0 * base.p99_ms),
                 _row("  flood: inside the daemon", f"p50 {flooded.inside_p50_ms:.2f} ms, p99 {flooded.inside_p99_ms:.2f} ms",
                      "", None),
                 _row("flood: daemon CPU", f"{flooded.daemon_cpu_percent:.1f} % of one core", "", None)]
    load: FloodFigures | None = results.get("flood")
    if load:
        errors = f", first error: {load.first_error}" if load.first_error else ""
        rows.append(_row("flood: requests sent / answered", f"{load.sent_per_s:.0f}/s / {load.replies_per_s:.0f}/s "
                         f"({load.error_replies} errors{errors})", "10 000/s sent", None))
    teleop: TeleopFigures | None = results.get("teleop")
    if teleop:
        target = f"<= TTL + 0.1 = {ttl_s + 0.1:.2f} s"
        for label, times_s in (("stop reaches the MCU", teleop.stop_began_s), ("motor targets at zero", teleop.zero_s),
                               ("wheels at rest", teleop.standstill_s)):
            rows.append(_row(f"teleop SIGKILL: {label}, max of {teleop.trials}", f"{max(times_s):.3f} s (median "
                             f"{np.median(times_s):.3f})", target, max(times_s) <= ttl_s + 0.1))
    kill: KillFigures | None = results.get("sigkill")
    if kill:
        rows += [_row("daemon SIGKILL: poses > 1 s old missing from the log", f"{kill.old_poses_missing} of "
                      f"{kill.old_poses_published}", "0", kill.old_poses_published > 0 and kill.old_poses_missing == 0),
                 _row("daemon SIGKILL: newest intact record", f"{kill.newest_record_age_s:.3f} s before the kill, "
                      f"{kill.records} records in {kill.files} file(s)", "", None),
                 _row("daemon SIGKILL: holes / damage before the tail", f"{kill.sequence_holes} / {kill.damage_before_tail} "
                      f"(torn tail {kill.tail_damage_bytes} bytes; robotd-dump info exit {kill.dump_info_exit})", "0 / 0",
                      kill.intact),
                 _row("daemon SIGKILL: simulator orphans", str(len(kill.orphans)), "0", not kill.orphans)]
    machine_load = results["load_1min"]
    rows.append(_row("machine load (1-min average) at start / end", " / ".join(f"{x:.2f}" for x in machine_load),
                     f"{os.cpu_count()} cores", None))
    return "\n".join(rows)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m robotd.tools.bench.daemon", description=__doc__.split("\n")[0])
    scripts = Path(sys.executable).parent
    parser.add_argument("--duration-s", type=float, default=60.0, help="latency window, each phase (default %(default)s)")
    parser.add_argument("--settle-s", type=float, default=10.0,
                        help="wait after 'ready' before measuring (default %(default)s)")
    parser.add_argument("--trials", type=int, default=20, help="teleop kills (default %(default)s)")
    parser.add_argument("--ttl-s", type=float, default=0.5, help="teleop velocity TTL (default %(default)s)")
    parser.add_argument("--linear-mps", type=float, default=0.2, help="teleop speed (default %(default)s)")
    parser.add_argument("--flood-rate-hz", type=float, default=10_000.0, help="status requests per second (default %(default)s)")
    parser.add_argument("--record-s", type=float, default=5.0, help="recording before the SIGKILL (default %(default)s)")
    parser.add_argument("--phases", default="latency,flood,teleop,sigkill", help="which phases (default %(default)s)")
    parser.add_argument("--robotd", default=str(scripts / "robotd"),
                        help="the daemon's command, split at spaces, e.g. 'nice -n -5 robotd' as the unit runs it "
                        "(default %(default)s)")
    parser.add_argument("--json", type=Path, help="also write the figures as JSON here")
    return parser


def run(args: argparse.Namespace, work_dir: Path) -> dict[str, Any]:
    """Start the daemon, run the chosen phases in order, stop it (phase 4 kills it)."""
    phases = set(args.phases.split(","))
    log_dir = work_dir / "logs"
    dump_command = [str(Path(sys.executable).parent / "robotd-dump")]
    results: dict[str, Any] = {"load_1min": [os.getloadavg()[0]]}
    context = zmq.Context()
    daemon = start_daemon(args.robotd.split(), log_dir, work_dir)
    try:
        _run_phases(args, phases, daemon, log_dir, dump_command, context, results)
    except BenchError as exc:
        state = "running" if daemon.process.poll() is None else f"exited with {daemon.process.returncode}"
        raise BenchError(f"{exc}\n(the daemon is {state}; its stderr ends:)\n{daemon.stderr_tail()}") from None
    finally:
        daemon.stop()
        context.destroy(linger=0)
    results["load_1min"].append(os.getloadavg()[0])
    return results


def _run_phases(args: argparse.Namespace, phases: set[str], daemon: Daemon, log_dir: Path, dump_command: list[str],
                context: zmq.Context, results: dict[str, Any]) -> None:
    """The chosen phases in order, their figures into ``results``."""
    time.sleep(args.settle_s)   # past the start-up transients (first frames, caches, log file)
    if "latency" in phases:
        print(f"daemon: phase 1, pose latency and CPU for {args.duration_s:g} s", file=sys.stderr)
        results["latency"] = measure_latency(daemon, args.duration_s, context)
    if "flood" in phases:
        print(f"daemon: phase 2, the same under a {args.flood_rate_hz:g}/s flood and an idle subscriber", file=sys.stderr)
        results["flood_latency"], results["flood"] = measure_under_flood(daemon, args.duration_s, args.flood_rate_hz, context)
    if "teleop" in phases:
        print(f"daemon: phase 3, {args.trials} teleop clients killed while driving", file=sys.stderr)
        results["teleop"] = measure_teleop_kill(daemon, args.trials, args.ttl_s, args.linear_mps, context)
    if "sigkill" in phases:
        print("daemon: phase 4, SIGKILL while recording", file=sys.stderr)
        results["sigkill"] = measure_sigkill(daemon, log_dir, dump_command, args.record_s, context)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))   # unwind: stop the daemon, remove the files
    work_dir = Path(tempfile.mkdtemp(prefix="robotd-bench-daemon-"))
    try:
        results = run(args, work_dir)
    except BenchError as exc:
        print(f"bench daemon: {exc}", file=sys.stderr)
        return 1
    finally:
        shutil.rmtree(work_dir, ignore_errors=True)
    print(report(results, args.ttl_s))
    if args.json:
        plain = {name: value if isinstance(value, list) else asdict(value) for name, value in results.items()}
        args.json.write_text(json.dumps(plain, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""A running ``robotd --sim`` for the daemon's tests: its process, an API client and subscribers.

Everything is real: the daemon process, its simulator child, ZeroMQ sockets, the pty MCU link.
Waits poll with generous deadlines (loaded two-core machines), never fixed sleeps for results.
"""

from __future__ import annotations

import itertools
import math
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgpack
import zmq

START_TIMEOUT_S = 600.0
"""A cold numba cache compiles the vision and renderer kernels first (minutes on a loaded machine)."""
WAIT_S = 30.0


class Collector:
    """A SUB socket on its own thread, keeping every ``[topic, body]`` message with its receive time."""

    def __init__(self, endpoint: str, topics: tuple[bytes, ...]) -> None:
        self._socket = zmq.Context.instance().socket(zmq.SUB)
        self._socket.setsockopt(zmq.RCVHWM, 100_000)
        self._socket.setsockopt(zmq.LINGER, 0)
        for topic in topics:
            self._socket.setsockopt(zmq.SUBSCRIBE, topic)
        self._socket.connect(endpoint)
        self._lock = threading.Lock()
        self.messages: list[tuple[str, dict, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self._socket.poll(50):
                continue
            topic, payload = self._socket.recv_multipart()
            with self._lock:
                self.messages.append((topic.decode(), msgpack.unpackb(payload, raw=False), time.monotonic()))
        self._socket.close(linger=0)

    def of(self, topic: str, since_s: float = -math.inf) -> list[dict]:
        """Bodies of ``topic`` received after ``since_s`` (monotonic), oldest first."""
        with self._lock:
            return [body for name, body, t_s in self.messages if name == topic and t_s > since_s]

    def wait_for(self, topic: str, predicate=lambda body: True, since_s: float = -math.inf,
                 timeout_s: float = WAIT_S) -> dict:
        """The first ``topic`` body after ``since_s`` that satisfies ``predicate``; AssertionError if none comes."""
        deadline = time.monotonic() + timeout_s
        while True:
            for body in self.of(topic, since_s):
                if predicate(body):
                    return body
            if time.monotonic() > deadline:
                seen = [(b.get("kind"), b.get("detail")) for b in self.of("event", since_s)
                        if b.get("kind") not in ("link_stale", "link_up")][-20:]
                last = [(b.get("accepted"), b.get("reason")) for b in self.of(topic, since_s)][-10:]
                raise AssertionError(f"no matching {topic} message within {timeout_s} s; events: {seen}; "
                                     f"last {topic} (accepted, reason): {last}")
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


class Client:
    """A DEALER client speaking the API's envelope; each request has a timeout."""

    _ids = itertools.count(1)

    def __init__(self, endpoint: str) -> None:
        self._socket = zmq.Context.instance().socket(zmq.DEALER)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.connect(endpoint)

    def request(self, cmd: str, timeout_s: float = WAIT_S, **args: Any) -> dict:
        """The reply to ``cmd`` with ``args``: ``{"v", "id", "ok", "result" | "error"}``."""
        request_id = next(self._ids)
        self._socket.send(msgpack.packb({"v": 1, "id": request_id, "cmd": cmd, "args": args}, use_bin_type=True))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._socket.poll(100):
                reply = msgpack.unpackb(self._socket.recv(), raw=False)
                if reply.get("id") == request_id:
                    return reply
        raise AssertionError(f"no reply to {cmd} within {timeout_s} s")

    def ok(self, cmd: str, **args: Any) -> Any:
        """The result of a request that must succeed."""
        reply = self.request(cmd, **args)
        assert reply["ok"], f"{cmd} {args} refused: {reply.get('error')}"
        return reply["result"]

    def close(self) -> None:
        self._socket.close(linger=0)


class Robotd:
    """``robotd --sim`` as a subprocess (stdin: simulator faults and ``stall:S``; stdout: its key lines)."""

    def __init__(self, directory: Path, *extra: str, env: dict[str, str] | None = None) -> None:
        self.directory = directory
        self.stderr_path = directory / "robotd.stderr"
        argv = [sys.executable, "-m", "robotd.cli", "--sim", "--log-level", "info", *extra]
        with open(self.stderr_path, "w") as stderr:
            self.process = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=stderr,
                                            text=True, env=env)
        self.lines: dict[str, str] = {}
        self._ready = threading.Event()
        self._stdout: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read_stdout, daemon=True).start()
        self.client: Client | None = None
        self.sub: Collector | None = None
        self.truth: Collector | None = None

    def _read_stdout(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            text = line.strip()
            if text == "ready":
                self._ready.set()
            key, sep, value = text.partition(": ")
            if sep:
                self.lines[key] = value

    def start(self) -> Robotd:
        """Wait for ``ready``; connect a client, a subscriber to every topic and one to the truth."""
        deadline = time.monotonic() + START_TIMEOUT_S
        while not self._ready.wait(0.2):
            assert self.process.poll() is None, f"robotd exited with {self.process.returncode}: {self.stderr()[-2000:]}"
            assert time.monotonic() < deadline, f"robotd not ready within {START_TIMEOUT_S} s: {self.stderr()[-2000:]}"
        self.client = Client(self.lines["api.cmd"])
        self.sub = Collector(self.lines["api.pub"], (b"",))
        self.truth = Collector(self.lines["truth"], (b"truth",))
        return self

    def inject(self, line: str) -> None:
        """A simulator fault (``unplug:1``) or ``stall:SECONDS`` for the daemon's loop."""
        assert self.process.stdin is not None
        self.process.stdin.write(line + "\n")
        self.process.stdin.flush()

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def sim_pid(self) -> int | None:
        """The simulator child's pid (from /proc), or None."""
        for task in Path(f"/proc/{self.process.pid}/task").glob("*"):
            children = (task / "children").read_text().split() if (task / "children").exists() else []
            if children:
                return int(children[0])
        return None

    def stop(self, signum: int | None = None, timeout_s: float = 60.0) -> int:
        """Send ``signum`` (default SIGTERM), close our sockets, wait; the exit status."""
        for part in (self.client, self.sub, self.truth):
            if part is not None:
                part.close()
        if self.process.poll() is None:
            if signum is None:
                self.process.terminate()
            else:
                os.kill(self.process.pid, signum)
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()


def travelled_m(truth: list[dict]) -> float:
    """Path length of a truth trajectory, m."""
    return sum(math.hypot(b["x_m"] - a["x_m"], b["y_m"] - a["y_m"]) for a, b in zip(truth, truth[1:]))


def truth_still(robotd: Robotd, window_s: float = 0.5, tolerance_m: float = 1e-4) -> bool:
    """The simulated robot has not moved over the last ``window_s`` (the wheels are at zero)."""
    recent = robotd.truth.of("truth", time.monotonic() - window_s)
    return len(recent) >= 5 and travelled_m(recent) < tolerance_m


def truth_moving(robotd: Robotd, window_s: float = 0.3, at_least_m: float = 0.01, at_least_rad: float = 0.03) -> bool:
    """The simulated robot drove at least ``at_least_m`` or turned ``at_least_rad`` over the last ``window_s``."""
    recent = robotd.truth.of("truth", time.monotonic() - window_s)
    turned_rad = sum(abs(math.remainder(b["yaw_rad"] - a["yaw_rad"], math.tau)) for a, b in zip(recent, recent[1:]))
    return travelled_m(recent) >= at_least_m or turned_rad >= at_least_rad


FINAL_KINDS = ("goal_reached", "goal_failed", "goal_cancelled", "goal_preempted")
"""The events that end a goal."""


def goal_event(robotd: Robotd, goal_id: str, kinds: tuple[str, ...], since_s: float = -math.inf,
               timeout_s: float = 60.0) -> dict:
    """The first ``event`` of goal ``goal_id`` with a kind in ``kinds`` (AssertionError if none comes)."""
    return robotd.sub.wait_for("event", lambda e: e.get("goal_id") == goal_id and e["kind"] in kinds, since_s,
                               timeout_s)


def start_goal(robotd: Robotd, timeout_s: float = WAIT_S, **args: Any) -> str:
    """The goal id of a ``goal`` that must be accepted, retried while odometry is stale (see :func:`drive`)."""
    deadline = time.monotonic() + timeout_s
    while True:
        reply = robotd.client.request("goal", **args)
        if reply["ok"]:
            return reply["result"]["goal_id"]
        assert "odometry stale" in reply["error"] and time.monotonic() < deadline, f"goal {args} refused: {reply['error']}"
        time.sleep(0.05)


def stale_failure(final: dict) -> bool:
    """A goal that failed because odometry went stale: a loaded machine held the daemon off the CPU
    for longer than ``safety.odometry_stale_s`` (not what a test is about)."""
    return final["kind"] == "goal_failed" and final.get("cause") == "odometry_stale"


def reach(robotd: Robotd, attempts: int = 3, timeout_s: float = 120.0, **args: Any) -> dict:
    """Run a goal to its end; its final event. A goal that failed on stale odometry
    (:func:`stale_failure`) is sent again, up to ``attempts`` times: goals with absolute targets
    (follow to x, turn_to a heading) end the same however far the first try got."""
    for _ in range(attempts):
        since = time.monotonic()
        final = goal_event(robotd, start_goal(robotd, **args), FINAL_KINDS, since, timeout_s)
        if not stale_failure(final):
            break
    return final


def latest(robotd: Robotd, topic: str = "pose") -> dict:
    """The newest ``topic`` body received (waiting for the first); ``truth`` from the simulator."""
    collector = robotd.truth if topic == "truth" else robotd.sub
    collector.wait_for(topic)
    return collector.of(topic)[-1]


def velocity(client: Client, timeout_s: float = WAIT_S, **args: Any) -> dict:
    """The result of a ``velocity`` that must be accepted, retried while odometry is stale (see :func:`drive`)."""
    deadline = time.monotonic() + timeout_s
    while True:
        reply = client.request("velocity", **args)
        if reply["ok"]:
            return reply["result"]
        assert "odometry stale" in reply["error"] and time.monotonic() < deadline, f"velocity refused: {reply['error']}"
        time.sleep(0.05)


def drive(client: Client, linear_mps: float, seconds: float, angular_radps: float = 0.0, ttl_s: float = 0.5) -> None:
    """Teleop for ``seconds``, renewing the command every 0.1 s.

    A refusal because odometry went stale (a loaded machine can hold the daemon off the CPU for
    longer than ``safety.odometry_stale_s``) is retried; any other refusal, or none accepted, fails.
    """
    end_s = time.monotonic() + seconds
    accepted = 0
    while time.monotonic() < end_s:
        reply = client.request("velocity", linear_mps=linear_mps, angular_radps=angular_radps, ttl_s=ttl_s)
        assert reply["ok"] or "odometry stale" in reply["error"], f"velocity refused: {reply['error']}"
        accepted += reply["ok"]
        time.sleep(0.1)
    assert accepted, "every velocity command was refused"

"""A mission driven through the API of a real ``robotd --sim``, as a client drives it.

:func:`trial_config` is the simulated robot's config (vision on, or off: odometry alone);
:class:`Trial` starts ``robotd --sim`` with it (the real drivers over the pty, the simulated
camera, recording into a directory), and :func:`run_mission` sends the mission's goals one after
the other through :mod:`robotd.client`, each when the previous one ended, so that the recorded
log holds each goal's end (:mod:`robotd.mission_summary` judges them from the log). The demo
(``./run demo``) and the navigation benchmark run two trials at once, vision on and off.
"""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from robotd.client import Client, GoalTimeout, Refused, goal_subscriber, settings, wait_for_goal
from robotd.daemon_child import DaemonChild, DaemonNotReady
from robotd.errors import RobotdError
from robotd.mission_summary import goal_targets
from robotd.simchild import default_config

DEMO_MISSION: tuple[dict[str, Any], ...] = (
    {"task": "follow", "lateral_m": 0.0, "to_x_m": 8.0},
    {"task": "turn_around"},
    {"task": "follow", "lateral_m": 0.4, "to_x_m": 1.0},
    {"task": "turn_around"},
)
"""Follow the centreline to 8 m, turn around, come back at 0.4 m left of it to 1 m, turn around."""
CRUISE_MPS = 0.5
"""The demo's cruise speed: ``safety.max_linear_mps`` (0.5), to keep the mission short."""
READY_TIMEOUT_S = 600.0
"""A cold numba cache compiles the vision and renderer kernels first (minutes on a loaded machine)."""
LOCALISE_TIMEOUT_S = 180.0
"""How long a goal refused for a passing reason is sent again: on a cold numba cache the corner
kernels compile on the first real frame, after ``ready`` (58 s at load 12 on two cores)."""
PASSING_REFUSALS = ("not localised", "odometry stale", "MCU link")
"""Refusals that pass: no image accepted yet after the start, or the daemon held off the CPU for
longer than ``safety.odometry_stale_s`` (a goal was refused so at load 16 on two cores)."""
STALL_S = 6.0
"""A follow or go_to whose distance to go has not shrunk by :data:`STALL_PROGRESS_M` for this long
is cancelled (a robot against a wall, with odometry that cannot see why)."""
STALL_PROGRESS_M = 0.01
TRUTH_TAIL_S = 2.0
"""After the mission the daemon runs this much longer, so that the simulator's truth of the last
goal's end reaches the recording (the last truth record was 1.3 s short of it at load 10)."""
ODOMETRY_STALE_S = 1.0


class TrialError(RobotdError):
    """A trial could not run (the daemon did not start or stopped); the message has its last words."""


def trial_config(vision: bool, cruise_mps: float = CRUISE_MPS) -> dict[str, Any]:
    """The simulated robot's config (``robotd-sim``'s nominal robot, camera and corridor) for a mission.

    ``vision=False``: no camera, odometry alone (``vision.enabled: false``), with no limit on the
    distance driven blind and standard-deviation limits so wide that the guard never stops it.
    """
    config = default_config(640, 480)
    config["navigation"] = {"cruise_mps": cruise_mps}
    # odometry_stale_s 1 s instead of 0.25: on a shared two-core machine at load 15 the daemon
    # was held off the CPU for 0.5 s, a safety stop that failed the goal (measured in the demo)
    config["safety"] = {"max_linear_mps": max(cruise_mps, 0.5), "odometry_stale_s": ODOMETRY_STALE_S}
    if not vision:
        config["vision"] = {"enabled": False}
        config["safety"].update(max_blind_distance_m=None, max_lateral_std_m=100.0, max_yaw_std_deg=180.0)
    return config


@dataclass
class Trial:
    """One ``robotd --sim`` process with its config, log directory and endpoints.

    Parameters
    ----------
    name : str
        A short label (``vision on``), also the name of its directory under ``work_dir``.
    config : dict
        The robot config (:func:`trial_config`), written to ``DIRECTORY/robot.yaml``.
    work_dir : Path
        Where its directory goes: ``robot.yaml``, ``robotd.stderr``, ``logs/``.
    sim_args : str
        ``robotd --sim-args`` (e.g. ``"--seed 3"``); empty: none.
    """

    name: str
    config: dict[str, Any]
    work_dir: Path
    sim_args: str = ""
    endpoints: dict[str, str] = field(default_factory=dict)
    child: DaemonChild | None = None

    @property
    def directory(self) -> Path:
        return self.work_dir / self.name.replace(" ", "-")

    @property
    def log_dir(self) -> Path:
        return self.directory / "logs"

    @property
    def stderr_path(self) -> Path:
        return self.directory / "robotd.stderr"

    def start(self) -> None:
        """Start ``robotd --sim`` (returns at once; :meth:`wait_ready` waits for it)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        config_path = self.directory / "robot.yaml"
        config_path.write_text(yaml.safe_dump(self.config, sort_keys=False))
        argv = [sys.executable, "-m", "robotd.cli", "--sim", "--config", str(config_path),
                "--log-dir", str(self.log_dir), "--log-level", "warning"]
        if self.sim_args:
            argv += ["--sim-args", self.sim_args]
        self.child = DaemonChild(argv, self.stderr_path)

    @property
    def process(self) -> subprocess.Popen | None:
        """The daemon's process once started."""
        return None if self.child is None else self.child.process

    def stderr_tail(self, lines: int = 15) -> str:
        return "" if self.child is None else self.child.stderr_tail(lines)

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        """Wait for ``ready`` and the ``api.cmd`` / ``api.pub`` lines; TrialError if it exits or hangs."""
        assert self.child is not None, "start() first"
        try:
            self.endpoints = self.child.wait_ready(timeout_s)
        except DaemonNotReady as exc:
            raise TrialError(f"{self.name}: {exc}") from None

    def stop(self, timeout_s: float = 60.0) -> int | None:
        """SIGTERM (wheels to zero, log flushed and closed), then wait; its exit status."""
        return None if self.child is None else self.child.stop(timeout_s)

    def log_files(self) -> list[Path]:
        """The logs it recorded, oldest first (one unless it rotated)."""
        return sorted(self.log_dir.glob("robotd-*.log"))


@dataclass
class GoalRun:
    """What the client saw of one goal: its id and final event (``kind`` ``goal_reached`` ...)."""

    goal: dict[str, Any]
    goal_id: str
    final: dict[str, Any]
    note: str | None = None       # why the client cancelled it (stalled, took too long)

    @property
    def reached(self) -> bool:
        return self.final.get("kind") == "goal_reached"


class _Watch:
    """A goal's progress events, and whether its distance to go stopped shrinking."""

    def __init__(self, on_event: Callable[[dict], None] | None) -> None:
        self.on_event = on_event
        self.best_m = math.inf
        self.improved_s = time.monotonic()

    def __call__(self, body: dict) -> None:
        to_go = body.get("distance_to_go_m")
        if isinstance(to_go, (int, float)) and to_go < self.best_m - STALL_PROGRESS_M:
            self.best_m, self.improved_s = float(to_go), time.monotonic()
        if self.on_event is not None:
            self.on_event(body)

    def stalled(self) -> bool:
        return time.monotonic() - self.improved_s > STALL_S


def goal_timeout_s(goal: dict[str, Any], start: tuple[float, float, float], cruise_mps: float) -> float:
    """How long the client lets a goal run: three times the drive at cruise speed, plus 30 s."""
    target = goal_targets([goal], start)[-1]
    distance_m = 0.0
    if target.x_m is not None and target.y_m is not None:
        distance_m = math.hypot(target.x_m - start[0], target.y_m - start[1])
    return 30.0 + 3.0 * distance_m / cruise_mps + float(goal.get("duration_s", 0.0))


def _send_goal(client: Client, goal: dict[str, Any]) -> str:
    """The goal's id; a goal refused for a passing reason (:data:`PASSING_REFUSALS`) is sent again
    for up to :data:`LOCALISE_TIMEOUT_S`."""
    deadline = time.monotonic() + LOCALISE_TIMEOUT_S
    while True:
        try:
            return str(client.request("goal", goal)["goal_id"])
        except Refused as exc:
            if not any(reason in exc.reason for reason in PASSING_REFUSALS) or time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _drive_goal(trial: Trial, client: Client, sub, goal: dict[str, Any], timeout_s: float,
                on_event: Callable[[dict], None] | None) -> GoalRun:
    """Send one goal and wait for its end, watching for a stall, the deadline and the daemon's exit."""
    goal_id = _send_goal(client, goal)
    watch = _Watch(on_event)
    watched = goal.get("task") in ("follow", "go_to")
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return GoalRun(goal, goal_id, wait_for_goal(sub, goal_id, timeout_s=1.0, on_event=watch))
        except GoalTimeout:
            pass
        if trial.process is not None and trial.process.poll() is not None:
            raise TrialError(f"{trial.name}: robotd --sim exited with status {trial.process.returncode} during goal "
                             f"{goal_id}:\n{trial.stderr_tail()}")
        note = (f"no progress for {STALL_S:g} s" if watched and watch.stalled()
                else f"not ended within {timeout_s:.0f} s" if time.monotonic() > deadline else None)
        if note is not None:
            client.request("cancel", {"goal_id": goal_id})
            return GoalRun(goal, goal_id, wait_for_goal(sub, goal_id, timeout_s=30.0, on_event=watch), note)


def run_mission(trial: Trial, goals: Sequence[dict[str, Any]], cruise_mps: float = CRUISE_MPS,
                on_event: Callable[[int, dict], None] | None = None, stop_on_failure: bool = True) -> list[GoalRun]:
    """Send each goal through the API of a ready ``trial`` and wait for its end.

    ``on_event(number, body)`` sees every event of goal ``number`` (1, 2, ...). A goal that stalls
    (:data:`STALL_S`) or outlasts :func:`goal_timeout_s` is cancelled; after a goal that was not
    reached the mission ends when ``stop_on_failure``.

    Raises
    ------
    robotd.client.ClientError
        A goal refused (other than "not localised" at the start), or the daemon went silent.
    """
    # 30 s per request: on a two-core machine at load 16 a goal request went unanswered for 10 s
    where = settings(endpoint=trial.endpoints["api.cmd"], pub_endpoint=trial.endpoints["api.pub"], timeout_s=30.0)
    client = Client(where)
    sub = goal_subscriber(where)
    initial = trial.config["initial_pose"]
    start = (float(initial["x_m"]), float(initial["y_m"]), math.radians(float(initial["yaw_deg"])))
    runs: list[GoalRun] = []
    try:
        for number, goal in enumerate(goals, 1):
            callback = None if on_event is None else (lambda body, n=number: on_event(n, body))
            run = _drive_goal(trial, client, sub, goal, goal_timeout_s(goal, start, cruise_mps), callback)
            runs.append(run)
            if not run.reached and stop_on_failure:
                break
            target = goal_targets([goal], start)[-1]
            start = (start[0] if target.x_m is None else target.x_m, start[1] if target.y_m is None else target.y_m,
                     start[2] if target.yaw_rad is None else target.yaw_rad)
    finally:
        sub.close()
        client.close()
    time.sleep(TRUTH_TAIL_S)
    return runs


@dataclass
class TrialRun:
    """A trial's mission: the goals it drove, or why it could not (``error``)."""

    trial: Trial
    runs: list[GoalRun] = field(default_factory=list)
    error: Exception | None = None

    def log(self) -> Path:
        """The trial's recorded log (the first, if it rotated); TrialError when there is none."""
        logs = self.trial.log_files()
        if not logs:
            raise TrialError(f"{self.trial.name}: robotd recorded no log in {self.trial.log_dir}")
        return logs[0]


def _drive(result: TrialRun, goals: Sequence[dict[str, Any]], cruise_mps: float,
           on_event: Callable[[str, int, dict], None] | None, on_ready: Callable[[Trial], None] | None,
           on_done: Callable[[TrialRun], None] | None, started: threading.Event) -> None:
    """One trial's thread: wait for its daemon (``started`` set then, ready or not), drive the
    mission, stop the daemon."""
    trial = result.trial
    try:
        try:
            trial.wait_ready()
        finally:
            started.set()
        if on_ready is not None:
            on_ready(trial)
        callback = None if on_event is None else (lambda number, body: on_event(trial.name, number, body))
        result.runs = run_mission(trial, goals, cruise_mps, callback)
    except Exception as exc:     # the caller reports it, after the other trials ended
        result.error = exc
    finally:
        trial.stop()
    if on_done is not None:
        on_done(result)


def run_trials(trials: Sequence[Trial], goals: Sequence[dict[str, Any]], cruise_mps: float = CRUISE_MPS,
               on_event: Callable[[str, int, dict], None] | None = None, on_ready: Callable[[Trial], None] | None = None,
               on_done: Callable[[TrialRun], None] | None = None, staggered: bool = False) -> list[TrialRun]:
    """Drive the same mission on every trial at the same time, a thread per trial; every daemon
    is stopped when this returns or raises (KeyboardInterrupt included).

    ``staggered``: each daemon starts when the one before it is ready, not at once; they still
    drive at the same time. The first then compiles the kernels they share (the estimator's) on
    a cold numba cache and the next loads them, so on two cores the first one's compile (its
    vision and its simulator's renderer) does not share the CPU with a third compiling process.

    ``on_event(name, number, body)``: each goal event; ``on_ready(trial)``: its daemon is ready;
    ``on_done(result)``: its daemon stopped (called on its thread).
    """
    results = [TrialRun(trial) for trial in trials]
    started = [threading.Event() for _ in results]
    threads = []
    try:
        for k, result in enumerate(results):
            if staggered and k:
                started[k - 1].wait()
            result.trial.start()
            threads.append(threading.Thread(target=_drive, name=result.trial.name, daemon=True, args=(
                result, goals, cruise_mps, on_event, on_ready, on_done, started[k])))
            threads[-1].start()
        for thread in threads:
            thread.join()
    finally:
        for result in results:
            result.trial.stop()
    return results

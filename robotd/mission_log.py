"""What a recorded run holds for judging it, read from a robotd log in one pass.

Trajectories (truth, fused, odometry-only), the goal and collision events, the vision decisions
and the pose records' ages: what ``robotd-dump plot`` draws and :mod:`robotd.mission_summary`
measures. Every time is host monotonic seconds (the daemon and ``robotd-sim`` share the clock):
a record's ``t_sensor_s`` where it has one (sample, exposure or simulation time), else its
``t_host_s``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from robotd.logfile import LogReader, Record
from robotd.records import RecordError, parse_planar_pose, parse_pose

GOAL_EVENT_KINDS = ("goal_accepted", "goal_progress", "goal_reached", "goal_failed", "goal_cancelled",
                    "goal_preempted")
GOAL_END_KINDS = ("goal_reached", "goal_failed", "goal_cancelled", "goal_preempted")
COLLISION_KIND = "sim_collision"
"""The daemon records the simulator's ``collision`` events under this kind (``robotd --sim``)."""
TOPICS = ("truth", "pose", "odom", "vision", "event")


@dataclass(frozen=True)
class LoggedEvent:
    """A goal or collision event of the log: ``t_s`` when it was recorded, its kind and whole body."""

    t_s: float
    kind: str
    body: dict[str, Any]


@dataclass(frozen=True)
class Trajectories:
    """What a log holds for plotting and judging: each array has one row per record of its topic."""

    t_truth_s: np.ndarray          # (M,)
    truth: np.ndarray              # (M, 3) x_m, y_m, yaw_rad
    t_pose_s: np.ndarray           # (N,) estimate times (the newest encoder sample of each)
    pose: np.ndarray               # (N, 6) x_m, y_m, yaw_rad, k_r, k_l, k_b
    pose_std: np.ndarray           # (N, 3) standard deviations of x, y, yaw
    t_odom_s: np.ndarray           # (K,)
    odom: np.ndarray               # (K, 3)
    pose_age_s: np.ndarray         # (N,) recorded minus estimate time: the sample's age when fused
    t_vision_s: np.ndarray         # (V,) exposure times of the vision results
    vision_accepted: np.ndarray    # (V,) bool: the filter's gate accepted it
    events: tuple[LoggedEvent, ...] = ()  # goal_* and sim_collision events, in log order
    skipped: tuple[str, ...] = ()  # why each malformed record was left out ("record seq 7 at offset 123: ...")


def _time(record: Record) -> float:
    return record.t_host_s if record.t_sensor_s is None else record.t_sensor_s


class _Collector:
    """Rows of each topic as they come; :meth:`result` turns them into :class:`Trajectories`."""

    def __init__(self) -> None:
        self.rows: dict[str, list] = {"truth": [], "pose": [], "odom": []}
        self.times: dict[str, list] = {"truth": [], "pose": [], "odom": []}
        self.stds: list[np.ndarray] = []
        self.ages: list[float] = []
        self.vision: list[tuple[float, bool]] = []
        self.events: list[LoggedEvent] = []
        self.skipped: list[str] = []

    def add(self, record: Record) -> None:
        topic, body = record.topic, record.body
        if topic == "event":
            kind = body.get("kind")
            if kind in GOAL_EVENT_KINDS or kind == COLLISION_KIND:
                self.events.append(LoggedEvent(record.t_host_s, str(kind), dict(body)))
            return
        if topic == "vision":
            decision = body.get("decision")
            self.vision.append((_time(record), isinstance(decision, dict) and decision.get("accepted") is True))
            return
        if topic == "pose":
            state, cov = parse_pose(body)
            self.rows["pose"].append(state)
            self.stds.append(np.sqrt(np.maximum(np.diag(cov)[:3], 0.0)))
            self.ages.append(record.t_host_s - _time(record))
        else:
            self.rows[topic].append(parse_planar_pose(body, topic))
        self.times[topic].append(_time(record))

    def result(self) -> Trajectories:
        def array(topic: str, width: int) -> np.ndarray:
            return np.asarray(self.rows[topic], float).reshape(-1, width)

        vision = np.asarray(self.vision, float).reshape(-1, 2)
        return Trajectories(np.asarray(self.times["truth"], float), array("truth", 3),
                            np.asarray(self.times["pose"], float), array("pose", 6),
                            np.asarray(self.stds, float).reshape(-1, 3), np.asarray(self.times["odom"], float),
                            array("odom", 3), np.asarray(self.ages, float), vision[:, 0], vision[:, 1] > 0.5,
                            tuple(self.events), tuple(self.skipped))


def read_trajectories(log: LogReader, records: Iterable[Record] | None = None) -> Trajectories:
    """Collect truth, fused and odometry-only poses, vision decisions and goal events from a log
    (``records``: the log's, e.g. with a progress bar); damaged records are skipped by the reader,
    malformed bodies here (and listed in ``skipped``)."""
    collector = _Collector()
    for record in log.records(topics=TOPICS) if records is None else records:
        if record.topic not in TOPICS:
            continue
        try:
            collector.add(record)
        except RecordError as exc:
            collector.skipped.append(f"record seq {record.seq} at offset {record.offset}: {exc}")
    return collector.result()


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and bool(np.isfinite(value))


def goal_ends(events: Iterable[LoggedEvent]) -> list[tuple[int, LoggedEvent]]:
    """The final event of each goal (reached, failed, cancelled, preempted), numbered 1, 2, ... in
    the order the goals first appear in the log."""
    numbers: dict[str, int] = {}
    ends = []
    for event in events:
        goal_id = str(event.body.get("goal_id"))
        if event.kind not in GOAL_EVENT_KINDS:
            continue
        number = numbers.setdefault(goal_id, len(numbers) + 1)
        if event.kind in GOAL_END_KINDS:
            ends.append((number, event))
    return ends


def task_position(task: Any) -> tuple[float, float] | None:
    """Where a task (wire form) asks the robot to stop, (x_m, y_m), when it says so: ``follow``
    (``to_x_m``, ``lateral_m``) and ``go_to`` (``x_m``, ``y_m``); None for turns and waits."""
    if not isinstance(task, dict):
        return None
    keys = {"follow": ("to_x_m", "lateral_m"), "go_to": ("x_m", "y_m")}.get(str(task.get("task")))
    if keys is None or not all(_finite(task.get(key)) for key in keys):
        return None
    return float(task[keys[0]]), float(task[keys[1]])


def event_pose(body: dict[str, Any]) -> tuple[float, float, float] | None:
    """The fused pose (x_m, y_m, yaw_rad) an end event carries, or None."""
    x_m, y_m, yaw_rad = (body.get(key) for key in ("x_m", "y_m", "yaw_rad"))
    if not (_finite(x_m) and _finite(y_m) and _finite(yaw_rad)):
        return None
    return float(x_m), float(y_m), float(yaw_rad)  # type: ignore[arg-type]  # _finite checked them

"""``robotctl goal ...``, ``robotctl mission FILE.yaml`` and ``robotctl cancel``: navigation goals.

The tasks and their fields are :mod:`robotd.navigation.tasks`' (the API's wire form); on the command
line and in mission files every heading is in degrees (``--yaw-deg``, ``yaw_deg:``) and is sent in
radians (``yaw_rad``). A goal is checked here for its structure (task names, keys, numbers) with
:func:`robotd.navigation.tasks.parse_goal`, so a typo never reaches the robot; the daemon checks it
again against its corridor and limits.

A mission file::

    mission:
      - task: follow          # hold y = 0 (the centreline) up to x = 8 m
        lateral_m: 0.0
        to_x_m: 8.0
      - turn_around           # a task without fields may be written as its name alone
      - task: turn_to
        yaw_deg: 90

While the goal runs robotctl shows its progress (a live line on a terminal, one line per event
otherwise) and exits with 0 when it is reached, 1 when it failed, was cancelled or preempted (the
cause on standard error), 2 when it was refused (by robotctl or by the daemon). Ctrl-C cancels the
goal and exits 130.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import sys
from collections.abc import Callable
from typing import Any

from robotd.client import Client, Refused, Settings, goal_subscriber, wait_for_goal
from robotd.errors import close_match
from robotd.navigation.tasks import (
    MAX_ABS_YAW_RAD,
    TASK_NAMES,
    GoalLimits,
    GoalRejected,
    parse_goal,
    task_to_wire,
)
from robotd.tools.cli import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_USAGE, CliError, finite_float
from robotd.yamlfile import load_yaml

EXIT_NOT_REACHED = EXIT_FAILURE
EXIT_REJECTED = EXIT_USAGE
STRUCTURE_ONLY = GoalLimits(max_abs_y_m=math.inf, x_range_m=None, max_speed_mps=math.inf)
"""Limits that refuse nothing in range: robotctl checks the structure; the daemon knows the corridor."""
MAX_ABS_YAW_DEG = math.degrees(MAX_ABS_YAW_RAD)


# ---------------------------------------------------------------------------- the tasks' fields
@dataclasses.dataclass(frozen=True)
class TaskFields:
    """One task's fields as a user writes them (headings in degrees), from the task's dataclass."""

    name: str
    required: tuple[str, ...]
    optional: tuple[str, ...]

    @property
    def keys(self) -> tuple[str, ...]:
        return (*self.required, *self.optional)


def _user_key(wire_key: str) -> str:
    """``yaw_rad`` -> ``yaw_deg``: what a person writes for a wire field."""
    return wire_key[:-len("_rad")] + "_deg" if wire_key.endswith("_rad") else wire_key


def _wire_key(user_key: str) -> str:
    return user_key[:-len("_deg")] + "_rad" if user_key.endswith("_deg") else user_key


TASKS: dict[str, TaskFields] = {
    name: TaskFields(name,
                     tuple(_user_key(field.name) for field in dataclasses.fields(cls)
                           if field.default is dataclasses.MISSING),
                     tuple(_user_key(field.name) for field in dataclasses.fields(cls)
                           if field.default is not dataclasses.MISSING))
    for cls, name in TASK_NAMES.items()
}


def to_wire(name: str, values: dict[str, float], label: Callable[[str], str]) -> dict[str, Any]:
    """A task in the wire form from the user's values (degrees to radians); ``label(key)`` names a
    field in errors (``--yaw-deg``, ``FILE: step 2 (turn_to): 'yaw_deg'``)."""
    wire: dict[str, Any] = {"task": name}
    for key, value in values.items():
        if key.endswith("_deg"):
            if abs(value) > MAX_ABS_YAW_DEG:
                raise GoalRejected(f"{label(key)} = {value:g} is beyond +-{MAX_ABS_YAW_DEG:g} deg")
            value = math.radians(value)
        wire[_wire_key(key)] = value
    return wire


def checked_goal(goal: dict[str, Any], where: Callable[[str], str]) -> dict[str, Any]:
    """``goal`` through ``parse_goal`` (structure only) and back to the wire form.

    ``where`` turns parse_goal's field path (``mission[2]`` or a task name) into the user's words.
    """
    try:
        tasks = parse_goal(goal, STRUCTURE_ONLY)
    except GoalRejected as exc:
        raise GoalRejected(where(str(exc))) from None
    if "mission" in goal:
        return {"mission": [task_to_wire(task) for task in tasks]}
    return task_to_wire(tasks[0])


# ---------------------------------------------------------------------------- mission files
def _step(item: Any, number: int, source: str) -> dict[str, Any]:
    """One step of a mission file (numbered from 1) in the wire form."""
    where = f"{source}: step {number}"
    if isinstance(item, str):
        item = {"task": item}
    if not isinstance(item, dict):
        raise GoalRejected(f"{where} must be a map with 'task' (or a task name alone), "
                           f"got {type(item).__name__}")
    name = item.get("task")
    if not isinstance(name, str) or name not in TASKS:
        hint = close_match(name, TASKS)
        said = f"; did you mean '{hint}'?" if hint else ""
        what = f"unknown task {name!r}" if "task" in item else "has no 'task'"
        raise GoalRejected(f"{where}: {what} (tasks: {', '.join(TASKS)}{said})")
    fields = TASKS[name]
    where = f"{where} ({name})"
    for key in item:
        if key == "task" or key in fields.keys:
            continue
        if _user_key(key) in fields.keys:
            raise GoalRejected(f"{where}: '{key}': headings in mission files are degrees: write {_user_key(key)}")
        hint = close_match(key, fields.keys)
        said = f"; did you mean '{hint}'?" if hint else ""
        raise GoalRejected(f"{where}: unknown key '{key}' (keys of {name}: {', '.join(fields.keys) or 'none'}{said})")
    for key in fields.required:
        if key not in item:
            raise GoalRejected(f"{where}: '{key}' is missing ({name} needs {', '.join(fields.required)})")
    values = {}
    for key in fields.keys:
        value = item.get(key)
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise GoalRejected(f"{where}: '{key}' must be a finite number, got {value!r}")
        values[key] = float(value)
    return to_wire(name, values, lambda key: f"{where}: '{key}'")


def load_mission(path: str) -> dict[str, Any]:
    """The goal of a mission file, ``{"mission": [TASK, ...]}`` in the wire form.

    Raises
    ------
    robotd.yamlfile.YamlFileError
        The file cannot be read or is not YAML.
    GoalRejected
        Naming the file, the step (from 1) and the key at fault.
    """
    data = load_yaml(path, "mission file")
    if not isinstance(data, dict) or "mission" not in data:
        keys = sorted(data) if isinstance(data, dict) else []
        said = f" (found '{keys[0]}'; did you mean 'mission'?)" if keys and close_match(keys[0], ("mission",)) else ""
        raise GoalRejected(f"{path}: a mission file is a map with the key 'mission': a list of steps{said}")
    extra = [key for key in data if key != "mission"]
    if extra:
        raise GoalRejected(f"{path}: unknown key '{extra[0]}' (a mission file holds only 'mission')")
    steps = data["mission"]
    if not isinstance(steps, list) or not steps:
        raise GoalRejected(f"{path}: 'mission' must be a non-empty list of steps, got {steps!r:.60}")
    goal = {"mission": [_step(item, index + 1, path) for index, item in enumerate(steps)]}

    def step_name(match: re.Match[str]) -> str:
        index = int(match[1])
        name = goal["mission"][index]["task"] if index < len(goal["mission"]) else "?"
        return f"step {index + 1} ({name})" + (f": '{match[2]}'" if match[2] else "")

    def where(message: str) -> str:  # parse_goal's mission[2].duration_s in the file's words
        return f"{path}: " + re.sub(r"mission\[(\d+)\](?:\.(\w+))?", step_name, message)

    return checked_goal(goal, where)


# ---------------------------------------------------------------------------- showing progress
def _num(value: Any, spec: str, scale: float = 1.0) -> str:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return "-"
    text = format(value * scale, spec)
    return format(0.0, spec) if float(text) == 0 else text  # a tiny negative is not "-0.000"


def pose_text(event: dict) -> str:
    """The final pose of an event: ``x 8.000 m, y +0.300 m, yaw +0.2 deg``, with standard deviations."""
    if not isinstance(event.get("x_m"), int | float):
        return ""
    text = (f"x {_num(event.get('x_m'), '.3f')} m, y {_num(event.get('y_m'), '+.3f')} m, "
            f"yaw {_num(event.get('yaw_rad'), '+.1f', 180 / math.pi)} deg")
    cov = event.get("cov")
    if isinstance(cov, list) and len(cov) == 3 and all(isinstance(row, list) and len(row) == 3 for row in cov):
        stds = [math.sqrt(cov[i][i]) if isinstance(cov[i][i], int | float) and cov[i][i] >= 0 else math.nan
                for i in range(3)]
        text += f" (sd {stds[0]:.3f} m, {stds[1]:.3f} m, {math.degrees(stds[2]):.2f} deg)"
    return text


def event_text(event: dict) -> str:
    """One goal event as a line of text."""
    kind = str(event.get("kind", ""))[len("goal_"):]
    head = f"goal {event.get('goal_id')}"
    index, count = event.get("task_index"), event.get("tasks")
    task = event.get("task")
    name = task.get("task", "") if isinstance(task, dict) else ""
    step = f"task {index + 1}/{count} {name}".rstrip() if isinstance(index, int) else ""
    if kind == "accepted":
        return f"{head} accepted: {count} task{'s' if count != 1 else ''}"
    if kind == "progress":
        parts = []
        if name in ("follow", "go_to"):
            parts += [f"{_num(event.get('distance_to_go_m'), '.2f')} m to go",
                      f"lateral error {_num(event.get('lateral_error_m'), '+.3f')} m"]
        if "yaw_to_go_rad" in event:
            parts.append(f"{_num(event.get('yaw_to_go_rad'), '+.1f', 180 / math.pi)} deg to turn")
        parts.append(f"{_num(event.get('elapsed_s'), '.1f')} s")
        return f"{head} {step}: {', '.join(parts)}"
    cause = f" ({event['cause']})" if event.get("cause") else ""
    by = f" by {event['by']}" if event.get("by") else ""
    pose = pose_text(event)
    detail = f": {event['detail']}" if event.get("detail") and kind != "reached" else ""
    return f"{head} {kind}{cause}{by}{detail}" + (f"; final pose {pose}" if pose else "")


class Progress:
    """Goal events as a live line on a terminal, or one line each otherwise."""

    def __init__(self, terminal: bool) -> None:
        self.terminal = terminal
        self.live = False

    def show(self, event: dict) -> None:
        if event.get("kind") not in ("goal_accepted", "goal_progress"):
            return  # the final event is robotctl's result, printed by its caller
        line = event_text(event)
        if self.terminal:
            try:
                columns = os.get_terminal_size(sys.stdout.fileno()).columns
            except OSError:
                columns = 0  # not known (0 too: a pty nobody sized)
            if columns > 1:
                line = line[:columns - 1]  # a wrapped line would not redraw in place
            sys.stdout.write(f"\r{line}\x1b[K")
            self.live = True
        else:
            sys.stdout.write(line + "\n")
        sys.stdout.flush()

    def end(self) -> None:
        """Close the live line, so the next output starts on a line of its own."""
        if self.live:
            sys.stdout.write("\n")
            sys.stdout.flush()
            self.live = False


# ---------------------------------------------------------------------------- commands
def run_goal(client: Client, settings: Settings, goal: dict[str, Any], no_wait: bool) -> int:
    """Send ``goal`` and (unless ``no_wait``) show it until it ends; robotctl's exit status."""
    sub = None if no_wait else goal_subscriber(settings)  # before the goal: none of its events is missed
    try:
        try:
            result = client.request("goal", goal)
        except Refused as exc:
            raise CliError(f"goal rejected: {exc.reason}", EXIT_REJECTED) from None
        goal_id = str(result["goal_id"]) if isinstance(result, dict) and "goal_id" in result else None
        if goal_id is None:
            raise CliError(f"goal: the daemon's reply has no goal_id: {result!r:.80}", EXIT_FAILURE)
        if sub is None:
            print(goal_id)
            return 0
        progress = Progress(sys.stdout.isatty())
        try:
            final = wait_for_goal(sub, goal_id, None, progress.show)
        except KeyboardInterrupt:
            progress.end()
            return _cancel_on_interrupt(client, goal_id)
        finally:
            progress.end()
    finally:
        if sub is not None:
            sub.close()
    if final.get("kind") == "goal_reached":
        print(event_text(final))
        return 0
    raise CliError(event_text(final), EXIT_NOT_REACHED)


def _cancel_on_interrupt(client: Client, goal_id: str) -> int:
    """Ctrl-C while waiting: cancel the goal, say so, exit 130."""
    try:
        client.request("cancel", {"goal_id": goal_id})
        said = f"goal {goal_id} cancelled"
    except Refused as exc:
        said = f"cancelling goal {goal_id}: {exc.reason}"
    print(f"robotctl: interrupted: {said}", file=sys.stderr)
    return EXIT_INTERRUPTED


def cmd_cancel(client: Client, goal_id: str | None) -> int:
    """``robotctl cancel [GOAL_ID]``: the reply as JSON."""
    result = client.request("cancel", {} if goal_id is None else {"goal_id": goal_id})
    print(json.dumps(result, sort_keys=True, default=repr))
    return 0


def goal_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The goal of ``robotctl goal TASK --flags`` or ``robotctl mission FILE``, checked."""
    if args.command == "mission":
        return load_mission(args.file)
    name = args.task.replace("-", "_")
    values = {key: getattr(args, key) for key in TASKS[name].keys if getattr(args, key) is not None}

    def where(message: str) -> str:
        for key in TASKS[name].keys:
            message = message.replace(f"{name}.{_wire_key(key)}", _flag(key))
        return message

    return checked_goal(to_wire(name, values, _flag), where)


def _flag(key: str) -> str:
    return "--" + key.replace("_", "-")


WAIT_HELP = ("Waits for the end, showing progress (a live line on a terminal, one line per event otherwise). "
             "Ctrl-C while waiting cancels the goal (exit 130). Exit status: 0 reached; 1 failed, cancelled or "
             "preempted (the cause on standard error); 2 rejected (by robotctl or the daemon) or bad arguments; "
             "4 no reply from the daemon. Headings are degrees here and radians on the wire.")


FIELD_HELP = {"lateral_m": "the line to hold: y in the corridor frame, m (left of the centreline positive)",
              "to_x_m": "where to stop along the corridor, m", "speed_mps": "cruise speed, m/s (default: the daemon's)",
              "x_m": "target x along the corridor, m", "y_m": "target y, m (left positive)",
              "yaw_deg": "heading, deg, counter-clockwise from +x (along the corridor)",
              "duration_s": "how long to stand still, s"}


def add_commands(add: Callable[..., argparse.ArgumentParser]) -> None:
    """The ``goal``, ``mission`` and ``cancel`` commands; ``add(name, help=..., **kwargs)`` makes a sub-parser."""
    waiting = argparse.ArgumentParser(add_help=False)
    waiting.add_argument("--no-wait", action="store_true", help="print the goal id once accepted and exit 0")
    goal = add("goal", help="drive one task (follow, go-to, turn-to, turn-around, wait)", connection=False,
               description="Send one navigation task. " + WAIT_HELP)
    tasks = goal.add_subparsers(dest="task", required=True, metavar="TASK")
    helps = {"follow": "hold the lateral offset LATERAL_M (m, left of the centreline positive) up to x = TO_X_M",
             "go_to": "drive to (X_M, Y_M), then turn to YAW_DEG if given",
             "turn_to": "turn in place to the heading YAW_DEG (counter-clockwise from +x)",
             "turn_around": "turn in place to face the other way along the corridor",
             "wait": "stand still for DURATION_S seconds"}
    for name, fields in TASKS.items():
        task = add(name.replace("_", "-"), help=helps.get(name, name), parsers=tasks, parents=[waiting],
                   description=f"{helps.get(name, name)}. {WAIT_HELP}")
        for key in fields.keys:
            task.add_argument(_flag(key), dest=key, type=finite_float, metavar=key.upper(),
                              required=key in fields.required, help=FIELD_HELP.get(key, key))
    mission = add("mission", help="drive the steps of a mission file (YAML)", parents=[waiting],
                  description="Send the steps of FILE.yaml as one mission and wait for its end (docs/api.md, "
                              "docs/missions/corridor-and-back.yaml). " + WAIT_HELP)
    mission.add_argument("file", metavar="FILE.yaml")
    cancel = add("cancel", help="cancel the running goal (or GOAL_ID only)")
    cancel.add_argument("goal_id", nargs="?", metavar="GOAL_ID", help="cancel only if this goal is the one running")

"""``robotctl watch``: the daemon's published pose, rates, status and events in the terminal.

On a terminal the view is redrawn in place five times a second; otherwise (a pipe, a log file) one
line per second and one per event are printed, so ``robotctl watch | grep stop`` works. A goal's
progress (two events a second) is a line of its own on the screen, not one of the events.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from typing import Any

import zmq

from robotd.client import Settings, decode_published, subscriber
from robotd.tools.robotctl import compact
from robotd.tools.robotctl_goal import event_text

TOPICS = ("pose", "odom", "vision", "status", "event")
RATE_WINDOW_S = 2.0
REDRAW_S = 0.2
LINE_S = 1.0
API_SHOWN = ("requests", "errors", "denied", "disconnects", "published")
MAX_DRAIN = 2000
"""Messages read per wake-up at most, so a fast pose stream cannot starve the redraw."""


class WatchView:
    """The newest message of each topic, arrival rates, and the last few events."""

    def __init__(self) -> None:
        self.latest: dict[str, dict] = {}
        self.arrivals: dict[str, deque[float]] = {topic: deque() for topic in TOPICS}
        self.events: deque[str] = deque(maxlen=6)
        self.goal_progress: dict | None = None

    def add(self, topic: str, body: Any, now_s: float) -> str | None:
        """Take one message; an event's line for the plain output, else None."""
        if topic not in self.arrivals or not isinstance(body, dict):
            return None
        self.latest[topic] = body
        arrivals = self.arrivals[topic]
        arrivals.append(now_s)
        while arrivals and arrivals[0] < now_s - RATE_WINDOW_S:
            arrivals.popleft()
        if topic == "event" and body.get("kind") == "goal_progress":
            self.goal_progress = body  # 2 per second: its own line on the screen, not the event list
            return None
        if topic == "event":
            if body.get("goal_id") is not None and body.get("kind") != "goal_accepted":
                self.goal_progress = None  # the goal ended
            line = f"event {body.get('kind')}: {body.get('detail')}"
            self.events.append(line)
            return line
        return None

    def rate_hz(self, topic: str, now_s: float) -> float:
        recent = [t for t in self.arrivals[topic] if t >= now_s - RATE_WINDOW_S]
        return len(recent) / RATE_WINDOW_S

    def pose_line(self, topic: str) -> str:
        pose = self.latest.get(topic)
        if pose is None:
            return f"{topic:<7} -"
        line = (f"{topic:<7} x {_num(pose.get('x_m'), '+8.3f')} m  y {_num(pose.get('y_m'), '+7.3f')} m  "
                f"yaw {_num(_degrees(pose.get('yaw_rad')), '+7.2f')} deg")
        cov = pose.get("cov")
        if isinstance(cov, list) and len(cov) == 3:
            stds = [_std(cov[i][i]) if isinstance(cov[i], list) and len(cov[i]) == 3 else math.nan for i in range(3)]
            line += f"  sd {stds[0]:.3f} m {stds[1]:.3f} m {math.degrees(stds[2]):.2f} deg"
        age_s = time.monotonic() - pose["t_s"] if isinstance(pose.get("t_s"), (int, float)) else math.nan
        if 0 <= age_s < 10:  # the daemon's clock is this machine's (monotonic): the newest pose's age
            line += f"  age {age_s * 1000:.0f} ms"
        return line

    def rates_line(self, now_s: float) -> str:
        vision = self.latest.get("vision", {})
        return ("rates   " + "  ".join(f"{topic} {self.rate_hz(topic, now_s):.1f}/s" for topic in ("pose", "vision"))
                + f"  last vision: {'accepted' if vision.get('accepted') else vision.get('reason', '-')}")

    def screen(self, now_s: float, endpoint: str) -> list[str]:
        """The full view: pose, odometry, wheel scales, rates, status and recent events."""
        status = self.latest.get("status", {})
        pose = self.latest.get("pose", {})
        safety: dict = status["safety"] if isinstance(status.get("safety"), dict) else {}
        lines = [f"robotd on {endpoint}   (Ctrl-C quits)", "", self.pose_line("pose"), self.pose_line("odom"),
                 "scales  " + "  ".join(f"{key} {_num(pose.get(key), '.4f')}" for key in ("k_r", "k_l", "k_b")),
                 self.rates_line(now_s), "",
                 f"status  {status.get('summary', 'waiting for the first status message')}"]
        for key in ("doing", "stopped_because", "owner"):
            if key in safety:
                lines.append(f"  {key}: {compact(safety[key])}")
        if self.goal_progress is not None:
            lines.append(f"  {event_text(self.goal_progress)}")
        for key in ("rates", "latency", "cpu_percent"):
            if key in status:
                lines.append(f"  {key}: {compact(status[key])}")
        api = status.get("api")
        if isinstance(api, dict):
            lines.append("  api: " + compact({key: api.get(key) for key in API_SHOWN}))
        lines += ["", "events", *(f"  {line}" for line in self.events)]
        return lines

    def plain_line(self, now_s: float) -> str:
        """One line for a non-terminal output."""
        status = self.latest.get("status", {})
        return (f"{self.pose_line('pose')} | {self.rates_line(now_s)[8:]} | "
                f"{status.get('summary', 'no status yet')}")


def _num(value: Any, spec: str) -> str:
    return format(value, spec) if isinstance(value, (int, float)) and not isinstance(value, bool) else "-"


def _degrees(value: Any) -> float | None:
    return math.degrees(value) if isinstance(value, (int, float)) else None


def _std(variance: Any) -> float:
    return math.sqrt(variance) if isinstance(variance, (int, float)) and variance >= 0 else math.nan


def _drain(socket: zmq.Socket, view: WatchView, plain: bool) -> None:
    for _ in range(MAX_DRAIN):
        try:
            frames = socket.recv_multipart(flags=zmq.NOBLOCK)
        except zmq.Again:
            return
        message = decode_published(frames)
        if message is None:
            continue
        line = view.add(*message, time.monotonic())
        if plain and line is not None:
            print(line, flush=True)


def watch(settings: Settings, for_s: float | None) -> int:
    """Show the published messages until Ctrl-C (or for ``for_s`` seconds); exit status 0."""
    socket = subscriber(settings, TOPICS)
    view = WatchView()
    terminal = sys.stdout.isatty()
    started_s = time.monotonic()
    next_output_s = started_s + (REDRAW_S if terminal else LINE_S)
    try:
        if terminal:
            sys.stdout.write("\x1b[?25l")  # hide the cursor while redrawing
        while for_s is None or time.monotonic() - started_s < for_s:
            if socket.poll(50):
                _drain(socket, view, plain=not terminal)
            now_s = time.monotonic()
            if now_s < next_output_s:
                continue
            next_output_s = now_s + (REDRAW_S if terminal else LINE_S)
            if terminal:
                sys.stdout.write("\x1b[H\x1b[J" + "\n".join(view.screen(now_s, settings.pub_endpoint)) + "\n")
                sys.stdout.flush()
            else:
                print(view.plain_line(now_s), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        if terminal:
            sys.stdout.write("\x1b[?25h")
            sys.stdout.flush()
        socket.close()
    return 0

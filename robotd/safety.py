"""Command arbitration and the daemon's own stops: teleop ownership, goals, TTL, limits, stop causes.

Pure logic on the event loop's thread (no I/O): the app feeds it requests, the navigator's
commands and the link's health, calls :meth:`Safety.tick` at a fixed rate and sends the wheel
speeds it returns to ``McuLink.set_velocity``.

Rules (docs/daemon.md has them for users):

* **Sources**: the wheels follow teleop (``velocity``) when a client holds it, else the running
  goal's command (:meth:`Safety.start_goal`, :meth:`Safety.goal_command`: the navigator's output),
  else zero. A goal is refused while a client holds teleop; a ``velocity`` accepted while a goal
  runs ends the goal's source (teleop preempts a goal; the app tells the navigator).
* **Ownership**: the first client whose ``velocity`` is accepted holds teleop until its TTL lapses
  or it sends ``stop``; another client's ``velocity`` meanwhile is refused. ``stop`` from any
  client is always honoured and releases the holder.
* **TTL**: a ``velocity`` holds for its ``ttl_s`` (<= 1 s); when it lapses unrenewed the wheels
  are commanded to zero at the next tick (``teleop_ttl_lapsed``).
* **Refusals**: motion (teleop or a goal) is refused while the e-stop is engaged, the MCU link is
  not up or odometry is stale; those causes also stop a robot in motion, and end a running goal
  (every stop does: the app fails the goal with the stop's cause), and a client must command again
  after they clear.
* **Limits**: every command (teleop or goal) is clipped to ``safety.max_linear_mps`` and
  ``max_angular_radps``; wheel speeds then change by at most ``max_accel_mps2`` per second. A stop
  (any cause) commands zero at once; the link's own ramp (and the firmware's command timeout, the
  last line of defence) still apply below this.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from robotd.config import SafetySection
from robotd.errors import RobotdError


class MotionRefused(RobotdError):
    """A motion command that cannot be obeyed now; the message says why."""


class StopCause(str, enum.Enum):  # noqa: UP042 (the value is what status and events carry)
    """Why the wheels were commanded to zero."""

    TTL_LAPSED = "teleop_ttl_lapsed"
    LINK_DOWN = "link_down"
    ODOMETRY_STALE = "odometry_stale"
    STOP = "stop"
    ESTOP = "estop"
    SHUTDOWN = "shutdown"
    # a goal's localisation became unsafe to drive on (robotd.navigation.guard's causes)
    NOT_LOCALISED = "not_localised"
    LOCALISATION_UNCERTAIN = "localisation_uncertain"
    VISION_ABSENT = "vision_absent"


@dataclass
class _Teleop:
    client: bytes
    linear_mps: float
    angular_radps: float
    expires_s: float


@dataclass(frozen=True)
class StopEvent:
    """A stop the app publishes as an ``event`` (kind ``safety_stop``) and records."""

    t_s: float
    cause: StopCause
    detail: str


class Safety:
    """The arbiter between clients, the robot's health and the wheels.

    Parameters
    ----------
    section : SafetySection
        Limits and timeouts.
    wheel_base_m : float
        Nominal wheel base, to turn (linear, angular) into wheel surface speeds.
    """

    def __init__(self, section: SafetySection, wheel_base_m: float) -> None:
        self.section = section
        self._half_base_m = wheel_base_m / 2.0
        self._teleop: _Teleop | None = None
        self._goal: tuple[float, float] | None = None    # the running goal's (linear, angular) command
        self._estop = False
        self._blocker: tuple[StopCause, str] | None = None     # link down / odometry stale, and why
        self._shutdown = False
        self._wheels_mps = (0.0, 0.0)
        self._last_tick_s: float | None = None
        self._stop_cause: StopCause | None = None
        self._stop_detail = "not commanded yet"
        self._events: list[StopEvent] = []
        self.counters: dict[str, int] = {"velocity_accepted": 0, "velocity_refused": 0, "stops": 0,
                                         "goals_started": 0}

    # ---- requests (from API handlers) --------------------------------------------------------
    def velocity(self, client: bytes, linear_mps: float, angular_radps: float, ttl_s: float, now_s: float) -> dict:
        """Accept a teleop command for ``ttl_s`` seconds, or raise :class:`MotionRefused` saying why.

        Returns what will be applied: the command after the speed limits, and until when.
        """
        refusal = self._refusal(client, now_s)
        if refusal is not None:
            self.counters["velocity_refused"] += 1
            raise MotionRefused(refusal)
        linear = _clip(linear_mps, self.section.max_linear_mps)
        angular = _clip(angular_radps, self.section.max_angular_radps)
        self._teleop = _Teleop(client, linear, angular, now_s + ttl_s)
        self._goal = None           # teleop preempts a goal
        self.counters["velocity_accepted"] += 1
        return {"linear_mps": linear, "angular_radps": angular, "expires_in_s": ttl_s,
                "clipped": (linear, angular) != (linear_mps, angular_radps)}

    def _blocked(self) -> str | None:
        """Why no client may move the robot now (None: motion allowed)."""
        if self._shutdown:
            return "the daemon is shutting down"
        if self._estop:
            return "e-stop engaged: release it with estop engage=false first"
        if self._blocker is not None:
            return f"motion refused: {self._blocker[1]}"
        return None

    def _refusal(self, client: bytes, now_s: float) -> str | None:
        blocked = self._blocked()
        if blocked is not None:
            return blocked
        holder = self._teleop
        if holder is not None and holder.client != client and now_s < holder.expires_s:
            return (f"teleop is held by another client for {holder.expires_s - now_s:.2f} s more "
                    "(until its TTL lapses or it sends stop)")
        return None

    def goal_refusal(self, now_s: float) -> str | None:
        """Why a goal cannot start now (e-stop, link, odometry, shutdown, a client holds teleop), or None."""
        blocked = self._blocked()
        if blocked is not None:
            return blocked
        holder = self._teleop
        if holder is not None and now_s < holder.expires_s:
            return (f"teleop is held by client {holder.client.hex()} for {holder.expires_s - now_s:.2f} s more "
                    "(until its TTL lapses or it sends stop)")
        return None

    def start_goal(self) -> None:
        """A goal takes the wheels (after :meth:`goal_refusal` said None); it commands zero until
        :meth:`goal_command`. A teleop hold whose TTL has lapsed is released without a stop: the
        goal drives on from the wheel speeds it finds."""
        self._teleop = None
        self._goal = (0.0, 0.0)
        self.counters["goals_started"] += 1

    def goal_command(self, linear_mps: float, angular_radps: float) -> None:
        """The running goal's command (the navigator's output), clipped to the limits; ignored
        when no goal holds the wheels (it was stopped or preempted)."""
        if self._goal is not None:
            self._goal = (_clip(linear_mps, self.section.max_linear_mps),
                          _clip(angular_radps, self.section.max_angular_radps))

    def end_goal(self) -> None:
        """The goal is over (reached, cancelled): the wheels go to zero at the next tick."""
        self._goal = None

    def stop_goal(self, now_s: float, cause: StopCause, detail: str) -> None:
        """Stop at once because driving the goal on is not safe (its localisation): a stop event."""
        self._stop(now_s, cause, detail)

    @property
    def goal_running(self) -> bool:
        """A goal holds the wheels."""
        return self._goal is not None

    def stop(self, now_s: float, detail: str = "stop requested") -> None:
        """Stop at once and release teleop (honoured from any client)."""
        self._stop(now_s, StopCause.STOP, detail)

    def estop(self, engage: bool, now_s: float) -> None:
        """Engage (stop now, refuse motion) or release the e-stop; releasing does not move the robot."""
        if engage and not self._estop:
            self._estop = True
            self._stop(now_s, StopCause.ESTOP, "e-stop engaged")
        elif not engage:
            self._estop = False

    def shutdown(self, now_s: float) -> None:
        """Stop for good (SIGTERM/SIGINT)."""
        self._shutdown = True
        self._stop(now_s, StopCause.SHUTDOWN, "the daemon is shutting down")

    def set_health(self, now_s: float, link_problem: str | None, odometry_problem: str | None) -> None:
        """The link's and odometry's health: a problem (text) stops the robot and refuses motion."""
        if link_problem is not None:
            blocker = (StopCause.LINK_DOWN, link_problem)
        elif odometry_problem is not None:
            blocker = (StopCause.ODOMETRY_STALE, odometry_problem)
        else:
            blocker = None
        if blocker is not None and (self._blocker is None or self._blocker[0] is not blocker[0]):
            self._stop(now_s, *blocker)
        self._blocker = blocker

    # ---- the periodic tick --------------------------------------------------------------------
    def tick(self, now_s: float) -> tuple[float, float]:
        """The wheel speeds (left, right), m/s, to send now: the held command after its TTL and the limits."""
        holder = self._teleop
        if holder is not None and now_s >= holder.expires_s:
            self._stop(now_s, StopCause.TTL_LAPSED,
                       f"teleop command not renewed within its TTL (client {holder.client.hex()})")
            holder = None
        command = (holder.linear_mps, holder.angular_radps) if holder is not None else self._goal
        if command is None:
            self._wheels_mps = (0.0, 0.0)   # a stop is immediate: the link's ramp bounds it physically
        else:
            linear_mps, angular_radps = command
            target = (linear_mps - angular_radps * self._half_base_m, linear_mps + angular_radps * self._half_base_m)
            dt_s = 0.0 if self._last_tick_s is None else max(0.0, now_s - self._last_tick_s)
            step = self.section.max_accel_mps2 * dt_s
            self._wheels_mps = (_toward(self._wheels_mps[0], target[0], step),
                                _toward(self._wheels_mps[1], target[1], step))
        self._last_tick_s = now_s
        return self._wheels_mps

    def take_events(self) -> list[StopEvent]:
        """The stops since the last call, oldest first."""
        events, self._events = self._events, []
        return events

    def status(self, now_s: float) -> dict:
        """What the robot is doing and why it is stopped, for the ``status`` message."""
        holder = self._teleop
        if holder is not None and now_s < holder.expires_s:
            doing = "teleop"
            why = ""
        elif self._goal is not None:
            doing = "goal"
            why = ""
        else:
            doing = "stopped"
            why = self._blocker[1] if self._blocker is not None else (
                "e-stop engaged" if self._estop else self._stop_detail)
        return {"doing": doing, "stopped_because": why,
                "stop_cause": None if self._stop_cause is None else self._stop_cause.value,
                "estop": self._estop, "motion_allowed": self._blocked() is None,
                "teleop_client": None if holder is None else holder.client.hex(),
                "wheels_mps": list(self._wheels_mps), "counters": dict(self.counters)}

    def _stop(self, now_s: float, cause: StopCause, detail: str) -> None:
        moving = self._teleop is not None or self._goal is not None or self._wheels_mps != (0.0, 0.0)
        self._teleop = None
        self._goal = None
        self._wheels_mps = (0.0, 0.0)
        if not moving and cause in (StopCause.LINK_DOWN, StopCause.ODOMETRY_STALE):
            return      # nothing stopped: status shows the problem while it lasts, the link's events say the rest
        self._stop_cause, self._stop_detail = cause, detail
        self.counters["stops"] += 1
        # every stop is an event; a requested one that found the robot at rest says so
        self._events.append(StopEvent(now_s, cause, detail if moving else f"{detail} (robot was at rest)"))


def _clip(value: float, limit: float) -> float:
    return math.copysign(min(abs(value), limit), value)


def _toward(now: float, goal: float, step: float) -> float:
    return now + min(max(goal - now, -step), step)

"""The motions a task is made of: drive along a line to a stop point, turn in place (with the
settle phase), hold still.

Each motion is a small state machine stepped by the navigator with the newest fused pose; it
returns the *target* command (the navigator's rate limiter makes it obtainable) and says when it is
done. A motion is done only once its target is zero and the commanded speeds have reached zero, so
the next one starts from rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from robotd.angles import wrap_angle
from robotd.navigation.follower import Line, LineFollower
from robotd.navigation.profile import Profile

Pose = tuple[float, float, float]
BACK_UP_MPS = 0.1
VIEW_AXIS_RAD = math.radians(20.0)
"""A heading within this of the corridor axis (either way) has the vanishing point in view of any
usual camera, so vision must give a fix there; across the corridor it may see only a wall."""
"""Top speed when a drive backs up to a stop point it passed: short distances, no lateral control."""


@dataclass
class Step:
    """What a motion wants now: the target command, whether it has finished, or why it cannot
    go on (``failure``: the detail of a ``not_localised`` goal failure)."""

    linear_mps: float
    angular_radps: float
    done: bool = False
    failure: str | None = None


@dataclass(frozen=True)
class Inputs:
    """One update's inputs to a motion.

    Attributes
    ----------
    t_s : float
        Time of the update, seconds (host monotonic, passed in).
    pose : tuple of float
        Fused (x_m, y_m, yaw_rad).
    last_vision_t_s : float
        Exposure time of the newest image accepted by the filter (-inf: none yet).
    at_rest : bool
        The last command was zero on both axes.
    """

    t_s: float
    pose: Pose
    last_vision_t_s: float
    at_rest: bool


class Drive:
    """Follow ``line`` forward to ``stop_along_m`` (its position along the line), then stop.

    Parameters
    ----------
    line : Line
        The line, directed towards the stop point.
    stop_along_m : float
        Where to stop, as a position along the line, metres.
    follower : LineFollower
        The steering law.
    profile : Profile
        Linear speed against the distance to go.
    """

    moving = True

    def __init__(self, line: Line, stop_along_m: float, follower: LineFollower, profile: Profile) -> None:
        self.line = line
        self.stop_along_m = stop_along_m
        self.follower = follower
        self.profile = profile
        self.to_go = math.inf
        self.cross_m = 0.0
        self._along_m: float | None = None

    def step(self, inputs: Inputs) -> Step:
        """Steer along the line at the profile's speed; done at rest within the profile's stop distance
        of the stop point (on either side: past it, the robot backs up to it)."""
        along_m, self.cross_m, _ = self.line.errors(*inputs.pose)
        driven_m = 0.0 if self._along_m is None else along_m - self._along_m
        self._along_m = along_m
        to_go_m = self.stop_along_m - along_m
        self.to_go = abs(to_go_m)
        speed = self.profile.speed(to_go_m)
        if speed > 0.0:
            return Step(*self.follower.command(self.line, inputs.pose, speed, driven_m))
        # past the stop point (a goal that started at speed, a preempted one): back up to it slowly
        back_mps = min(self.profile.speed(-to_go_m), BACK_UP_MPS)
        if back_mps > 0.0:
            return Step(*self.follower.back_up(self.line, inputs.pose, back_mps))
        return Step(0.0, 0.0, done=inputs.at_rest)


class Turn:
    """Turn in place to ``target_rad``, then settle: hold until vision has seen the robot at rest,
    and correct the heading again if the fused yaw moved (a turn on odometry carries the wheel-base
    error; the image after it shows how much).

    Parameters
    ----------
    target_rad : float
        Heading to reach, radians.
    profile : Profile
        Turn rate against the angle to go (its ``stop`` is the angle at which the turn stops).
    tolerance_rad : float
        The heading must be within this of the target when the motion is done.
    vision_enabled : bool
        False: no image will come; the settle phase only waits ``still_s``.
    still_s : float
        How long after the turn's command reached zero the robot counts as still: the settle
        phase waits for an image exposed after that.
    settle_timeout_s : float
        Longest wait for such an image. Then, if the target is within :data:`VIEW_AXIS_RAD` of the
        corridor axis (where vision must see the vanishing point), the heading cannot be trusted
        (odometry lost part of the turn, or the camera stopped): the motion fails. Across the
        corridor, where the camera may see only a wall, it ends on the heading it has.
    max_corrections : int
        Most re-turns after a settle.
    """

    moving = True

    def __init__(self, target_rad: float, profile: Profile, tolerance_rad: float, vision_enabled: bool,
                 still_s: float, settle_timeout_s: float, max_corrections: int) -> None:
        self.target_rad = float(wrap_angle(target_rad))
        self.profile = profile
        self.tolerance_rad = tolerance_rad
        self.vision_enabled = vision_enabled
        self.still_s = still_s
        self.settle_timeout_s = settle_timeout_s
        self.max_corrections = max_corrections
        self.expect_fix = vision_enabled and abs(math.sin(self.target_rad)) < math.sin(VIEW_AXIS_RAD)
        self.corrections = 0
        self.to_go = math.inf
        self.state = "turning"            # turning -> stopping -> settling -> (turning again) -> done
        self._rest_t_s = 0.0

    def step(self, inputs: Inputs) -> Step:
        """Turn, stop, settle, maybe correct; done at rest within the tolerance (or corrections spent)."""
        error = float(wrap_angle(self.target_rad - inputs.pose[2]))
        self.to_go = abs(error)
        if self.state == "turning":
            rate = self.profile.speed(abs(error))
            if rate > 0.0:
                return Step(0.0, math.copysign(rate, error))
            self.state = "stopping"
        if self.state == "stopping":
            if not inputs.at_rest:
                return Step(0.0, 0.0)
            self.state, self._rest_t_s = "settling", inputs.t_s
        return self._settle(inputs, error)

    def _settle(self, inputs: Inputs, error: float) -> Step:
        waited_s = inputs.t_s - self._rest_t_s
        if self.vision_enabled:
            seen = inputs.last_vision_t_s >= self._rest_t_s + self.still_s
            if not seen and waited_s < self.settle_timeout_s:
                return Step(0.0, 0.0)
            if not seen and self.expect_fix:
                return Step(0.0, 0.0, failure=(
                    f"no camera image accepted within {self.settle_timeout_s:g} s after turning to "
                    f"{math.degrees(self.target_rad):.1f} deg, along the corridor where vision must see it: "
                    "the heading after the turn is not confirmed"))
        elif waited_s < self.still_s:
            return Step(0.0, 0.0)
        # correct when the settled heading is off by more than half the tolerance: margin for noise
        if abs(error) > 0.5 * self.tolerance_rad and self.corrections < self.max_corrections:
            self.corrections += 1
            self.state = "turning"
            return Step(0.0, 0.0)
        self.state = "done"
        return Step(0.0, 0.0, done=True)


class Hold:
    """Stand still for ``duration_s`` seconds from the first step."""

    moving = False

    def __init__(self, duration_s: float) -> None:
        self.duration_s = duration_s
        self._start_t_s: float | None = None
        self.to_go = duration_s

    def step(self, inputs: Inputs) -> Step:
        """Zero; done when the time is up and the robot is commanded to rest."""
        if self._start_t_s is None:
            self._start_t_s = inputs.t_s
        self.to_go = max(0.0, self._start_t_s + self.duration_s - inputs.t_s)
        return Step(0.0, 0.0, done=self.to_go == 0.0 and inputs.at_rest)


Motion = Drive | Turn | Hold

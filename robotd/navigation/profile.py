"""Speed profiles: how fast to go with a distance (or an angle) left, and the command's rate limit.

A trapezoid driven by feedback: the speed allowed at a remaining distance d is the one from which
the robot can still brake to rest at the stop point with the planning deceleration,
``sqrt(2 a (d - d_stop))``, capped by the cruise speed, with a small creep floor so that the robot
reaches the stop point instead of approaching it asymptotically. The same rule serves linear
motion (metres, m/s) and turns in place (radians, rad/s). :class:`RateLimiter` keeps the commanded
speeds' rate of change within the acceleration limits, so the planned deceleration (a fraction of
the limit) is always obtainable and the stop never overshoots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Profile:
    """A trapezoidal speed profile along one axis (linear: m, m/s, m/s^2; angular: rad, rad/s, rad/s^2).

    Attributes
    ----------
    cruise : float
        Top speed, > 0.
    accel : float
        Planning deceleration (and acceleration), > 0: below the hard limit, so the rate limiter
        never has to cut a braking command.
    stop : float
        Distance from the target at which the speed command goes to zero (a fraction of the
        tolerance: what the robot still travels while braking from ``creep`` keeps it inside).
    creep : float
        Smallest speed commanded while farther than ``stop`` from the target.
    """

    cruise: float
    accel: float
    stop: float
    creep: float

    def speed(self, to_go: float) -> float:
        """Speed (>= 0) allowed with ``to_go`` left to the target; 0 within ``stop`` of it or past it."""
        if not to_go > self.stop:
            return 0.0
        braking = math.sqrt(2.0 * self.accel * (to_go - self.stop))
        return min(self.cruise, max(self.creep, braking))


class RateLimiter:
    """The last (linear, angular) command, and the next one moved toward a target within the limits.

    Parameters
    ----------
    max_linear_accel_mps2, max_angular_accel_radps2 : float
        Largest rates of change of the commanded linear and angular speed.
    wheel_base_m : float or None
        With it, each wheel's surface speed (linear -+ angular x base / 2) also changes by at most
        ``max_linear_accel_mps2``: the daemon's Safety ramps the wheels with that limit, so a command
        within it reaches the wheels as commanded (None: no per-wheel limit).
    """

    def __init__(self, max_linear_accel_mps2: float, max_angular_accel_radps2: float,
                 wheel_base_m: float | None = None) -> None:
        self.max_linear_accel_mps2 = max_linear_accel_mps2
        self.max_angular_accel_radps2 = max_angular_accel_radps2
        self.half_base_m = None if wheel_base_m is None else wheel_base_m / 2.0
        self.linear_mps = 0.0
        self.angular_radps = 0.0
        self._t_s: float | None = None

    def reset(self, t_s: float | None = None) -> None:
        """The robot is commanded to rest (no goal runs); the next command starts from zero."""
        self.linear_mps = 0.0
        self.angular_radps = 0.0
        self._t_s = t_s

    def step(self, t_s: float, linear_mps: float, angular_radps: float) -> tuple[float, float]:
        """The command at ``t_s``: the target, each axis moved from the last command by at most its
        limit, both changes scaled down together when a wheel would change faster than allowed."""
        dt_s = 0.0 if self._t_s is None else max(0.0, t_s - self._t_s)
        self._t_s = t_s
        linear_step = _toward(self.linear_mps, linear_mps, self.max_linear_accel_mps2 * dt_s) - self.linear_mps
        angular_step = _toward(self.angular_radps, angular_radps, self.max_angular_accel_radps2 * dt_s) - self.angular_radps
        if self.half_base_m is not None:
            wheel_step = abs(linear_step) + abs(angular_step) * self.half_base_m    # the faster-changing wheel
            allowed = self.max_linear_accel_mps2 * dt_s
            if wheel_step > allowed:
                linear_step, angular_step = linear_step * allowed / wheel_step, angular_step * allowed / wheel_step
        self.linear_mps += linear_step
        self.angular_radps += angular_step
        return self.linear_mps, self.angular_radps


def _toward(now: float, goal: float, step: float) -> float:
    return now + min(max(goal - now, -step), step)

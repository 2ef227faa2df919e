"""The path follower: a turn rate that holds a differential-drive robot on a straight line.

Kanayama-style lateral and heading error feedback, with the gains scheduled on speed and an
integral of the lateral error over distance (docs/navigation.md, "The controller"). With ``c`` the
robot's signed distance from the line (left of the line's direction positive), ``e`` = line
heading - robot heading and ``v`` >= 0 the forward speed, the law is

    w = v * (b - k_y * sat(c)) + max(k_e * v, k_min) * sin(e),     db/ds = -k_i * c

Linearised in the distance driven s (dc/ds = -e, de/ds = -w / v), the lateral error obeys
d3c/ds3 + k_e d2c/ds2 + k_y dc/ds + k_i c = 0: with k_e = 3 / L, k_y = 3 / L**2, k_i = 1 / L**3 all
three poles sit at -1 / L, so the robot joins and holds the line over the same *distance* at every
speed (convergence length ``L``), critically damped, which is what a corridor cares about. ``b`` is
a curvature bias learned over distance: wheels whose radii differ make a straight command drive an
arc of constant curvature kappa (independent of speed), which a proportional law could only hold
with a standing lateral error kappa / k_y; the bias takes it away and is kept from one drive to the
next, and learns only near the line. ``sat`` bounds the approach angle to the line
(asin(k_y c_sat / k_e) = 26 deg in steady approach) so a large offset is joined at a shallow angle
instead of by steering at a wall. ``k_min`` keeps the heading held while the robot creeps
at the end of a drive, where k_e v would let it drift.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from robotd.angles import wrap_angle


@dataclass(frozen=True)
class Line:
    """A directed straight line: through (``x_m``, ``y_m``) with heading ``heading_rad``."""

    x_m: float
    y_m: float
    heading_rad: float

    def errors(self, x_m: float, y_m: float, yaw_rad: float) -> tuple[float, float, float]:
        """(along_m, cross_m, heading_error_rad) of a pose: position along the line from its
        origin, signed distance from it (left positive), line heading - robot heading in [-pi, pi)."""
        cos_h, sin_h = math.cos(self.heading_rad), math.sin(self.heading_rad)
        dx, dy = x_m - self.x_m, y_m - self.y_m
        return (dx * cos_h + dy * sin_h, -dx * sin_h + dy * cos_h,
                float(wrap_angle(self.heading_rad - yaw_rad)))


@dataclass(frozen=True)
class FollowerGains:
    """Gains of :class:`LineFollower` (docs/navigation.md gives the reasons of the defaults).

    Attributes
    ----------
    convergence_m : float
        ``L``: the three poles of the lateral error sit at -1 / L per metre driven, metres.
    min_heading_gain_per_s : float
        ``k_min``: the heading gain's floor at low speed, 1/s.
    lateral_saturation_m : float
        ``c_sat``: the lateral error beyond which the term stops growing, metres.
    learning_band_m : float
        The bias learns only while the robot is within this of the line: there the linear analysis
        holds, while during a lane change the integral would wind up and overshoot the lane
        (docs/navigation.md: 1.7 instead of 3.8 cm joining a lane 0.4 m away, wheels off +-2 %).
    max_curvature_bias_per_m : float
        Largest |b|, 1/m (wheel radii off by +-2 % on a 0.3 m base need 0.13).
    """

    convergence_m: float = 0.5
    min_heading_gain_per_s: float = 1.0
    lateral_saturation_m: float = 0.15
    learning_band_m: float = 0.05
    max_curvature_bias_per_m: float = 0.5


class LineFollower:
    """Forward speed and turn rate to follow a :class:`Line` at a reference speed.

    Parameters
    ----------
    gains : FollowerGains
        The law's gains.
    max_angular_radps : float
        Largest |turn rate| commanded, rad/s.

    Attributes
    ----------
    curvature_bias_per_m : float
        ``b``, learned while driving and kept across drives (it belongs to the robot's wheels), 1/m.
    """

    def __init__(self, gains: FollowerGains, max_angular_radps: float) -> None:
        self.gains = gains
        self.max_angular_radps = max_angular_radps
        self.curvature_bias_per_m = 0.0

    def command(self, line: Line, pose: tuple[float, float, float], speed_mps: float,
                driven_m: float) -> tuple[float, float]:
        """(linear_mps, angular_radps) for a pose, driving forward at up to ``speed_mps`` (>= 0).

        ``driven_m`` is the distance driven along the line since the last call: the bias learns
        per metre, so it does not wind up while the robot stands. The forward speed is scaled by
        cos(heading error): no forward motion when the robot faces across the line or away from
        it (the caller turns it in place first).
        """
        g = self.gains
        _, cross_m, heading_error_rad = line.errors(*pose)
        length_m = g.convergence_m
        if abs(cross_m) < g.learning_band_m:
            bias = self.curvature_bias_per_m - cross_m * max(0.0, driven_m) / length_m ** 3
            limit = g.max_curvature_bias_per_m
            self.curvature_bias_per_m = min(max(bias, -limit), limit)
        linear_mps = speed_mps * max(0.0, math.cos(heading_error_rad))
        lateral = min(max(cross_m, -g.lateral_saturation_m), g.lateral_saturation_m)
        heading_gain = max(3.0 * linear_mps / length_m, g.min_heading_gain_per_s)
        curvature = self.curvature_bias_per_m - 3.0 * lateral / length_m ** 2
        angular = linear_mps * curvature + heading_gain * math.sin(heading_error_rad)
        return linear_mps, min(max(angular, -self.max_angular_radps), self.max_angular_radps)

    def back_up(self, line: Line, pose: tuple[float, float, float], speed_mps: float) -> tuple[float, float]:
        """(linear_mps, angular_radps) reversing along the line at ``speed_mps`` (>= 0) with the heading held.

        Only for the few centimetres back to a stop point passed: the lateral error is not
        corrected (reversing, the lateral loop's sign flips; over such distances it cannot grow).
        """
        _, _, heading_error_rad = line.errors(*pose)
        angular = self.gains.min_heading_gain_per_s * math.sin(heading_error_rad)
        return (-speed_mps * max(0.0, math.cos(heading_error_rad)),
                min(max(angular, -self.max_angular_radps), self.max_angular_radps))

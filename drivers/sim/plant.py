"""Differential-drive truth for the simulator: wheels, motors, slip and quantised encoders.

The plant is what the robot really does. The firmware turns a commanded wheel surface speed (m/s)
into a wheel angular rate with the *nominal* wheel radius it was built with, so a wheel whose true
radius differs travels proportionally further or shorter than commanded: the scale error that the
estimator has to learn. Motor limits (speed, acceleration) apply to that angular rate, expressed in
the firmware's nominal m/s. Encoders count wheel rotation, so slip changes the ground travel but
not the ticks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robotd.angles import wrap_angle_exact
from robotd.drivers.samples import TICK_MODULUS


@dataclass(frozen=True)
class PlantParams:
    """True and nominal robot parameters.

    Attributes
    ----------
    nominal_wheel_radius_m : float
        What the MCU firmware believes; converts commands in m/s to wheel rad/s.
    left_wheel_radius_m, right_wheel_radius_m : float
        The true radii (differ from nominal: scale error).
    wheel_base_m : float
        True distance between the wheel contact points.
    ticks_per_rev : int
        Encoder counts per wheel revolution.
    slip_std : float
        Standard deviation of the fractional random slip of each wheel's ground travel per step.
    max_wheel_speed_mps : float
        Motor speed limit, in the firmware's nominal surface speed.
    max_wheel_accel_mps2 : float
        Motor acceleration limit, in the firmware's nominal surface speed per second.
    """

    nominal_wheel_radius_m: float = 0.05
    left_wheel_radius_m: float = 0.05
    right_wheel_radius_m: float = 0.05
    wheel_base_m: float = 0.30
    ticks_per_rev: int = 2048
    slip_std: float = 0.0
    max_wheel_speed_mps: float = 1.0
    max_wheel_accel_mps2: float = 2.0

    def __post_init__(self) -> None:
        positive = ("nominal_wheel_radius_m", "left_wheel_radius_m", "right_wheel_radius_m",
                    "wheel_base_m", "ticks_per_rev", "max_wheel_speed_mps", "max_wheel_accel_mps2")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"PlantParams.{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.slip_std) and self.slip_std >= 0):
            raise ValueError(f"PlantParams.slip_std must be finite and >= 0, got {self.slip_std!r}")


class DiffDrivePlant:
    """The true motion of a differential-drive robot and its wheel encoders.

    Parameters
    ----------
    params : PlantParams
        True and nominal parameters.
    x_m, y_m, yaw_rad : float
        Initial pose of the wheel-axle midpoint in the corridor frame.
    rng : numpy.random.Generator, optional
        Source of wheel slip; a generator seeded with 0 when omitted, so runs repeat.
    """

    def __init__(self, params: PlantParams, x_m: float = 0.0, y_m: float = 0.0,
                 yaw_rad: float = 0.0, rng: np.random.Generator | None = None) -> None:
        self.params = params
        self._x_m = float(x_m)
        self._y_m = float(y_m)
        self._yaw_rad = float(yaw_rad)
        self._rng = rng if rng is not None else np.random.default_rng(0)
        # Wheel state in the firmware's nominal surface speed and in revolutions turned.
        self._left_speed_mps = 0.0
        self._right_speed_mps = 0.0
        self._left_revs = 0.0
        self._right_revs = 0.0

    @property
    def pose(self) -> tuple[float, float, float]:
        """True pose (x_m, y_m, yaw_rad), yaw wrapped to (-pi, pi]."""
        return self._x_m, self._y_m, self._yaw_rad

    @property
    def ticks(self) -> tuple[int, int]:
        """Cumulative left and right encoder counts, quantised and wrapped to uint32."""
        tpr = self.params.ticks_per_rev
        return (math.floor(self._left_revs * tpr) % TICK_MODULUS,
                math.floor(self._right_revs * tpr) % TICK_MODULUS)

    @property
    def wheel_speeds_mps(self) -> tuple[float, float]:
        """Current left and right motor speeds in the firmware's nominal surface speed."""
        return self._left_speed_mps, self._right_speed_mps

    def step(self, dt_s: float, left_cmd_mps: float, right_cmd_mps: float) -> None:
        """Advance the truth by ``dt_s`` seconds while the motors chase the commanded speeds.

        Parameters
        ----------
        dt_s : float
            Time step, seconds (>= 0).
        left_cmd_mps, right_cmd_mps : float
            Commanded wheel surface speeds as the firmware understands them (nominal radius),
            metres per second; clipped to the speed limit and reached at the acceleration limit.
        """
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s!r}")
        if not (math.isfinite(left_cmd_mps) and math.isfinite(right_cmd_mps)):
            raise ValueError(f"wheel commands must be finite, got {left_cmd_mps!r}, {right_cmd_mps!r}")
        if dt_s == 0:
            return
        p = self.params
        left_old, right_old = self._left_speed_mps, self._right_speed_mps
        self._left_speed_mps = self._chase(left_old, left_cmd_mps, dt_s)
        self._right_speed_mps = self._chase(right_old, right_cmd_mps, dt_s)
        # Speed changes linearly within the step, so the mean speed gives the exact rotation.
        circumference_m = 2.0 * math.pi * p.nominal_wheel_radius_m
        left_drev = 0.5 * (left_old + self._left_speed_mps) * dt_s / circumference_m
        right_drev = 0.5 * (right_old + self._right_speed_mps) * dt_s / circumference_m
        self._left_revs += left_drev
        self._right_revs += right_drev

        left_ground_m = 2.0 * math.pi * p.left_wheel_radius_m * left_drev
        right_ground_m = 2.0 * math.pi * p.right_wheel_radius_m * right_drev
        if p.slip_std > 0:
            slip_left, slip_right = self._rng.normal(0.0, p.slip_std, size=2)
            left_ground_m *= 1.0 + slip_left
            right_ground_m *= 1.0 + slip_right
        travel_m = 0.5 * (left_ground_m + right_ground_m)
        dyaw_rad = (right_ground_m - left_ground_m) / p.wheel_base_m
        heading_rad = self._yaw_rad + 0.5 * dyaw_rad   # midpoint heading: exact for a constant arc to 2nd order
        self._x_m += travel_m * math.cos(heading_rad)
        self._y_m += travel_m * math.sin(heading_rad)
        self._yaw_rad = wrap_angle_exact(self._yaw_rad + dyaw_rad)

    def _chase(self, speed_mps: float, cmd_mps: float, dt_s: float) -> float:
        """One motor's speed after ``dt_s`` moving toward the (clipped) command at the accel limit."""
        p = self.params
        target = min(max(cmd_mps, -p.max_wheel_speed_mps), p.max_wheel_speed_mps)
        max_change = p.max_wheel_accel_mps2 * dt_s
        return speed_mps + min(max(target - speed_mps, -max_change), max_change)

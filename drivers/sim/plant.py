"""Differential-drive truth for the simulator: wheels, motors, slip and quantised encoders.

The plant is what the robot really does. The firmware turns a commanded wheel surface speed (m/s)
into a wheel angular rate with the *nominal* wheel radius it was built with, so a wheel whose true
radius differs travels proportionally further or shorter than commanded: the scale error that the
estimator has to learn. Motor limits (speed, acceleration) apply to that angular rate, expressed in
the firmware's nominal m/s. Encoders count wheel rotation, so slip changes the ground travel but
not the ticks.

Walls (:class:`Walls`, optional): the robot's footprint is a disc around the wheel-axle midpoint
that cannot pass the corridor's side walls or its end walls. A step that would carry it into a
wall ends where the disc touches it, and the wheels *stall* on the share of the step's forward
travel the wall took: they stop turning instead of spinning in place, so the encoders keep
counting exactly what the robot did (a turn on the spot against a wall still ticks). The motors'
forward speed drops to zero while the wall blocks it; driving away or turning works at once.
Each new contact with a wall is counted and kept as a :class:`Contact` until
:meth:`DiffDrivePlant.take_contacts` collects it.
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


WALL_NAMES = ("left", "right", "start", "end")
"""The four walls: left (y = +W/2), right (y = -W/2), start (the end wall at the smaller x) and end."""
CONTACT_RELEASE_M = 0.005
"""A contact ends once the footprint is this far from the wall again: pressing against a wall
with slipping wheels, or backing off a millimetre, is still the same contact."""


@dataclass(frozen=True)
class Walls:
    """Where the robot's footprint cannot go: the corridor's side walls and its two end walls.

    Attributes
    ----------
    half_width_m : float
        The side walls are at y = +-half_width_m.
    x_min_m, x_max_m : float
        The end walls (``-inf`` / ``inf`` for none).
    footprint_radius_m : float
        Radius of the robot's footprint, a disc centred on the wheel-axle midpoint (the robot's
        half width: a disc contains the robot however it is turned, so a turn on the spot never
        pushes it into a wall).
    """

    half_width_m: float
    x_min_m: float
    x_max_m: float
    footprint_radius_m: float

    def __post_init__(self) -> None:
        r = self.footprint_radius_m
        if not (math.isfinite(r) and r > 0):
            raise ValueError(f"Walls.footprint_radius_m must be finite and > 0, got {r!r}")
        if not (math.isfinite(self.half_width_m) and self.half_width_m > r):
            raise ValueError(f"the corridor (half width {self.half_width_m!r} m) is too narrow for a robot "
                             f"footprint of radius {r:g} m")
        if math.isnan(self.x_min_m) or math.isnan(self.x_max_m) or not self.x_max_m - self.x_min_m > 2 * r:
            raise ValueError(f"the end walls at x = {self.x_min_m!r} and {self.x_max_m!r} m leave no room for "
                             f"a robot footprint of radius {r:g} m")

    def centre_limits(self) -> tuple[float, float, float, float]:
        """(x_lo, x_hi, y_lo, y_hi): where the footprint's centre may be, metres."""
        r = self.footprint_radius_m
        return self.x_min_m + r, self.x_max_m - r, -self.half_width_m + r, self.half_width_m - r

    def problem(self, x_m: float, y_m: float) -> str | None:
        """Why a footprint centred at (x_m, y_m) is not inside the corridor, or None when it is."""
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            return f"position ({x_m!r}, {y_m!r}) is not finite"
        x_lo, x_hi, y_lo, y_hi = self.centre_limits()
        r = self.footprint_radius_m
        reach = f"the robot's footprint (a disc of radius {r:g} m) would cross the"
        if y_m > y_hi:
            return f"{reach} left wall at y = {self.half_width_m:g} m: y_m must be <= {y_hi:g}, got {y_m:g}"
        if y_m < y_lo:
            return f"{reach} right wall at y = {-self.half_width_m:g} m: y_m must be >= {y_lo:g}, got {y_m:g}"
        if x_m < x_lo:
            return f"{reach} start wall at x = {self.x_min_m:g} m: x_m must be >= {x_lo:g}, got {x_m:g}"
        if x_m > x_hi:
            return f"{reach} end wall at x = {self.x_max_m:g} m: x_m must be <= {x_hi:g}, got {x_m:g}"
        return None


@dataclass(frozen=True)
class Contact:
    """The footprint touched a wall: which one (:data:`WALL_NAMES`) and where its centre stopped."""

    wall: str
    x_m: float
    y_m: float

    def describe(self) -> str:
        """One line for logs and the simulator's ``collision`` event."""
        return f"{self.wall} wall: robot stopped at x={self.x_m:.3f} y={self.y_m:.3f} m"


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
    walls : Walls, optional
        Walls the footprint cannot pass (None: an unbounded floor).

    Raises
    ------
    ValueError
        The initial pose puts the footprint through a wall (:meth:`Walls.problem`).
    """

    def __init__(self, params: PlantParams, x_m: float = 0.0, y_m: float = 0.0,
                 yaw_rad: float = 0.0, rng: np.random.Generator | None = None,
                 walls: Walls | None = None) -> None:
        if walls is not None and (problem := walls.problem(x_m, y_m)) is not None:
            raise ValueError(f"initial pose: {problem}")
        self.params = params
        self.walls = walls
        self.collisions = 0                         # contacts with a wall so far
        self._touching: set[str] = set()            # walls in contact now
        self._contacts: list[Contact] = []          # new contacts not yet taken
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

    def take_contacts(self) -> list[Contact]:
        """The contacts with a wall that began since the last call (oldest first)."""
        contacts, self._contacts = self._contacts, []
        return contacts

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
        # ground travel per wheel revolution (true radius, this step's slip)
        left_grip_m = 2.0 * math.pi * p.left_wheel_radius_m
        right_grip_m = 2.0 * math.pi * p.right_wheel_radius_m
        if p.slip_std > 0:
            slip_left, slip_right = self._rng.normal(0.0, p.slip_std, size=2)
            left_grip_m *= 1.0 + slip_left
            right_grip_m *= 1.0 + slip_right
        left_ground_m = left_grip_m * left_drev
        right_ground_m = right_grip_m * right_drev
        travel_m = 0.5 * (left_ground_m + right_ground_m)
        dyaw_rad = (right_ground_m - left_ground_m) / p.wheel_base_m
        heading_rad = self._yaw_rad + 0.5 * dyaw_rad   # midpoint heading: exact for a constant arc to 2nd order
        dx_m, dy_m = travel_m * math.cos(heading_rad), travel_m * math.sin(heading_rad)
        hits = self._blocking(dx_m, dy_m) if self.walls is not None else []
        if hits:
            # The wall takes the rest of the forward travel: both wheels stall on it (they stop
            # turning, so the encoders do not count it); the turn is not hindered.
            free = min(share for share, _ in hits)
            lost_m = (1.0 - free) * travel_m
            left_drev -= lost_m / left_grip_m if left_grip_m != 0 else 0.0
            right_drev -= lost_m / right_grip_m if right_grip_m != 0 else 0.0
            dx_m, dy_m = free * dx_m, free * dy_m
            forward_mps = 0.5 * (self._left_speed_mps + self._right_speed_mps)
            self._left_speed_mps -= forward_mps
            self._right_speed_mps -= forward_mps
        self._left_revs += left_drev
        self._right_revs += right_drev
        self._x_m += dx_m
        self._y_m += dy_m
        self._yaw_rad = wrap_angle_exact(self._yaw_rad + dyaw_rad)
        if self.walls is not None:
            self._track_contacts(hits)

    def _blocking(self, dx_m: float, dy_m: float) -> list[tuple[float, str]]:
        """(share of the move (dx_m, dy_m) before the footprint meets the wall, wall) for each wall
        the move would cross."""
        assert self.walls is not None
        x_lo, x_hi, y_lo, y_hi = self.walls.centre_limits()
        x, y = self._x_m, self._y_m
        hits = []
        for moving, position, limit, wall in ((dy_m, y, y_hi, "left"), (-dy_m, -y, -y_lo, "right"),
                                              (-dx_m, -x, -x_lo, "start"), (dx_m, x, x_hi, "end")):
            if moving > 0 and position + moving > limit:
                hits.append((max(0.0, (limit - position) / moving), wall))
        return hits

    def _track_contacts(self, hits: list[tuple[float, str]]) -> None:
        """Count a contact with each wall that stopped this step (``hits`` of :meth:`_blocking`)
        and was not touched already; end the contacts the footprint has moved
        :data:`CONTACT_RELEASE_M` away from."""
        assert self.walls is not None
        x_lo, x_hi, y_lo, y_hi = self.walls.centre_limits()
        # the footprint rests on the wall that stopped it first (exactly, whatever the rounding)
        first = min((share for share, _ in hits), default=1.0)
        stopped = [wall for share, wall in hits if share <= first]
        for wall in stopped:
            if wall == "left":
                self._y_m = y_hi
            elif wall == "right":
                self._y_m = y_lo
            elif wall == "start":
                self._x_m = x_lo
            else:
                self._x_m = x_hi
        gaps = {"left": y_hi - self._y_m, "right": self._y_m - y_lo, "start": self._x_m - x_lo,
                "end": x_hi - self._x_m}
        self._touching = {wall for wall in self._touching if gaps[wall] < CONTACT_RELEASE_M}
        for wall in stopped:
            if wall not in self._touching:
                self._touching.add(wall)
                self.collisions += 1
                self._contacts.append(Contact(wall, self._x_m, self._y_m))

    def _chase(self, speed_mps: float, cmd_mps: float, dt_s: float) -> float:
        """One motor's speed after ``dt_s`` moving toward the (clipped) command at the accel limit."""
        p = self.params
        target = min(max(cmd_mps, -p.max_wheel_speed_mps), p.max_wheel_speed_mps)
        max_change = p.max_wheel_accel_mps2 * dt_s
        return speed_mps + min(max(target - speed_mps, -max_change), max_change)

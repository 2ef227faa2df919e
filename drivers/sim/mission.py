"""Mission controllers of the simulated runs: wheel commands from the true pose.

Two controllers, each closed around the plant's true pose (like a perfect navigator, so that the
estimator under test never steers its own trajectory):

- :class:`WeavingMission` (``robotd.simlog``, the demo, the replay benchmark): weaves between lanes
  along the corridor and turns around on the spot at the end of each leg, so it runs for any
  duration;
- :func:`lane_following_command` (the fusion trial, :mod:`robotd.drivers.sim.fusion_trial`): a lane
  every few seconds and one turn-around at a given time.
"""

from __future__ import annotations

import math

import numpy as np

from robotd.angles import wrap_angle, wrap_angle_exact

CRUISE_MPS = 0.4
"""Forward speed of both controllers."""

# --- the weaving mission ------------------------------------------------------------------------

LOOKAHEAD_M = 1.0
"""Pure-pursuit look-ahead along the corridor when steering to a lane."""
HEADING_GAIN_PER_S = 2.5
MAX_TURN_RATE_RAD_S = 0.8
TURNED_TOLERANCE_RAD = 0.01
LEG_LANES = ((0.0, 4.0), (0.4, 7.0), (-0.35, 8.0), (0.0, 7.0))
"""One leg of the mission: (lane y_m as seen facing the direction of travel, duration_s) in turn;
after the last the robot turns around on the spot and drives the next leg the other way."""


class WeavingMission:
    """Weave between lanes along the corridor and turn around at the end of each leg.

    Parameters
    ----------
    wheel_base_m : float
        Nominal wheel base used to turn a turn rate into wheel speeds (the controller only knows
        the nominal value, like real firmware).
    """

    def __init__(self, wheel_base_m: float) -> None:
        self.wheel_base_m = wheel_base_m
        self.direction = 1.0          # +1 drives towards +x, -1 back towards -x
        self.lane_index = 0
        self.lane_started_s = 0.0
        self.turning = False

    def command(self, t_s: float, x_m: float, y_m: float, yaw_rad: float) -> tuple[float, float]:
        """(left_mps, right_mps) for the true pose at time ``t_s``."""
        if self.turning:
            target = 0.0 if self.direction > 0 else math.pi
            error = wrap_angle_exact(target - yaw_rad)
            if abs(error) < TURNED_TOLERANCE_RAD:
                self.turning = False
                self.lane_index, self.lane_started_s = 0, t_s
            else:
                rate = float(np.clip(HEADING_GAIN_PER_S * error, -MAX_TURN_RATE_RAD_S, MAX_TURN_RATE_RAD_S))
                return self._wheels(0.0, rate)
        lane_y_m, duration_s = LEG_LANES[self.lane_index]
        if t_s - self.lane_started_s >= duration_s:
            self.lane_index += 1
            self.lane_started_s = t_s
            if self.lane_index == len(LEG_LANES):
                self.direction = -self.direction
                self.turning = True
                return self._wheels(0.0, 0.0)
            lane_y_m, duration_s = LEG_LANES[self.lane_index]
        # lanes are given as seen facing the direction of travel, so "left" stays left
        target_y = self.direction * lane_y_m
        heading = math.atan2(target_y - y_m, self.direction * LOOKAHEAD_M)
        error = wrap_angle_exact(heading - yaw_rad)
        rate = float(np.clip(HEADING_GAIN_PER_S * error, -MAX_TURN_RATE_RAD_S, MAX_TURN_RATE_RAD_S))
        return self._wheels(CRUISE_MPS * max(0.0, math.cos(error)), rate)

    def _wheels(self, speed_mps: float, rate_rad_s: float) -> tuple[float, float]:
        half = 0.5 * rate_rad_s * self.wheel_base_m
        return speed_mps - half, speed_mps + half


# --- lane following with one turn-around --------------------------------------------------------

LANES_M = (0.0, 0.45, -0.45, 0.2, -0.3)
"""Lateral targets of :func:`lane_following_command`, one every :data:`LANE_PERIOD_S`."""
LANE_PERIOD_S = 4.0
SPIN_RAD_PER_S = 0.8


def lane_following_command(pose: tuple[float, float, float], t_s: float, turn_at_s: float, turned: bool,
                           wheel_base_m: float) -> tuple[float, float, bool]:
    """Lane-following and turn-around controller on the true pose: (left_mps, right_mps, spinning).

    Parameters
    ----------
    pose : (x_m, y_m, yaw_rad)
        The true pose.
    t_s : float
        Time, seconds.
    turn_at_s : float
        From this time on, until ``turned``, the robot spins on the spot.
    turned : bool
        The turn-around is done (the caller decides when the heading is reversed): follow the lanes
        back towards -x.
    wheel_base_m : float
        Nominal wheel base (turn rate to wheel speeds).
    """
    _, y, yaw = pose
    direction = 1.0 if not turned else -1.0
    heading = 0.0 if not turned else math.pi
    if t_s >= turn_at_s and not turned:
        return -SPIN_RAD_PER_S * wheel_base_m / 2, SPIN_RAD_PER_S * wheel_base_m / 2, True
    lane = LANES_M[int(t_s // LANE_PERIOD_S) % len(LANES_M)]
    # steer toward the lane: heading offset proportional to the lateral error, limited
    offset = max(-0.35, min(0.35, -1.2 * (y - lane) * direction))
    omega = 2.5 * wrap_angle(heading + offset - yaw)
    half = omega * wheel_base_m / 2
    return CRUISE_MPS - half, CRUISE_MPS + half, False

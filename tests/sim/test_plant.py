"""The differential-drive truth: kinematics, scale errors, limits, quantised wrapping encoders."""

import math

import numpy as np
import pytest

from robotd.drivers.samples import TICK_MODULUS, tick_delta
from robotd.drivers.sim.plant import DiffDrivePlant, PlantParams

DT_S = 0.005


def drive(plant: DiffDrivePlant, seconds: float, left_mps: float, right_mps: float) -> None:
    for _ in range(round(seconds / DT_S)):
        plant.step(DT_S, left_mps, right_mps)


def test_straight_line_reaches_the_commanded_speed_at_the_accel_limit():
    plant = DiffDrivePlant(PlantParams(max_wheel_accel_mps2=2.0))
    drive(plant, 0.25, 0.5, 0.5)       # exactly the ramp time 0.5 / 2.0
    assert plant.wheel_speeds_mps == pytest.approx((0.5, 0.5))
    x_m, y_m, yaw_rad = plant.pose
    assert x_m == pytest.approx(0.5 * 2.0 * 0.25**2)   # a t^2 / 2 during the ramp
    assert (y_m, yaw_rad) == (0.0, 0.0)
    drive(plant, 1.0, 0.5, 0.5)
    assert plant.pose[0] == pytest.approx(0.0625 + 0.5)


def test_speed_is_clipped_to_the_motor_limit():
    plant = DiffDrivePlant(PlantParams(max_wheel_speed_mps=0.4, max_wheel_accel_mps2=100.0))
    drive(plant, 0.5, 3.0, -3.0)
    assert plant.wheel_speeds_mps == pytest.approx((0.4, -0.4))


def test_spin_in_place_turns_at_the_rate_set_by_the_true_wheel_base():
    plant = DiffDrivePlant(PlantParams(wheel_base_m=0.25, max_wheel_accel_mps2=1e6))
    drive(plant, 1.0, -0.1, 0.1)
    x_m, y_m, yaw_rad = plant.pose
    # the first step ramps from rest, so it covers half a step at speed
    assert yaw_rad == pytest.approx(0.2 * (1.0 - DT_S / 2) / 0.25)
    assert abs(x_m) < 1e-12 and abs(y_m) < 1e-12


def test_circle_closes_on_itself():
    params = PlantParams(wheel_base_m=0.3, max_wheel_accel_mps2=1e6)
    plant = DiffDrivePlant(params)
    v_left, v_right = 0.2, 0.4
    period_s = 2 * math.pi * params.wheel_base_m / (v_right - v_left)
    drive(plant, period_s, v_left, v_right)
    x_m, y_m, yaw_rad = plant.pose
    assert math.hypot(x_m, y_m) < 2e-3
    assert abs(math.remainder(yaw_rad, 2 * math.pi)) < 1e-2


def test_true_radius_scales_ground_travel_but_encoders_count_commanded_rotation():
    params = PlantParams(nominal_wheel_radius_m=0.05, left_wheel_radius_m=0.051,
                         right_wheel_radius_m=0.051, max_wheel_accel_mps2=1e6)
    plant = DiffDrivePlant(params)
    drive(plant, 2.0, 0.5, 0.5)
    commanded_m = 0.5 * (2.0 - DT_S / 2)    # the first step ramps from rest
    assert plant.pose[0] == pytest.approx(commanded_m * 0.051 / 0.05)
    revs = commanded_m / (2 * math.pi * 0.05)
    assert plant.ticks == (math.floor(revs * 2048), math.floor(revs * 2048))


def test_unequal_radii_make_a_straight_command_curve_left():
    params = PlantParams(left_wheel_radius_m=0.0495, right_wheel_radius_m=0.0505)
    plant = DiffDrivePlant(params)
    drive(plant, 3.0, 0.5, 0.5)
    assert plant.pose[2] > 0.0 and plant.pose[1] > 0.0


def test_ticks_are_quantised_and_wrap_backwards_through_zero():
    plant = DiffDrivePlant(PlantParams(max_wheel_accel_mps2=1e6))
    plant.step(0.001, -0.1, 0.1)
    left, right = plant.ticks
    revs = 0.1 * 0.001 / (2 * math.pi * 0.05)
    assert right == math.floor(revs * 2048)
    assert left == TICK_MODULUS + math.floor(-revs * 2048)
    assert tick_delta(left, 0) == math.floor(-revs * 2048)


def test_slip_moves_the_robot_but_not_the_encoders_and_is_repeatable_by_seed():
    def run(seed):
        p = DiffDrivePlant(PlantParams(slip_std=0.05), rng=np.random.default_rng(seed))
        drive(p, 1.0, 0.3, 0.3)
        return p

    no_slip = DiffDrivePlant(PlantParams())
    drive(no_slip, 1.0, 0.3, 0.3)
    a, b, c = run(1), run(1), run(2)
    assert a.pose == b.pose
    assert a.pose != c.pose
    assert a.pose != no_slip.pose
    assert a.ticks == no_slip.ticks


@pytest.mark.parametrize("bad", [{"wheel_base_m": 0.0}, {"ticks_per_rev": -1},
                                 {"slip_std": float("nan")}])
def test_bad_params_name_the_field(bad):
    name = next(iter(bad))
    with pytest.raises(ValueError, match=name):
        PlantParams(**bad)


def test_non_finite_commands_are_refused():
    plant = DiffDrivePlant(PlantParams())
    with pytest.raises(ValueError, match="finite"):
        plant.step(DT_S, float("nan"), 0.0)
    assert plant.pose == (0.0, 0.0, 0.0)

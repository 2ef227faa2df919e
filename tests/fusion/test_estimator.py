"""Estimator behaviour end to end: unknown start, facing back down the corridor, priors, counters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robotd.fusion.estimator import Estimator, FusionConfig

M_PER_TICK = 2 * math.pi * 0.05 / 2048
R_VISION = np.diag([math.radians(0.3) ** 2, 0.015**2])


def drive_straight(estimator: Estimator, t0: float, ticks0: int, n: int, ticks_per_sample: int,
                   vision=None, every: int = 50) -> tuple[float, int]:
    """n samples at 1 kHz with equal wheel increments; vision(t) -> (yaw, lateral) every `every`."""
    t, ticks = t0, ticks0
    for i in range(1, n + 1):
        t = t0 + 0.001 * i
        ticks = ticks0 + ticks_per_sample * i
        estimator.add_encoder(t, ticks, ticks)
        if vision is not None and i % every == 0:
            yaw, lateral = vision(t)
            estimator.add_vision(t - 0.0005, yaw, lateral, R_VISION)
    return t, ticks


def test_before_any_encoder_sample_the_estimate_is_the_initial_pose():
    estimator = Estimator(FusionConfig(x_m=1.0, y_m=-0.2, yaw_rad=0.1))
    estimate = estimator.estimate
    assert math.isnan(estimate.t_s)
    np.testing.assert_array_equal(estimate.state, [1.0, -0.2, 0.1, 1.0, 1.0, 1.0])
    np.testing.assert_array_equal(estimate.odom_pose, [1.0, -0.2, 0.1])
    yaw, lateral, cov = estimator.prior_at(0.0)
    assert (yaw, lateral) == (0.1, -0.2) and cov.shape == (2, 2)


def test_initial_yaw_is_wrapped():
    estimator = Estimator(FusionConfig(yaw_rad=math.radians(370.0)))
    assert estimator.estimate.state[2] == pytest.approx(math.radians(10.0))
    assert estimator.estimate.odom_pose[2] == pytest.approx(math.radians(10.0))


def test_unknown_start_is_found_by_the_first_images():
    rng = np.random.default_rng(0)
    # the robot is really 0.6 m left of where the config says, turned by 10 deg
    true_y, true_yaw = 0.6, math.radians(10.0)
    estimator = Estimator(FusionConfig(y_m=0.0, y_std_m=1.0, yaw_rad=0.0, yaw_std_rad=math.radians(30)))
    estimator.add_encoder(0.0, 0, 0)
    for k in range(1, 21):
        estimator.add_encoder(0.01 * k, 0, 0)         # standing still
        decision = estimator.add_vision(0.01 * k - 0.005, true_yaw + rng.normal(0, 0.005),
                                        true_y + rng.normal(0, 0.015), R_VISION)
        assert decision.accepted
    state, cov = estimator.estimate.state, estimator.estimate.cov
    assert state[1] == pytest.approx(true_y, abs=0.01)
    assert state[2] == pytest.approx(true_yaw, abs=math.radians(0.3))
    assert math.sqrt(cov[1, 1]) < 0.01


def test_a_confident_wrong_start_rejects_the_images():
    """The other side of the coin: a too small initial std makes good images look like outliers."""
    estimator = Estimator(FusionConfig(y_m=0.0, y_std_m=0.01))
    estimator.add_encoder(0.0, 0, 0)
    estimator.add_encoder(0.01, 0, 0)
    assert estimator.add_vision(0.005, 0.0, 0.6, R_VISION).reason == "outlier"


def test_robot_facing_back_down_the_corridor():
    """Driving along -x at y = +0.3: vision reports yaw ~0 and lateral -0.3 (as if facing +x)."""
    config = FusionConfig(x_m=10.0, y_m=0.25, yaw_rad=math.pi - 0.02, y_std_m=0.1,
                          yaw_std_rad=math.radians(3))
    estimator = Estimator(config)
    yaw, lateral, _ = estimator.prior_at(0.0)
    assert yaw == pytest.approx(-0.02) and lateral == pytest.approx(-0.25)
    true_y, true_yaw = 0.3, math.pi               # the truth: exactly facing -x at y = 0.3
    t, ticks = drive_straight(estimator, 0.0, 0, 1, 10)
    drive_straight(estimator, t, ticks, 2000, 10, vision=lambda t: (0.0, -true_y))
    state = estimator.estimate.state
    assert estimator.counters["vision_accepted"] == 40
    assert state[1] == pytest.approx(true_y, abs=0.01)
    assert abs(math.remainder(state[2] - true_yaw, 2 * math.pi)) < math.radians(0.3)
    assert state[0] < 10.0 - 2000 * 10 * M_PER_TICK * 0.9      # moved towards -x


def test_yaw_estimate_crosses_plus_minus_pi_smoothly():
    """Measurements either side of 180 deg pull the estimate to 180 deg, not through 0."""
    estimator = Estimator(FusionConfig(yaw_rad=math.pi - 0.01, yaw_std_rad=0.05))
    estimator.add_encoder(0.0, 0, 0)
    for k in range(1, 41):
        estimator.add_encoder(0.01 * k, 0, 0)
        # vision yaw mod 180 alternates +-0.005 around 0, i.e. robot at pi -+ 0.005
        estimator.add_vision(0.01 * k - 0.005, 0.005 if k % 2 else -0.005, 0.0, R_VISION)
    yaw = estimator.estimate.state[2]
    assert abs(abs(yaw) - math.pi) < 0.003
    assert estimator.counters["vision_accepted"] == 40


def test_prior_at_a_past_time_is_the_state_then():
    estimator = Estimator(FusionConfig())
    drive_straight(estimator, 0.0, 0, 500, 10)
    early, late = estimator.prior_at(0.1), estimator.prior_at(0.5)
    assert early[2][1, 1] < late[2][1, 1]      # uncertainty grows with the distance driven
    assert estimator.prior_at(5.0)[2][1, 1] == late[2][1, 1]


def test_estimates_are_snapshots_not_views():
    estimator = Estimator(FusionConfig())
    drive_straight(estimator, 0.0, 0, 10, 10)
    first = estimator.estimate
    x = first.state[0]
    drive_straight(estimator, 0.01, 100, 10, 10)
    assert first.state[0] == x and estimator.estimate.state[0] > x


def test_parameters_are_learned_from_heading_corrections():
    """The right wheel is really 2 % larger: a straight-looking run curves, vision says straight."""
    estimator = Estimator(FusionConfig(wheel_scale_std=0.03, wheel_base_scale_std=0.001))
    t, left, right = 0.0, 0, 0
    estimator.add_encoder(t, left, right)
    true_yaw = 0.0
    for i in range(1, 20001):
        t = 0.001 * i
        # the robot drives straight, so the right wheel (2 % larger) turns 2 % fewer ticks
        left += 10
        right += 10 / 1.02
        estimator.add_encoder(t, left, round(right))
        if i % 50 == 0:
            estimator.add_vision(t - 0.0005, true_yaw, 0.0, R_VISION)
    k_r, k_l = estimator.estimate.state[3:5]
    assert k_r / k_l == pytest.approx(1.02, abs=0.002)


def test_vision_scales_weigh_the_update_but_the_test_sees_the_frame():
    """vision_covariance_scale acts on test and update, vision_update_scale on the update alone."""
    def one_update(**scales):
        estimator = Estimator(FusionConfig(y_std_m=0.05, **scales))
        estimator.add_encoder(0.0, 0, 0)
        estimator.add_encoder(0.01, 0, 0)
        decision = estimator.add_vision(0.005, 0.0, 0.08, R_VISION)
        return decision, estimator.estimate.cov[1, 1]

    plain, plain_var = one_update()
    tested_alike, update_only_var = one_update(vision_update_scale=16.0)
    scaled, scaled_var = one_update(vision_covariance_scale=16.0)
    # the test: the same probability with the update-only scale, a different one with R scaled
    assert tested_alike.probability == plain.probability
    assert scaled.probability != plain.probability
    # the update: both scales weigh the frame as R x 16 does (1 / P = 1 / P0 + 1 / R for the lateral)
    expected = 1.0 / (1.0 / 0.05**2 + 1.0 / (16.0 * 0.015**2))
    assert update_only_var == pytest.approx(expected, rel=1e-9)
    assert scaled_var == pytest.approx(expected, rel=1e-9)
    assert plain_var == pytest.approx(1.0 / (1.0 / 0.05**2 + 1.0 / 0.015**2), rel=1e-9)


@pytest.mark.parametrize("name", ["vision_covariance_scale", "vision_update_scale"])
def test_vision_scales_below_one_are_refused(name):
    with pytest.raises(ValueError, match=name):
        FusionConfig(**{name: 0.5})

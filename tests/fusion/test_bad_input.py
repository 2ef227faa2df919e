"""Bad encoder and vision input is rejected with a reason and never reaches the state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robotd.fusion.estimator import Estimator, FusionConfig

R_VISION = np.diag([math.radians(0.5) ** 2, 0.02**2])


def assert_healthy(estimator: Estimator) -> None:
    state, cov = estimator.estimate.state, estimator.estimate.cov
    assert np.all(np.isfinite(state)) and np.all(np.isfinite(cov))
    np.testing.assert_array_equal(cov, cov.T)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def driven(n: int = 200, dt_s: float = 0.001) -> tuple[Estimator, int]:
    """An estimator after n samples driving forward at 10 ticks per sample per wheel."""
    estimator = Estimator(FusionConfig())
    for i in range(1, n + 1):
        assert estimator.add_encoder(i * dt_s, 10 * i, 10 * i) is not None
    return estimator, n


@pytest.mark.parametrize("t_s, left, right, reason", [
    (float("nan"), 2010, 2010, "non_finite"),
    (float("inf"), 2010, 2010, "non_finite"),
    (0.201, float("nan"), 2010, "non_finite"),
    (0.201, 2010, float("-inf"), "non_finite"),
    (0.201, 2010.5, 2010, "non_integer_ticks"),
    (0.201, "10", 2010, "non_numeric"),
    (10**400, 2010, 2010, "non_finite"),
    (0.201, 10**400, 2010, "ticks_out_of_range"),
    (0.201, -1, 2010, "ticks_out_of_range"),
    (0.201, 2010, 2**32, "ticks_out_of_range"),
    (np.float64(0.201), np.int64(2010 + 5000), 2010, "tick_jump"),
    (None, 2010, 2010, "non_numeric"),
    (0.150, 2010, 2010, "time_backwards"),
    (0.200, 2010, 2010, "time_repeated"),
    (5.0, 2010, 2010, "time_jump"),
    (0.201, 2010 + 5000, 2010, "tick_jump"),
    (0.201, 2010, (2010 - 5000) % 2**32, "tick_jump"),
])
def test_bad_encoder_sample_is_rejected_with_its_reason(t_s, left, right, reason):
    estimator, _ = driven()
    before = estimator.estimate
    assert estimator.add_encoder(t_s, left, right) is None
    assert estimator.counters[f"encoder_rejected_{reason}"] == 1
    after = estimator.estimate
    np.testing.assert_array_equal(after.state, before.state)
    np.testing.assert_array_equal(after.cov, before.cov)
    # the next good sample continues from the last good one
    assert estimator.add_encoder(0.201, 2010, 2010) is not None
    assert estimator.estimate.state[0] == pytest.approx(before.state[0] + 10 * 2 * math.pi * 0.05 / 2048)
    assert_healthy(estimator)


def test_tick_counter_wrap_is_ordinary_motion():
    estimator = Estimator(FusionConfig())
    start = 2**32 - 25
    for i in range(6):
        assert estimator.add_encoder(0.001 * i, (start + 10 * i) % 2**32, (start + 10 * i) % 2**32)
    metres_per_tick = 2 * math.pi * 0.05 / 2048
    assert estimator.estimate.state[0] == pytest.approx(50 * metres_per_tick)
    assert estimator.estimate.odom_pose[0] == pytest.approx(50 * metres_per_tick)
    assert estimator.counters == {"encoder_accepted": 6}


def test_tick_jump_limit_follows_max_wheel_speed_and_interval():
    config = FusionConfig(max_wheel_speed_mps=1.0)
    metres_per_tick = 2 * math.pi * config.wheel_radius_m / config.ticks_per_rev
    ok_ticks = int(1.0 * 0.01 / metres_per_tick)           # exactly top speed for 10 ms
    estimator = Estimator(config)
    estimator.add_encoder(0.0, 0, 0)
    assert estimator.add_encoder(0.01, ok_ticks, ok_ticks) is not None
    assert estimator.add_encoder(0.02, 3 * ok_ticks + ok_ticks, ok_ticks) is None
    assert estimator.counters["encoder_rejected_tick_jump"] == 1


def test_mcu_counter_reset_reanchors_after_two_agreeing_samples():
    estimator, n = driven()
    x_before = estimator.estimate.state[0]
    # the MCU restarts: counters restart at zero
    assert estimator.add_encoder(0.201, 0, 0) is None
    assert estimator.add_encoder(0.202, 10, 10) is not None
    assert estimator.counters["encoder_reanchored"] == 1
    metres_per_tick = 2 * math.pi * 0.05 / 2048
    assert estimator.estimate.state[0] == pytest.approx(x_before + 10 * metres_per_tick)
    assert estimator.add_encoder(0.203, 20, 20) is not None
    assert_healthy(estimator)


def test_clock_step_forward_reanchors_and_old_vision_is_refused():
    estimator, n = driven()
    assert estimator.add_encoder(100.0, 2010, 2010) is None
    assert estimator.counters["encoder_rejected_time_jump"] == 1
    assert estimator.add_encoder(100.001, 2020, 2020) is not None
    assert estimator.counters["encoder_reanchored"] == 1
    assert estimator.add_vision(0.15, 0.0, 0.0, R_VISION).reason == "older_than_history"
    assert_healthy(estimator)


def test_repeated_glitches_never_reanchor_on_disagreeing_samples():
    estimator, n = driven()
    for k in range(5):
        assert estimator.add_encoder(0.2 - 0.01 * k, 0, 0) is None     # backwards each time
    assert "encoder_reanchored" not in estimator.counters
    assert estimator.add_encoder(0.201, 2010, 2010) is not None


def test_standing_still_gains_no_uncertainty():
    estimator = Estimator(FusionConfig())
    estimator.add_encoder(0.0, 100, 100)
    first = estimator.estimate.cov
    for i in range(1, 1000):
        estimator.add_encoder(0.001 * i, 100, 100)
    np.testing.assert_array_equal(estimator.estimate.cov, first)


@pytest.mark.parametrize("t, yaw, lateral, cov, reason", [
    (float("nan"), 0.0, 0.0, R_VISION, "non_finite"),
    (0.15, float("nan"), 0.0, R_VISION, "non_finite"),
    (0.15, 0.0, float("inf"), R_VISION, "non_finite"),
    (0.15, 0.0, 0.0, np.array([[np.nan, 0.0], [0.0, 1e-4]]), "bad_covariance"),
    (0.15, 0.0, 0.0, np.diag([1e-4, -1e-4]), "bad_covariance"),
    (0.15, 0.0, 0.0, np.array([[1e-4, 5e-5], [0.0, 1e-4]]), "bad_covariance"),
    (0.15, 0.0, 0.0, np.zeros((2, 2)), "bad_covariance"),
    (0.15, 0.0, 0.0, np.eye(3), "bad_covariance"),
    (0.15, 0.0, 0.0, "cov", "non_numeric"),
    (0.15, "0.1", 0.0, R_VISION, "non_numeric"),
    (10**400, 0.0, 0.0, R_VISION, "non_finite"),        # integers beyond any float
    (0.15, 10**400, 0.0, R_VISION, "non_finite"),
    (0.15, 0.0, -(10**400), R_VISION, "non_finite"),
    (0.15, 0.0, 0.0, [[10**400, 0], [0, 1]], "bad_covariance"),
])
def test_bad_vision_measurement_is_rejected_with_its_reason(t, yaw, lateral, cov, reason):
    estimator, _ = driven()
    before = estimator.estimate
    decision = estimator.add_vision(t, yaw, lateral, cov)
    assert not decision.accepted and decision.reason == reason
    assert estimator.counters[f"vision_rejected_{reason}"] == 1
    np.testing.assert_array_equal(estimator.estimate.state, before.state)
    np.testing.assert_array_equal(estimator.estimate.cov, before.cov)


@pytest.mark.parametrize("scale", [1e-150, 1e150])
def test_extreme_but_valid_covariances_keep_the_state_healthy(scale):
    estimator, _ = driven()
    decision = estimator.add_vision(0.15, 0.0, 0.0, R_VISION * scale)
    assert decision.reason in ("accepted", "outlier") and 0.0 <= decision.probability <= 1.0
    assert_healthy(estimator)


def test_vision_captured_in_the_future_is_refused():
    estimator, _ = driven()
    assert estimator.add_vision(0.2 + 0.6, 0.0, 0.0, R_VISION).reason == "in_the_future"
    assert estimator.add_vision(0.2 + 0.01, 0.0, 0.0, R_VISION).accepted


def test_vision_before_any_encoder_sample_is_refused():
    estimator = Estimator(FusionConfig())
    assert estimator.add_vision(0.0, 0.0, 0.0, R_VISION).reason == "no_encoder_yet"


def test_burst_of_outliers_is_rejected_and_state_stays_healthy():
    estimator, n = driven(500)
    rng = np.random.default_rng(3)
    y_before = estimator.estimate.state[1]
    for k in range(50):
        estimator.add_encoder(0.5 + 0.001 * (k + 1), 10 * (n + k + 1), 10 * (n + k + 1))
        estimator.add_vision(0.5 + 0.001 * k, rng.uniform(-1.5, 1.5), rng.uniform(-1.0, 1.0), R_VISION)
    assert estimator.counters.get("vision_rejected_outlier", 0) >= 45
    assert abs(estimator.estimate.state[1] - y_before) < 0.1
    assert_healthy(estimator)


def test_config_rejects_bad_values_by_name():
    with pytest.raises(ValueError, match="FusionConfig.wheel_base_m must be > 0"):
        FusionConfig(wheel_base_m=-0.3)
    with pytest.raises(ValueError, match="FusionConfig.x_m must be a finite number"):
        FusionConfig(x_m=float("nan"))
    with pytest.raises(ValueError, match="FusionConfig.vision_valid_probability"):
        FusionConfig(vision_valid_probability=1.0)

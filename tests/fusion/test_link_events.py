"""What the MCU link tells the estimator: a reset (new tick baseline) or a gap without one (travel kept)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robotd.fusion.estimator import GAP_POSITION_STD_PER_M, Estimator, FusionConfig

M_PER_TICK = 2 * math.pi * 0.05 / 2048
TICKS_PER_SAMPLE = 3            # 1 kHz: 0.092 m/s on both wheels
STEP_M = TICKS_PER_SAMPLE * M_PER_TICK


def drive(estimator: Estimator, t0_s: float, left0: int, right0: int, n: int, d_left: int = TICKS_PER_SAMPLE,
          d_right: int = TICKS_PER_SAMPLE) -> tuple[float, int, int]:
    """n samples at 1 kHz after (t0_s, left0, right0), with these increments; returns the last sample."""
    t, left, right = t0_s, left0, right0
    for i in range(1, n + 1):
        t, left, right = t0_s + 0.001 * i, left0 + d_left * i, right0 + d_right * i
        assert estimator.add_encoder(t, left, right) is not None
    return t, left, right


def test_reset_mid_run_reanchors_without_a_pose_jump_or_a_rejection():
    estimator = Estimator(FusionConfig())
    t, left, right = drive(estimator, 0.0, 5_000_000, 7_000_000, 500)
    before = estimator.estimate
    estimator.reanchor_encoders()
    # the MCU rebooted: its counters restart from zero, and time goes on
    after = estimator.add_encoder(t + 0.001, 0, 0)
    assert after is not None
    np.testing.assert_array_equal(after.state, before.state)       # no increment across the reset
    np.testing.assert_array_equal(after.cov, before.cov)
    np.testing.assert_array_equal(after.odom_pose, before.odom_pose)
    drive(estimator, t + 0.001, 0, 0, 500)
    counters = estimator.counters
    assert counters["encoder_reanchored"] == 1
    assert not any(key.startswith("encoder_rejected") for key in counters)
    assert counters["encoder_accepted"] == 500 + 1 + 500
    # motion continues from the new baseline: 499 steps before (the first sample anchors), none
    # across the reset, 500 after
    assert estimator.estimate.state[0] == pytest.approx(999 * STEP_M, rel=1e-9)


def test_without_the_call_a_reset_costs_a_rejected_sample():
    # the fallback that reanchor_encoders spares: two agreeing rejected samples re-anchor
    estimator = Estimator(FusionConfig())
    t, _, _ = drive(estimator, 0.0, 5_000_000, 7_000_000, 500)
    assert estimator.add_encoder(t + 0.001, 0, 0) is None
    assert estimator.add_encoder(t + 0.002, 3, 3) is not None
    assert estimator.counters["encoder_rejected_tick_jump"] == 1
    assert estimator.counters["encoder_reanchored"] == 1


def test_long_gap_without_reset_keeps_the_travel():
    config = FusionConfig()
    gap_s = 2.0
    assert gap_s > config.max_encoder_gap_s
    # the counters keep running during the gap: the truth is the uninterrupted run
    continuous = Estimator(config)
    drive(continuous, 0.0, 100, 200, 1000 + 2000 + 500)

    estimator = Estimator(config)
    t, left, right = drive(estimator, 0.0, 100, 200, 1000)
    before = estimator.estimate
    estimator.resume_after_gap()
    gap_steps = round(gap_s / 0.001)
    back = estimator.add_encoder(t + gap_s, left + TICKS_PER_SAMPLE * gap_steps, right + TICKS_PER_SAMPLE * gap_steps)
    assert back is not None
    assert estimator.counters["encoder_gap_bridged"] == 1
    assert not any(key.startswith("encoder_rejected") for key in estimator.counters)
    # the whole gap's travel is in x, and x, y got the extra uncertainty of the unknown path
    travel_m = gap_steps * STEP_M
    assert back.state[0] - before.state[0] == pytest.approx(travel_m, rel=1e-9)
    assert back.odom_pose[0] - before.odom_pose[0] == pytest.approx(travel_m, rel=1e-9)
    extra_var = (GAP_POSITION_STD_PER_M * travel_m) ** 2
    assert back.cov[0, 0] - before.cov[0, 0] >= extra_var
    assert back.cov[1, 1] - before.cov[1, 1] >= extra_var
    drive(estimator, t + gap_s, left + TICKS_PER_SAMPLE * gap_steps, right + TICKS_PER_SAMPLE * gap_steps, 500)
    np.testing.assert_allclose(estimator.estimate.state[:3], continuous.estimate.state[:3], atol=1e-9)


def test_long_gap_without_the_call_loses_the_travel():
    estimator = Estimator(FusionConfig())
    t, left, right = drive(estimator, 0.0, 100, 200, 1000)
    x_before = estimator.estimate.state[0]
    assert estimator.add_encoder(t + 2.0, left + 6000, right + 6000) is None       # time_jump
    assert estimator.add_encoder(t + 2.001, left + 6003, right + 6003) is not None  # re-anchored
    assert estimator.counters["encoder_rejected_time_jump"] == 1
    assert estimator.estimate.state[0] - x_before < 10 * STEP_M


def test_gap_with_more_travel_than_the_wheels_can_do_reanchors():
    # the link saw no reset, but the ticks jumped by more than max_wheel_speed_mps allows over the gap
    estimator = Estimator(FusionConfig(max_wheel_speed_mps=1.0))
    t, left, right = drive(estimator, 0.0, 100, 200, 1000)
    before = estimator.estimate
    estimator.resume_after_gap()
    impossible = round(2 * (1.5 * 1.0 * 2.0) / M_PER_TICK)   # twice what 1.5 x the top speed covers in 2 s
    back = estimator.add_encoder(t + 2.0, left + impossible, right + impossible)
    assert back is not None
    np.testing.assert_array_equal(back.state, before.state)
    assert estimator.counters["encoder_reanchored"] == 1
    assert "encoder_gap_bridged" not in estimator.counters


def test_short_gap_after_resume_is_an_ordinary_sample():
    plain, told = Estimator(FusionConfig()), Estimator(FusionConfig())
    for estimator in (plain, told):
        t, left, right = drive(estimator, 0.0, 0, 0, 100)
    told.resume_after_gap()
    for estimator in (plain, told):
        estimator.add_encoder(t + 0.3, left + 300, right + 330)
    np.testing.assert_array_equal(told.estimate.state, plain.estimate.state)
    np.testing.assert_array_equal(told.estimate.cov, plain.estimate.cov)
    assert told.counters == plain.counters


def test_a_pending_reset_is_kept_when_the_link_comes_back():
    estimator = Estimator(FusionConfig())
    t, left, right = drive(estimator, 0.0, 5_000_000, 5_000_000, 100)
    before = estimator.estimate
    estimator.reanchor_encoders()
    estimator.resume_after_gap()        # the link's "up" after the reset must not undo it
    # counts that could pass for travel over the gap: only the reset says they are a new baseline
    back = estimator.add_encoder(t + 2.0, left + 100, right + 100)
    assert back is not None
    np.testing.assert_array_equal(back.state, before.state)
    assert estimator.counters["encoder_reanchored"] == 1


def test_bad_samples_after_the_call_leave_it_pending():
    estimator = Estimator(FusionConfig())
    t, left, right = drive(estimator, 0.0, 5_000_000, 5_000_000, 100)
    estimator.reanchor_encoders()
    assert estimator.add_encoder(float("nan"), 0, 0) is None        # rejected, the re-anchor still due
    assert estimator.add_encoder(t + 0.001, 0, 0) is not None
    assert estimator.counters["encoder_reanchored"] == 1


def test_batch_path_sees_the_link_event():
    # add_encoders must give exactly what add_encoder gives around a reset
    per_sample, batched = Estimator(FusionConfig()), Estimator(FusionConfig())
    times = 0.001 * np.arange(1, 201)
    ticks = np.concatenate([1_000_000 + 3 * np.arange(100), 3 * np.arange(100)]).astype(np.int64)
    for i in range(100):
        per_sample.add_encoder(float(times[i]), int(ticks[i]), int(ticks[i]))
    batched.add_encoders(times[:100], ticks[:100], ticks[:100])
    per_sample.reanchor_encoders()
    batched.reanchor_encoders()
    for i in range(100, 200):
        per_sample.add_encoder(float(times[i]), int(ticks[i]), int(ticks[i]))
    run = batched.add_encoders(times[100:], ticks[100:], ticks[100:])
    assert run.accepted.all()
    np.testing.assert_array_equal(run.state[-1], per_sample.estimate.state)
    np.testing.assert_array_equal(run.cov[-1], per_sample.estimate.cov)
    assert batched.counters == per_sample.counters == {"encoder_accepted": 200, "encoder_reanchored": 1}


def test_batch_path_bridges_a_gap_as_the_per_sample_path_does():
    per_sample, batched = Estimator(FusionConfig()), Estimator(FusionConfig())
    times = np.concatenate([0.001 * np.arange(1, 101), 2.1 + 0.001 * np.arange(100)])
    ticks = np.concatenate([3 * np.arange(100), 6300 + 3 * np.arange(100)]).astype(np.int64)
    for estimator in (per_sample, batched):
        for i in range(100):
            estimator.add_encoder(float(times[i]), int(ticks[i]), int(ticks[i]))
        estimator.resume_after_gap()
    for i in range(100, 200):
        per_sample.add_encoder(float(times[i]), int(ticks[i]), int(ticks[i]))
    run = batched.add_encoders(times[100:], ticks[100:], ticks[100:])
    assert run.accepted.all()
    np.testing.assert_array_equal(run.state[-1], per_sample.estimate.state)
    np.testing.assert_array_equal(run.cov[-1], per_sample.estimate.cov)
    assert batched.counters == per_sample.counters == {"encoder_accepted": 200, "encoder_gap_bridged": 1}

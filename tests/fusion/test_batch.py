"""add_encoders (the replay's batch path) equals add_encoder sample by sample, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from robotd.fusion.estimator import Estimator, FusionConfig

R_VISION = np.diag([math.radians(0.5) ** 2, 0.02**2])
CONFIGS = {
    "loose": FusionConfig(history_s=10.0, wheel_noise_m2_per_m=1e-4, y_std_m=0.3, yaw_std_rad=0.2),
    # rows dropped by time and by count during the run, and the arrays compacted
    "short": FusionConfig(history_s=0.08, max_history_samples=40, wheel_noise_m2_per_m=1e-4,
                          y_std_m=0.3, yaw_std_rad=0.2),
}
ROBUST = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@st.composite
def streams(draw):
    """Encoder samples with every kind of glitch, and vision results arriving between them.

    Returns the events in arrival order: ("encoder", t, left, right) or ("vision", t_capture, yaw, lateral).
    """
    n = draw(st.integers(2, 250))
    t, left, right = 0.0, draw(st.integers(0, 2**32 - 1)), draw(st.integers(0, 2**32 - 1))
    events, times = [], []
    for _ in range(n):
        kind = draw(st.sampled_from(["ok"] * 12 + ["back", "repeat", "gap", "jump", "nan", "reset"]))
        dt = draw(st.floats(0.0005, 0.004))
        step_l, step_r = draw(st.integers(-8, 8)), draw(st.integers(-8, 8))
        if kind == "back":
            sample = (t - dt, left, right)
        elif kind == "repeat":
            sample = (t, left, right)
        elif kind == "gap":
            sample = (t + 5.0, left, right)
        elif kind == "jump":
            sample = (t + dt, (left + 100000) % 2**32, right)
        elif kind == "nan":
            sample = (float("nan"), left, right)
        elif kind == "reset":       # an MCU reset: counters restart, the next samples follow them
            t, left, right = t + dt, 0, 0
            sample = (t, left, right)
        else:
            t, left, right = t + dt, (left + step_l) % 2**32, (right + step_r) % 2**32
            sample = (t, left, right)
        events.append(("encoder", *sample))
        times.append(t)
        if draw(st.integers(0, 9)) == 0:       # a vision result, captured up to 60 samples back
            back = draw(st.integers(0, min(60, len(times) - 1)))
            t_capture = times[-1 - back] + draw(st.sampled_from([0.0, 0.0002, 0.003]))
            lateral = draw(st.one_of(st.none(), st.floats(-0.5, 0.5)))
            events.append(("vision", t_capture, draw(st.floats(-0.3, 0.3)), lateral))
    return events


def per_sample(events, config):
    estimator, estimates, decisions = Estimator(config), [], []
    for kind, a, b, c in events:
        if kind == "encoder":
            estimates.append(estimator.add_encoder(a, b, c))
        else:
            decisions.append(estimator.add_vision(a, b, c, R_VISION))
    return estimator, estimates, decisions


def batched(events, config):
    """Feeds every run of encoder samples between two vision results through add_encoders."""
    estimator, runs, decisions, pending = Estimator(config), [], [], []

    def flush():
        if pending:
            t, left, right = zip(*pending)
            runs.append(estimator.add_encoders(np.array(t), np.array(left), np.array(right)))
            pending.clear()

    for kind, a, b, c in events:
        if kind == "encoder":
            pending.append((a, b, c))
        else:
            flush()
            decisions.append(estimator.add_vision(a, b, c, R_VISION))
    flush()
    return estimator, runs, decisions


def assert_same(events, config):
    reference, estimates, decisions = per_sample(events, config)
    estimator, runs, batch_decisions = batched(events, config)
    accepted = [e for e in estimates if e is not None]
    assert np.concatenate([r.accepted for r in runs]).tolist() == [e is not None for e in estimates]
    for name in ("t_s", "state", "cov", "odom_pose"):
        got = np.concatenate([getattr(r, name) for r in runs])
        want = np.array([getattr(e, name) for e in accepted]).reshape(got.shape)
        np.testing.assert_array_equal(got, want, err_msg=name)
    assert estimator.counters == reference.counters
    for got, want in zip(batch_decisions, decisions, strict=True):
        assert (got.accepted, got.reason) == (want.accepted, want.reason)
        np.testing.assert_array_equal(got.probability, want.probability)
        np.testing.assert_array_equal(got.innovation, want.innovation)
    np.testing.assert_array_equal(estimator.estimate.state, reference.estimate.state)
    np.testing.assert_array_equal(estimator.estimate.cov, reference.estimate.cov)
    return reference.counters


@pytest.mark.parametrize("config_name", sorted(CONFIGS))
@settings(max_examples=60, **ROBUST)
@given(events=streams())
def test_batch_path_equals_per_sample_path_bit_for_bit(config_name, events):
    counters = assert_same(events, CONFIGS[config_name])
    event(f"rejections={any(k.startswith('encoder_rejected') for k in counters)}")
    event(f"accepted vision={counters.get('vision_accepted', 0) > 0}")


def test_batch_path_over_a_long_run_with_evictions_and_compaction():
    """Thousands of samples: rows evicted by time in batches, the arrays compacted several times."""
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.0008, 0.0012, 12000))
    left = np.cumsum(rng.integers(2, 8, 12000)) % 2**32
    right = np.cumsum(rng.integers(2, 8, 12000)) % 2**32
    events = []
    for i in range(12000):
        events.append(("encoder", float(t[i]), int(left[i]), int(right[i])))
        if i % 33 == 32:        # 30 fps vision, 10 samples late
            events.append(("vision", float(t[i - 10]) + 0.0003, 0.0, 0.0))
    config = FusionConfig(history_s=0.5, max_history_samples=900, y_std_m=0.3)
    counters = assert_same(events, config)
    assert counters["encoder_accepted"] == 12000


def test_batch_of_non_integer_ticks_is_rejected_sample_by_sample():
    estimator = Estimator(FusionConfig())
    run = estimator.add_encoders([0.001, 0.002, 0.003], [0.0, 1.5, 2.0], [0, 1, 2])
    assert run.accepted.tolist() == [True, False, True]
    assert estimator.counters["encoder_rejected_non_integer_ticks"] == 1
    assert len(run) == 2 and run.state.shape == (2, 6) and run.cov.shape == (2, 6, 6)


def test_batch_needs_equal_lengths():
    with pytest.raises(ValueError, match="equally long"):
        Estimator(FusionConfig()).add_encoders([0.001, 0.002], [0], [0, 1])

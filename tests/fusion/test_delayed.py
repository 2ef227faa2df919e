"""Delayed visual updates give exactly what a filter fed in time order gives."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from robotd.fusion.estimator import Estimator, FusionConfig

R_VISION = np.diag([math.radians(0.5) ** 2, 0.02**2])
# a loose start, so that most generated measurements pass the test and some fail it
CONFIG = FusionConfig(history_s=10.0, wheel_noise_m2_per_m=1e-4, y_std_m=0.3, yaw_std_rad=0.2)


@st.composite
def runs(draw):
    """Encoder samples (t, left, right) and visual measurements with their arrival sample."""
    n = draw(st.integers(5, 120))
    dts = draw(st.lists(st.floats(0.0005, 0.02), min_size=n, max_size=n))
    times = np.cumsum(dts)
    # counters start near the uint32 wrap so some runs cross it
    left = draw(st.integers(0, 2**32 - 1))
    right = draw(st.integers(0, 2**32 - 1))
    samples = []
    for t, dt in zip(times, dts):
        speed = 4000.0 * dt      # ticks per sample, well inside the wheels' limit
        left = (left + draw(st.integers(-int(speed), int(speed)))) % 2**32
        right = (right + draw(st.integers(-int(speed), int(speed)))) % 2**32
        samples.append((float(t), left, right))
    n_vision = draw(st.integers(1, 8))
    visions = []
    used = set()
    for arrival_order in range(n_vision):
        slot = draw(st.integers(0, n - 1))
        frac = draw(st.sampled_from([0.0, 0.25, 0.5, 0.99]))
        t_next = times[slot + 1] if slot + 1 < n else times[slot] + 0.01
        t_capture = float(times[slot] + frac * (t_next - times[slot]))
        if t_capture in used:       # equal capture times are ordered by arrival: not a delay test
            continue
        used.add(t_capture)
        yaw = draw(st.floats(-0.3, 0.3))
        lateral = draw(st.floats(-0.5, 0.5))
        yaw_only = draw(st.booleans()) and draw(st.booleans())
        delay = draw(st.integers(0, 40))
        tie = draw(st.integers(0, 3))
        visions.append((t_capture, yaw, None if yaw_only else lateral, delay, tie, arrival_order))
    return samples, visions


# a history so short that rows are dropped during the run (by time and by count)
SHORT_CONFIG = FusionConfig(history_s=0.08, max_history_samples=40, wheel_noise_m2_per_m=1e-4,
                            y_std_m=0.3, yaw_std_rad=0.2)


def feed_in_time_order(samples, visions, config=CONFIG) -> Estimator:
    estimator = Estimator(config)
    pending = sorted(visions, key=lambda v: v[0])
    for t, left, right in samples:
        while pending and pending[0][0] < t:
            v = pending.pop(0)
            estimator.add_vision(v[0], v[1], v[2], R_VISION)
        estimator.add_encoder(t, left, right)
    for v in pending:
        estimator.add_vision(v[0], v[1], v[2], R_VISION)
    return estimator


def arrival_index(times, vision) -> int:
    """Index of the sample after which a measurement arrives (may be past the end)."""
    return int(np.searchsorted(times, vision[0], side="right")) + vision[3] - 1


def feed_delayed(samples, visions, config=CONFIG) -> Estimator:
    """Each measurement arrives ``delay`` samples after its capture; ties in a random order."""
    estimator = Estimator(config)
    times = [s[0] for s in samples]
    arrivals: dict[int, list] = {}
    for v in visions:
        arrivals.setdefault(arrival_index(times, v) + 1, []).append(v)
    for index in range(len(samples) + 41):
        if index < len(samples):
            estimator.add_encoder(*samples[index])
        for v in sorted(arrivals.get(index + 1, []), key=lambda v: (v[4], v[5])):
            estimator.add_vision(v[0], v[1], v[2], R_VISION)
    return estimator


def without_revisions(counters: dict[str, int]) -> dict[str, int]:
    return {k: v for k, v in counters.items() if k != "vision_revised"}


# generation draws hundreds of values per run: on a loaded machine that is slow, not wrong
ROBUST = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@settings(max_examples=80, **ROBUST)
@given(runs())
def test_delayed_and_reordered_measurements_equal_time_ordered_filter(run):
    samples, visions = run
    in_order = feed_in_time_order(samples, visions)
    delayed = feed_delayed(samples, visions)
    a, b = in_order.estimate, delayed.estimate
    np.testing.assert_allclose(b.state, a.state, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.cov, a.cov, rtol=0, atol=1e-9)
    assert without_revisions(delayed.counters) == without_revisions(in_order.counters)
    event(f"accepted={in_order.counters.get('vision_accepted', 0) > 0}")
    event(f"revised={delayed.counters.get('vision_revised', 0) > 0}")


@settings(max_examples=60, **ROBUST)
@given(runs())
def test_delayed_updates_stay_exact_while_the_history_drops_rows(run):
    samples, visions = run
    times = [s[0] for s in samples]
    config = SHORT_CONFIG

    def within_history(v) -> bool:
        """Late by less than the window the history guarantees (history_s, max rows)."""
        arrival = min(arrival_index(times, v), len(times) - 1)
        row = int(np.searchsorted(times, v[0], side="right")) - 1
        return (times[arrival] - v[0] < config.history_s
                and arrival - row < config.max_history_samples - 1)

    visions = [v for v in visions if within_history(v)]
    in_order = feed_in_time_order(samples, visions, config)
    delayed = feed_delayed(samples, visions, config)
    np.testing.assert_allclose(delayed.estimate.state, in_order.estimate.state, rtol=0, atol=1e-9)
    np.testing.assert_allclose(delayed.estimate.cov, in_order.estimate.cov, rtol=0, atol=1e-9)
    assert without_revisions(delayed.counters) == without_revisions(in_order.counters)
    assert "vision_rejected_older_than_history" not in delayed.counters


def test_late_measurement_moves_the_estimate_by_the_update_and_repropagation():
    """A sanity anchor for the property test: the late update does change the estimate."""
    samples = [(0.001 * i, 10 * i, 10 * i) for i in range(1, 300)]
    visions = [(0.1005, 0.0, 0.1, 50, 0, 0)]
    no_vision = feed_in_time_order(samples, [])
    delayed = feed_delayed(samples, visions)
    assert delayed.counters["vision_accepted"] == 1
    assert abs(delayed.estimate.state[1] - no_vision.estimate.state[1]) > 0.05


def test_measurement_older_than_history_is_rejected_and_counted():
    estimator = Estimator(FusionConfig(history_s=0.1))
    for i in range(1, 1001):
        estimator.add_encoder(0.001 * i, 10 * i, 10 * i)
    before = estimator.estimate
    decision = estimator.add_vision(0.85, 0.0, 0.0, R_VISION)
    assert not decision.accepted and decision.reason == "older_than_history"
    assert estimator.counters["vision_rejected_older_than_history"] == 1
    np.testing.assert_array_equal(estimator.estimate.state, before.state)
    # just inside the window it is applied
    assert estimator.add_vision(0.95, 0.0, 0.0, R_VISION).accepted


def test_history_row_limit_bounds_memory_whatever_the_rate():
    estimator = Estimator(FusionConfig(history_s=100.0, max_history_samples=50))
    for i in range(1, 501):
        estimator.add_encoder(0.001 * i, 10 * i, 10 * i)
    assert estimator.add_vision(0.44, 0.0, 0.0, R_VISION).reason == "older_than_history"
    assert estimator.add_vision(0.46, 0.0, 0.0, R_VISION).accepted


def test_measurement_captured_after_the_newest_sample_is_moved_behind_later_samples():
    """A result stamped later than the newest encoder sample is re-applied once samples catch up."""
    samples = [(0.001 * i, 10 * i, 11 * i) for i in range(1, 100)]
    visions = [(0.0505, 0.01, 0.1, 0, 0, 0)]
    in_order = feed_in_time_order(samples, visions)
    early = Estimator(CONFIG)
    for t, left, right in samples[:49]:          # newest sample at 0.049 < t_capture
        early.add_encoder(t, left, right)
    early.add_vision(visions[0][0], visions[0][1], visions[0][2], R_VISION)
    for t, left, right in samples[49:]:
        early.add_encoder(t, left, right)
    np.testing.assert_allclose(early.estimate.state, in_order.estimate.state, rtol=0, atol=1e-9)
    np.testing.assert_allclose(early.estimate.cov, in_order.estimate.cov, rtol=0, atol=1e-9)

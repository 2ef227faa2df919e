"""MCU -> host clock mapping: drift, jitter, wrap, resets, jumps, host stalls."""

import numpy as np
import pytest

from robotd.drivers.mcu.clock import MCU_CLOCK_MODULUS, ClockMapper
from robotd.drivers.sim.clock_trial import clock_mapping_errors


def test_target_error_within_1_ms_after_10_s_at_200_hz_100_ppm_2_ms_jitter_with_margin():
    for seed in range(3):
        errors = clock_mapping_errors(10.0, 200.0, 100.0, 2e-3, seed)
        # the target is 1 ms; demand a quarter of it so the test fails well before the target does
        assert np.max(np.abs(errors[-200:])) < 0.25e-3


def test_drift_is_learned_as_the_rate():
    mapper = ClockMapper()
    rng = np.random.default_rng(4)
    for i in range(4000):
        t = 100.0 + i / 200
        mapper.update(round(i / 200 * (1 + 100e-6) * 1e6), t + rng.uniform(0, 2e-3))
    assert mapper.rate == pytest.approx(1 / (1 + 100e-6), abs=10e-6)


def test_once_settled_mapped_time_never_follows_its_receive_time():
    mapper = ClockMapper()
    rng = np.random.default_rng(5)
    for i in range(1000):
        receive_s = 5.0 + i / 200 + rng.exponential(1e-3)
        mapped_s = mapper.update(i * 5000, receive_s).host_s
        if i >= 200:
            assert mapped_s <= receive_s


def test_mapped_times_slew_rather_than_step_back_when_the_first_samples_arrive_late():
    mapper = ClockMapper()
    late_s = [0.030, 0.025, 0.020] + [0.0] * 40            # a backlog drains, then on time
    mapped = [mapper.update(i * 5000, 1.0 + i * 0.005 + d).host_s for i, d in enumerate(late_s)]
    assert np.all(np.diff(mapped) >= 0.75 * 0.005 - 1e-12)  # increasing, never bunched
    assert mapped[-1] == pytest.approx(1.0 + 42 * 0.005, abs=1e-9)   # the line caught up


def test_a_batch_clamped_to_one_receive_time_keeps_its_spacing():
    mapper = ClockMapper()
    mapped = [mapper.update(i * 5000, 3.0).host_s for i in range(4)]   # all read at once
    assert np.diff(mapped) == pytest.approx([0.00375] * 3)


def test_u32_wrap_is_unwrapped():
    mapper = ClockMapper()
    start_us = MCU_CLOCK_MODULUS - 10_000
    mapped = [mapper.update((start_us + i * 5000) % MCU_CLOCK_MODULUS, 50.0 + i * 0.005) for i in range(10)]
    assert not any(m.reset for m in mapped)
    assert [m.host_s for m in mapped] == pytest.approx([50.0 + i * 0.005 for i in range(10)], abs=1e-9)
    assert mapper.to_host_s((start_us + 20 * 5000) % MCU_CLOCK_MODULUS) == pytest.approx(50.1, abs=1e-9)


def test_timestamps_going_backwards_restart_the_mapping():
    mapper = ClockMapper()
    for i in range(400):
        mapper.update(7_000_000 + i * 5000, 10.0 + i * 0.005)
    mapped = mapper.update(1000, 12.5)                      # the MCU rebooted
    assert mapped.reset and mapper.resets == 1
    assert mapped.host_s == pytest.approx(12.5)
    assert mapper.update(6000, 12.505).host_s == pytest.approx(12.505)


def test_a_forward_clock_jump_restarts_the_mapping():
    mapper = ClockMapper()
    for i in range(400):
        mapper.update(i * 5000, 10.0 + i * 0.005)
    assert mapper.update(400 * 5000 + 3_000_000, 12.0).reset
    assert not mapper.update(401 * 5000 + 3_000_000, 12.005).reset


def test_a_host_stall_does_not_drag_the_mapping():
    # The host stops reading for 0.6 s; the buffered samples then arrive in a burst.
    mapper = ClockMapper()
    rng = np.random.default_rng(6)
    errors = []
    for i in range(3000):
        true_s = 20.0 + i / 200
        receive_s = true_s + rng.uniform(0, 2e-3)
        if 1000 <= i < 1120:
            receive_s = max(receive_s, 20.0 + 1120 / 200)
        mapped = mapper.update(i * 5000, receive_s)
        assert not mapped.reset
        errors.append(mapped.host_s - true_s)
    assert max(abs(e) for e in errors[-200:]) < 0.25e-3


def test_bad_window_is_refused_with_its_values():
    with pytest.raises(ValueError, match="window_s"):
        ClockMapper(window_s=0.1, bucket_s=0.25)

"""A simulated trial of the MCU -> host clock mapping under crystal drift and transport jitter.

An MCU whose crystal runs ``drift_ppm`` fast samples at ``rate_hz``; each sample reaches the host
after a random delay (uniform in [0, jitter] or exponential with that mean). The trial returns the
mapping error of every sample. ``python -m robotd.tools.bench.clock`` reports it over many seeds;
the tests check the target (issue 4: <= 1 ms after 10 s at 200 Hz, 100 ppm, 2 ms jitter).
"""

from __future__ import annotations

import numpy as np

from robotd.drivers.mcu.clock import MCU_CLOCK_MODULUS, ClockMapper


def clock_mapping_errors(seconds: float, rate_hz: float, drift_ppm: float, jitter_s: float, seed: int,
                         exponential: bool = False, host_start_s: float = 12345.678,
                         mcu_start_us: int = MCU_CLOCK_MODULUS - 3_000_000) -> np.ndarray:
    """Mapping errors (mapped - true host time) of every sample of one run, seconds, shape (n,).

    The MCU counter starts 3 s before its wrap, so every run also crosses the u32 wrap.
    """
    rng = np.random.default_rng(seed)
    mapper = ClockMapper()
    n = int(seconds * rate_hz)
    true_host_s = host_start_s + np.arange(n) / rate_hz
    mcu_us = (mcu_start_us + np.round((true_host_s - host_start_s) * (1 + drift_ppm * 1e-6) * 1e6)
              .astype(np.int64)) % MCU_CLOCK_MODULUS
    delay_s = rng.exponential(jitter_s, n) if exponential else rng.uniform(0.0, jitter_s, n)
    errors = np.empty(n)
    for i in range(n):
        errors[i] = mapper.update(int(mcu_us[i]), float(true_host_s[i] + delay_s[i])).host_s - true_host_s[i]
    return errors

"""Benchmark: MCU -> host clock mapping error under drift and transport jitter.

Simulates an MCU whose crystal runs ``--drift-ppm`` fast, sampling at ``--rate-hz``, with each
sample reaching the host after a random delay (uniform in [0, jitter] or exponential with that
mean), and reports the mapping error (mapped time minus true sample time) after ``--seconds``.
Target (issue 4): <= 1 ms after 10 s at 200 Hz with 100 ppm drift and 2 ms jitter.

    .venv/bin/python -m robotd.tools.bench.clock [--seconds 10] [--jitter-ms 2] [--drift-ppm 100] [--seeds 20]
"""

from __future__ import annotations

import argparse

import numpy as np

from robotd.drivers.mcu.clock import MCU_CLOCK_MODULUS, ClockMapper


def simulate(seconds: float, rate_hz: float, drift_ppm: float, jitter_s: float, seed: int,
             exponential: bool = False, host_start_s: float = 12345.678,
             mcu_start_us: int = MCU_CLOCK_MODULUS - 3_000_000) -> np.ndarray:
    """Mapping errors (mapped - true host time) of every sample of one run, seconds.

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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rate-hz", type=float, default=200.0)
    parser.add_argument("--drift-ppm", type=float, default=100.0)
    parser.add_argument("--jitter-ms", type=float, default=2.0)
    parser.add_argument("--seeds", type=int, default=20)
    args = parser.parse_args(argv)
    edges_s = [0.0, 1.0, 2.0, 5.0, args.seconds]
    for exponential in (False, True):
        final, worst_by_window = [], []
        for seed in range(args.seeds):
            errors = np.abs(simulate(args.seconds, args.rate_hz, args.drift_ppm, args.jitter_ms * 1e-3, seed,
                                     exponential))
            final.append(errors[-1])
            worst_by_window.append([errors[int(a * args.rate_hz):int(b * args.rate_hz)].max()
                                    for a, b in zip(edges_s, edges_s[1:])])
        worst = np.max(worst_by_window, axis=0)
        kind = "exponential (mean)" if exponential else "uniform [0, jitter]"
        windows = ", ".join(f"{a:g}-{b:g} s: {w * 1e3:.3f}" for a, b, w in zip(edges_s, edges_s[1:], worst))
        print(f"jitter {args.jitter_ms} ms {kind}, drift {args.drift_ppm} ppm, {args.rate_hz} Hz, {args.seeds} seeds: "
              f"final |error| max {max(final) * 1e3:.3f} ms after {args.seconds:g} s; worst |error| in ms by time "
              f"since start ({windows})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

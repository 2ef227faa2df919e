"""Benchmark the estimator: microseconds per encoder sample, milliseconds per delayed vision update.

Targets (issue 3): encoder prediction <= 10 us per sample; a vision update that re-applies 100
buffered encoder samples <= 1 ms. Also reported: the batch path robotd-replay uses
(``add_encoders`` on runs of 33 samples, as between 30 fps vision results at 1 kHz). Both are measured through the public ``Estimator`` API, so
input checks, history bookkeeping and the returned ``Estimate`` are included. The median of
several repetitions is reported, as CPU time of this process (what the estimator costs) and as
wall time (which also counts waiting for a core on a shared machine).

Usage::

    python -m robotd.tools.bench.fusion [--samples 20000] [--updates 300] [--repeats 5]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

import numpy as np

from robotd.fusion.estimator import Estimator, FusionConfig

DT_S = 0.001                 # 1 kHz encoders
TICKS_PER_SAMPLE = (10, 11)  # a gentle left curve at ~0.3 m/s
R_VISION = np.diag([math.radians(0.3) ** 2, 0.015**2])


def warmed_up_estimator() -> tuple[Estimator, float, int, int]:
    """An estimator past its first second (history full, numba kernels loaded)."""
    estimator = Estimator(FusionConfig())
    left = right = 0
    t = 0.0
    for _ in range(1500):
        t += DT_S
        left += TICKS_PER_SAMPLE[0]
        right += TICKS_PER_SAMPLE[1]
        estimator.add_encoder(t, left, right)
    return estimator, t, left, right


def bench_prediction_us(samples: int, clock=time.process_time) -> float:
    """Mean microseconds per ``add_encoder`` call over ``samples`` calls, by ``clock``."""
    estimator, t, left, right = warmed_up_estimator()
    stamps = t + DT_S * np.arange(1, samples + 1)
    lefts = left + TICKS_PER_SAMPLE[0] * np.arange(1, samples + 1)
    rights = right + TICKS_PER_SAMPLE[1] * np.arange(1, samples + 1)
    calls = list(zip(stamps.tolist(), lefts.tolist(), rights.tolist()))
    add = estimator.add_encoder
    start = clock()
    for t_s, l_ticks, r_ticks in calls:
        add(t_s, l_ticks, r_ticks)
    return (clock() - start) / samples * 1e6


def bench_batched_prediction_us(samples: int, run_length: int = 33, clock=time.process_time) -> float:
    """Mean microseconds per sample of ``add_encoders`` over runs of ``run_length`` samples (the
    replay's path: 1 kHz encoders between 30 fps vision results)."""
    estimator, t, left, right = warmed_up_estimator()
    steps = np.arange(1, samples + 1)
    stamps = t + DT_S * steps
    lefts = left + TICKS_PER_SAMPLE[0] * steps
    rights = right + TICKS_PER_SAMPLE[1] * steps
    runs = [(stamps[i:i + run_length], lefts[i:i + run_length], rights[i:i + run_length])
            for i in range(0, samples, run_length)]
    add = estimator.add_encoders
    start = clock()
    for run in runs:
        add(*run)
    return (clock() - start) / samples * 1e6


def bench_delayed_update_ms(updates: int, reapplied: int = 100, clock=time.process_time) -> float:
    """Mean milliseconds per ``add_vision`` for an image captured ``reapplied`` samples ago."""
    estimator, t, left, right = warmed_up_estimator()
    total_s = 0.0
    for _ in range(updates):
        for _ in range(reapplied):
            t += DT_S
            left += TICKS_PER_SAMPLE[0]
            right += TICKS_PER_SAMPLE[1]
            estimator.add_encoder(t, left, right)
        t_capture = t - (reapplied - 0.5) * DT_S       # just after the sample 100 back
        yaw, lateral, _ = estimator.prior_at(t_capture)
        start = clock()
        decision = estimator.add_vision(t_capture, yaw, lateral, R_VISION)
        total_s += clock() - start
        if not decision.accepted:
            raise RuntimeError(f"benchmark measurement was not applied: {decision}")
    return total_s / updates * 1e3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=20000, help="encoder samples per repeat")
    parser.add_argument("--updates", type=int, default=300, help="vision updates per repeat")
    parser.add_argument("--repeats", type=int, default=5, help="repetitions; the median is reported")
    args = parser.parse_args(argv)
    if min(args.samples, args.updates, args.repeats) < 1:
        parser.error("--samples, --updates and --repeats must be >= 1")
    for name, clock in (("CPU", time.process_time), ("wall", time.perf_counter)):
        predict = statistics.median(bench_prediction_us(args.samples, clock) for _ in range(args.repeats))
        batched = statistics.median(bench_batched_prediction_us(args.samples, clock=clock)
                                    for _ in range(args.repeats))
        update = statistics.median(bench_delayed_update_ms(args.updates, clock=clock)
                                   for _ in range(args.repeats))
        print(f"{name:>4}: encoder prediction (add_encoder) {predict:.2f} us per sample (target <= 10); "
              f"delayed vision update re-applying 100 samples (add_vision) {update:.3f} ms (target <= 1); "
              f"batched prediction (add_encoders, runs of 33) {batched:.2f} us per sample")
    return 0


if __name__ == "__main__":
    sys.exit(main())

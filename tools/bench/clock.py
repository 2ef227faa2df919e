"""Benchmark: MCU -> host clock mapping error under drift and transport jitter.

Runs :func:`robotd.drivers.sim.clock_trial.clock_mapping_errors`: an MCU whose crystal runs
``--drift-ppm`` fast, sampling at ``--rate-hz``, with each sample reaching the host after a random
delay (uniform in [0, jitter] or exponential with that mean); reports the mapping error (mapped
time minus true sample time) after ``--seconds``.
Target (issue 4): <= 1 ms after 10 s at 200 Hz with 100 ppm drift and 2 ms jitter.

    .venv/bin/python -m robotd.tools.bench.clock [--seconds 10] [--jitter-ms 2] [--drift-ppm 100] [--seeds 20]
"""

from __future__ import annotations

import argparse

import numpy as np

from robotd.drivers.sim.clock_trial import clock_mapping_errors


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
            errors = np.abs(clock_mapping_errors(args.seconds, args.rate_hz, args.drift_ppm, args.jitter_ms * 1e-3, seed,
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

"""Benchmark: MCU link recovery after a replug, and how fast stale odometry is flagged.

Runs the real link against the simulated MCU over a real pty. Targets (issue 4): the link is back
within 1 s of the device reappearing; odometry is marked stale within 3 sample periods of the
last sample.

* replug: unplug for a random 0.2-2 s (so the reconnect backoff reaches every phase up to its cap),
  replug, and time from replug to the link's ``up`` event.
* stale: step the firmware at its 5 ms period, stop, and time from the last sample's arrival to the
  ``stale`` event, in sample periods.

    .venv/bin/python -m robotd.tools.bench.link [--trials 10]
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import numpy as np

from robotd.drivers.mcu.link import LinkEvent, LinkState, McuLink
from robotd.drivers.sim.mcu import SimMcuConfig, SimulatedMcu
from robotd.drivers.sim.plant import DiffDrivePlant, PlantParams

TIMEOUT_S = 10.0


class _Watch:
    """Latest sample arrival time and the state events of one link."""

    def __init__(self) -> None:
        self.events: list[LinkEvent] = []
        self.last_sample_s = float("nan")
        self._changed = threading.Condition()

    def on_sample(self, _sample) -> None:
        self.last_sample_s = time.monotonic()

    def on_event(self, event: LinkEvent) -> None:
        with self._changed:
            self.events.append(event)
            self._changed.notify_all()

    def wait_state(self, state: LinkState, since: int) -> LinkEvent:
        def found():
            return next((e for e in self.events[since:] if e.kind == "state" and e.state is state), None)
        with self._changed:
            if not self._changed.wait_for(found, TIMEOUT_S):
                raise SystemExit(f"link never reached {state.value}")
            return found()


def replug_delays_s(trials: int, rng: np.random.Generator) -> list[float]:
    """Seconds from replug to ``up``, one per trial."""
    delays = []
    with SimulatedMcu(DiffDrivePlant(PlantParams())).start() as sim:
        watch = _Watch()
        with McuLink(str(sim.path), on_sample=watch.on_sample, on_event=watch.on_event):
            watch.wait_state(LinkState.UP, 0)
            for _ in range(trials):
                since = len(watch.events)
                sim.unplug()
                watch.wait_state(LinkState.DOWN, since)
                time.sleep(rng.uniform(0.2, 2.0))
                since = len(watch.events)
                replugged_s = time.monotonic()
                sim.replug()
                delays.append(watch.wait_state(LinkState.UP, since).t_s - replugged_s)
    return delays


def stale_delays_periods(trials: int) -> list[float]:
    """Sample periods from the last sample's arrival to ``stale``, one per trial."""
    period_s = 1.0 / SimMcuConfig().sample_rate_hz
    delays = []
    with SimulatedMcu(DiffDrivePlant(PlantParams())) as sim:
        watch = _Watch()
        with McuLink(str(sim.path), on_sample=watch.on_sample, on_event=watch.on_event):
            for _ in range(trials):
                since = len(watch.events)
                for _ in range(100):                 # 0.5 s of samples at the firmware's period
                    sim.step(period_s, wait_input_s=period_s)
                watch.wait_state(LinkState.UP, since)
                since = len(watch.events)
                stale = watch.wait_state(LinkState.STALE, since)
                delays.append((stale.t_s - watch.last_sample_s) / period_s)
    return delays


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=10)
    args = parser.parse_args(argv)
    logging.getLogger("robotd.drivers.mcu.link").setLevel(logging.ERROR)   # the unplugs are on purpose
    replug = replug_delays_s(args.trials, np.random.default_rng(0))
    print(f"replug -> up: median {np.median(replug) * 1e3:.0f} ms, max {max(replug) * 1e3:.0f} ms "
          f"over {args.trials} unplugs of 0.2-2 s (target < 1000 ms)")
    stale = stale_delays_periods(args.trials)
    print(f"last sample -> stale: median {np.median(stale):.2f}, max {max(stale):.2f} sample periods "
          f"over {args.trials} trials (target < 3)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

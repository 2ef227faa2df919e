"""Benchmark: MCU link recovery after a replug, stale detection, and how fast an e-stop leaves.

Runs the real link against the simulated MCU over a real pty. Targets (issue 4): the link is back
within 1 s of the device reappearing; odometry is marked stale within 3 sample periods of the
moment it could be (the last sample's arrival plus the transport allowance ``transport_latency_s``,
which covers a bridge's batching: ``docs/hardware.md``).

* replug: unplug for a random 0.2-2 s (so the reconnect backoff reaches every phase up to its cap),
  replug, and time from replug to the link's ``up`` event.
* stale: step the firmware at its 5 ms period, stop, and time from the last sample's arrival to the
  ``stale`` event, in sample periods, less the transport allowance.
* bridge: 2 s of normal streaming through an FTDI-like bridge that delivers every 16 ms; stale
  events counted for the old rule (2 periods, no allowance) and the defaults.
* e-stop: time from ``emergency_stop()`` being called (on another thread, as an asyncio loop would)
  to its frame being readable on the MCU's end of the pty, and how long the call itself took.

    .venv/bin/python -m robotd.tools.bench.link [--trials 10]
"""

from __future__ import annotations

import argparse
import logging
import os
import select
import threading
import time

import numpy as np

from robotd.drivers.mcu.link import LinkConfig, LinkEvent, LinkState, McuLink
from robotd.drivers.mcu.protocol import Decoder, EmergencyStop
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
    """Sample periods from the last sample's arrival plus the transport allowance to ``stale``, one per trial."""
    period_s = 1.0 / SimMcuConfig().sample_rate_hz
    allowance_s = LinkConfig().transport_latency_s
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
                delays.append((stale.t_s - watch.last_sample_s - allowance_s) / period_s)
    return delays


def stale_events_through_a_bridge(config: LinkConfig, seconds: float = 2.0) -> int:
    """Stale events in ``seconds`` of normal streaming through a bridge delivering every 16 ms."""
    with SimulatedMcu(DiffDrivePlant(PlantParams()), SimMcuConfig(bridge_latency_s=0.016)).start() as sim:
        watch = _Watch()
        with McuLink(str(sim.path), config, on_sample=watch.on_sample, on_event=watch.on_event):
            watch.wait_state(LinkState.UP, 0)
            since = len(watch.events)
            time.sleep(seconds)
            return sum(e.kind == "state" and e.state is LinkState.STALE for e in watch.events[since:])


def _call_on_another_thread(function, *args) -> tuple[float, float]:
    """Run ``function(*args)`` on a new thread (as an asyncio loop would call); (start, end) times, s."""
    times_s: list[float] = []

    def timed() -> None:
        times_s.append(time.monotonic())
        function(*args)
        times_s.append(time.monotonic())

    caller = threading.Thread(target=timed)
    caller.start()
    caller.join()
    return times_s[0], times_s[1]


def estop_delays_s(trials: int) -> tuple[list[float], list[float]]:
    """(call -> frame readable at the MCU end, duration of the call), seconds, one pair per trial."""
    period_s = 1.0 / SimMcuConfig().sample_rate_hz
    to_wire, call = [], []
    with SimulatedMcu(DiffDrivePlant(PlantParams())) as sim:
        watch = _Watch()
        with McuLink(str(sim.path), on_sample=watch.on_sample, on_event=watch.on_event) as link:
            while link.state is not LinkState.UP:
                sim.step(period_s, wait_input_s=period_s)
            master_fd = sim._master_fd          # the firmware's end of the wire: read it here directly
            assert master_fd is not None
            decoder = Decoder()
            for trial in range(trials):
                time.sleep(0.05)
                while select.select([master_fd], [], [], 0)[0]:
                    decoder.feed(os.read(master_fd, 4096))      # drain commands and heartbeats
                called_s, returned_s = _call_on_another_thread(link.emergency_stop, trial % 2 == 0)
                call.append(returned_s - called_s)
                while True:
                    if not select.select([master_fd], [], [], 1.0)[0]:
                        raise SystemExit("the e-stop never reached the MCU's end")
                    messages = decoder.feed(os.read(master_fd, 4096))
                    if any(isinstance(m, EmergencyStop) for m in messages):
                        to_wire.append(time.monotonic() - called_s)
                        break
    return to_wire, call


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=10)
    args = parser.parse_args(argv)
    logging.getLogger("robotd.drivers.mcu.link").setLevel(logging.ERROR)   # the unplugs are on purpose
    replug = replug_delays_s(args.trials, np.random.default_rng(0))
    print(f"replug -> up: median {np.median(replug) * 1e3:.0f} ms, max {max(replug) * 1e3:.0f} ms "
          f"over {args.trials} unplugs of 0.2-2 s (target < 1000 ms)")
    stale = stale_delays_periods(args.trials)
    print(f"last sample + {LinkConfig().transport_latency_s * 1e3:.0f} ms allowance -> stale: median "
          f"{np.median(stale):.2f}, max {max(stale):.2f} sample periods over {args.trials} trials (target < 3)")
    old_rule = stale_events_through_a_bridge(LinkConfig(transport_latency_s=0.0))
    new_rule = stale_events_through_a_bridge(LinkConfig())
    print(f"2 s of streaming through a 16 ms batching bridge: {old_rule} stale events with the old rule "
          f"(2 periods), {new_rule} with the defaults (2 periods + {LinkConfig().transport_latency_s * 1e3:.0f} ms)")
    to_wire, call = estop_delays_s(args.trials * 3)
    print(f"emergency_stop() -> frame at the MCU's end: median {np.median(to_wire) * 1e3:.2f} ms, max "
          f"{max(to_wire) * 1e3:.2f} ms; the call itself: median {np.median(call) * 1e6:.0f} us, max "
          f"{max(call) * 1e6:.0f} us ({len(call)} trials)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Figures for the daemon's status (rates, latency percentiles, CPU share), and thread priorities."""

from __future__ import annotations

import collections
import logging
import os
import threading
import time

import numpy as np

LATENCY_WINDOW = 2000
"""Latencies kept for the percentiles (10 s of poses at 200 Hz)."""


class Rates:
    """Events per second by name, over the interval between two :meth:`take` calls."""

    def __init__(self, now_s: float) -> None:
        self._counts: collections.Counter[str] = collections.Counter()
        self._since_s = now_s

    def add(self, name: str, count: int = 1) -> None:
        self._counts[name] += count

    def take(self, now_s: float, names: tuple[str, ...]) -> dict[str, float]:
        """Rates in Hz of ``names`` (zero when none came) since the last call; restarts the interval."""
        span_s = max(now_s - self._since_s, 1e-9)
        rates = {f"{name}_hz": round(self._counts[name] / span_s, 2) for name in names}
        self._counts.clear()
        self._since_s = now_s
        return rates


class Latency:
    """A window of latencies, seconds, and their percentiles in milliseconds."""

    def __init__(self, window: int = LATENCY_WINDOW) -> None:
        self._values: collections.deque[float] = collections.deque(maxlen=window)

    def add(self, seconds: float) -> None:
        self._values.append(seconds)

    def percentiles_ms(self) -> dict[str, float | None]:
        """p50, p99 and max of the window, ms (None before the first value)."""
        if not self._values:
            return {"p50_ms": None, "p99_ms": None, "max_ms": None}
        values = np.asarray(self._values) * 1000.0
        p50, p99 = np.percentile(values, [50, 99])
        return {"p50_ms": round(float(p50), 3), "p99_ms": round(float(p99), 3),
                "max_ms": round(float(values.max()), 3)}


class CpuShare:
    """This process's CPU time as a share of one core, between two :meth:`take` calls."""

    def __init__(self) -> None:
        self._cpu_s = time.process_time()
        self._wall_s = time.monotonic()

    def take(self) -> float:
        """Percent of one core since the last call."""
        cpu_s, wall_s = time.process_time(), time.monotonic()
        share = (cpu_s - self._cpu_s) / max(wall_s - self._wall_s, 1e-9)
        self._cpu_s, self._wall_s = cpu_s, wall_s
        return round(100.0 * share, 1)


def lower_thread_priority(niceness: int) -> None:
    """Raise the calling thread's nice value by ``niceness`` (Linux schedules threads one by one).

    The vision and recorder threads call it, so that when the CPU is short the event loop and the
    MCU link's threads (encoders, commands, the watchdog) run first. Lowering one's own priority
    needs no privilege; where it fails (another OS) it is logged and skipped.
    """
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + niceness)
    except (AttributeError, OSError) as exc:
        logging.getLogger(__name__).debug("cannot lower the priority of thread %s: %s",
                                          threading.current_thread().name, exc)

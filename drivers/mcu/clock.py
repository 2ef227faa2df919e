"""Mapping the MCU's microsecond clock to the host monotonic clock.

The model is host_s = offset + rate * mcu_s, with the rate off by the crystal's drift (~100 ppm).
Each sample gives a pair (mcu_time_us, host receive time). Transport only ever delays a sample
(serial transmission, USB polling, scheduling), so the receive times scatter *above* the true line
and their lower envelope is the line plus the minimum transport delay. We keep, per bucket of MCU
time, the pair with the smallest ``host - mcu`` (a min-filter), fit a straight line through the
bucket minima of a sliding window, drop buckets that sit well above it (a host stall delays every
sample in a bucket) and fit again.

The u32 microsecond counter is unwrapped (it wraps every 71.6 minutes). A timestamp that goes
backwards, or one that would place a sample after the time it was received by more than
``max_lead_s``, means the MCU reset or its clock jumped: the mapping starts over from that sample.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

MCU_CLOCK_MODULUS = 2**32
# The drift is fitted once the bucket minima span this much MCU time, seconds.
MIN_FIT_SPAN_S = 1.0
# Consecutive mapped times are at least this fraction of their MCU spacing apart (see update()):
# close enough to the truth that speed-plausibility checks downstream still pass.
MIN_ADVANCE = 0.75


class MappedTime(NamedTuple):
    """One mapped sample time.

    Attributes
    ----------
    host_s : float
        The sample's time on the host monotonic clock, seconds. It increases with the MCU time,
        by at least ``MIN_ADVANCE`` of the MCU step, and it is not after the receive time unless
        keeping that spacing requires it (a batch read while the mapping settles).
    reset : bool
        True when this sample restarted the mapping (MCU reset or clock jump).
    """

    host_s: float
    reset: bool


class ClockMapper:
    """Estimates host monotonic time from MCU timestamps; see the module docstring.

    Parameters
    ----------
    window_s : float
        MCU-time span of the bucket minima the line is fitted to, seconds.
    bucket_s : float
        MCU-time length of one min-filter bucket, seconds (a few dozen samples per bucket).
    max_lead_s : float
        How far a sample may map after its own receive time before it counts as a forward jump
        of the MCU clock, seconds; well above the mapping error, well below any real jump.
    """

    def __init__(self, window_s: float = 20.0, bucket_s: float = 0.25, max_lead_s: float = 0.05) -> None:
        if not (0 < bucket_s and window_s > MIN_FIT_SPAN_S + bucket_s):
            raise ValueError(f"need bucket_s > 0 and window_s > {MIN_FIT_SPAN_S} s + bucket_s (to fit the drift), "
                             f"got window_s={window_s!r}, bucket_s={bucket_s!r}")
        self.window_s = window_s
        self.bucket_s = bucket_s
        self.max_lead_s = max_lead_s
        self.resets = 0
        self._last_host_s = -math.inf  # mapped time of the latest sample, kept across restarts
        self._start()

    def _start(self) -> None:
        self._last_raw_us: int | None = None
        self._origin_us = 0           # unwrapped MCU time of the first sample
        self._last_ext_us = 0         # unwrapped MCU time of the latest sample
        self._buckets: deque[tuple[float, float]] = deque()   # (mcu_s, host_s - mcu_s) minima
        self._bucket_end_s = 0.0
        self._bucket_min: tuple[float, float] | None = None
        # host_s = mcu_s + intercept_s + slope * (mcu_s - ref_s); rate = 1 + slope
        self._intercept_s = 0.0
        self._slope = 0.0
        self._ref_s = 0.0

    @property
    def rate(self) -> float:
        """Host seconds per MCU second (1 + drift)."""
        return 1.0 + self._slope

    @property
    def ready(self) -> bool:
        """True once at least one sample has been seen since the last (re)start."""
        return self._last_raw_us is not None

    def update(self, mcu_time_us: int, host_receive_s: float) -> MappedTime:
        """Add one (MCU timestamp, receive time) pair and map the sample's time.

        Parameters
        ----------
        mcu_time_us : int
            The sample's MCU timestamp, microseconds, u32 wrapping.
        host_receive_s : float
            When the sample reached the host, host monotonic seconds.
        """
        reset = False
        step_us = 0
        if self._last_raw_us is not None:
            step_us = _signed_step_us(mcu_time_us, self._last_raw_us)
            jumped = step_us < 0 or (self._map_ext(self._last_ext_us + step_us)
                                     > host_receive_s + self.max_lead_s)
            if jumped:
                self.resets += 1
                self._start()
                reset = True
                step_us = 0
            else:
                self._last_ext_us += step_us
        if self._last_raw_us is None:
            self._origin_us = self._last_ext_us = 0
        self._last_raw_us = mcu_time_us
        self._add_pair(self._mcu_s(self._last_ext_us), host_receive_s)
        host_s = min(self._map_ext(self._last_ext_us), host_receive_s)
        # A refit may lower the line (early on, as the least-delayed sample is found), and a
        # batch of samples read at once may all be clamped to one receive time. Consumers need
        # increasing, evenly spaced times, so slew instead: advance at least MIN_ADVANCE of the
        # MCU's own step, and let the line catch up.
        host_s = max(host_s, self._last_host_s + MIN_ADVANCE * step_us * 1e-6)
        self._last_host_s = host_s
        return MappedTime(host_s, reset)

    def to_host_s(self, mcu_time_us: int) -> float:
        """Host time of an MCU timestamp near the latest one (within +-35 minutes), seconds."""
        if self._last_raw_us is None:
            return math.nan
        return self._map_ext(self._last_ext_us + _signed_step_us(mcu_time_us, self._last_raw_us))

    def _mcu_s(self, ext_us: int) -> float:
        return (ext_us - self._origin_us) * 1e-6

    def _map_ext(self, ext_us: int) -> float:
        mcu_s = self._mcu_s(ext_us)
        return mcu_s + self._intercept_s + self._slope * (mcu_s - self._ref_s)

    def _add_pair(self, mcu_s: float, host_s: float) -> None:
        lag_s = host_s - mcu_s
        if self._bucket_min is None:                       # first sample after a (re)start
            self._bucket_min = (mcu_s, lag_s)
            self._bucket_end_s = mcu_s + self.bucket_s
            self._intercept_s, self._slope, self._ref_s = lag_s, 0.0, mcu_s
            return
        if mcu_s >= self._bucket_end_s:
            self._buckets.append(self._bucket_min)
            while self._buckets and self._buckets[0][0] < mcu_s - self.window_s:
                self._buckets.popleft()
            self._bucket_min = (mcu_s, lag_s)
            self._bucket_end_s = mcu_s + self.bucket_s
            self._fit()
        elif lag_s < self._bucket_min[1]:
            self._bucket_min = (mcu_s, lag_s)
        if not self._buckets or self._buckets[-1][0] - self._buckets[0][0] < MIN_FIT_SPAN_S:
            # Too short to see drift (a slope from a fraction of a second of minima is mostly
            # their noise): rate 1 through the lowest lag so far.
            lowest = min([self._bucket_min, *self._buckets], key=lambda pair: pair[1])
            self._intercept_s, self._slope, self._ref_s = lowest[1], 0.0, lowest[0]

    def _fit(self) -> None:
        points = list(self._buckets)
        if points[-1][0] - points[0][0] < MIN_FIT_SPAN_S:
            return
        intercept, slope, ref = _line_fit(points)
        residuals = [lag - (intercept + slope * (x - ref)) for x, lag in points]
        spread = sorted(abs(r) for r in residuals)[len(residuals) // 2]
        # Buckets far above the envelope were delayed as a whole (host stall); fit without them.
        limit = max(3.0 * spread, 1e-4)
        kept = [p for p, r in zip(points, residuals) if r <= limit]
        if 2 <= len(kept) < len(points):
            intercept, slope, ref = _line_fit(kept)
        self._intercept_s, self._slope, self._ref_s = intercept, slope, ref


def _signed_step_us(mcu_time_us: int, last_raw_us: int) -> int:
    """Microseconds from ``last_raw_us`` to ``mcu_time_us`` on the wrapping u32 clock, -2**31..2**31-1."""
    step = (mcu_time_us - last_raw_us) % MCU_CLOCK_MODULUS
    return step - MCU_CLOCK_MODULUS if step >= MCU_CLOCK_MODULUS // 2 else step


def _line_fit(points: list[tuple[float, float]]) -> tuple[float, float, float]:
    """Least-squares line y = a + b (x - ref) through (x, y) points, ref = mean x."""
    n = len(points)
    ref = sum(x for x, _ in points) / n
    mean_y = sum(y for _, y in points) / n
    sxx = sum((x - ref) ** 2 for x, _ in points)
    sxy = sum((x - ref) * (y - mean_y) for x, y in points)
    slope = sxy / sxx if sxx > 0 else 0.0
    return mean_y, slope, ref

"""Bounded history of the filter, so a late visual measurement is applied at its image's time.

Each accepted encoder sample is one *row*: its time, its tick increments (left, right) and the state and
covariance after it (after the visual updates attached to it as well). A visual measurement for
an image exposed at ``t_capture`` is attached to the last row with ``t <= t_capture``; within a
row, measurements are ordered by capture time, then by arrival. Inserting one recomputes the rows
after it from the buffered increments, re-testing every later measurement, so the result is
exactly what a filter fed in time order computes (same operations, same order, bit for bit).

The oldest row is the *base*. Its predecessor is gone, so the state after its encoder step but
before its measurements is kept separately; a measurement may then attach to any row from the
base on, and anything older is rejected by the caller as older than the history. Rows are
dropped once they are older than
``history_s`` behind the newest or beyond ``max_rows`` (in batches, see ``EVICT_BATCH_ROWS``).

Storage is a pair of preallocated arrays compacted to the front when full, so appending is O(1)
amortised and the re-propagation runs over contiguous rows in one compiled call.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from .ekf import GateParams, UpdateResult, gated_update
from .encoder_step import EncoderLimits
from .model import FILTER_SIZE, STATE_SIZE, X, Y, append_run, append_step, propagate

# Rows are dropped in batches once this many are past the time window, so the per-sample cost is
# one float comparison; the history therefore spans between history_s and a batch more.
EVICT_BATCH_ROWS = 32


@dataclass(eq=False)
class VisionEvent:
    """A visual measurement held in the history (mutable: its decision is revised on replay).

    Attributes
    ----------
    t_capture_s : float
        Exposure time of the image, seconds.
    z : ndarray, shape (2,)
        ``[yaw_rad, lateral_m]`` (lateral NaN for yaw-only).
    R : ndarray, shape (2, 2)
        Measurement covariance.
    arrival : int
        Arrival counter, the tie-break between equal capture times.
    row : int
        Global number of the encoder row it follows.
    result : UpdateResult | None
        The latest decision for it.
    """

    t_capture_s: float
    z: np.ndarray
    R: np.ndarray
    arrival: int
    row: int = -1
    result: UpdateResult | None = None

    def key(self) -> tuple[int, float, int]:
        return self.row, self.t_capture_s, self.arrival

    @property
    def decision(self) -> UpdateResult:
        """The latest decision (:meth:`History.insert` makes one for every event it holds)."""
        assert self.result is not None, "a VisionEvent is decided when it is inserted"
        return self.result


class History:
    """Rows of (time, increments, state, covariance) plus the visual measurements between them.

    Parameters
    ----------
    consts : ndarray, shape (5,)
        Motion-model constants (:func:`fusion.model.motion_constants`).
    gate : GateParams
        Settings of the visual test, re-run on every replayed measurement.
    history_s : float
        How far behind the newest encoder sample rows are kept, seconds.
    max_rows : int
        Upper bound on the number of rows kept, whatever their times (memory bound).
    """

    def __init__(self, consts: np.ndarray, gate: GateParams, history_s: float, max_rows: int):
        self._consts = consts
        self._gate = gate
        self._history_s = history_s
        self._max_rows = max(2, max_rows)
        capacity = 2 * self._max_rows + 2
        self._times = np.zeros(capacity)
        self._increments = np.zeros((capacity, 2))
        self._states = np.zeros((capacity, FILTER_SIZE))
        self._covs = np.zeros((capacity, FILTER_SIZE, FILTER_SIZE))
        self._lo = 0            # array index of the base row
        self._hi = 0            # one past the newest row
        self._offset = 0        # global row number of array index 0
        self._visions: list[VisionEvent] = []   # sorted by VisionEvent.key()
        # the base row's state before its own measurements (its predecessor row is gone)
        self._base_state = np.zeros(FILTER_SIZE)
        self._base_cov = np.zeros((FILTER_SIZE, FILTER_SIZE))
        self._scratch_states = np.zeros((2, FILTER_SIZE))
        self._scratch_covs = np.zeros((2, FILTER_SIZE, FILTER_SIZE))
        self._scratch_increments = np.zeros((2, 2))
        self._newest_time_s = float("nan")
        self._evict_after_s = float("inf")      # newest time beyond which a batch is due

    # ------------------------------------------------------------------ queries
    @property
    def empty(self) -> bool:
        return self._hi == self._lo

    @property
    def newest_time_s(self) -> float:
        return self._newest_time_s

    @property
    def oldest_replayable_time_s(self) -> float:
        """Earliest capture time a measurement may have (the base row's time); inf if empty."""
        return float(self._times[self._lo]) if self._hi > self._lo else float("inf")

    @property
    def state(self) -> np.ndarray:
        """The filter's state after the newest row, shape (FILTER_SIZE,) (a view: copy before keeping it)."""
        return self._states[self._hi - 1]

    @property
    def cov(self) -> np.ndarray:
        """Its covariance, shape (FILTER_SIZE, FILTER_SIZE) (a view)."""
        return self._covs[self._hi - 1]

    def newest_copy(self) -> tuple[float, np.ndarray, np.ndarray]:
        """Time, published state (6,) and covariance (6, 6) after the newest row, as copies."""
        newest = self._hi - 1
        return (self._newest_time_s, self._states[newest, :STATE_SIZE].copy(),
                self._covs[newest, :STATE_SIZE, :STATE_SIZE].copy())

    def snapshot_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Published state (6,) and covariance (6, 6) after the last row at or before ``t_s`` (the
        base if older), views."""
        index = max(self._index_at(t_s), self._lo)
        return self._states[index, :STATE_SIZE], self._covs[index, :STATE_SIZE, :STATE_SIZE]

    # ------------------------------------------------------------------ updates
    def reset(self, t_s: float, state: np.ndarray, cov: np.ndarray) -> None:
        """Forget everything; the given state at ``t_s`` becomes the base row."""
        self._offset += self._hi
        self._lo, self._hi = 0, 1
        self._times[0] = t_s
        self._increments[0] = 0.0
        self._states[0] = state
        self._covs[0] = cov
        self._base_state[:] = state
        self._base_cov[:] = cov
        self._visions.clear()
        self._newest_time_s = float(t_s)
        self._evict_after_s = float("inf")

    def append(self, t_s: float, left_delta_ticks: int, right_delta_ticks: int) -> list[VisionEvent]:
        """Predict through one encoder sample (``t_s`` later than every row) with these tick increments.

        Measurements attached to the previous row but captured at or after ``t_s`` move behind
        the new row, and are re-applied there. Returns the measurements whose decision changed.
        """
        if self._hi == self._times.shape[0]:
            self._compact()
        new = self._hi
        self._hi += 1
        visions = self._visions
        # sorted, so only the newest measurement can sit on the previous row with a later capture
        if visions and visions[-1].row == new - 1 + self._offset and visions[-1].t_capture_s >= t_s:
            self._times[new] = t_s
            self._increments[new] = (left_delta_ticks, right_delta_ticks)
            for event in reversed(visions):
                if event.row != new - 1 + self._offset or event.t_capture_s < t_s:
                    break
                event.row = new + self._offset
            # their order among themselves is unchanged, and they now sort after everything else
            revised = self._replay(new - 1)
        else:
            append_step(self._times, self._increments, self._states, self._covs, new, t_s,
                        left_delta_ticks, right_delta_ticks, self._consts)
            revised = []
        self._newest_time_s = t_s
        self._after_append(new, t_s)
        return revised

    def _after_append(self, new: int, t_s: float) -> None:
        """Evict rows, or schedule the next eviction, once row ``new`` (time ``t_s``) is appended."""
        if new - self._lo >= self._max_rows or t_s > self._evict_after_s:
            self._evict()
        elif new - self._lo == EVICT_BATCH_ROWS + 1:
            self._schedule_eviction()

    def append_run(self, t_in: np.ndarray, left_in: np.ndarray, right_in: np.ndarray, start: int,
                   reference: np.ndarray, limits: EncoderLimits, odom: np.ndarray,
                   odom_out: np.ndarray) -> int:
        """Append consecutive plain samples in one compiled call (see :func:`fusion.model.append_run`).

        ``t_in``, ``left_in``, ``right_in`` are sample times and cumulative tick counts (n,),
        ``reference`` the last accepted (t_s, left_ticks, right_ticks), ``limits`` the step rule's.
        Returns 0 when the first sample needs :meth:`append` (it moves a measurement behind it,
        or the arrays need compacting); the run ends after a sample that evicts rows or schedules
        an eviction, which is then done here as :meth:`append` does it.
        Returns the number of samples appended, as the newest rows.
        """
        capacity = self._times.shape[0]
        if self.empty or self._hi == capacity:
            return 0
        visions = self._visions
        if visions and visions[-1].row == self._hi - 1 + self._offset and visions[-1].t_capture_s >= t_in[start]:
            return 0
        lo = self._lo
        row_last = lo + self._max_rows                  # that row evicts
        if self._hi <= lo + EVICT_BATCH_ROWS + 1:
            row_last = min(row_last, lo + EVICT_BATCH_ROWS + 1)     # that row schedules an eviction
        count = append_run(self._times, self._increments, self._states, self._covs, self._hi, capacity,
                           row_last, t_in, left_in, right_in, start, t_in.shape[0], reference,
                           self._evict_after_s, limits.tick_modulus, limits.max_encoder_gap_s,
                           limits.max_ticks_per_s, limits.slack_ticks, self._consts, odom, odom_out)
        if count:
            self._hi += count
            self._newest_time_s = float(t_in[start + count - 1])
            self._after_append(self._hi - 1, self._newest_time_s)
        return count

    def restart_after_step(self, t_s: float, left_delta_ticks: int, right_delta_ticks: int,
                           position_var_m2: float) -> None:
        """Predict one step from the newest row, add ``position_var_m2`` to x and y, and restart there.

        For a step the ordinary rows cannot hold (the wheel travel over a long link gap, whose
        path is unknown): the result becomes the base of a new history at ``t_s``, as :meth:`reset`.
        """
        state, cov = self._step_from(self._hi - 1, left_delta_ticks, right_delta_ticks)
        cov = cov.copy()
        cov[X, X] += position_var_m2
        cov[Y, Y] += position_var_m2
        self.reset(t_s, state.copy(), cov)

    def newest_rows(self, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Times (count,), published states (count, 6) and covariances (count, 6, 6) of the newest rows, copies."""
        rows = slice(self._hi - count, self._hi)
        return (self._times[rows].copy(), self._states[rows, :STATE_SIZE].copy(),
                self._covs[rows, :STATE_SIZE, :STATE_SIZE].copy())

    def insert(self, event: VisionEvent) -> list[VisionEvent]:
        """Attach a measurement at its capture time and re-apply everything after it.

        The caller has checked ``event.t_capture_s >= oldest_replayable_time_s``. Sets
        ``event.row`` and ``event.result``; returns the *other* measurements whose decision changed.
        """
        index = self._index_at(event.t_capture_s)
        event.row = index + self._offset
        position = bisect.bisect_right(self._visions, event.key(), key=VisionEvent.key)
        self._visions.insert(position, event)
        last_in_row = position + 1 == len(self._visions) or self._visions[position + 1].row != event.row
        if last_in_row:
            # the snapshot of its row already holds everything before it: update it in place
            event.result = gated_update(self._states[index], self._covs[index], event.z, event.R,
                                        self._gate)
            return self._replay(index + 1)
        return [v for v in self._replay(index) if v is not event]

    # ------------------------------------------------------------------ internals
    def _index_at(self, t_s: float) -> int:
        """Array index of the last row with time <= t_s (``lo - 1`` if before the base)."""
        return self._lo + int(np.searchsorted(self._times[self._lo:self._hi], t_s, side="right")) - 1

    def _replay(self, first: int) -> list[VisionEvent]:
        """Recompute rows ``first .. hi-1`` from row ``first - 1``, re-applying their measurements.

        For the base row (``first == lo``) the step itself comes from the kept pre-measurement state.
        """
        revised: list[VisionEvent] = []
        first_row = first + self._offset
        start = bisect.bisect_left(self._visions, (first_row, -np.inf, -1), key=VisionEvent.key)
        index = first
        if first == self._lo:
            self._states[first] = self._base_state
            self._covs[first] = self._base_cov
            index = first + 1
        for event in self._visions[start:]:
            row_index = event.row - self._offset
            propagate(self._states, self._covs, self._increments, index, row_index + 1, self._consts)
            index = max(index, row_index + 1)
            before = event.result
            event.result = gated_update(self._states[row_index], self._covs[row_index], event.z,
                                        event.R, self._gate)
            if before is not None and before.accepted != event.result.accepted:
                revised.append(event)
        propagate(self._states, self._covs, self._increments, index, self._hi, self._consts)
        return revised

    def _evict(self) -> None:
        """Drop the rows older than the time window or beyond the row limit, keeping two or more."""
        horizon_s = self._newest_time_s - self._history_s
        lo, hi = self._lo, self._hi
        # The first base from which the row after it is inside the window (times increase) ...
        in_window = lo + int(np.searchsorted(self._times[lo + 1:hi], horizon_s, side="left"))
        # ... and within the row limit, keeping two rows or more.
        lo = max(lo, min(hi - 2, max(hi - self._max_rows, in_window)))
        if lo != self._lo:
            # the new base's state before its measurements: its step from the row before it
            self._base_state[:], self._base_cov[:] = self._step_from(lo - 1, *self._increments[lo])
            self._lo = lo
            first_kept = bisect.bisect_left(self._visions, (lo + self._offset, -np.inf, -1),
                                            key=VisionEvent.key)
            del self._visions[:first_kept]
        self._schedule_eviction()

    def _step_from(self, index: int, left_delta_ticks: float, right_delta_ticks: float
                   ) -> tuple[np.ndarray, np.ndarray]:
        """State and covariance one encoder step after row ``index`` (scratch views: copy to keep)."""
        self._scratch_states[0] = self._states[index]
        self._scratch_covs[0] = self._covs[index]
        self._scratch_increments[1] = (left_delta_ticks, right_delta_ticks)
        propagate(self._scratch_states, self._scratch_covs, self._scratch_increments, 1, 2, self._consts)
        return self._scratch_states[1], self._scratch_covs[1]

    def _schedule_eviction(self) -> None:
        """Due when the row a batch past the base falls out of the window."""
        batch_row = self._lo + EVICT_BATCH_ROWS
        self._evict_after_s = (float(self._times[batch_row]) + self._history_s
                               if batch_row < self._hi else float("inf"))

    def _compact(self) -> None:
        """Move the kept rows to the front of the arrays."""
        lo, hi = self._lo, self._hi
        count = hi - lo
        for array in (self._times, self._increments, self._states, self._covs):
            array[:count] = array[lo:hi]
        self._offset += lo
        self._lo, self._hi = 0, count

"""Ordering of the MCU's EncoderReports: new, lost in between, duplicated, or late.

The MCU numbers its reports with a wrapping u16 ``seq`` (+1 per report) and stamps each with its
microsecond clock at the sampling instant. A transport that repeats or reorders frames (a TCP
bridge reconnecting, a buggy firmware retransmitting) must not make the host deliver a sample
twice or step time backwards, nor count a repeat as a wrap-around of 65535 lost samples.

A report is *old* when its ``seq`` is at most :data:`REORDER_WINDOW` - 1 behind the newest report
accepted and it matches what was seen: a ``duplicate`` repeats an accepted report's ``seq`` with
the very same timestamp; an ``out_of_order`` report has a ``seq`` that was skipped (it was counted
lost when the gap was seen, and it stays lost: samples after it were already delivered) and a
timestamp between those of the reports either side of the gap. A gap of at least
:data:`REORDER_WINDOW` reports, more than the MCU time since the newest one can hold (less than
half of it), is a ``restart``: the sequence started over while
the MCU clock ran on, as after a reset that does not restart the timer. Anything else is ``new``:
its gap (reports skipped) is returned, and the caller, which also sees the clock, decides whether a
backwards timestamp is a reset or a clock jump. Requiring a match keeps an MCU that rebooted soon after its previous
boot (seq and timestamps restarting just behind the old ones) from being taken for repeats.

No I/O, no clocks: the link calls :meth:`ReportOrder.classify` then :meth:`ReportOrder.accept`.
"""

from __future__ import annotations

import enum
from collections import deque

SEQ_MODULUS = 2**16
MCU_CLOCK_MODULUS = 2**32
# How far behind the newest report a repeated or late one may be and still be recognised as such,
# in reports (320 ms at 200 Hz): far beyond any serial or USB reordering, short enough that a
# reboot soon after the previous one is not mistaken for a burst of late reports.
REORDER_WINDOW = 64


class Order(str, enum.Enum):  # noqa: UP042 (the values are the counter names)
    """What an EncoderReport is relative to the ones before it."""

    NEW = "new"
    DUPLICATE = "duplicate"
    OUT_OF_ORDER = "out_of_order"
    RESTART = "restart"        # seq jumped further than the time since the newest report allows


class ReportOrder:
    """Classifies EncoderReports by ``seq`` and MCU time; see the module docstring.

    Attributes
    ----------
    sample_period_us : int
        The MCU's sample period (from its McuHello), microseconds: a gap of ``g`` reports needs
        about ``(g + 1)`` periods of MCU time; a large one with less than half that is ``RESTART``
        (large: a burst of a few frames sent back to back must not count).
    """

    def __init__(self, sample_period_us: int = 5000) -> None:
        self.sample_period_us = max(int(sample_period_us), 1)
        self.restart()

    def restart(self) -> None:
        """Forget every report (after an MCU reset: its sequence starts over)."""
        self._newest_seq: int | None = None
        self._newest_time_us = 0
        self._seen: dict[int, int] = {}                   # seq -> timestamp of the window's accepted reports
        self._seen_order: deque[int] = deque()
        self._skipped: dict[int, tuple[int, int]] = {}    # seq -> timestamps of the reports around its gap

    @property
    def newest_seq(self) -> int | None:
        """The seq of the newest accepted report, None before the first."""
        return self._newest_seq

    @property
    def newest_time_us(self) -> int:
        """The MCU timestamp of the newest accepted report, microseconds (0 before the first)."""
        return self._newest_time_us

    def classify(self, seq: int, mcu_time_us: int) -> tuple[Order, int | None]:
        """(order, gap) of a report; gap = reports skipped before it (None for the first one).

        The gap is only meaningful for ``Order.NEW`` (0 otherwise). An ``OUT_OF_ORDER`` report is
        remembered as arrived, so a further copy of it is a ``DUPLICATE``.
        """
        if self._newest_seq is None:
            return Order.NEW, None
        if (self._newest_seq - seq) % SEQ_MODULUS < REORDER_WINDOW:
            if self._seen.get(seq) == mcu_time_us:
                return Order.DUPLICATE, 0
            around = self._skipped.get(seq)
            if around is not None and _between(around[0], mcu_time_us, around[1]):
                del self._skipped[seq]
                self._remember(seq, mcu_time_us)          # a further copy of it is a duplicate
                return Order.OUT_OF_ORDER, 0
        gap = (seq - self._newest_seq - 1) % SEQ_MODULUS
        step_us = (mcu_time_us - self._newest_time_us) % MCU_CLOCK_MODULUS
        if (gap >= REORDER_WINDOW and step_us < MCU_CLOCK_MODULUS // 2
                and 2 * step_us < (gap + 1) * self.sample_period_us):
            # Far more reports missing than the MCU could have sent meanwhile: its sequence
            # started over while its clock ran on (a reset that does not restart the timer).
            return Order.RESTART, gap
        return Order.NEW, gap

    def accept(self, seq: int, mcu_time_us: int) -> None:
        """Make a ``NEW`` report the newest one (call after :meth:`classify`)."""
        if self._newest_seq is not None:
            gap = (seq - self._newest_seq - 1) % SEQ_MODULUS
            around = (self._newest_time_us, mcu_time_us)
            for i in range(max(0, gap - REORDER_WINDOW), gap):    # only the window's can still arrive
                self._skipped[(self._newest_seq + 1 + i) % SEQ_MODULUS] = around
        self._newest_seq, self._newest_time_us = seq, mcu_time_us
        self._remember(seq, mcu_time_us)
        if self._skipped:
            self._skipped = {s: t for s, t in self._skipped.items() if (seq - s) % SEQ_MODULUS < REORDER_WINDOW}

    def _remember(self, seq: int, mcu_time_us: int) -> None:
        self._seen[seq] = mcu_time_us
        self._seen_order.append(seq)
        if len(self._seen_order) > REORDER_WINDOW:
            old = self._seen_order.popleft()
            newest = seq if self._newest_seq is None else self._newest_seq
            if (newest - old) % SEQ_MODULUS >= REORDER_WINDOW:   # not re-seen meanwhile
                self._seen.pop(old, None)


def _between(low_us: int, time_us: int, high_us: int) -> bool:
    """low < time < high on the wrapping u32 MCU clock."""
    return 0 < (time_us - low_us) % MCU_CLOCK_MODULUS < (high_us - low_us) % MCU_CLOCK_MODULUS

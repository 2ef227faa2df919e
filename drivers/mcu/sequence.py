"""Ordering of the MCU's EncoderReports: new, lost in between, duplicated, or late.

The MCU numbers its reports with a wrapping u16 ``seq`` (+1 per report) and stamps each with its
microsecond clock at the sampling instant. A transport that repeats or reorders frames (a TCP
bridge reconnecting, a buggy firmware retransmitting) must not make the host deliver a sample
twice or step time backwards, nor count a repeat as a wrap-around of 65535 lost samples.

A report is *old* when its ``seq`` is at most :data:`REORDER_WINDOW` - 1 behind the newest report
accepted and its timestamp is not later than the newest one's, by no more than the time that many
sample periods take (twice over, for a firmware with jittery stamps). An old report is a
``duplicate`` when a report with its ``seq`` was accepted, ``out_of_order`` when its ``seq`` had
been skipped (it was counted lost when the gap was seen, and it stays lost: its time is behind the
samples already delivered). Anything else is ``new``; its gap (reports skipped) is returned, and
the caller (which also sees the clock) decides whether a discontinuity is a reset.

No I/O, no clocks: the link calls :meth:`ReportOrder.classify` then :meth:`ReportOrder.accept`.
"""

from __future__ import annotations

import enum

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


class ReportOrder:
    """Classifies EncoderReports by ``seq`` and MCU time; see the module docstring.

    Parameters
    ----------
    sample_period_us : int
        The MCU's sample period (from its McuHello), microseconds.
    """

    def __init__(self, sample_period_us: int = 5000) -> None:
        self.sample_period_us = max(int(sample_period_us), 1)
        self.restart()

    def restart(self) -> None:
        """Forget every report (after an MCU reset: its sequence starts over)."""
        self._newest_seq: int | None = None
        self._newest_time_us = 0
        self._skipped: set[int] = set()      # seqs within the window that never arrived

    @property
    def newest_seq(self) -> int | None:
        """The seq of the newest accepted report, None before the first."""
        return self._newest_seq

    def classify(self, seq: int, mcu_time_us: int) -> tuple[Order, int | None]:
        """(order, gap) of a report; gap = reports skipped before it (None for the first one).

        The gap is only meaningful for ``Order.NEW`` (0 otherwise). An ``OUT_OF_ORDER`` report is
        remembered as arrived, so a further copy of it is a ``DUPLICATE``.
        """
        if self._newest_seq is None:
            return Order.NEW, None
        behind = (self._newest_seq - seq) % SEQ_MODULUS
        if behind < REORDER_WINDOW:
            earlier_us = (self._newest_time_us - mcu_time_us) % MCU_CLOCK_MODULUS
            if earlier_us <= 2 * (behind + 1) * self.sample_period_us:
                if seq in self._skipped:
                    self._skipped.discard(seq)           # a second copy of it is a duplicate
                    return Order.OUT_OF_ORDER, 0
                return Order.DUPLICATE, 0
        return Order.NEW, (seq - self._newest_seq - 1) % SEQ_MODULUS

    def accept(self, seq: int, mcu_time_us: int) -> None:
        """Make a ``NEW`` report the newest one (call after :meth:`classify`)."""
        if self._newest_seq is not None:
            gap = (seq - self._newest_seq - 1) % SEQ_MODULUS
            if gap:
                first = max(0, gap - REORDER_WINDOW)          # only the window's can still arrive
                self._skipped.update((self._newest_seq + 1 + i) % SEQ_MODULUS for i in range(first, gap))
        self._skipped.discard(seq)
        self._newest_seq, self._newest_time_us = seq, mcu_time_us
        if self._skipped:
            self._skipped = {s for s in self._skipped if (seq - s) % SEQ_MODULUS < REORDER_WINDOW}

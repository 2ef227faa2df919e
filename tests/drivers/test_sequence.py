"""drivers/mcu/sequence.py on its own: repeated, late, lost and restarted report sequences."""

from robotd.drivers.mcu.sequence import REORDER_WINDOW, Order, ReportOrder

PERIOD_US = 5000


def feed(order: ReportOrder, reports) -> list[tuple[Order, int | None]]:
    """Classify each (seq, time_us); accept the new ones, as the link does."""
    results = []
    for seq, time_us in reports:
        result = order.classify(seq, time_us)
        if result[0] is Order.NEW:
            order.accept(seq, time_us)
        results.append(result)
    return results


def stream(first_seq: int, count: int, first_time_us: int = 1000):
    return [((first_seq + i) % 2**16, (first_time_us + i * PERIOD_US) % 2**32) for i in range(count)]


def test_a_continuous_stream_across_both_wraps_is_all_new_without_gaps():
    reports = stream(2**16 - 5, 10, 2**32 - 3 * PERIOD_US)
    assert feed(ReportOrder(PERIOD_US), reports) == [(Order.NEW, None)] + [(Order.NEW, 0)] * 9


def test_repeats_of_any_recent_report_are_duplicates_and_late_ones_out_of_order_once():
    order = ReportOrder(PERIOD_US)
    reports = stream(100, 20)
    feed(order, reports[:5] + reports[7:20])                  # seqs 105 and 106 go missing
    assert order.classify(*reports[19]) == (Order.DUPLICATE, 0)
    assert order.classify(*reports[3]) == (Order.DUPLICATE, 0)
    assert order.classify(*reports[5]) == (Order.OUT_OF_ORDER, 0)
    assert order.classify(*reports[5]) == (Order.DUPLICATE, 0)    # a second copy of the late one
    assert order.classify(*reports[6]) == (Order.OUT_OF_ORDER, 0)


def test_a_gap_is_counted_once_and_a_report_with_the_right_seq_but_another_time_is_new():
    order = ReportOrder(PERIOD_US)
    feed(order, stream(0, 10))
    assert order.classify(13, 1000 + 13 * PERIOD_US) == (Order.NEW, 3)
    # seq 5 again, but not the report seen: an MCU rebooted soon after its previous boot
    assert order.classify(5, 1000 + 5 * PERIOD_US + 37)[0] is Order.NEW


def test_reports_beyond_the_window_are_not_taken_for_repeats():
    order = ReportOrder(PERIOD_US)
    reports = stream(0, REORDER_WINDOW + 10)
    feed(order, reports)
    assert order.classify(*reports[5])[0] is not Order.DUPLICATE


def test_a_sequence_restart_while_the_clock_runs_on_is_a_restart_and_a_long_loss_is_not():
    order = ReportOrder(PERIOD_US)
    feed(order, stream(0, 500))
    newest_time_us = 1000 + 499 * PERIOD_US
    assert order.classify(0, newest_time_us + PERIOD_US)[0] is Order.RESTART
    # 200 reports lost while unplugged for a second: a gap, not a restart
    assert order.classify(700, newest_time_us + 201 * PERIOD_US) == (Order.NEW, 200)
    # a few reports sent back to back (a burst) are not a restart either
    assert order.classify(503, newest_time_us + PERIOD_US) == (Order.NEW, 3)


def test_restart_forgets_everything():
    order = ReportOrder(PERIOD_US)
    feed(order, stream(0, 10))
    order.restart()
    assert order.newest_seq is None and order.classify(3, 1000 + 3 * PERIOD_US) == (Order.NEW, None)

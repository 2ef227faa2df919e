"""Waiting on a condition in tests that talk to threads, ptys and sockets.

Conditions are polled, never slept for a fixed time, with a generous deadline: the tests run on
loaded two-core machines, where a thread may be scheduled late by hundreds of milliseconds.
"""

import time

WAIT_S = 15.0


def wait_until(predicate, timeout_s: float = WAIT_S) -> bool:
    """Poll ``predicate()`` every 10 ms until it is true or ``timeout_s`` passed; its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return bool(predicate())

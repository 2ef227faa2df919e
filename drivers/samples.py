"""Messages produced at the hardware edge: encoder samples and camera frames.

Every time is seconds on the host's monotonic clock (``time.monotonic()``), which is the one clock
the daemon, the recorder and the simulator share on a machine. Units are in the field names.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robotd.fusion import encoder_step

# Cumulative tick counters are unsigned 32-bit on the wire and wrap; consumers take differences
# with :func:`tick_delta`, which is exact as long as fewer than 2**31 ticks pass between samples.
TICK_MODULUS = 2**32


def tick_delta(new_ticks: int, old_ticks: int) -> int:
    """Signed tick increment between two wrapping cumulative counts (the estimator's rule,
    :func:`robotd.fusion.encoder_step.tick_delta`, at the wire's modulus)."""
    return encoder_step.tick_delta(new_ticks, old_ticks, TICK_MODULUS)


@dataclass(frozen=True, slots=True)
class EncoderSample:
    """One encoder reading from the MCU.

    Attributes
    ----------
    t_s : float
        Sampling instant mapped to the host monotonic clock, seconds (what odometry integrates).
    left_ticks, right_ticks : int
        Cumulative tick counts, unsigned 32-bit, wrapping (see :func:`tick_delta`).
    seq : int
        MCU sequence number (wraps at 2**16).
    mcu_time_us : int
        The MCU's own timestamp of the sampling instant, microseconds (wraps at 2**32).
    t_received_s : float
        When the bytes carrying it were read from the port, host monotonic seconds; always
        >= ``t_s`` except while the clock mapping slews (see ``drivers/mcu/clock.py``). The
        difference is the transport latency; the log records both.
    """

    t_s: float
    left_ticks: int
    right_ticks: int
    seq: int = 0
    mcu_time_us: int = 0
    t_received_s: float = float("nan")


@dataclass(frozen=True, slots=True)
class Frame:
    """One grey camera image.

    Attributes
    ----------
    t_capture_s : float
        Exposure time on the host monotonic clock (from the V4L2 buffer timestamp), seconds.
    image : ndarray, shape (height_px, width_px), uint8
        Grey image.
    seq : int
        Frame counter of the source.
    t_received_s : float
        When the frame reached the process, seconds; always >= ``t_capture_s``.
    """

    t_capture_s: float
    image: np.ndarray
    seq: int = 0
    t_received_s: float = float("nan")

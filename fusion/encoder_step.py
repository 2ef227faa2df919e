"""The one rule for whether an encoder sample may follow the previous one, and its tick increments.

Used by :class:`fusion.estimator.Estimator` (per sample, in Python), by the compiled batch path
:func:`fusion.model.append_run` (which compiles these same functions with numba) and, for the
modular difference, by ``robotd.drivers.samples.tick_delta``. It is plain arithmetic on purpose, so
that one source serves the interpreter and the kernels and both give the same bits. No numba
import here: the drivers use :func:`tick_delta` without loading the kernels.

Convention everywhere in fusion: left before right, and the names say whether a value is a
cumulative tick count (``left_ticks``) or an increment between two samples (``left_delta_ticks``).
"""

from __future__ import annotations

from typing import NamedTuple

# A wheel may exceed max_wheel_speed_mps briefly (wheel spin, a bump), and each count is quantised,
# so allow this factor over the limit plus this many ticks before calling an increment a glitch.
TICK_JUMP_SPEED_MARGIN = 1.5
TICK_JUMP_SLACK_TICKS = 2.0

#: What :func:`step_problem` returns; ``STEP_REASONS[code]`` is the rejection reason counted.
STEP_OK, STEP_TIME_BACKWARDS, STEP_TIME_REPEATED, STEP_TIME_JUMP, STEP_TICK_JUMP = range(5)
STEP_REASONS: tuple[str | None, ...] = (None, "time_backwards", "time_repeated", "time_jump", "tick_jump")


class EncoderLimits(NamedTuple):
    """What makes a step between two encoder samples plausible.

    Attributes
    ----------
    tick_modulus : int
        Cumulative tick counters wrap at this value (2**32 for the MCU's uint32 counters).
    max_encoder_gap_s : float
        Longest plausible interval between two samples, seconds; longer is a ``time_jump``.
    max_ticks_per_s : float
        Largest plausible tick rate of a wheel (its top speed with a margin), ticks per second.
    slack_ticks : float
        Ticks allowed on top of ``max_ticks_per_s * dt`` (quantisation).
    """

    tick_modulus: int
    max_encoder_gap_s: float
    max_ticks_per_s: float
    slack_ticks: float = TICK_JUMP_SLACK_TICKS

    @classmethod
    def from_wheel(cls, tick_modulus: int, max_encoder_gap_s: float, max_wheel_speed_mps: float,
                   metres_per_tick: float) -> EncoderLimits:
        """Limits for a wheel whose top speed is ``max_wheel_speed_mps`` (times the margin)."""
        return cls(tick_modulus, max_encoder_gap_s,
                   max_wheel_speed_mps * TICK_JUMP_SPEED_MARGIN / metres_per_tick)


def tick_delta(new_ticks: int, old_ticks: int, tick_modulus: int) -> int:
    """Signed tick increment between two cumulative counts wrapping at ``tick_modulus``.

    Exact while fewer than ``tick_modulus / 2`` ticks pass between the two counts. Python's
    sign convention for ``%`` (numba's follows it) makes the result lie in
    ``[-tick_modulus / 2, tick_modulus / 2)``.
    """
    half = tick_modulus // 2
    return (new_ticks - old_ticks + half) % tick_modulus - half


def step_problem(dt_s: float, left_delta_ticks: int, right_delta_ticks: int, max_encoder_gap_s: float,
                 max_ticks_per_s: float, slack_ticks: float) -> int:
    """Whether a sample ``dt_s`` after the previous one, with these increments, is plausible.

    Parameters
    ----------
    dt_s : float
        Time since the previous accepted sample, seconds.
    left_delta_ticks, right_delta_ticks : int
        Increments from :func:`tick_delta`.
    max_encoder_gap_s, max_ticks_per_s, slack_ticks
        The fields of :class:`EncoderLimits` (scalars, so that numba kernels can call this).

    Returns
    -------
    int
        ``STEP_OK``, or the code of the first problem found (time before ticks).
    """
    if dt_s < 0.0:
        return STEP_TIME_BACKWARDS
    if dt_s == 0.0:
        return STEP_TIME_REPEATED
    if not dt_s <= max_encoder_gap_s:
        return STEP_TIME_JUMP
    limit = max_ticks_per_s * dt_s + slack_ticks
    if abs(left_delta_ticks) > limit or abs(right_delta_ticks) > limit:
        return STEP_TICK_JUMP
    return STEP_OK


__all__ = ["EncoderLimits", "STEP_OK", "STEP_REASONS", "STEP_TICK_JUMP", "STEP_TIME_BACKWARDS",
           "STEP_TIME_JUMP", "STEP_TIME_REPEATED", "TICK_JUMP_SLACK_TICKS", "TICK_JUMP_SPEED_MARGIN",
           "step_problem", "tick_delta"]

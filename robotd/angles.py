"""The angle-wrap rule of robotd: angles folded into [-pi, pi).

A leaf module (it imports nothing of robotd), like :mod:`robotd.errors`, so that every layer may
use it: ``robotd.fusion`` and ``robotd.vision`` at the bottom (which may not import each other),
the simulator in ``robotd.drivers`` and the tools.

:func:`wrap_angle` is plain arithmetic on purpose: the same function works on a float, on a numpy
array (element by element) and inside a numba kernel, where :mod:`robotd.fusion.model` compiles it
(numba's float ``%`` follows Python's sign convention, as numpy's does, so all three give the same
bits). It rounds once. :func:`wrap_angle_exact` is the same fold for one Python float without any
rounding (IEEE remainder), for values that are compared or stored as given (a configured initial
yaw, the simulator's truth, a gate on a yaw difference). The two differ in the last bit for some
angles, and every log and figure was made with the one each place uses, so neither replaces the
other.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np

_Angle = TypeVar("_Angle", float, np.ndarray)


def wrap_angle(angle_rad: _Angle) -> _Angle:
    """Angle folded into [-pi, pi), radians.

    Parameters
    ----------
    angle_rad : float or ndarray
        Any angle(s), radians.

    Returns
    -------
    float or ndarray
        The same angle(s) plus a multiple of 2 pi, in [-pi, pi) up to round-off (the sum with pi
        is rounded, so an input within an ulp of an odd multiple of pi may come back as +pi).
    """
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def wrap_angle_exact(angle_rad: float) -> float:
    """One angle folded into [-pi, pi] exactly (``math.remainder``: no rounding), radians."""
    return math.remainder(angle_rad, 2.0 * math.pi)


__all__ = ["wrap_angle", "wrap_angle_exact"]

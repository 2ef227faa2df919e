"""The one angle-wrap rule of robotd: angles folded into [-pi, pi).

A leaf module (it imports nothing of robotd), like :mod:`robotd.errors`, so that every layer may
use it: ``robotd.fusion`` and ``robotd.vision`` at the bottom (which may not import each other),
the simulator in ``robotd.drivers`` and the tools. It is plain arithmetic on purpose: the same
function works on a float, on a numpy array (element by element) and inside a numba kernel, where
:mod:`robotd.fusion.model` compiles it (numba's float ``%`` follows Python's sign convention, as
numpy's does, so all three give the same bits).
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


__all__ = ["wrap_angle"]

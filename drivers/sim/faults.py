"""Fault specifications for the simulator: parsed from ``--fault`` flags or typed on stdin.

A fault is ``KIND[:ARG][@AT_S]``: what goes wrong, an optional amount, and optionally when
(seconds after the simulator started; without ``@`` it happens at once).

====================  =================================  =========================================
kind                  ARG (default; accepted range)      effect
====================  =================================  =========================================
``garbage``           bytes (64; 1-65536)                random bytes on the serial line
``bad-crc``           —                                  one encoder frame with a wrong CRC
``oversize``          bytes (600; 1-65536)               a frame far above the size limit
``truncated``         —                                  half an encoder frame
``unknown-type``      —                                  a frame of an undefined type
``protocol-version``  MAJOR.MINOR (2.0; each 0-255)      firmware reflashed: re-enumerates with it
``unplug``            s until replug (1.0; <= 3600)      close the pty, replug after ARG s
``mcu-reset``         cause: power_on/brownout/watchdog  reboot: ticks, clock, seq restart
``clock-jump``        seconds, -2147.48..2147.48 (1.0)   MCU clock jumps without a reset
``drop``              frames (5; 1-1000000)              the next ARG frames are not sent
``freeze``            seconds (1.0; <= 3600)             camera repeats its last frame
``no-frames``         seconds (1.0; <= 3600)             camera delivers nothing
``wrong-size``        frames (5; 1-1000000)              frames at half width and height
``vision-outliers``   seconds (2.0; <= 3600)             frames rendered 10 deg off in yaw
====================  =================================  =========================================

Every number must be finite and in its range, and ``@AT_S`` at most :data:`MAX_AT_S`: a fault the
simulator cannot carry out is refused when it is parsed or scheduled (:class:`FaultSpecError`),
not when its time comes. A clock jump is bounded by half the wrap of the MCU's 32-bit microsecond
clock (2**31 us): a longer one reads, modulo the wrap, as a jump the other way. ``vision-outliers``
renders the frames exposed in the next ARG seconds from the true pose turned by
:data:`~drivers.sim.camera.OUTLIER_YAW_RAD` (10 deg), then truthfully again.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from robotd.errors import RobotdError

# kind -> (type of ARG, default ARG)
FAULT_KINDS: dict[str, tuple[type, int | float | str | None]] = {
    "garbage": (int, 64),
    "bad-crc": (type(None), None),
    "oversize": (int, 600),
    "truncated": (type(None), None),
    "unknown-type": (type(None), None),
    "protocol-version": (str, "2.0"),
    "unplug": (float, 1.0),
    "mcu-reset": (str, "power_on"),
    "clock-jump": (float, 1.0),
    "drop": (int, 5),
    "freeze": (float, 1.0),
    "no-frames": (float, 1.0),
    "wrong-size": (int, 5),
    "vision-outliers": (float, 2.0),
}
# kind -> (lowest, highest) accepted numeric ARG, both included
_ARG_RANGES: dict[str, tuple[float, float]] = {
    "garbage": (1, 65536),
    "oversize": (1, 65536),
    "unplug": (0.001, 3600.0),
    "clock-jump": (-2**31 / 1e6, (2**31 - 1) / 1e6),
    "drop": (1, 1_000_000),
    "freeze": (0.001, 3600.0),
    "no-frames": (0.001, 3600.0),
    "wrong-size": (1, 1_000_000),
    "vision-outliers": (0.001, 3600.0),
}
CAMERA_FAULTS = frozenset({"drop", "freeze", "no-frames", "wrong-size", "vision-outliers"})
"""The kinds that need the simulated camera."""
MAX_AT_S = 1e6
"""Latest time a fault may be scheduled at, seconds after start (11.6 days)."""
_RESET_CAUSES = ("power_on", "brownout", "watchdog")
_SPEC = re.compile(r"^(?P<kind>[a-z-]+)(?::(?P<arg>[^@]+))?(?:@(?P<at>[^@]+))?$")


class FaultSpecError(RobotdError, ValueError):
    """A fault specification that cannot be used; the message quotes it and says why."""


@dataclass(frozen=True)
class Fault:
    """One fault: ``kind`` from :data:`FAULT_KINDS`, its argument, and when (None = now)."""

    kind: str
    arg: int | float | str | None
    at_s: float | None = None

    def __str__(self) -> str:
        text = self.kind if self.arg is None else f"{self.kind}:{self.arg}"
        return text if self.at_s is None else f"{text}@{self.at_s:g}"


def parse_fault(spec: str) -> Fault:
    """Parse ``KIND[:ARG][@AT_S]``.

    Raises
    ------
    FaultSpecError
        Unknown kind, an argument of the wrong type or range, or a bad time.
    """
    match = _SPEC.match(spec.strip())
    if match is None:
        raise FaultSpecError(f"fault {spec!r}: expected KIND[:ARG][@SECONDS], e.g. 'drop:10@5'")
    kind, arg_text, at_text = match["kind"], match["arg"], match["at"]
    if kind not in FAULT_KINDS:
        raise FaultSpecError(f"fault {spec!r}: unknown kind {kind!r}; one of {', '.join(FAULT_KINDS)}")
    arg_type, default = FAULT_KINDS[kind]
    arg: int | float | str | None = default
    if arg_text is not None:
        if arg_type is type(None):
            raise FaultSpecError(f"fault {spec!r}: {kind} takes no argument")
        try:
            arg = int(arg_text) if arg_type is int else float(arg_text) if arg_type is float else arg_text
        except ValueError:
            expected = "an integer" if arg_type is int else "a number"
            raise FaultSpecError(f"fault {spec!r}: argument {arg_text!r} is not {expected}") from None
    at_s = None
    if at_text is not None:
        try:
            at_s = float(at_text)
        except ValueError:
            raise FaultSpecError(f"fault {spec!r}: time {at_text!r} is not a number of seconds") from None
    return check_fault(Fault(kind, arg, at_s), spec)


def check_fault(fault: Fault, spec: str | None = None) -> Fault:
    """``fault`` itself if the simulator can carry it out (see the module docstring's ranges).

    Raises
    ------
    FaultSpecError
        Unknown kind, an argument of the wrong type or out of range, or a time that is not finite,
        negative or later than :data:`MAX_AT_S`; the message quotes ``spec`` (default: the fault).
    """
    where = f"fault {spec if spec is not None else str(fault)!r}"
    kind, arg, at_s = fault.kind, fault.arg, fault.at_s
    if kind not in FAULT_KINDS:
        raise FaultSpecError(f"{where}: unknown kind {kind!r}; one of {', '.join(FAULT_KINDS)}")
    arg_type = FAULT_KINDS[kind][0]
    if arg_type is float and type(arg) is int:
        arg = float(arg)
    if type(arg) is not arg_type:
        raise FaultSpecError(f"{where}: argument {arg!r} is not of type {arg_type.__name__}")
    if kind == "protocol-version" and not (re.fullmatch(r"\d{1,3}\.\d{1,3}", str(arg))
                                           and all(int(part) <= 255 for part in str(arg).split("."))):
        raise FaultSpecError(f"{where}: version must be MAJOR.MINOR, each 0-255, e.g. 2.0")
    if kind == "mcu-reset" and arg not in _RESET_CAUSES:
        raise FaultSpecError(f"{where}: reset cause must be one of {', '.join(_RESET_CAUSES)}")
    if kind in _ARG_RANGES and isinstance(arg, (int, float)):
        low, high = _ARG_RANGES[kind]
        if not (math.isfinite(arg) and low <= arg <= high):
            raise FaultSpecError(f"{where}: argument must be a finite number from {low:g} to {high:g}, got {arg!r}")
    if at_s is not None and not (math.isfinite(at_s) and 0 <= at_s <= MAX_AT_S):
        raise FaultSpecError(f"{where}: time must be 0 .. {MAX_AT_S:g} seconds after start, got {at_s!r}")
    return Fault(kind, arg, at_s)

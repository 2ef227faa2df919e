"""Fault specifications for the simulator: parsed from ``--fault`` flags or typed on stdin.

A fault is ``KIND[:ARG][@AT_S]``: what goes wrong, an optional amount, and optionally when
(seconds after the simulator started; without ``@`` it happens at once).

====================  =================================  =========================================
kind                  ARG (default)                      effect
====================  =================================  =========================================
``garbage``           bytes (64)                         random bytes on the serial line
``bad-crc``           —                                  one encoder frame with a wrong CRC
``oversize``          bytes (600)                        a frame far above the size limit
``truncated``         —                                  half an encoder frame
``unknown-type``      —                                  a frame of an undefined type
``protocol-version``  MAJOR.MINOR (2.0)                  firmware reflashed: re-enumerates with it
``unplug``            seconds until replug (1.0)         close the pty, replug after ARG s
``mcu-reset``         cause: power_on/brownout/watchdog  reboot: ticks, clock, seq restart
``clock-jump``        seconds, may be negative (1.0)     MCU clock jumps without a reset
``drop``              frames (5)                         the next ARG frames are not sent
``freeze``            seconds (1.0)                      camera repeats its last frame
``no-frames``         seconds (1.0)                      camera delivers nothing
``wrong-size``        frames (5)                         frames at half width and height
====================  =================================  =========================================
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from robotd.errors import RobotdError

# kind -> (type of ARG, default ARG)
FAULT_KINDS: dict[str, tuple[type, object]] = {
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
}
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
            arg = arg_type(arg_text)
        except ValueError:
            expected = "an integer" if arg_type is int else "a number"
            raise FaultSpecError(f"fault {spec!r}: argument {arg_text!r} is not {expected}") from None
    if kind == "protocol-version" and not re.fullmatch(r"\d{1,3}\.\d{1,3}", str(arg)):
        raise FaultSpecError(f"fault {spec!r}: version must be MAJOR.MINOR, e.g. 2.0")
    if kind == "mcu-reset" and arg not in _RESET_CAUSES:
        raise FaultSpecError(f"fault {spec!r}: reset cause must be one of {', '.join(_RESET_CAUSES)}")
    if isinstance(arg, (int, float)) and kind != "clock-jump" and not (math.isfinite(arg) and arg > 0):
        raise FaultSpecError(f"fault {spec!r}: argument must be > 0")
    if kind == "clock-jump" and not math.isfinite(arg):
        raise FaultSpecError(f"fault {spec!r}: argument must be finite")
    at_s = None
    if at_text is not None:
        try:
            at_s = float(at_text)
        except ValueError:
            raise FaultSpecError(f"fault {spec!r}: time {at_text!r} is not a number of seconds") from None
        if not (math.isfinite(at_s) and at_s >= 0):
            raise FaultSpecError(f"fault {spec!r}: time must be >= 0 seconds")
    return Fault(kind, arg, at_s)

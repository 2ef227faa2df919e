"""Teleop key handling for ``robotctl teleop``: key events and time in, velocity commands out.

A terminal reports key presses, never releases: while a key is held it repeats the key (after the
keyboard's repeat delay, typically 0.25-0.66 s, then every 25-40 ms). So a key counts as held until
no repeat came for ``first_repeat_s`` after the first press, or for ``repeat_gap_s`` once it repeats;
then the robot is stopped. While held, the command is renewed every ``renew_s`` with a
time-to-live ``ttl_s``, so the daemon stops the robot by itself when robotctl dies.

Everything here is a pure function of its inputs (:func:`step`, :func:`decode_keys`), which the
tests drive directly; ``tools/robotctl_teleop.py`` does the terminal and the socket.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

MOTION_KEYS: dict[str, tuple[int, int]] = {
    "up": (1, 0), "w": (1, 0), "down": (-1, 0), "s": (-1, 0),
    "left": (0, 1), "a": (0, 1), "right": (0, -1), "d": (0, -1),
}
"""Key -> (sign of linear speed, sign of angular speed); left turns are positive (counter-clockwise)."""

STOP_KEYS = frozenset({"space", "k"})
QUIT_KEYS = frozenset({"q", "ctrl-c", "eof"})
FASTER_KEYS = frozenset({"+", "="})
SLOWER_KEYS = frozenset({"-", "_"})


@dataclass(frozen=True)
class TeleopSettings:
    """Speeds and timing of teleop (m/s, rad/s, s)."""

    linear_mps: float = 0.2
    angular_radps: float = 0.8
    ttl_s: float = 0.5
    renew_s: float = 0.1
    first_repeat_s: float = 0.7
    repeat_gap_s: float = 0.2
    scale_step: float = 1.25
    min_scale: float = 0.25
    max_scale: float = 4.0


@dataclass(frozen=True)
class TeleopState:
    """What is held: the key (None: nothing), when it was last seen, whether it repeats, the speed scale."""

    key: str | None = None
    last_key_s: float = 0.0
    repeating: bool = False
    scale: float = 1.0
    last_sent_s: float = float("-inf")
    quit: bool = False


@dataclass(frozen=True)
class Velocity:
    """A command to send now: ``velocity`` with these speeds and ``ttl_s`` (zero speeds: stop)."""

    linear_mps: float
    angular_radps: float
    ttl_s: float

    @property
    def is_stop(self) -> bool:
        return self.linear_mps == 0.0 and self.angular_radps == 0.0


def motion(state: TeleopState, settings: TeleopSettings) -> tuple[float, float]:
    """The (linear m/s, angular rad/s) the held key asks for (zeros when nothing is held)."""
    if state.key is None:
        return 0.0, 0.0
    linear_sign, angular_sign = MOTION_KEYS[state.key]
    return (linear_sign * settings.linear_mps * state.scale, angular_sign * settings.angular_radps * state.scale)


def step(state: TeleopState, key: str | None, now_s: float,
         settings: TeleopSettings = TeleopSettings()) -> tuple[TeleopState, Velocity | None]:
    """Advance teleop by one key event (``key``) or one tick of time (``key=None``).

    Parameters
    ----------
    state : TeleopState
        The state returned by the previous call (``TeleopState()`` at first).
    key : str or None
        A name from :func:`decode_keys`, or None when only time passed.
    now_s : float
        Monotonic time, s.

    Returns
    -------
    (TeleopState, Velocity or None)
        The new state and the command to send now, if any. After a quit key the state has
        ``quit=True`` and the command is a stop.
    """
    before = motion(state, settings)
    if key in QUIT_KEYS:
        return replace(state, key=None, quit=True), _send(replace(state, key=None), now_s, settings)[1]
    if key in MOTION_KEYS:
        same = key == state.key
        state = replace(state, key=key, last_key_s=now_s, repeating=same)
    elif key in STOP_KEYS:
        state = replace(state, key=None)
    elif key in FASTER_KEYS or key in SLOWER_KEYS:
        factor = settings.scale_step if key in FASTER_KEYS else 1.0 / settings.scale_step
        state = replace(state, scale=min(settings.max_scale, max(settings.min_scale, state.scale * factor)))
    elif key is None and state.key is not None:
        hold_s = settings.repeat_gap_s if state.repeating else settings.first_repeat_s
        if now_s - state.last_key_s > hold_s:
            state = replace(state, key=None)  # released: no repeat came in time
    after = motion(state, settings)
    if after != before:
        return _send(state, now_s, settings)
    if state.key is not None and now_s - state.last_sent_s >= settings.renew_s:
        return _send(state, now_s, settings)  # renew the time-to-live while the key is held
    return state, None


def _send(state: TeleopState, now_s: float, settings: TeleopSettings) -> tuple[TeleopState, Velocity]:
    linear, angular = motion(state, settings)
    return replace(state, last_sent_s=now_s), Velocity(linear, angular, settings.ttl_s)


_ESCAPES = {b"\x1b[A": "up", b"\x1b[B": "down", b"\x1b[C": "right", b"\x1b[D": "left",
            b"\x1bOA": "up", b"\x1bOB": "down", b"\x1bOC": "right", b"\x1bOD": "left"}
_BYTES = {b" ": "space", b"\x03": "ctrl-c", b"\x04": "eof"}


def decode_keys(data: bytes) -> tuple[list[str], bytes]:
    """Key names in raw terminal input, and an unfinished escape sequence to prepend to the next read.

    Arrow keys (``ESC [ A`` or ``ESC O A`` ...) become ``up``/``down``/``left``/``right``, letters
    are lower-cased, space is ``space``, Ctrl-C ``ctrl-c``, Ctrl-D ``eof``; other escape
    sequences (function keys) are skipped.
    """
    keys: list[str] = []
    i = 0
    while i < len(data):
        if data[i:i + 1] == b"\x1b":
            sequence = data[i:i + 3]
            if len(sequence) < 3 and sequence in (b"\x1b", b"\x1b[", b"\x1bO"):
                return keys, data[i:]
            if sequence in _ESCAPES:
                keys.append(_ESCAPES[sequence])
                i += 3
                continue
            i += 1  # another sequence (a function key: ESC [ 1 5 ~): skip it to its final byte
            if data[i:i + 1] in (b"[", b"O"):
                i += 1
                while i < len(data) and 0x20 <= data[i] <= 0x3F:
                    i += 1
                i += 1
            continue
        char = data[i:i + 1]
        keys.append(_BYTES.get(char) or char.decode("latin-1").lower())
        i += 1
    return keys, b""

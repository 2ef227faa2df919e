"""tools/teleop_keys: key events and time -> velocity commands, without a terminal."""

import pytest

from robotd.tools.teleop_keys import TeleopSettings, TeleopState, Velocity, decode_keys, step

SETTINGS = TeleopSettings(linear_mps=0.2, angular_radps=0.8, ttl_s=0.5, renew_s=0.1, first_repeat_s=0.7,
                          repeat_gap_s=0.2)


def run(events, until_s, tick_s=0.01):
    """Feed (time, key) events and ticks every tick_s up to until_s; the (time, command) sent."""
    state, sent = TeleopState(), []
    pending = sorted(events)
    t = 0.0
    while t <= until_s + 1e-9:
        while pending and pending[0][0] <= t + 1e-9:
            _, key = pending.pop(0)
            state, command = step(state, key, t, SETTINGS)
            if command is not None:
                sent.append((round(t, 3), command))
        state, command = step(state, None, t, SETTINGS)
        if command is not None:
            sent.append((round(t, 3), command))
        t = round(t + tick_s, 6)
    return state, sent


def test_press_drives_at_once_and_a_tap_stops_when_no_repeat_comes():
    state, sent = run([(0.0, "w")], until_s=1.5)
    assert sent[0] == (0.0, Velocity(0.2, 0.0, 0.5))
    stops = [t for t, command in sent if command.is_stop]
    assert stops == [pytest.approx(0.71, abs=0.011)]  # the first-repeat window passed without a repeat
    drives = [t for t, command in sent if not command.is_stop]
    assert all(b - a == pytest.approx(0.1, abs=0.011) for a, b in zip(drives, drives[1:]))  # renewed every 0.1 s
    assert drives[-1] < stops[0] and state.key is None


def test_held_key_renews_and_release_is_a_gap_in_the_repeats():
    repeats = [(0.5 + 0.03 * k, "up") for k in range(40)]  # repeat starts after 0.5 s, every 30 ms until 1.67 s
    _, sent = run([(0.0, "up"), *repeats], until_s=3.0)
    stops = [t for t, command in sent if command.is_stop]
    assert stops == [pytest.approx(1.67 + 0.21, abs=0.011)]
    assert max(t for t, command in sent if not command.is_stop) < stops[0]
    gaps = [b - a for (a, _), (b, _) in zip(sent, sent[1:]) if b < stops[0]]
    assert max(gaps) <= 0.1 + 0.01 + 1e-6  # never longer than renew_s (+ one tick) between commands while held


def test_direction_change_space_and_speed_scale():
    _, sent = run([(0.0, "a"), (0.05, "d"), (0.1, "space"), (0.2, "+"), (0.25, "s")], until_s=0.3)
    commands = [command for _, command in sent]
    assert commands[:3] == [Velocity(0.0, 0.8, 0.5), Velocity(0.0, -0.8, 0.5), Velocity(0.0, 0.0, 0.5)]
    assert commands[3] == Velocity(-0.25, 0.0, 0.5)  # "+" scaled by 1.25, then backwards
    scale_only = run([(0.0, "-")], until_s=0.2)[1]
    assert scale_only == []  # changing the speed while standing still sends nothing


@pytest.mark.parametrize("key", ["q", "ctrl-c", "eof"])
def test_quit_keys_stop_and_quit(key):
    state, command = step(TeleopState(), "w", 0.0, SETTINGS)
    state, command = step(state, key, 0.05, SETTINGS)
    assert state.quit and command == Velocity(0.0, 0.0, 0.5)


def test_speed_scale_is_bounded():
    state = TeleopState()
    for k in range(30):
        state, _ = step(state, "+", k * 0.01, SETTINGS)
    assert state.scale == SETTINGS.max_scale


def test_decode_arrow_keys_letters_and_split_escape_sequences():
    assert decode_keys(b"\x1b[A\x1b[Bw A\x03\x04") == (["up", "down", "w", "space", "a", "ctrl-c", "eof"], b"")
    assert decode_keys(b"\x1bOC\x1bOD") == (["right", "left"], b"")
    assert decode_keys(b"d\x1b[") == (["d"], b"\x1b[")
    assert decode_keys(b"\x1b[" + b"A") == (["up"], b"")
    assert decode_keys(b"\x1b[15~q") == (["q"], b"")  # F5 is skipped

"""firmware.stepper: the trapezoidal profile, exact arrival, braking through a reversed target."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware.simboard import SimPin
from firmware.stepper import Stepper, check_profile, ramp_table


class CountingPin(SimPin):
    def __init__(self) -> None:
        super().__init__()
        self.rises = 0

    def on(self) -> None:
        if not self.v:
            self.rises += 1
        self.v = 1


def make(speed: int = 2400, accel: int = 400000, start: int = 1000) -> tuple[Stepper, CountingPin]:
    step = CountingPin()
    return Stepper(step, SimPin(), SimPin(1), speed, accel, start), step


def run(s: Stepper, limit: int = 100000) -> list[tuple[int, int, int]]:
    """Step until at rest; (position after the step, interval, level) per step."""
    out = []
    for _ in range(limit):
        dt = s.step()
        if dt == 0:
            break
        out.append((s.pos, dt, s.level))
        if s.at_rest():
            break
    return out


def test_ramp_table_matches_constant_acceleration() -> None:
    t = ramp_table(2400, 400000, 1000)
    assert t[0] == 1000 and t[-1] == round(1e6 / 2400)
    for lvl in range(len(t) - 1):
        v = math.sqrt(1000**2 + 2 * 400000 * lvl)
        assert abs(t[lvl] - 1e6 / v) <= 0.5
    assert list(t) == sorted(t, reverse=True)


def test_check_profile_limits() -> None:
    assert check_profile(2400, 400000, 1000) is None
    assert check_profile(2400, 0, 1000) is not None
    assert check_profile(500, 400000, 1000) is not None  # top speed below the start speed
    assert check_profile(20000, 1000, 1000) is not None  # ramp longer than the table
    with pytest.raises(ValueError):
        make(speed=20000, accel=1000)


def test_long_move_is_a_trapezoid_and_arrives_exactly() -> None:
    s, pin = make()
    s.enable(True)
    s.move_to(500)
    steps = run(s)
    assert s.pos == 500 and pin.rises == 500 and s.at_rest()
    intervals = [dt for _, dt, _ in steps]
    top = len(s.table) - 1
    # accelerate through every level, cruise at the top, brake back to the start speed
    assert intervals[:top + 1] == list(s.table)
    assert intervals[-(top + 1):] == list(reversed(s.table))
    assert set(intervals[top + 1:-(top + 1)]) == {s.table[top]}
    # the time is that of the trapezoid: ramps at constant acceleration plus a cruise
    t_ramp = (2400 - 1000) / 400000
    cruise = (500 - 2 * top - 2) / 2400
    assert abs(sum(intervals) * 1e-6 - (2 * t_ramp + cruise)) < 0.002


def test_short_move_is_a_triangle() -> None:
    s, _ = make()
    s.move_to(-6)
    steps = run(s)
    assert s.pos == -6 and len(steps) == 6
    levels = [lvl for _, _, lvl in steps]
    assert max(levels) <= 3 and levels[-1] == 0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(-400, 400), st.integers(0, 40)), min_size=1, max_size=6))
def test_retargeting_never_jumps_a_speed_level_and_ends_at_the_target(moves) -> None:
    s, pin = make()
    prev_level = 0
    prev_dir = 0
    for target, after in moves:
        s.move_to(target)
        for _ in range(after):  # change the target while moving
            dt = s.step()
            if dt == 0:
                break
            assert abs(s.level - prev_level) <= 1
            if s.moving and prev_dir and s.moving != prev_dir:
                assert prev_level == 0  # reversals only at the start speed
            prev_level, prev_dir = s.level, s.moving or prev_dir
    final = moves[-1][0]
    s.move_to(final)
    for _ in range(10000):
        dt = s.step()
        if dt == 0:
            break
        assert abs(s.level - prev_level) <= 1
        prev_level = s.level
    assert s.pos == final and s.at_rest()


def test_target_behind_is_reached_by_braking_through() -> None:
    s, _ = make()
    s.move_to(1000)
    for _ in range(50):
        s.step()
    assert s.level == len(s.table) - 1
    s.move_to(0)
    positions = [p for p, _, _ in run(s)]
    peak = max(positions)
    assert peak > 50 and peak <= 50 + len(s.table)  # overshoot of at most the braking distance
    assert s.pos == 0


def test_stop_here_brakes_within_the_braking_distance() -> None:
    s, _ = make()
    s.move_to(1000)
    for _ in range(40):
        s.step()
    pos, brake = s.pos, s.braking_steps()
    s.stop_here()
    run(s)
    assert s.pos == pos + brake and s.at_rest()


def test_enable_pin_active_low_and_dir_invert() -> None:
    en, d = SimPin(), SimPin()
    s = Stepper(SimPin(), d, en, dir_invert=True)
    assert en.v == 1 and not s.enabled
    s.enable(True)
    assert en.v == 0
    s.move_to(3)
    s.step()
    assert d.v == 0  # inverted: forward is DIR low

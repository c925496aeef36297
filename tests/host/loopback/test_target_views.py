"""What an emulated node's photodiode is told about the robot: the CPython group's target
function gives World.stepper_view's angle and range on the board's grid (from vectorised
blocks) and off it, across the node clock's wrap, and nothing while the robot is hidden."""

from __future__ import annotations

import math

import pytest

from host.loopback import LoopbackConfig
from host.loopback.nodes import TARGET_GRID_US, CPythonGroup
from host.loopback.world import World
from protocol.ticks import TICKS_MASK


@pytest.fixture
def group() -> CPythonGroup:
    world = World(LoopbackConfig(virtual_time=True, seed=2, headings_deg=[10.0, 200.0, -45.0]))
    return CPythonGroup(world, seed=2, max_ppm=50.0)


def _truth(group: CPythonGroup, addr: int, t_node: int) -> tuple[float, float]:
    s = group.slots[addr]
    world_s = group.clock(addr).world_us(t_node, s.t) * 1e-6
    ang, rng = group.world.stepper_view(s.index, world_s)
    return ang, rng


def _same(got: tuple[float, float], want: tuple[float, float]) -> None:
    assert math.remainder(got[0] - want[0], 2 * math.pi) == pytest.approx(0.0, abs=1e-7)
    assert got[1] == pytest.approx(want[1], abs=1e-7)


def test_grid_and_off_grid_views_match_the_world(group: CPythonGroup) -> None:
    for addr in group.addresses:
        target = group.board(addr)._target
        now = group.slots[addr].now
        start = now - now % TARGET_GRID_US
        for k in list(range(0, 1200, 7)) + [499, 500, 501]:  # across two blocks
            t = (start + k * TARGET_GRID_US) & TICKS_MASK
            _same(target(t), _truth(group, addr, t))
        for t in (now + 1, now + 12345, now + 999_999):  # off the grid
            _same(target(t & TICKS_MASK), _truth(group, addr, t & TICKS_MASK))


def test_views_across_the_node_clock_wrap(group: CPythonGroup) -> None:
    addr = group.addresses[0]
    s = group.slots[addr]
    target = group.board(addr)._target
    wrap = (TICKS_MASK + 1) - s.now  # node µs until the clock wraps
    t0 = s.now + wrap - wrap % TARGET_GRID_US - 3 * TARGET_GRID_US  # grid points around it
    for k in range(8):
        t = (t0 + k * TARGET_GRID_US) & TICKS_MASK
        _same(target(t), _truth(group, addr, t))


def test_hidden_robot_is_not_seen(group: CPythonGroup) -> None:
    addr = group.addresses[1]
    target = group.board(addr)._target
    now = group.slots[addr].now
    t = now - now % TARGET_GRID_US
    assert target(t) is not None
    group.world.hidden.add(group.slots[addr].index)
    assert target(t) is None and target(t + 1) is None
    group.world.hidden.clear()
    assert target(t) is not None

"""The path grammar: parsing, exact circles, constant-speed Lissajous curves, clear errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from host.scene import DEFAULT_PATH, PathError, parse_path

PAPER = np.array([[-3.0, -3.0], [0.0, 0.0], [3.0, -3.0]])


def test_default_path_keeps_clear_of_the_beacons() -> None:
    p = parse_path(DEFAULT_PATH)
    assert p.min_distance_to(PAPER) >= 0.3


def test_circle_position_velocity_and_lap() -> None:
    p = parse_path("circle:1,-2,1.5")
    t = np.linspace(0, 30, 301)
    pos, vel = p.state(t, 0.5)
    np.testing.assert_allclose(np.linalg.norm(pos - [1, -2], axis=-1), 1.5, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(vel, axis=-1), 0.5, atol=1e-12)
    np.testing.assert_allclose(pos[0], [2.5, -2.0])
    assert p.lap_time(0.5) == pytest.approx(2 * math.pi * 1.5 / 0.5)
    np.testing.assert_allclose(p.position(p.lap_time(0.5), 0.5), pos[0], atol=1e-12)
    h = 1e-6
    fd = (p.position(t + h, 0.5) - p.position(t - h, 0.5)) / (2 * h)
    np.testing.assert_allclose(vel, fd, atol=1e-7)
    assert vel[0, 1] > 0  # counter-clockwise


def test_lissajous_is_travelled_at_constant_speed() -> None:
    p = parse_path("lissajous:0,-2,2,1,1,2")
    t = np.linspace(0, 2 * p.lap_time(0.7), 2001)
    pos, vel = p.state(t, 0.7)
    np.testing.assert_allclose(np.linalg.norm(vel, axis=-1), 0.7, atol=1e-9)
    h = 1e-4
    fd = (p.position(t + h, 0.7) - p.position(t - h, 0.7)) / (2 * h)
    np.testing.assert_allclose(fd, vel, atol=2e-3)
    np.testing.assert_allclose(p.position(p.lap_time(0.7), 0.7), [2.0, -2.0], atol=1e-6)
    assert pos[:, 0].max() == pytest.approx(2.0, abs=1e-3)
    assert pos[:, 1].min() == pytest.approx(-3.0, abs=1e-3)


def test_static_path() -> None:
    p = parse_path("static:1.5,-2")
    pos, vel = p.state(np.array([0.0, 5.0]), 0.5)
    np.testing.assert_allclose(pos, [[1.5, -2.0], [1.5, -2.0]])
    assert np.all(vel == 0) and p.length == 0 and math.isinf(p.lap_time(1.0))


def test_spec_round_trips() -> None:
    for spec in ("circle:0,-2,1.5", "lissajous:0,-2,2,1,3,2", "static:1,2"):
        p = parse_path(spec)
        assert parse_path(p.spec) == p


@pytest.mark.parametrize("spec", [
    "", "circle", "circle:0,0", "circle:0,0,-1", "circle:0,0,x", "square:0,0,1",
    "lissajous:0,0,1,1,1.5,2", "lissajous:0,0,0,1,1,2", "static:1", "circle:0,0,inf",
])
def test_malformed_paths_raise_path_error(spec: str) -> None:
    with pytest.raises(PathError) as info:
        parse_path(spec)
    assert "\n" not in str(info.value)

"""The POSE line written directly (host.daemon.sinks.Pose.line) is byte for byte what
``json.dumps(pose.to_dict(), separators=(",", ":"))`` gives, on ordinary, non-finite, partial
and oddly typed poses."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from host.daemon.sinks import Pose, _pose_text


def _reference(p: Pose) -> bytes:
    return (json.dumps(p.to_dict(), separators=(",", ":")) + "\n").encode()


def _random_pose(rng: np.random.Generator, k: int) -> Pose:
    a = rng.normal(size=(4, 4))
    cov = (a @ a.T * 10.0 ** rng.integers(-8, 4)).tolist()
    if k % 5 == 0:  # not exactly symmetric (the mirrored entries are formatted once if so)
        cov[2][1] += 1e-12
    names: tuple = (tuple(int(v) for v in rng.choice(np.arange(1, 40), rng.integers(0, 6),
                                                     replace=False))
                    if k % 2 else tuple(f"{b}:{a}" for b in (0, 1) for a in range(1, 17)))
    heading = float(rng.normal()) if k % 3 == 0 else None
    return Pose(seq=k, time=1.7e9 + float(rng.random()) * 1e4, x=float(rng.normal()) * 50,
                y=float(rng.normal()), vx=float(rng.normal()) * 1e-7, vy=0.0, cov=cov,
                method="mins-fixed", status=("ok", "degraded", "stale")[k % 3],
                age=float(rng.random()) * 0.05, pair=names[:2] if len(names) >= 2 else None,
                S=float(rng.random()) * 5 if k % 4 else None, beacons=names,
                heading=heading, heading_sigma=0.01 if heading is not None else None,
                heading_cov=(1e-5, -2e-5) if k % 6 == 0 else None,
                w=0.25 if k % 6 == 0 else None)


def test_random_poses_match_json_dumps() -> None:
    rng = np.random.default_rng(14)
    for k in range(500):
        p = _random_pose(rng, k)
        # the direct encoder itself (no fallback to json.dumps) on every ordinary pose
        assert (_pose_text(p) + "\n").encode() == _reference(p), k
        assert p.line() == _reference(p), k


def _base(**kw) -> Pose:
    d = dict(seq=3, time=1700000000.123456789, x=1.5, y=-2.25, vx=0.0, vy=1e-300,
             cov=[[1.0, 0.0, 0.0, 0.0], [0.0, 2.0, 0.0, 0.0], [0.0, 0.0, 3.0, 0.0],
                  [0.0, 0.0, 0.0, 4.0]],
             method="mins-fixed", status="ok", age=0.0012345678, pair=(1, 2), S=1.5,
             beacons=(1, 2, 3))
    d.update(kw)
    return Pose(**d)


@pytest.mark.parametrize("kw", [
    {},
    {"x": math.nan, "vy": math.inf},  # served as null
    {"cov": [[math.nan, 0.0, 0.0, 0.0], [0.0, math.inf, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0],
             [0.0, 0.0, 0.0, -math.inf]]},
    {"cov": [[1e308, 1e308, 0.0, 0.0], [1e308, 1e308, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0],
             [0.0, 0.0, 0.0, 1.0]]},  # finite, but the sum overflows
    {"cov": np.eye(4) * 0.5},  # a numpy matrix
    {"cov": [[1.0, 0.0, 0.2, 0.0], [-0.0, 2.0, 0.0, 0.0], [0.2, 0.0, 3.0, 0.0],
             [0.0, 0.0, 0.0, 4.0]]},  # 0.0 mirrored by -0.0: equal, but not the same JSON
    {"cov": [[1.0, 0.5], [0.5, 1.0]]},  # a 2x2 block only
    {"S": math.nan}, {"S": -1.0}, {"S": None}, {"S": np.float64(0.75)}, {"S": 2},
    {"pair": None}, {"pair": ("0:1", "1:7")}, {"beacons": ()},
    {"beacons": ("0:1", "1:\u00e9\"\\")},  # escaped as json.dumps escapes (ASCII only)
    {"method": "\u00e9t\u00e9\n"},
    {"time": 12}, {"time": math.inf}, {"age": math.nan}, {"age": np.float64(0.5)},
    {"heading": 0.5, "heading_sigma": 0.1},
    {"heading": 0.5, "heading_sigma": 0.1, "heading_cov": (math.nan, 1.0), "w": math.inf},
    {"heading": math.nan, "heading_sigma": 0.1, "w": 1.0},  # no heading: no heading fields
    {"heading": 1, "heading_sigma": 0.1},  # an int heading stays an int
    {"x": 2, "y": np.float32(0.1)},  # made floats, as to_dict does
    {"beacons": (True, 2)}, {"S": True},  # a bool is JSON true, not 1
])
def test_edge_poses_match_json_dumps(kw: dict) -> None:
    p = _base(**kw)
    assert p.line() == _reference(p)


def test_equal_tuples_of_other_types_are_not_confused() -> None:
    """(1, 2) and (1.0, 2.0) or (True, 2) are equal tuples with different JSON."""
    lines = [_base(beacons=b).line() for b in ((1, 2), (True, 2), (1, 2))]
    assert lines[0] == lines[2] == _reference(_base(beacons=(1, 2)))
    assert lines[1] == _reference(_base(beacons=(True, 2)))
    assert b'"beacons":[true,2]' in lines[1]


def test_an_unserialisable_value_fails_as_json_dumps_does() -> None:
    p = _base(beacons=(np.int64(1), 2))
    with pytest.raises(TypeError):
        p.line()

"""The site file (host/site.py): loading, the visibility rule, and one-line errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from host.scene import parse_path
from host.site import WAREHOUSE, SiteError, load_site, parse_site

SMALL = {
    "site": {"name": "corridor"},
    "beacon": [
        {"address": 1, "x": 0.0, "y": 0.0},
        {"address": 2, "x": 10.0, "y": 0.0, "range": 5.0},
        {"address": 3, "x": 5.0, "y": 5.0, "aim_deg": -90.0, "fov_deg": 90.0,
         "heading_deg": 30.0},
        {"address": 4, "x": 0.0, "y": 10.0},
    ],
    "obstacle": [{"name": "wall", "points": [[2, 8], [2, 12]]}],
}


def small():
    return parse_site(json.loads(json.dumps(SMALL)), source="small")


def test_warehouse_loads_32_beacons_on_two_buses_with_obstacles() -> None:
    s = load_site(WAREHOUSE)
    assert s.n == 32 and sorted(s.addresses) == list(range(1, 33))
    assert {k: len(v) for k, v in s.buses().items()} == {"a": 16, "b": 16}
    assert len(s.obstacles) == 5 and s.segments.shape == (20, 2, 2)
    route = parse_path(s.path)
    vis = s.visible(route.sample(2000))
    assert vis.sum(axis=1).min() >= 3  # the route is covered everywhere by 3 or more
    assert vis.sum(axis=1).max() < 16  # ... and occlusion is real: far from all 32 at once
    # the heading (stepper zero) and the aim (centre of the field of view) are kept apart
    b = s.beacons[3]
    assert math.degrees(b.heading_rad) == 180.0 and math.degrees(b.aim_rad) == -90.0


def test_visibility_rule_range_fov_and_walls() -> None:
    s = small()
    assert s.sees(0, 5.0, 0.0)  # all round, no range limit
    assert s.sees(1, 6.0, 0.0) and not s.sees(1, 4.9, 0.0)  # beacon 2: range 5
    assert s.sees(2, 5.0, 1.0)  # beacon 3 looks down, 90° wide
    assert not s.sees(2, 5.0, 9.0)  # behind it
    assert not s.sees(2, 10.0, 4.0)  # 11° below its horizon: outside ±45°
    assert s.sees(2, 9.0, 0.0)  # 45° off its aim: inside (the edge counts as seen)
    assert not s.sees(3, 4.0, 10.0)  # the wall x=2, y 8..12 stands between
    assert s.sees(3, 1.5, 10.0)  # in front of the wall
    assert not s.sees(3, 4.0, 6.0)  # the sight line passes through the wall's end (2, 8)
    assert s.sees(3, 4.0, 5.0)  # passes below the wall


def test_vectorised_visibility_agrees_with_per_point() -> None:
    s = load_site(WAREHOUSE)
    rng = np.random.default_rng(3)
    pts = rng.uniform(0.0, 40.0, (300, 2))
    vis = s.visible(pts)
    assert vis.shape == (300, 32)
    for k in range(0, 300, 7):
        for i in range(32):
            assert vis[k, i] == s.sees(i, *pts[k])
    for i in (0, 13, 31):
        assert (s.visible_from(i, pts) == vis[:, i]).all()
    assert 0.05 < vis.mean() < 0.5


def test_toml_and_json_give_the_same_site(tmp_path) -> None:  # noqa: ANN001
    j = tmp_path / "s.json"
    j.write_text(json.dumps(SMALL))
    t = tmp_path / "s.toml"
    t.write_text('[site]\nname = "corridor"\n'
                 '[[beacon]]\naddress = 1\nx = 0.0\ny = 0.0\n'
                 '[[beacon]]\naddress = 2\nx = 10.0\ny = 0.0\nrange = 5.0\n'
                 '[[beacon]]\naddress = 3\nx = 5.0\ny = 5.0\naim_deg = -90.0\nfov_deg = 90.0\n'
                 'heading_deg = 30.0\n'
                 '[[beacon]]\naddress = 4\nx = 0.0\ny = 10.0\n'
                 '[[obstacle]]\nname = "wall"\npoints = [[2, 8], [2, 12]]\n')
    a, b = load_site(str(j)), load_site(str(t))
    assert a.beacons == b.beacons and np.array_equal(a.segments, b.segments)
    pts = np.random.default_rng(0).uniform(-2, 12, (500, 2))
    assert (a.visible(pts) == b.visible(pts)).all()


def test_daemon_views_of_a_site() -> None:
    s = load_site(WAREHOUSE)
    rows = s.daemon_beacons("b")
    assert len(rows) == 16 and all(r["bus"] == "b" for r in rows)
    assert set(rows[0]) == {"address", "position", "heading_rad", "sigma_rad", "bus", "name"}
    sees = s.visibility([32, 1])  # the daemon's index 0 is address 32, 1 is address 1
    x, y = 20.0, 3.5
    assert sees(0, x, y) == s.sees(s.index_of(32), x, y)
    assert sees(1, x, y) == s.sees(s.index_of(1), x, y)
    with pytest.raises(KeyError, match="no beacon at address 99"):
        s.visibility([99])


def _bad(mutate) -> str:  # noqa: ANN001
    doc = json.loads(json.dumps(SMALL))
    mutate(doc)
    with pytest.raises(SiteError) as err:
        parse_site(doc, source="f.toml")
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("f.toml")
    return msg


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d.update(beacons=[]), "unknown key 'beacons'"),
    (lambda d: d["beacon"][1].pop("address"), "beacon[1].address: missing"),
    (lambda d: d["beacon"][1].update(address=1), "already beacon[0]"),
    (lambda d: d["beacon"][1].update(address=300), "1..254"),
    (lambda d: d["beacon"][1].update(x=0.0), "same position"),
    (lambda d: d["beacon"][2].update(fov_deg=400), "at most 360"),
    (lambda d: d["beacon"][2].update(range=-1), "must be > 0"),
    (lambda d: d["beacon"][2].update(x="five"), "finite number"),
    (lambda d: d["beacon"][2].update(colour="red"), "beacon[2].colour: unknown key"),
    (lambda d: d["beacon"][3].update(x=2.0), "sits on an obstacle"),
    (lambda d: d.update(beacon=d["beacon"][:1]), "at least 2 beacons"),
    (lambda d: d["obstacle"][0].update(points=[[1, 1]]), "at least 2 points"),
    (lambda d: d["obstacle"][0].update(points=[[1, 1], [1, 1]]), "the same"),
    (lambda d: d.update(robot={"path": "circle:0,0"}), "robot.path"),
    (lambda d: d.update(robot={"speed": 0}), "robot.speed"),
    (lambda d: d.update(site={"extent": [0, 0, 1, 2]}), "xmin < xmax"),
])
def test_bad_sites_are_one_line(mutate, words) -> None:  # noqa: ANN001
    assert words in _bad(mutate)


def test_bad_files_are_one_line(tmp_path) -> None:  # noqa: ANN001
    cases = {"missing.toml": None, "bin.toml": b"\xff\xfe\x00", "bad.toml": b"[[beacon]\n",
             "bad.json": b"{", "big.toml": b"#" * (1 << 20 + 1)}
    for name, data in cases.items():
        p = tmp_path / name
        if data is not None:
            p.write_bytes(data)
        with pytest.raises(SiteError) as err:
            load_site(str(p))
        assert "\n" not in str(err.value) and name in str(err.value)


def test_polyline_route_is_travelled_at_constant_speed() -> None:
    p = parse_path("polyline:0,0,4,0,4,3")
    assert p.length == pytest.approx(12.0)
    pos, vel = p.state(np.array([0.0, 2.0, 5.0, 7.0, 11.0, 12.0]), 1.0)
    assert np.allclose(pos, [[0, 0], [2, 0], [4, 1], [4, 3], [0.8, 0.6], [0, 0]])
    assert np.allclose(np.linalg.norm(vel, axis=-1), 1.0)
    assert parse_path(p.spec) == p
    for bad in ("polyline:0,0", "polyline:0,0,1", "polyline:0,0,0,0,1,1"):
        with pytest.raises(ValueError):
            parse_path(bad)


def test_route_rounds_the_polyline_corners_at_constant_speed() -> None:
    p = parse_path("route:1,0,0,6,0,6,4,0,4")  # a 6 x 4 rectangle, corners of radius 1
    assert p.length == pytest.approx(2 * (4 + 2) + 2 * math.pi)
    t = np.linspace(0.0, p.length, 4001)
    pos, vel = p.state(t, 1.0)
    step = np.hypot(*np.diff(pos, axis=0).T)
    assert np.allclose(step, p.length / 4000, rtol=1e-6)  # continuous, constant speed
    assert np.allclose(np.linalg.norm(vel, axis=-1), 1.0)
    fd = np.diff(pos, axis=0) / (p.length / 4000)
    # velocity is the derivative (to the midpoint rule's error where a line meets an arc)
    assert np.abs(fd - (vel[1:] + vel[:-1]) / 2).max() < 1e-3
    # R = 0 is the polyline
    q, r = parse_path("route:0,0,0,6,0,6,4"), parse_path("polyline:0,0,6,0,6,4")
    assert np.allclose(q.position(t, 1.0), r.position(t, 1.0))
    for bad in ("route:1,0,0,1,0", "route:-1,0,0,6,0,6,4", "route:5,0,0,6,0,6,4"):
        with pytest.raises(ValueError):
            parse_path(bad)

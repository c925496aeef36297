"""The daemon reads a site file (``site = "FILE"``, ``--site``): the beacons, their headings,
noise and buses come from it, ``sim://`` emulates the same site, and the estimator is told
which beacons can see the robot. Every bad input is one ConfigError line (exit 2 from the CLI)."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest

from host.daemon.app import site_visibility
from host.daemon.cli import main as daemon_main
from host.daemon.config import load_config
from host.errors import ConfigError
from host.loopback.config import config_from_url
from host.loopback.world import World
from host.site import WAREHOUSE, SiteError, load_site

# Four beacons on two buses; a wall at y = 5 hides beacon 4 from all of the robot's circle.
SMALL = """
[site]
name = "small"
[defaults]
range = 30.0
[robot]
path = "circle:0,-2,1.5"
speed = 0.5
[[beacon]]
name = "n1"
address = 1
bus = "a"
x = -4.0
y = -5.0
heading_deg = 10.0
sigma_deg = 0.5
[[beacon]]
name = "n2"
address = 2
bus = "a"
x = 4.0
y = -5.0
[[beacon]]
name = "n3"
address = 3
bus = "b"
x = 0.0
y = 3.0
heading_deg = -20.0
[[beacon]]
name = "n4"
address = 4
bus = "b"
x = 0.0
y = 8.0
[[obstacle]]
name = "wall"
points = [[-30, 5], [30, 5]]
"""


@pytest.fixture
def small(tmp_path: Path) -> Path:
    p = tmp_path / "small.toml"
    p.write_text(SMALL)
    return p


def test_warehouse_from_site_with_one_sim_bus():
    cfg = load_config(None, {"site": "warehouse"})
    site = load_site(WAREHOUSE)
    assert cfg.site == WAREHOUSE
    assert len(cfg.beacons) == 32 == site.n
    assert [b.address for b in cfg.beacons] == site.addresses
    assert [b.position for b in cfg.beacons] == [b.position for b in site.beacons]
    assert [b.heading_rad for b in cfg.beacons] == pytest.approx(list(site.headings_rad))
    # one sim:// for a two-bus site: one loopback carries every beacon (its addresses differ)
    assert len(cfg.buses) == 1 and {b.bus for b in cfg.beacons} == {0}
    lb = config_from_url(cfg.bus.url)
    assert lb.addresses == site.addresses and lb.nodes == 32


def test_one_bus_per_label_in_order_of_appearance(small):
    cfg = load_config(None, {"site": str(small), "buses": [{"url": "/dev/ttyS0"},
                                                            {"url": "/dev/ttyS1"}]})
    assert [b.url for b in cfg.buses] == ["/dev/ttyS0", "/dev/ttyS1"]
    assert [b.name for b in cfg.beacons] == ["0:1", "0:2", "1:3", "1:4"]
    assert cfg.beacons[0].sigma_rad == pytest.approx(math.radians(0.5))
    assert cfg.beacons[2].heading_rad == pytest.approx(math.radians(-20.0))


def test_a_sim_bus_per_label_emulates_that_labels_beacons(small):
    cfg = load_config(None, {"site": str(small), "buses": [{"url": "sim://?seed=4"},
                                                            {"url": "sim://"}]})
    a, b = (config_from_url(bc.url) for bc in cfg.buses)
    assert a.seed == 4 and a.addresses == [1, 2] and b.addresses == [3, 4]
    assert b.beacons == [(0.0, 3.0), (0.0, 8.0)]
    assert b.headings_deg == pytest.approx([-20.0, 0.0])
    # the loopback's world sees with that bus's beacons only: node 1 of bus b is beacon 4
    w = World(b)
    assert w.site is not None and w.site.n == 2
    assert w.site.sees(0, 0.0, -2.0) and not w.site.sees(1, 0.0, -2.0)


def test_site_path_in_a_config_file_is_relative_to_the_file(tmp_path, small):
    sub = tmp_path / "etc"
    sub.mkdir()
    (sub / "optiloc.toml").write_text('site = "../small.toml"\n[bus]\nurl = "sim://"\n')
    cfg = load_config(sub / "optiloc.toml")
    assert Path(cfg.site).resolve() == small.resolve()
    assert len(cfg.beacons) == 4


def test_visibility_reaches_the_estimator_glue(small):
    cfg = load_config(None, {"site": str(small)})
    vis = site_visibility(cfg)
    assert vis is not None
    assert [vis(i, 0.0, -2.0) for i in range(4)] == [True, True, True, False]
    assert site_visibility(load_config()) is None


@pytest.mark.parametrize("over, key, text", [
    ({"site": 3}, "site", "must be the path of a site file"),
    ({"site": ""}, "site", "must be the path of a site file"),
    ({"site": "/nonexistent/site.toml"}, "site", "cannot read"),
    ({"site": "warehouse", "bus.url": "/dev/ttyS0"}, "site", "one --bus"),
    ({"site": "warehouse", "buses": [{"url": "sim://"}, {"url": "sim://?time_scale=0.5"}]},
     "site", "only the first of several sim:// buses"),
    ({"site": "warehouse", "buses": [{"url": "sim://?time_scale=0.5"}] * 2},
     "site", "only the first of several sim:// buses"),
    ({"site": "warehouse", "buses": [{"url": "sim://"}] * 3}, "site", "3 bus URL(s)"),
])
def test_bad_site_settings_are_one_line(over, key, text):
    with pytest.raises(ConfigError) as ei:
        load_config(None, over)
    assert ei.value.key == key and text in str(ei.value), str(ei.value)
    assert "\n" not in str(ei.value)


@pytest.mark.parametrize("body, text", [
    ("[[beacon]\n", "not valid TOML"),
    (SMALL.replace("address = 2", "address = 1"), "already beacon"),
    (SMALL.replace("sigma_deg = 0.5", "sigma_deg = 50"), "sigma_deg must be within"),
    (SMALL.replace('bus = "b"', 'bus = "a"').replace("address = 3", "address = 1"),
     "already beacon"),
])
def test_bad_site_files_are_one_line(tmp_path, body, text):
    p = tmp_path / "bad.toml"
    p.write_text(body)
    with pytest.raises(ConfigError) as ei:
        load_config(None, {"site": str(p)})
    assert text in str(ei.value) and "\n" not in str(ei.value)


def test_site_and_beacons_together_are_refused(tmp_path, small):
    p = tmp_path / "c.toml"
    p.write_text(f'site = "{small}"\n[[beacons]]\naddress = 1\nposition = [0, 0]\n'
                 '[[beacons]]\naddress = 2\nposition = [1, 0]\n')
    with pytest.raises(ConfigError, match="either site or"):
        load_config(p)


def test_repeated_addresses_need_one_sim_per_bus(tmp_path):
    p = tmp_path / "rep.toml"
    p.write_text(SMALL.replace("address = 3", "address = 1").replace("address = 4",
                                                                     "address = 2"))
    with pytest.raises(ConfigError, match="addresses repeat"):
        load_config(None, {"site": str(p)})
    cfg = load_config(None, {"site": str(p), "buses": [{"url": "sim://"}, {"url": "sim://"}]})
    assert [b.name for b in cfg.beacons] == ["0:1", "0:2", "1:1", "1:2"]


def test_loopback_bus_key_needs_a_site_and_a_known_label():
    with pytest.raises(ValueError, match="only with a site"):
        config_from_url("sim://?bus=a")
    with pytest.raises(SiteError, match="no beacon is on bus 'zz'"):
        config_from_url("sim://?site=warehouse&bus=zz")
    lb = config_from_url("sim://?site=warehouse&bus=b")
    assert lb.addresses == list(range(17, 33))


@pytest.mark.parametrize("args, text", [
    (["--site", "/nonexistent/x.toml"], "config: site:"),
    (["--site", "warehouse", "--bus", "/dev/ttyS0"], "one --bus"),
])
def test_cli_site_errors_exit_2_with_one_line(capsys, tmp_path, args, text):
    rc = daemon_main([*args, "--listen", "", "--unix", str(tmp_path / "s.sock")])
    err = capsys.readouterr().err
    assert rc == 2 and text in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err


@pytest.mark.timeout(180)
def test_daemon_runs_a_two_bus_site_on_one_emulated_loopback(tmp_path, small):
    """host-daemon --site small.toml --bus 'sim://?time_scale=...': the daemon tracks the robot
    with the three beacons that see it; the one behind the wall is never live, yet poses are
    ``ok`` (every beacon that sees the robot is live) and its hints are withheld."""
    from tests.host.daemon.emurun import run_on_clock, wait_for

    url = "sim://?seed=5&time_scale=0.3"
    cfg = load_config(None, {"site": str(small), "bus.url": url, "server.listen": "",
                             "server.unix": str(tmp_path / "d.sock"), "log_level": "warning"})
    assert cfg.bus.url.startswith(url) and "site=" in cfg.bus.url

    async def body(d, sink, loop):
        assert d.fusion.visible is not None
        ok = await wait_for(lambda: sum(p.status == "ok" for p, _ in sink.poses) >= 150, 30.0)
        assert ok, f"{len(sink.poses)} poses"
        await asyncio.sleep(0)
        return [p for p, _ in sink.poses if not p.reissue], d.fusion.out_of_sight

    (poses, withheld), lb, _sel = run_on_clock(cfg.bus.url, body, config=cfg)
    late = poses[-100:]
    assert all(p.status == "ok" for p in late)
    assert all(4 not in p.beacons for p in poses)
    assert all(set(p.beacons) == {1, 2, 3} for p in late)
    err = [math.hypot(p.x - lb.truth(p.time)[0], p.y - lb.truth(p.time)[1]) for p in late]
    assert sum(err) / len(err) < 0.15
    assert withheld > 0  # beacon 4 was never hinted toward a robot it cannot see


def test_follow_implies_the_emulated_clock():
    lb = config_from_url("sim://?follow=/tmp/x.clock")
    assert lb.emulated_clock and lb.follow == "/tmp/x.clock"


@pytest.mark.timeout(240)
def test_two_sim_buses_run_on_the_first_ones_emulated_clock(tmp_path, small):
    """One sim:// per bus label: bus 0's loopback sets the emulated clock, bus 1's follows it
    (``follow=``), the daemon's loop runs on it, and the beacons of both buses feed one
    estimator: poses ``ok`` from beacons 1, 2 (bus a) and 3 (bus b), never 4 (walled off)."""
    from tests.host.daemon.emurun import run_on_clock, wait_for

    clk = str(tmp_path / "bus0.clock")
    cfg = load_config(None, {"site": str(small), "buses": [
        {"url": f"sim://?seed=5&time_scale=0.3&clock={clk}"},
        {"url": f"sim://?seed=6&follow={clk}"}],
        "server.listen": "", "server.unix": str(tmp_path / "d.sock"), "log_level": "warning"})

    async def body(d, sink, loop):
        assert len(d.masters) == 2
        ok = await wait_for(lambda: sum(p.status == "ok" for p, _ in sink.poses) >= 150, 40.0)
        assert ok, f"{len(sink.poses)} poses, {d.nodes_info()}"
        return [p for p, _ in sink.poses if not p.reissue], d.backends[1].loopback.stats

    (poses, st1), lb, _sel = run_on_clock(cfg.bus.url, body, config=cfg)
    late = poses[-100:]
    assert all(p.status == "ok" and set(p.beacons) == {"0:1", "0:2", "1:3"} for p in late)
    assert all("1:4" not in p.beacons for p in poses)
    # both loopbacks' robots are at the same place at the same emulated time
    err = [math.hypot(p.x - lb.truth(p.time)[0], p.y - lb.truth(p.time)[1]) for p in late]
    assert sum(err) / len(err) < 0.15
    assert st1["collisions"] == 0

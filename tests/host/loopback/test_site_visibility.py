"""The loopback on a site (host/site.py): a beacon the site hides the robot from sees no lobe,
so its node never reports a bearing and keeps scanning; the others track as usual."""

from __future__ import annotations

import json
import math

from host.loopback import Loopback, LoopbackConfig
from host.loopback.config import config_from_url
from host.loopback.probe import BusProbe, bring_up, track_virtual
from host.site import WAREHOUSE
from protocol import messages as m

SITE = {
    "beacon": [
        {"address": 1, "x": -3.0, "y": -3.0},
        {"address": 2, "x": 0.0, "y": 0.0, "heading_deg": 40.0},
        {"address": 3, "x": 3.0, "y": -3.0},
        {"address": 4, "x": -3.0, "y": 1.0, "aim_deg": 90.0, "fov_deg": 120.0},
    ],
    # a wall between beacon 3 and the robot at (0, -2)
    "obstacle": [{"name": "wall", "points": [[1.5, -3.5], [1.5, -1.0]]}],
}


def test_hidden_beacon_never_reports_and_keeps_scanning(tmp_path) -> None:  # noqa: ANN001
    site = tmp_path / "s.json"
    site.write_text(json.dumps(SITE))
    cfg = LoopbackConfig(virtual_time=True, site=str(site), path="static:0,-2", seed=3)
    assert cfg.nodes == 4 and cfg.addresses == [1, 2, 3, 4] and cfg.headings_deg[1] == 40.0
    with Loopback(cfg) as lb:
        probe = BusProbe(lb.transact)
        bring_up(probe, cfg.addresses, lb.advance)
        lb.advance(1.5)
        recs = track_virtual(lb, 3.0, probe=probe)
        for addr in (1, 2):  # these see the robot: bearings, within 0.2° of the truth
            mine = [r for r in recs if r["addr"] == addr and r["q"] == m.Q_OK]
            assert len(mine) >= 20
            assert max(abs(math.degrees(r["err"])) for r in mine) < 0.2
        for addr in (3, 4):  # 3: behind the wall; 4: the robot is outside its field of view
            assert not [r for r in recs if r["addr"] == addr]
            f = probe.get_bearing(addr)
            assert f.payload[m.F_STATE] in (m.ST_SCANNING, m.ST_LOST)


def test_sim_url_takes_the_site_and_its_route() -> None:
    cfg = config_from_url("sim://?site=warehouse", virtual_time=True)
    assert cfg.site == WAREHOUSE and cfg.nodes == 32 and cfg.speed == 1.0
    assert cfg.path.startswith("route:")
    cfg = config_from_url("sim://?site=warehouse&path=static:20,3.5&speed=0.3")
    assert cfg.path == "static:20,3.5" and cfg.speed == 0.3


def test_warehouse_32_nodes_only_the_seeing_ones_report() -> None:
    """All 32 warehouse beacons as firmware nodes on one emulated bus (1 Mbaud), the robot on
    the site's route: every bearing comes from a beacon the site says sees the robot at that
    bearing's time (to within the 2 ms it takes to cross a lobe), at least three report, and
    the bearings are right."""
    cfg = LoopbackConfig(virtual_time=True, site="warehouse", seed=1, baud=1_000_000)
    assert cfg.nodes == 32 and cfg.path.startswith("route:") and cfg.speed == 1.0
    with Loopback(cfg) as lb:
        probe = BusProbe(lb.transact)
        bring_up(probe, cfg.addresses, lb.advance, timeout=60)
        lb.advance(1.0)
        recs = track_virtual(lb, 3.0, poll_hz=10, probe=probe)
        site = lb.engine.world.site
        ok = [r for r in recs if r["q"] == m.Q_OK]
        assert len({r["addr"] for r in ok}) >= 3
        for r in ok:
            i = cfg.addresses.index(r["addr"])
            assert site.sees(i, r["x"], r["y"]), r
            assert abs(math.degrees(r["err"])) < 0.3

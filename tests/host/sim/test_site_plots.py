"""A site study's figures: the floor maps (beacons that see, CRLB, static fix errors) and the
route errors, written as PNG files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from host.sim.plots import static_fix_maps, write_study_plots  # noqa: E402
from host.sim.study import StudyConfig, run_study  # noqa: E402
from host.site import load_site  # noqa: E402

SITE = {
    "site": {"extent": [0, 10, 0, 8]},
    "robot": {"path": "route:1,2,2,8,2,8,6,2,6", "speed": 1.0},
    "beacon": [{"address": 1, "x": 0.5, "y": 0.5}, {"address": 2, "x": 9.5, "y": 0.5},
               {"address": 3, "x": 9.5, "y": 7.5}, {"address": 4, "x": 0.5, "y": 7.5},
               {"address": 5, "x": 5.0, "y": 4.5, "fov_deg": 180, "aim_deg": 90}],
    "obstacle": [{"points": [[4, 3.5], [6, 3.5], [6, 4], [4, 4]], "closed": True}],
}


def test_site_figures_are_written(tmp_path) -> None:  # noqa: ANN001
    f = tmp_path / "site.json"
    f.write_text(json.dumps(SITE))
    site = load_site(str(f))
    cfg = StudyConfig(beacons=tuple(map(tuple, site.positions)), path=site.path, speed=1.0,
                      laps=0.5, sigmas_deg=(1.0,), trials=3, site=str(f),
                      methods=("mins-fixed", "ml-static"))
    res = run_study(cfg)
    files = write_study_plots(res, str(tmp_path / "plots"))
    names = sorted(p.rsplit("/", 1)[-1] for p in files)
    assert names == ["error_vs_sigma.png", "site_error_map.png", "site_route_errors.png"]
    for p in files:
        with open(p, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_static_maps_follow_visibility_and_reach_the_bound() -> None:
    site = load_site_from(SITE)
    m = static_fix_maps(site, math.radians(1.0), step=0.5, draws=64)
    seen = m["seen"]
    assert ((seen >= 2) == np.isfinite(m["crlb"])).all()
    ok = np.isfinite(m["ml"]) & np.isfinite(m["crlb"])
    assert np.median(m["ml"][ok] / m["crlb"][ok]) == pytest.approx(1.0, abs=0.1)
    assert np.median(m["mins"][ok] / m["crlb"][ok]) >= 1.0  # one pair is never better


def load_site_from(doc: dict):
    from host.site import parse_site

    return parse_site(json.loads(json.dumps(doc)))

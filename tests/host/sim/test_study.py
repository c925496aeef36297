"""The study: schedules, statistics, divergence, the paper comparison and the JSON document."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from host.sim.study import (
    PAPER_TABLE1,
    StudyConfig,
    format_table,
    run_study,
    schedule,
    to_json,
)


def test_schedules() -> None:
    t, i = schedule(3, 10.0, 0.3, asynchronous=False)
    np.testing.assert_allclose(t, [0, 0, 0, 0.1, 0.1, 0.1, 0.2, 0.2, 0.2])
    assert list(i) == [0, 1, 2] * 3
    t, i = schedule(3, 10.0, 0.3, asynchronous=True)
    np.testing.assert_allclose(t, np.arange(9) / 30.0)
    assert list(i) == [0, 1, 2] * 3
    assert np.all(np.diff(t) > 0)


@pytest.fixture(scope="module")
def small() -> object:
    cfg = StudyConfig(sigmas_deg=(0.5, 2.0), trials=12, laps=0.5, seed=3)
    return run_study(cfg)


def test_study_rows_cover_every_method_and_sigma(small) -> None:  # noqa: ANN001
    cfg = small.config
    assert len(small.results) == len(cfg.methods) * len(cfg.sigmas_deg)
    for r in small.results:
        assert r.trials == 12 and r.diverged_trials == 0
        assert 0 < r.mean_error <= r.rmse and r.std_error > 0
        assert r.crlb_rmse > 0
    # more noise, more error; the bound scales with σ
    for m in cfg.methods:
        assert small.row(m, 2.0).rmse > small.row(m, 0.5).rmse
    ratio = small.row("ml-static", 2.0).crlb_rmse / small.row("ml-static", 0.5).crlb_rmse
    assert ratio == pytest.approx(4.0, rel=1e-9)


def test_statistics_are_computed_from_the_errors(small) -> None:  # noqa: ANN001
    e = small.errors["mins-fixed"][1]  # σ = 2.0
    r = small.row("mins-fixed", 2.0)
    assert r.mean_error == pytest.approx(e.mean())
    assert r.std_error == pytest.approx(e.std())
    assert r.rmse == pytest.approx(np.sqrt(np.mean(e**2)))


def test_same_seed_same_figures() -> None:
    cfg = StudyConfig(sigmas_deg=(1.0,), trials=4, laps=0.2, methods=("mins-fixed", "ml-static"))
    a, b = run_study(cfg), run_study(cfg)
    assert [r.mean_error for r in a.results] == [r.mean_error for r in b.results]


def test_divergence_is_counted() -> None:
    # With q = 0 a CV filter cannot follow a fast turn: every trial drifts off the circle.
    cfg = StudyConfig(sigmas_deg=(1.0,), trials=3, laps=1.0, methods=("mins-fixed",),
                      path="circle:0,-2,6", speed=3.0, q=0.0)
    res = run_study(cfg)
    r = res.results[0]
    half = res.errors["mins-fixed"].shape[-1] // 2
    expect = int(np.sum(res.errors["mins-fixed"][0][:, half:].mean(axis=1) > 1.0))
    assert r.diverged_trials == expect and expect == 3


def test_table_and_json(small, tmp_path) -> None:  # noqa: ANN001
    text = format_table(small)
    for m in small.config.methods:
        assert m in text
    assert "paper" in text and "Verdict" in text
    assert f"{PAPER_TABLE1['mins-fixed'][0]:.4f}" in text
    doc = to_json(small)
    path = tmp_path / "s.json"
    path.write_text(json.dumps(doc))
    back = json.loads(path.read_text())
    assert set(back) >= {"config", "results"}
    keys = {"method", "sigma_deg", "mean_error", "std_error", "rmse", "diverged_trials",
            "trials", "crlb_rmse"}
    assert all(set(r) == keys for r in back["results"])
    assert back["config"]["trials"] == 12


def test_async_study_runs_and_pairs_latest_bearings() -> None:
    cfg = StudyConfig(sigmas_deg=(1.0,), trials=6, laps=0.3, asynchronous=True,
                      methods=("mins-variable", "bearing-filter"))
    res = run_study(cfg)
    assert len(res.times) == 3 * int(0.3 * 2 * np.pi * 1.5 / 0.5 * 10)
    assert all(r.diverged_trials == 0 for r in res.results)


def test_site_study_uses_only_the_beacons_that_see() -> None:
    """The warehouse, 30 s of its route, 6 trials: no divergence; ml-static's RMSE over the
    times two or more beacons see is within 5% of that visible set's CRLB; the CRLB is that of
    the visible beacons (larger than all 32's would be), and the run is reproducible."""
    from host.estimator import crlb_rmse
    from host.site import WAREHOUSE, load_site

    site = load_site(WAREHOUSE)
    cfg = StudyConfig(beacons=tuple(map(tuple, site.positions)), path=site.path, speed=1.0,
                      laps=30.0 / 271.0, sigmas_deg=(1.0,), trials=6, seed=1, site=WAREHOUSE,
                      methods=("mins-fixed", "ml-static", "bearing-filter"))
    res = run_study(cfg)
    assert all(r.diverged_trials == 0 for r in res.results)
    ml = res.row("ml-static", 1.0)
    assert abs(ml.visible_rmse / ml.crlb_rmse - 1.0) <= 0.05
    assert res.visible_t is not None and res.visible_t.sum(axis=1).max() < 32
    vis = site.visible(res.truth)
    assert (vis == res.visible_t).all()
    own = crlb_rmse(res.truth, site.positions, np.where(vis, np.radians(1.0), np.inf))
    assert np.isfinite(own).all()  # the route is seen by two or more everywhere
    assert ml.crlb_rmse == pytest.approx(math.sqrt(float(np.mean(own**2))), rel=1e-12)
    all32 = crlb_rmse(res.truth, site.positions, np.full(32, np.radians(1.0)))
    assert ml.crlb_rmse > 1.2 * math.sqrt(float(np.mean(all32**2)))
    assert [r.mean_error for r in run_study(cfg).results] == [r.mean_error for r in res.results]
    assert "site" in format_table(res) and "visible_rmse" in json.dumps(to_json(res))

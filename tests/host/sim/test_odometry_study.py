"""`host-sim study --odometry`: bad options are one line; a small run prints every target,
writes its JSON and both figures, and the pose filter beats the bearing-only methods."""

from __future__ import annotations

import json

import pytest

from host.sim.cli import main
from host.sim.odometry import FUSED, OdometryConfig, run_odometry_study, targets


@pytest.mark.parametrize("argv", [
    ["study", "--odometry", "--path", "static:0,-2"],
    ["study", "--odometry", "--occlusion", "10"],
    ["study", "--odometry", "--occlusion", "a+3"],
    ["study", "--odometry", "--occlusion", "10+0"],
    ["study", "--odometry", "--occlusion", "17+3"],  # the lap ends before they see again
    ["study", "--odometry", "--slip", "-0.1"],
    ["study", "--odometry", "--track", "0"],
    ["study", "--odometry", "--lag-ms", "nan"],
])
def test_bad_odometry_options_exit_2_with_one_line(argv, capsys) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("host-sim: error: ") and err.count("\n") == 1


def test_small_run_prints_targets_and_writes_figures(tmp_path, capsys) -> None:
    out = tmp_path / "o.json"
    plots = tmp_path / "plots"
    assert main(["study", "--odometry", "--trials", "4", "--methods", "bearing-filter",
                 "--laps", "0.6", "--occlusion", "5+2", "--json", str(out),
                 "--plots", str(plots)]) == 0
    text = capsys.readouterr().out
    assert "targets (issue 15):" in text and "pose-filter" in text
    doc = json.loads(out.read_text())
    assert {r["sigma_deg"] for r in doc["targets"]} == {1.0, 3.0}
    assert (plots / "odometry_occlusion.png").stat().st_size > 10_000
    assert (plots / "odometry_heading.png").stat().st_size > 10_000


def test_fused_beats_bearing_only_and_survives_the_occlusion() -> None:
    cfg = OdometryConfig(trials=6, sigmas_deg=(3.0,), methods=("bearing-filter",), laps=0.7,
                         occlusion_at=6.0, occlusion_s=3.0, seed=4)
    res = run_odometry_study(cfg)
    fused = res.mean_error("in time", FUSED, 0)
    assert fused < 0.7 * res.mean_error("in time", "bearing-filter", 0)
    grow, _ = res.growth(FUSED, 0)
    assert grow < 0.1 < res.growth("bearing-filter", 0)[0]
    rows = {r["target"]: r for r in targets(res)}
    assert any(k.startswith("lagged") and r["met"] for k, r in rows.items())

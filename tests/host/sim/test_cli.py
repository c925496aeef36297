"""`host-sim`: bad arguments exit 2 with one line; study, map and bench produce their outputs."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from host.sim.cli import main


@pytest.mark.parametrize("argv", [
    ["study", "--beacons", "0,0"],
    ["study", "--beacons", "0,0;0,0;1,1"],
    ["study", "--beacons", "0,0;1"],
    ["study", "--beacons", "a,b;1,1"],
    ["study", "--methods", "mins-fixed,kalman"],
    ["study", "--sigma-deg", "1,0"],
    ["study", "--sigma-deg", "-1"],
    ["study", "--sigma-deg", "x"],
    ["study", "--path", "circle:0,0"],
    ["study", "--path", "ellipse:0,0,1"],
    ["study", "--trials", "0"],
    ["study", "--trials", "two"],
    ["study", "--rate", "-5"],
    ["study", "--speed", "0"],
    ["sensitivity-map", "--beacons", "1,1", "--out", "x.png"],
    ["sensitivity-map"],
    ["frobnicate"],
    [],
])
def test_bad_arguments_exit_2_with_one_line(argv: list[str], capsys) -> None:  # noqa: ANN001
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("host-sim: error: ")
    assert err.count("\n") == 1 and "Traceback" not in err


def test_bad_argument_in_a_real_process_has_no_traceback() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "host.sim.cli", "study", "--beacons", "0,0;0,0"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "duplicate" in proc.stderr


def test_small_study_prints_table_and_writes_json(tmp_path, capsys) -> None:  # noqa: ANN001
    out = tmp_path / "r.json"
    rc = main(["study", "--trials", "5", "--sigma-deg", "1,2", "--laps", "0.3",
               "--methods", "mins-fixed,bearing-filter", "--json", str(out),
               "--beacons", "-3,-3;0,0;3,-3;0,-5"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "mins-fixed" in text and "bearing-filter" in text and "Verdict" not in text
    doc = json.loads(out.read_text())
    assert len(doc["results"]) == 4
    assert doc["config"]["beacons"][3] == [0.0, -5.0]
    assert {r["sigma_deg"] for r in doc["results"]} == {1.0, 2.0}


def test_plots_and_sensitivity_map(tmp_path, capsys) -> None:  # noqa: ANN001
    pytest.importorskip("matplotlib")
    rc = main(["study", "--trials", "3", "--sigma-deg", "1", "--laps", "0.2",
               "--plots", str(tmp_path / "p")])
    assert rc == 0
    names = sorted(p.name for p in (tmp_path / "p").iterdir())
    assert names == ["error_vs_sigma.png", "pair_choice.png", "sensitivity_map.png",
                     "sensitivity_spacing.png", "trajectories.png"]
    for p in (tmp_path / "p").iterdir():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    png = tmp_path / "m.png"
    assert main(["sensitivity-map", "--beacons", "0,0;4,0", "--out", str(png),
                 "--resolution", "60", "--norm", "frobenius"]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_bench_agrees_with_filterpy(capsys) -> None:  # noqa: ANN001
    assert main(["bench", "--trials", "4", "--steps", "30"]) == 0
    out = capsys.readouterr().out
    assert "agree to 1e-9" in out and "steps/s" in out


@pytest.mark.parametrize("argv, words", [
    (["study", "--site", "/nonexistent/site.toml"], "cannot read"),
    (["study", "--site", "warehouse", "--beacons", "0,0;1,1"], "--beacons and --site"),
])
def test_bad_site_arguments_exit_2(argv: list[str], words: str, capsys) -> None:  # noqa: ANN001
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("host-sim: error: ") and words in err and err.count("\n") == 1

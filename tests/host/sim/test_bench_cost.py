"""host-sim bench's estimator cost table: both paths on the same bearings, an honest verdict."""

from __future__ import annotations

from host.sim.bench import CostRow, format_cost, run_cost_bench
from host.sim.cli import main


def test_cost_bench_times_both_paths_on_every_layout() -> None:
    rows = run_cost_bench(methods=("mins-fixed", "ekf-angle"), epochs=20,
                          paths=("floats", "numpy"))
    got = {(r.layout, r.method, r.path) for r in rows}
    assert got == {(lay, m, p) for lay in ("paper", "warehouse", "ring")
                   for m in ("mins-fixed", "ekf-angle") for p in ("floats", "numpy")}
    assert all(r.epochs == 20 and r.median_us > 0 and r.p90_us >= r.median_us for r in rows)
    assert all(r.n == (3 if r.layout == "paper" else 32) for r in rows)
    assert all(r.visible_mean == 32 for r in rows if r.layout == "ring")  # all see the robot
    text = format_cost(rows)
    assert "numpy/floats" in text and "load average" in text and "Python loop" in text
    assert "N=32 ring" in text


def _row(layout: str, path: str, us: float) -> CostRow:
    return CostRow(layout, 3 if layout == "paper" else 32, "mins-fixed", us, us * 1.5, 10, 5.0,
                   path)


def test_cost_verdict_says_by_how_much_a_target_is_missed() -> None:
    missed = format_cost([_row("paper", "floats", 90.0), _row("warehouse", "floats", 250.0)])
    assert missed.splitlines()[2].endswith("MISSED by 50 µs")
    met = format_cost([_row("paper", "floats", 90.0), _row("warehouse", "floats", 150.0),
                       _row("warehouse", "numpy", 900.0)])
    assert met.rstrip().splitlines()[2].endswith("met") and "6.0x" in met
    # the verdict is the worse of the two N = 32 sites
    ring = format_cost([_row("paper", "floats", 90.0), _row("warehouse", "floats", 150.0),
                        _row("ring", "floats", 260.0)])
    assert ring.splitlines()[2].endswith("MISSED by 60 µs")


def test_cost_numpy_flag(capsys) -> None:  # noqa: ANN001
    assert main(["bench", "--trials", "2", "--steps", "5", "--cost-epochs", "5",
                 "--cost-numpy"]) == 0
    assert "N=32 numpy path" in capsys.readouterr().out

"""Issue 15's figures: the odometry study's targets (200 trials, σ 1° and 3°), and what the
pose filter costs the daemon (batch 1) per input, in time and late.

    .venv/bin/python -m tests.bench.odometry_bench [--trials N] [--skip-study]

Prints figures; asserts nothing about time (a shared machine's timings vary).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time

import numpy as np


def cost_per_event(late_s: float, seconds: float = 6.0,
                   method: str = "mins-fixed", scalar: bool = True) -> dict[str, float]:
    """Median µs per input of a batch-1 FusedEstimator fed 3 beacons at 50 Hz and odometry
    and gyro at 50 Hz each, the odometry and gyro arriving ``late_s`` after measured; and the
    process CPU time per second of the run (``cpu_share``: after its first quarter, the
    start's fit left out). ``scalar=False``: the numpy batch path at batch 1, for comparison."""
    from host.estimator import make_estimator
    from host.estimator.posekf import FusedEstimator, PoseFilterOptions
    from host.scene import PAPER_BEACONS
    from host.sim.odometry import OdometryConfig, _arrivals, draw_events

    cfg = OdometryConfig(trials=1, sigmas_deg=(1.0,), rate=50.0, laps=seconds / 18.85,
                         lag_s=late_s, jitter_s=0.2 * late_s)
    ev = draw_events(cfg, np.array([math.radians(1.0)]), np.random.default_rng(0))
    order, _ = _arrivals(cfg, ev, "lagged" if late_s > 0 else "in time",
                         np.random.default_rng(1))
    base = make_estimator(method, np.array(PAPER_BEACONS), math.radians(1.0))
    est = FusedEstimator(base, PoseFilterOptions(horizon=late_s * 1.5 + 0.15, scalar=scalar))
    per: dict[int, list[float]] = {0: [], 1: [], 2: []}
    for j in order:
        k = int(ev.kind[j])
        t0 = time.process_time()  # CPU time: a loaded machine does not inflate it
        if k == 0:
            est.observe(ev.t[j], int(ev.beacon[j]), ev.a[j])
            est.estimate(ev.t[j])  # the daemon asks for a pose after every bearing
        elif k == 1:
            est.odom(ev.t[j], ev.a[j], ev.b[j], ev.r[j])
        else:
            est.gyro(ev.t[j], ev.a[j], ev.gyro_var)
        per[k].append((time.process_time() - t0) * 1e6)
    out = {name: statistics.median(per[k][len(per[k]) // 4:])
           for k, name in ((0, "bearing+estimate"), (1, "odom"), (2, "gyro"))}
    total_s = sum(sum(v[len(v) // 4:]) for v in per.values()) * 1e-6
    span = float(ev.t.max()) * 0.75
    out["cpu_share"] = total_s / span
    out["reruns_per_input"] = est.pf.reruns / max(1, len(order))
    # the wrapped strategy alone on the same bearings (what the daemon spends without inputs)
    alone = make_estimator(method, np.array(PAPER_BEACONS), math.radians(1.0))
    base_s = []
    for j in order:
        if int(ev.kind[j]) == 0:
            t0 = time.process_time()
            alone.observe(ev.t[j], int(ev.beacon[j]), ev.a[j])
            alone.estimate(ev.t[j])
            base_s.append(time.process_time() - t0)
    out["base_share"] = sum(base_s[len(base_s) // 4:]) / span
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--skip-study", action="store_true")
    a = ap.parse_args(argv if argv is not None else [])
    print("pose filter at batch 1 (the daemon), 3 beacons x 50 Hz + odometry 50 Hz + gyro "
          "50 Hz; CPU = process time per second of the run "
          f"(load average {os.getloadavg()[0]:.1f}):")
    runs = (("mins-fixed", 0.0, True), ("mins-fixed", 0.2, True), ("bearing-filter", 0.0, True),
            ("mins-fixed", 0.0, False), ("mins-fixed", 0.2, False))
    for method, late, scalar in runs:
        c = cost_per_event(late, method=method, scalar=scalar)
        path = "floats" if scalar else "numpy (the batch path at B = 1)"
        print(f"  {path}, wrapping {method}, inputs {late * 1e3:3.0f} ms late: median µs per "
              "bearing+estimate "
              f"{c['bearing+estimate']:.0f}, per odometry {c['odom']:.0f}, per gyro "
              f"{c['gyro']:.0f}; events re-run per input {c['reruns_per_input']:.1f}; "
              f"{100 * c['cpu_share']:.1f}% of a core (the wrapped strategy alone: "
              f"{100 * c['base_share']:.1f}%)")
    if not a.skip_study:
        from host.sim.odometry import OdometryConfig, format_odometry, run_odometry_study

        res = run_odometry_study(OdometryConfig(trials=a.trials))
        print(format_odometry(res))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""Benchmarks of `host-sim bench`: our batched KF against FilterPy, and the estimators' cost.

1. Our batched constant-velocity KF against FilterPy's KalmanFilter in a per-trial loop. Both
   filters see the same inputs (noisy position fixes along the default path, one set per trial)
   with the same F, Q, R and start; we check they agree to 1e-9 and print filter steps per
   second for each and their ratio.
2. Every estimator's cost per epoch at batch 1 (the daemon's shape) on the paper's 3 beacons
   and on the shipped 32-beacon warehouse (host/sites/warehouse.toml) with its visibility: the
   float path the daemon runs (host.estimator.single) and, when asked, the numpy path on the
   same bearings in the same run (so their ratio does not depend on the machine's load).
Figures, never assertions: this is a benchmark, not a test.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from host.estimator import kalman
from host.scene import DEFAULT_PATH, parse_path

__all__ = ["BenchResult", "run_bench", "make_inputs", "CostRow", "run_cost_bench", "format_cost"]


@dataclass
class BenchResult:
    trials: int
    steps: int
    ours_steps_per_s: float
    filterpy_steps_per_s: float
    max_abs_diff_x: float
    max_abs_diff_p: float

    @property
    def ratio(self) -> float:
        return self.ours_steps_per_s / self.filterpy_steps_per_s

    @property
    def agree(self) -> bool:
        return self.max_abs_diff_x <= 1e-9 and self.max_abs_diff_p <= 1e-9

    def format(self) -> str:
        return "\n".join([
            f"constant-velocity KF, {self.trials} trials x {self.steps} steps, same inputs",
            f"  ours (numpy, batched over trials): {self.ours_steps_per_s:14,.0f} steps/s",
            f"  FilterPy KalmanFilter, per trial:  {self.filterpy_steps_per_s:14,.0f} steps/s",
            f"  ratio ours / FilterPy:             {self.ratio:14.1f} x",
            f"  max |Δx| = {self.max_abs_diff_x:.2e}, max |ΔP| = {self.max_abs_diff_p:.2e} "
            f"-> {'agree to 1e-9' if self.agree else 'DISAGREE (> 1e-9)'}",
        ])


def make_inputs(trials: int, steps: int, seed: int, dt: float = 0.1, sigma: float = 0.05):
    """Noisy position fixes z (steps, trials, 2) along the default path, and R (2, 2)."""
    path = parse_path(DEFAULT_PATH)
    t = np.arange(steps) * dt
    truth = path.position(t, 0.5)
    rng = np.random.default_rng(seed)
    z = truth[:, None, :] + sigma * rng.standard_normal((steps, trials, 2))
    r = np.array([[sigma**2, 0.3 * sigma**2], [0.3 * sigma**2, 1.5 * sigma**2]])
    return z, r


def _ours(z: np.ndarray, r: np.ndarray, x0: np.ndarray, p0: np.ndarray, dt: float, q: float):
    x = np.broadcast_to(x0, (z.shape[1], 4)).copy()
    p = np.broadcast_to(p0, (z.shape[1], 4, 4)).copy()
    for k in range(z.shape[0]):
        x, p = kalman.predict(x, p, dt, q)
        x, p = kalman.update_position(x, p, z[k], r)
    return x, p


def _filterpy(z: np.ndarray, r: np.ndarray, x0: np.ndarray, p0: np.ndarray, dt: float, q: float):
    from filterpy.kalman import KalmanFilter

    f = kalman.cv_transition(dt)
    qm = kalman.cv_process_noise(dt, q)
    h = np.hstack([np.eye(2), np.zeros((2, 2))])
    xs, ps = [], []
    for b in range(z.shape[1]):
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = x0.reshape(4, 1).copy()
        kf.P = p0.copy()
        kf.F, kf.Q, kf.H, kf.R = f, qm, h, r
        for k in range(z.shape[0]):
            kf.predict()
            kf.update(z[k, b].reshape(2, 1))
        xs.append(kf.x.ravel().copy())
        ps.append(kf.P.copy())
    return np.array(xs), np.array(ps)


def run_bench(trials: int = 200, steps: int = 200, seed: int = 0, q: float = 0.02) -> BenchResult:
    """Time both filters over the same inputs and compare their final states."""
    dt = 0.1
    z, r = make_inputs(trials, steps, seed, dt)
    x0 = np.array([z[0, 0, 0], z[0, 0, 1], 0.0, 0.0])
    p0 = np.diag([r[0, 0], r[1, 1], 1.0, 1.0])
    _ours(z[:5], r, x0, p0, dt, q)  # warm-up (imports, caches)
    t0 = time.perf_counter()
    xo, po = _ours(z, r, x0, p0, dt, q)
    t_ours = time.perf_counter() - t0
    t0 = time.perf_counter()
    xf, pf = _filterpy(z, r, x0, p0, dt, q)
    t_fp = time.perf_counter() - t0
    n = trials * steps
    return BenchResult(
        trials, steps, n / t_ours, n / t_fp,
        float(np.max(np.abs(xo - xf))), float(np.max(np.abs(po - pf))),
    )


# ------------------------------------------------------------------ estimator cost per epoch
@dataclass
class CostRow:
    """Cost of one method on one layout: per-epoch µs (median, p90) and the epochs timed."""

    layout: str
    n: int
    method: str
    median_us: float
    p90_us: float
    epochs: int
    visible_mean: float
    path: str = "floats"  # "floats" (make_estimator's batch-1 default) or "numpy" (scalar=False)


def _cost_scene(layout: str) -> tuple[np.ndarray, object, float, object]:
    """(beacons, path, speed, site or None) of the paper's triangle or the shipped warehouse."""
    from host.scene import DEFAULT_SPEED, PAPER_BEACONS
    from host.site import WAREHOUSE, load_site

    if layout == "paper":
        return np.array(PAPER_BEACONS, dtype=float), parse_path(DEFAULT_PATH), DEFAULT_SPEED, None
    if layout == "ring":  # tests/bench/cpu_bench's 32x2 site: every beacon sees the robot
        a = 2 * math.pi * np.arange(32) / 32
        ring = np.stack([5.0 * np.cos(a), -2.0 + 5.0 * np.sin(a)], axis=1)
        return ring, parse_path("circle:0,-2,2"), DEFAULT_SPEED, None
    site = load_site(WAREHOUSE)
    assert site.path is not None
    return site.positions, parse_path(site.path), float(site.speed or 1.0), site


def run_cost_bench(methods: tuple[str, ...] = ("mins-fixed", "mins-variable", "avg-variable",
                                               "ekf-angle", "ml-static", "bearing-filter"),
                   epochs: int = 1500, rate: float = 50.0, seed: int = 0,
                   paths: tuple[str, ...] = ("floats",),
                   makers: dict[str, Callable[..., Any]] | None = None,
                   layouts: tuple[str, ...] = ("paper", "warehouse", "ring")) -> list[CostRow]:
    """Estimator cost per epoch as the daemon pays it (batch 1): one bearing in, one estimate
    out. The visible beacons are polled round-robin at `rate` per second each (the daemon's
    default); a beacon that loses sight is reported lost (Estimator.lost) and polled no more
    until it sees again. Timed: observe() + estimate() of each epoch and the estimate read as
    the daemon reads it (Estimate.floats(): Python numbers), after 200 warm-up epochs,
    in this thread's CPU time (time.thread_time_ns: what other processes on a loaded machine
    take does not count, unlike wall time; but a loaded machine's shared cores and caches still
    slow it). paths: "floats" (the batch-1 float path) and/or "numpy" (the batched path at
    B = 1); with both, each epoch is timed on one then the other, on the same bearings, so the
    machine's load weighs on both alike and their ratio holds. makers: instead of paths, named
    estimator factories (method, beacons, sigma) -> estimator, timed the same way on the same
    bearings, in turn first and second from one epoch to the next (tests/bench/cost_ab_bench
    sets a git revision's float path beside this tree's)."""
    from host.estimator import make_estimator

    if makers is None:
        makers = {q: (lambda m, b, s, q=q: make_estimator(m, b, s, batch=1,
                                                          scalar=q == "floats"))
                  for q in paths}
        turns = False
    else:
        paths, turns = tuple(makers), True
    rows = []
    for layout in layouts:
        beacons, path, speed, site = _cost_scene(layout)
        n = len(beacons)
        sigma = np.radians(1.0)
        for method in methods:
            rng = np.random.default_rng(seed)
            ests = [makers[q](method, beacons, sigma) for q in paths]
            theta = np.zeros(1)
            t, k, vis_prev = 0.0, 0, np.zeros(n, dtype=bool)
            times: list[list[int]] = [[] for _ in paths]
            counts = []
            start = 0.37 * path.lap_time(speed) if path.length else 0.0
            while len(counts) < epochs + 200:
                pos = path.position(start + t, speed)
                vis = site.visible(pos) if site is not None else np.ones(n, dtype=bool)
                for i in np.flatnonzero(vis_prev & ~vis):
                    for est in ests:
                        est.lost(int(i))
                vis_prev = vis
                seen = np.flatnonzero(vis)
                if len(seen) == 0:
                    t += 1.0 / rate
                    continue
                i = int(seen[k % len(seen)])
                k += 1
                d = pos - beacons[i]
                theta[0] = math.atan2(d[1], d[0]) + sigma * rng.standard_normal()
                pairs = list(zip(ests, times, strict=True))
                for est, out in (pairs[::-1] if turns and len(counts) % 2 else pairs):
                    t0 = time.thread_time_ns()
                    est.observe(t, i, theta)
                    est.estimate(t).floats()  # read as the daemon reads it (fusion.py)
                    out.append(time.thread_time_ns() - t0)
                counts.append(len(seen))
                t += 1.0 / (rate * len(seen))
            for path_name, ts in zip(paths, times, strict=True):
                us = np.array(ts[200:]) * 1e-3
                rows.append(CostRow(layout, n, method, float(np.median(us)),
                                    float(np.percentile(us, 90)), len(us),
                                    float(np.mean(counts[200:])), path_name))
    return rows


def python_speed_ms(repeat: int = 5) -> float:
    """Thread CPU ms of a fixed pure-Python loop (the best of `repeat`): printed beside the cost
    table, so runs on a quiet and on a loaded machine can be told apart."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.thread_time_ns()
        acc = 0.0
        for k in range(100_000):
            acc += k * 0.5
        best = min(best, (time.thread_time_ns() - t0) * 1e-6)
    return best


def format_cost(rows: list[CostRow], target_us: float = 200.0) -> str:
    """The cost table: each method at N = 3 beside N = 32 (and the numpy path's N = 32 with the
    ratio, where it was timed), and the verdict on the target."""
    by = {(r.layout, r.method, r.path): r for r in rows}
    methods = list(dict.fromkeys(r.method for r in rows))
    numpy_too = any(r.path == "numpy" for r in rows)
    load = os.getloadavg()
    cores = os.cpu_count() or 1
    out = ["estimator cost per epoch (one bearing in, one estimate out; batch 1, the daemon's "
           "shape), median (p90) µs of thread CPU time; load average "
           + " ".join(f"{v:.2f}" for v in load)
           + f" on {cores} cores; a fixed Python loop took {python_speed_ms():.2f} ms",
           f"  {'method':<15} {'N=3 paper':>16} {'N=32 warehouse':>16} {'N=32 ring':>16}"
           + (f" {'N=32 numpy path':>16} {'numpy/floats':>12}" if numpy_too else "")
           + f"   target N=32 <= {target_us:.0f} µs"]
    for m in methods:
        a, b = by.get(("paper", m, "floats")), by.get(("warehouse", m, "floats"))
        ring = by.get(("ring", m, "floats"))
        cells = [f"{r.median_us:6.0f} ({r.p90_us:5.0f})" if r else f"{'—':>16}"
                 for r in (a, b, ring)]
        line = f"  {m:<15} {cells[0]:>16} {cells[1]:>16} {cells[2]:>16}"
        if numpy_too:
            c = by.get(("warehouse", m, "numpy"))
            line += (f" {c.median_us:6.0f} ({c.p90_us:5.0f})" if c else f" {'—':>16}")
            line += (f" {c.median_us / b.median_us:11.1f}x" if c and b else f" {'—':>12}")
        worst = max((r for r in (b, ring) if r is not None), key=lambda r: r.median_us,
                    default=None)
        verdict = "" if worst is None else ("met" if worst.median_us <= target_us else
                                            f"MISSED by {worst.median_us - target_us:.0f} µs")
        out.append(f"{line}   {verdict}")
    w = next((r for r in rows if r.layout == "warehouse"), None)
    if w is not None:
        out.append(f"  (warehouse: {w.visible_mean:.1f} of 32 beacons see the robot on average "
                   f"along its route; ring: the 32 of cpu_bench's 32x2 site around the robot's "
                   f"circle, all seeing it; {w.epochs} epochs timed per method)")
    if load[0] > cores:
        out.append(f"  (load {load[0]:.1f} > {cores} cores: every figure is inflated by the "
                   "machine's other work; the ratio to the numpy path is not)")
    return "\n".join(out)

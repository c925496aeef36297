"""What an epoch holds: one per bearing, or one per POLL (the daemon's ``estimator.epochs``).

    python -m tests.bench.epoch_bench [--seconds 10] [--seeds 2] [--methods mins-fixed,...]

The daemon's shape (batch 1, the float path) on two sites: the cpu_bench's 32-beacon ring
(16 bearings a POLL, 54 POLLs/s, as its two buses deliver them) and the paper's triangle (3 a
POLL at 50/s). Each POLL's bearings are measured at staggered times in the 10 ms before it
ends, with Gaussian noise of σ. "bearing": every bearing its own epoch (estimate() after each,
as the daemon did); "cycle": the estimator holds the epoch open (Estimator.hold) and fuses it
once, when the POLL is over. Figures: the pose's RMS position error at each POLL's end (after
3 s), the mean over the seeds, and the estimator's CPU per POLL (thread time, median of the
POLLs) — for the same bearings. Prints; asserts nothing.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

import numpy as np

from host.estimator import make_estimator
from host.scene import PAPER_BEACONS

RING = np.array([(5.0 * math.cos(2 * math.pi * k / 32), -2.0 + 5.0 * math.sin(2 * math.pi * k / 32))
                 for k in range(32)])
PAPER = np.array(PAPER_BEACONS, dtype=float)


def _path(site: np.ndarray):
    if len(site) == 32:  # a circle of radius 2 inside the ring
        return lambda t: (2.0 * math.cos(0.25 * t), -2.0 + 2.0 * math.sin(0.25 * t))
    cx, cy = site.mean(axis=0)
    return lambda t: (cx + 0.3 * math.cos(0.25 * t), cy + 0.3 * math.sin(0.25 * t))


def run(method: str, site: np.ndarray, hold: bool, sigma_deg: float, seed: int,
        per_poll: int, polls_hz: float, seconds: float) -> tuple[float, float]:
    """(RMS error, median estimator µs per POLL) of one track."""
    n = len(site)
    est = make_estimator(method, site, math.radians(sigma_deg), batch=1)
    est.hold = hold
    pos = _path(site)
    rng = np.random.default_rng(seed)
    theta = np.zeros(1)
    errs, cost = [], []
    k, t, dt = 0, 0.0, 1.0 / polls_hz
    clock = time.thread_time
    while t < seconds:
        c = 0.0
        tm = t
        for j in range(per_poll):
            i = k % n
            k += 1
            tm = t - 0.01 + 0.005 * j / per_poll
            x, y = pos(tm)
            theta[0] = math.atan2(y - site[i][1], x - site[i][0]) \
                + rng.normal(0.0, math.radians(sigma_deg))
            c0 = clock()
            est.observe(tm, i, theta)
            if not hold:
                est.estimate(tm)
            c += clock() - c0
        c0 = clock()
        e = est.estimate(tm).floats()
        cost.append(c + clock() - c0)
        if e.valid and t > 3.0:
            x, y = pos(tm)
            errs.append(math.hypot(e.x[0] - x, e.x[1] - y))
        t += dt
    return math.sqrt(sum(v * v for v in errs) / len(errs)), statistics.median(cost) * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--methods", default="mins-fixed,mins-variable,ml-static")
    args = ap.parse_args(argv if argv is not None else [])
    print("epochs: RMS position error (gu) at each POLL's end, mean of "
          f"{args.seeds} seeds, {args.seconds:g} s each; estimator µs per POLL (median)")
    for name, site, per_poll, hz in (("32-beacon ring", RING, 16, 54.0),
                                     ("paper triangle", PAPER, 3, 50.0)):
        print(f"  {name}: {per_poll} bearings a POLL, {hz:g} POLLs/s")
        for method in args.methods.split(","):
            for sig in (0.5, 1.0, 2.0):
                out = {}
                for hold in (False, True):
                    r = [run(method, site, hold, sig, s, per_poll, hz, args.seconds)
                         for s in range(args.seeds)]
                    out[hold] = (statistics.mean(e for e, _ in r),
                                 statistics.median(c for _, c in r))
                (eb, cb), (ec, cc) = out[False], out[True]
                print(f"    {method:14s} σ {sig:3.1f}°: per bearing {eb:.4f} gu {cb:6.0f} µs | "
                      f"per POLL {ec:.4f} gu {cc:6.0f} µs | error ×{ec / eb:.3f}, "
                      f"CPU ×{cc / cb:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

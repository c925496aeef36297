"""Benchmark: our batched constant-velocity KF against FilterPy's KalmanFilter in a per-trial loop.

Both filters see the same inputs (noisy position fixes along the default path, one set per
trial) with the same F, Q, R and start; we check they agree to 1e-9 and print filter steps per
second for each and their ratio. Figures, never assertions: this is a benchmark, not a test.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from host.estimator import kalman
from host.scene import DEFAULT_PATH, parse_path

__all__ = ["BenchResult", "run_bench", "make_inputs"]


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

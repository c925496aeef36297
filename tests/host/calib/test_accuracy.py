"""After calibration the daemon's fusion is as accurate as with a perfectly known installation.

Truth: heading offsets up to +-20 deg, beacons off their nominal positions, 1 deg noise. The
calibration (TruthSampler at ten points, 50 samples, robot on its marks to 0.01 grid units) gives
offsets, positions, sigma and R_c; the same stepper-frame bearings along the default circle then
go through the daemon's Fusion with the calibrated config and with the true one. Figure: RMSE
ratio calibrated / perfect over eight seeded installations; the median must be <= 1.10 (the
target), and no single installation may be off by more than 1.25 (mark placement limits it).
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from host.calib.solver import CalibrationData, SolveOptions, solve
from host.daemon.buscore import Bearing
from host.daemon.config import BeaconConfig, Config, EstimatorConfig
from host.daemon.fusion import Fusion
from host.daemon.sinks import Sink
from tests.host.calib.fake import TruthSampler

NOMINAL = np.array([[-3.0, -3.0], [0.0, 0.0], [3.0, -3.0]])
# a commissioning grid: ten marks spread over the working area, off every baseline
POINTS = np.array([[0, -2], [-1.5, -1.2], [1.5, -1.2], [0, -4.5], [2, -2.5], [-2, -2.5],
                   [-1, -3.8], [1, -3.8], [0, -1], [-3.5, -1.5]], dtype=float)


class _Poses(Sink):
    def __init__(self) -> None:
        self.poses: list = []

    def pose(self, pose) -> None:  # noqa: ANN001
        self.poses.append(pose)


def _config(pos: np.ndarray, heads: np.ndarray, sigma: np.ndarray, method: str,
            r: tuple | None) -> Config:
    return Config(beacons=tuple(BeaconConfig(i + 1, (float(p[0]), float(p[1])), float(h),
                                             float(s))
                                for i, (p, h, s) in enumerate(zip(pos, heads, sigma,
                                                                  strict=True))),
                  estimator=EstimatorConfig(method=method, R=r))


def _track_rmse(cfg: Config, stepper: np.ndarray, times: np.ndarray, truth: np.ndarray) -> float:
    sink = _Poses()
    clock = {"t": 0.0}
    fusion = Fusion(cfg, sink, now=lambda: clock["t"])
    errs = []
    for k, t in enumerate(times):
        i = k % 3
        clock["t"] = t
        theta = (stepper[k] + cfg.beacons[i].heading_rad + math.pi) % (2 * math.pi) - math.pi
        p = fusion.bearing(Bearing(address=i + 1, index=i, t=float(t), theta=float(theta)))
        if p is not None and t > 2.0:  # after the filter settles
            errs.append(math.hypot(p.x - truth[k, 0], p.y - truth[k, 1]))
    return float(np.sqrt(np.mean(np.square(errs))))


def _calibrated_ratio(method: str, seed: int) -> float:
    rng = np.random.default_rng(seed)
    heads = np.radians(rng.uniform(-20.0, 20.0, 3))
    true_b = NOMINAL + rng.normal(0.0, 0.08, NOMINAL.shape)
    sigma = np.radians(np.full(3, 1.0))

    sampler = TruthSampler(true_b, heads, sigma, seed=seed + 10, placement_sd=0.01)

    async def collect() -> np.ndarray:
        rows = []
        for p in POINTS:
            await sampler.place(*p)
            rows.append(await sampler.collect(50, 1.0))
        return np.stack(rows)

    data = CalibrationData(POINTS, asyncio.run(collect()))
    res = solve(data, NOMINAL, options=SolveOptions(positions=True, point_sigma=0.01))
    assert res.plausible, res.problems

    # one robot run: 3 beacons in turn at 90 Hz total, 30 s on the default circle
    times = np.arange(0, 30.0, 1 / 90.0)
    ang = 0.5 * times / 1.5
    truth = np.stack([1.5 * np.cos(ang), -2.0 + 1.5 * np.sin(ang)], axis=1)
    idx = np.arange(len(times)) % 3
    d = truth - true_b[idx]
    theta = np.arctan2(d[:, 1], d[:, 0])
    stepper = theta - heads[idx] + sigma[idx] * rng.standard_normal(len(times))

    rc = tuple(map(tuple, res.rc.tolist())) if "fixed" in method else None
    perfect = _track_rmse(_config(true_b, heads, sigma, method, None), stepper, times, truth)
    calibrated = _track_rmse(_config(res.beacons, res.offsets, res.sigma, method, rc),
                             stepper, times, truth)
    naive = _track_rmse(_config(NOMINAL, np.zeros(3), sigma, method, None), stepper, times,
                        truth)
    print(f"{method} seed {seed}: RMSE perfect {perfect:.4f}, calibrated {calibrated:.4f} "
          f"(ratio {calibrated / perfect:.3f}), uncalibrated {naive:.4f} grid units")
    assert naive > 3 * perfect  # the offsets matter: without them the track is far off
    return calibrated / perfect


@pytest.mark.parametrize("method", ["mins-fixed", "bearing-filter"])
def test_calibrated_within_10_percent_of_perfect(method: str) -> None:
    ratios = [_calibrated_ratio(method, seed) for seed in range(8)]
    print(f"{method}: ratios {', '.join(f'{r:.3f}' for r in ratios)}")
    assert float(np.median(ratios)) <= 1.10
    assert max(ratios) <= 1.25

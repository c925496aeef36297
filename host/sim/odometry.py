"""The odometry study: bearing-only estimators against the pose filter fed the robot's wheel
odometry and gyro, on the same runs (``host-sim study --odometry``).

The robot drives the path as a differential-drive robot: speed v along the path, heading θ its
direction of travel, yaw rate ω = dθ/dt, wheel speeds v ∓ ω track/2. Every trial draws

- bearings as the study does (Gaussian σ, each beacon at its own time: (k + i/N) / rate);
- wheel odometry at ``odom_rate``: each wheel's speed off by (slip · |wheel speed| + v_sigma)
  · N(0, 1), white, turned into (v, ω) — the noise model the daemon's inputs assume
  (host.daemon.inputs ``odom_noise``), so the filter is told the truth about its inputs;
- a gyro at ``odom_rate``: ω + bias + gyro_sigma · N(0, 1), the bias fixed (0.5°/s).

Three scenarios on those same draws:

  in time     every input fused when measured;
  occlusion   no bearing from any beacon in [occlusion_at, occlusion_at + occlusion_s);
  lagged      odometry and gyro arrive lag ± jitter (uniform) after they were measured, out
              of order among themselves; bearings in time.

Every estimator is asked for its estimate on one output grid (``out_rate``) with what has
arrived by then. Figures, after ``warmup_s``: mean position error per method; the pose
filter's heading RMSE; its NEES on (x, y, θ), averaged over the trials at each output time,
against the 95% χ² band of that average; the occlusion's error growth (mean over trials of
the error when the beacons see again minus when they went blind) and the re-acquisition jump:
the filter's position 0.3 s after the first bearing minus where a copy of it fed only the
odometry put it, in σ of that copy's reported covariance.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from host.daemon.config import InputsConfig
from host.daemon.inputs import Inputs
from host.estimator import calibrate_rc, make_estimator, wrap_angle
from host.estimator.posekf import FusedEstimator, PoseFilterOptions
from host.scene import DEFAULT_PATH, DEFAULT_SPEED, PAPER_BEACONS, parse_path
from host.sim.study import calibration_locations

__all__ = ["OdometryConfig", "OdometryResult", "run_odometry_study", "format_odometry",
           "chi2_band"]

Array = NDArray[np.float64]
SCENARIOS = ("in time", "occlusion", "lagged")
FUSED = "pose-filter"
JUMP_AFTER_S = 0.3
SETTLED_S = 5.0  # the heading of a track started at ~1 s has settled by then (the figures)


@dataclass
class OdometryConfig:
    """One odometry study (JSON-serialisable through ``as_dict``)."""

    beacons: tuple[tuple[float, float], ...] = PAPER_BEACONS
    path: str = DEFAULT_PATH
    speed: float = DEFAULT_SPEED
    rate: float = 10.0  # bearings per beacon per second
    laps: float = 1.0
    sigmas_deg: tuple[float, ...] = (1.0, 3.0)
    trials: int = 200
    seed: int = 0
    methods: tuple[str, ...] = ("mins-fixed", "mins-variable", "ekf-angle", "bearing-filter")
    base: str = "bearing-filter"  # the strategy the pose filter starts from and falls back to
    odom_rate: float = 50.0
    slip: float = 0.02
    v_sigma: float = 0.005
    track: float = 1.0
    gyro_bias_dps: float = 0.5
    gyro_sigma: float = 0.005
    occlusion_at: float = 10.0
    occlusion_s: float = 3.0
    lag_s: float = 0.2
    jitter_s: float = 0.05
    warmup_s: float = 2.0
    out_rate: float = 20.0
    q_v: float | None = None  # the pose filter's process noise; None = PoseFilterOptions'
    q_w: float | None = None

    def as_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["beacons"] = [list(b) for b in self.beacons]
        return d


@dataclass
class OdometryResult:
    config: OdometryConfig
    times: Array  # (T,) output times
    #: (scenario, method) -> (S, trials, T) position error (NaN: no estimate yet)
    errors: dict[tuple[str, str], Array] = field(default_factory=dict)
    #: scenario -> (S, trials, T) heading error of the pose filter, rad (NaN: not fused)
    heading_errors: dict[str, Array] = field(default_factory=dict)
    nees: dict[str, Array] = field(default_factory=dict)  # scenario -> (S, T) trial-mean NEES
    #: scenario -> (S, T) RMS over trials of the filter's reported heading σ, rad
    heading_sigma: dict[str, Array] = field(default_factory=dict)
    jump_sigma: Array | None = None  # (S, trials) re-acquisition jump in σ
    elapsed_s: float = 0.0
    rerun_events: int = 0

    def mask_after_warmup(self) -> NDArray[np.bool_]:
        return self.times >= self.config.warmup_s

    def mean_error(self, scenario: str, method: str, si: int) -> float:
        e = self.errors[(scenario, method)][si][:, self.mask_after_warmup()]
        return float(np.nanmean(e))

    def heading_rmse_deg(self, scenario: str, si: int) -> float:
        h = self.heading_errors[scenario][si][:, self.mask_after_warmup()]
        return math.degrees(math.sqrt(float(np.nanmean(h**2))))

    def fused_share(self, scenario: str, si: int) -> float:
        h = self.heading_errors[scenario][si][:, self.mask_after_warmup()]
        return float(np.isfinite(h).mean())

    def occlusion_window(self) -> tuple[int, int]:
        """Output indices: the first at or after the beacons went blind, the last before they
        see again."""
        c = self.config
        k0 = int(np.searchsorted(self.times, c.occlusion_at))
        k1 = int(np.searchsorted(self.times, c.occlusion_at + c.occlusion_s)) - 1
        return k0, k1

    def growth(self, method: str, si: int) -> tuple[float, float]:
        """(mean, 95th percentile) over trials of the error growth through the occlusion."""
        k0, k1 = self.occlusion_window()
        e = self.errors[("occlusion", method)][si]
        g = e[:, k1] - e[:, k0]
        return float(np.nanmean(g)), float(np.nanpercentile(g, 95))

    def nees_summary(self, scenario: str, si: int) -> tuple[float, float, tuple[float, float]]:
        """(time-mean of the trial-averaged NEES, share of output times inside the band, band)."""
        n = self.nees[scenario][si]
        keep = self.mask_after_warmup() & np.isfinite(n)
        if scenario == "occlusion":
            keep &= ~self._occluded_or_reacquiring()
        lo, hi = chi2_band(3, self.config.trials)
        vals = n[keep]
        return float(vals.mean()), float(((vals >= lo) & (vals <= hi)).mean()), (lo, hi)

    def _occluded_or_reacquiring(self) -> NDArray[np.bool_]:
        c = self.config
        return (self.times >= c.occlusion_at) & (self.times < c.occlusion_at + c.occlusion_s + 1)


def chi2_band(dim: int, trials: int, p: float = 0.95) -> tuple[float, float]:
    """The two-sided p band of the average of ``trials`` NEES values of dimension ``dim``:
    χ²(dim · trials) quantiles / trials (Wilson–Hilferty, exact to ~1e-4 here)."""
    k = dim * trials
    z = _norm_ppf(0.5 + p / 2)
    c = 2.0 / (9.0 * k)

    def q(zz: float) -> float:
        return k * (1.0 - c + zz * math.sqrt(c)) ** 3 / trials

    return q(-z), q(z)


def _norm_ppf(p: float) -> float:
    """Standard normal quantile by bisection on erf (no scipy at run time)."""
    lo, hi = -10.0, 10.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if 0.5 * (1.0 + math.erf(mid / math.sqrt(2.0))) < p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def truth(path: Any, t: Array, speed: float) -> tuple[Array, Array, Array, Array]:
    """Position (T, 2), heading (T,), speed (T,), yaw rate (T,) of the robot at times t."""
    pos, vel = path.state(t, speed)
    heading = np.arctan2(vel[:, 1], vel[:, 0])
    h = 1e-3
    _, v_a = path.state(t - h, speed)
    _, v_b = path.state(t + h, speed)
    w = wrap_angle(np.arctan2(v_b[:, 1], v_b[:, 0]) - np.arctan2(v_a[:, 1], v_a[:, 0])) / (2 * h)
    return pos, heading, np.hypot(vel[:, 0], vel[:, 1]), w


@dataclass
class _Events:
    """Every trial's inputs, as arrays over events (E,) and trials (B,)."""

    t: Array  # measurement time
    kind: NDArray[np.int64]  # 0 bearing, 1 odometry, 2 gyro
    beacon: NDArray[np.int64]
    a: Array  # (E, B): bearing, v or wz
    b: Array  # (E, B): w (odometry)
    r: Array  # (E, B, 2, 2) odometry covariance (zeros otherwise)
    gyro_var: float


def draw_events(cfg: OdometryConfig, batch_sigma: Array, rng: np.random.Generator) -> _Events:
    """Bearings, odometry and gyro samples for every trial (the module docstring's models)."""
    path = parse_path(cfg.path)
    beacons = np.asarray(cfg.beacons, dtype=float)
    n = beacons.shape[0]
    duration = cfg.laps * path.lap_time(cfg.speed)
    batch = batch_sigma.shape[0]
    kb = np.arange(int(math.floor(duration * cfg.rate)))
    tb = ((kb[:, None] + np.arange(n)[None, :] / n) / cfg.rate).reshape(-1)
    ib = np.tile(np.arange(n), len(kb))
    pos_b, _, _, _ = truth(path, tb, cfg.speed)
    d = pos_b - beacons[ib]
    theta = np.arctan2(d[:, 1], d[:, 0])
    bear = wrap_angle(theta[:, None] + batch_sigma[None, :] * rng.standard_normal((len(tb), batch)))

    ko = np.arange(int(math.floor(duration * cfg.odom_rate)))
    to = ko / cfg.odom_rate + 0.1 / cfg.odom_rate  # off the bearings' grid
    tg = to + 0.5 / cfg.odom_rate
    _, _, v, w = truth(path, to, cfg.speed)
    half = 0.5 * cfg.track * w
    vl, vr = v - half, v + half
    sl = cfg.slip * np.abs(vl) + cfg.v_sigma
    sr = cfg.slip * np.abs(vr) + cfg.v_sigma
    ml = vl[:, None] + sl[:, None] * rng.standard_normal((len(to), batch))
    mr = vr[:, None] + sr[:, None] * rng.standard_normal((len(to), batch))
    vm, wm = 0.5 * (ml + mr), (mr - ml) / cfg.track
    noise = Inputs(InputsConfig(enabled=True, track=cfg.track, slip=cfg.slip,
                                v_sigma=cfg.v_sigma), now=lambda: 0.0)
    var_v, var_w, cov = noise.odom_noise(vm, wm)  # from the measured speeds, as the daemon
    r = np.empty((len(to), batch, 2, 2))
    r[..., 0, 0], r[..., 1, 1] = var_v, var_w
    r[..., 0, 1] = r[..., 1, 0] = cov
    _, _, _, wg = truth(path, tg, cfg.speed)
    bias = math.radians(cfg.gyro_bias_dps)
    gyro = wg[:, None] + bias + cfg.gyro_sigma * rng.standard_normal((len(tg), batch))

    t = np.concatenate([tb, to, tg])
    kind = np.concatenate([np.zeros(len(tb), int), np.ones(len(to), int), np.full(len(tg), 2)])
    beacon = np.concatenate([ib, np.zeros(len(to) + len(tg), int)])
    a = np.concatenate([bear, vm, gyro])
    b = np.concatenate([np.zeros_like(bear), wm, np.zeros_like(gyro)])
    rr = np.concatenate([np.zeros((len(tb), batch, 2, 2)), r,
                         np.zeros((len(tg), batch, 2, 2))])
    order = np.argsort(t, kind="stable")
    return _Events(t[order], kind[order], beacon[order], a[order], b[order], rr[order],
                   cfg.gyro_sigma**2)


def _arrivals(cfg: OdometryConfig, ev: _Events, scenario: str,
              rng: np.random.Generator) -> tuple[NDArray[np.int64], Array]:
    """Event indices in arrival order for a scenario (occluded bearings left out)."""
    arrive = ev.t.copy()
    keep = np.ones(len(ev.t), dtype=bool)
    if scenario == "occlusion":
        blind = (ev.kind == 0) & (ev.t >= cfg.occlusion_at) & \
            (ev.t < cfg.occlusion_at + cfg.occlusion_s)
        keep &= ~blind
    if scenario == "lagged":
        inputs = ev.kind > 0
        arrive[inputs] += cfg.lag_s + rng.uniform(-cfg.jitter_s, cfg.jitter_s, inputs.sum())
    idx = np.flatnonzero(keep)
    return idx[np.argsort(arrive[idx], kind="stable")], arrive


def _run(est: Any, ev: _Events, order: NDArray[np.int64], arrive: Array, t_out: Array,
         fused: bool, jump: dict[str, Any] | None = None) -> dict[str, Array]:
    """Feed the events in arrival order, estimating on the output grid."""
    nt, batch = len(t_out), ev.a.shape[1]
    xs = np.full((nt, batch, 2), np.nan)
    out: dict[str, Array] = {}
    if fused:
        out["heading"] = np.full((nt, batch), np.nan)
        out["full"] = np.zeros((nt, batch, 3))
        out["P3"] = np.zeros((nt, batch, 3, 3))
    k = 0
    shadow = None
    check_k = None

    def emit(k: int) -> None:
        e = est.estimate(t_out[k])
        xs[k] = np.where(e.valid[:, None], e.x[:, :2], np.nan)
        if fused:
            out["heading"][k] = np.where(e.fused, e.heading, np.nan)
            out["full"][k] = e.full[:, :3]
            out["P3"][k] = e.full_P[:, :3, :3]
        if shadow is not None and k == check_k and jump is not None:
            es = shadow.estimate(t_out[k])
            d = e.x[:, :2] - es.x[:, :2]
            p = es.P[:, :2, :2]
            det = p[:, 0, 0] * p[:, 1, 1] - p[:, 0, 1] ** 2
            d2 = (p[:, 1, 1] * d[:, 0] ** 2 - 2 * p[:, 0, 1] * d[:, 0] * d[:, 1]
                  + p[:, 0, 0] * d[:, 1] ** 2) / det
            ok = e.fused & es.fused
            jump["sigma"] = np.where(ok, np.sqrt(np.maximum(d2, 0.0)), np.nan)

    for j in order:
        while k < nt and t_out[k] < arrive[j]:
            emit(k)
            k += 1
        kind = ev.kind[j]
        if kind == 0:
            if jump is not None and shadow is None and ev.t[j] >= jump["after"]:
                shadow = copy.deepcopy(est)
                check_k = int(np.searchsorted(t_out, ev.t[j] + JUMP_AFTER_S))
            est.observe(ev.t[j], int(ev.beacon[j]), ev.a[j])
        elif fused:
            targets = [est] if shadow is None or k > (check_k or 0) else [est, shadow]
            for target in targets:
                if kind == 1:
                    target.odom(ev.t[j], ev.a[j], ev.b[j], ev.r[j])
                else:
                    target.gyro(ev.t[j], ev.a[j], ev.gyro_var)
    while k < nt:
        emit(k)
        k += 1
    out["xy"] = xs
    return out


def run_odometry_study(cfg: OdometryConfig) -> OdometryResult:
    """Run every scenario of the module docstring; see OdometryResult for the figures."""
    t0 = time.perf_counter()
    path = parse_path(cfg.path)
    if path.kind == "static":
        raise ValueError("the odometry study needs a moving path (a static robot has no heading)")
    beacons = np.asarray(cfg.beacons, dtype=float)
    n = beacons.shape[0]
    sig = np.deg2rad(np.asarray(cfg.sigmas_deg, dtype=float))
    n_sig, trials = len(sig), int(cfg.trials)
    batch = n_sig * trials
    sigma_b = np.repeat(sig, trials)
    sigma_bn = np.broadcast_to(sigma_b[:, None], (batch, n)).copy()
    rng = np.random.default_rng(cfg.seed)
    ev = draw_events(cfg, sigma_b, rng)
    duration = cfg.laps * path.lap_time(cfg.speed)
    t_out = np.arange(1, int(duration * cfg.out_rate)) / cfg.out_rate
    pos_t, head_t, _, _ = truth(path, t_out, cfg.speed)
    locs = calibration_locations(path, cfg.speed, beacons)
    r_fixed = {}
    for strategy in ("mins", "avg"):
        r_fixed[strategy] = np.repeat(np.stack([
            calibrate_rc(beacons, s, locs, 50, cfg.seed + 1, strategy) for s in sig]),
            trials, axis=0)

    def build(method: str) -> Any:
        opts: dict[str, Any] = {}
        if "fixed" in method.split("-"):
            opts["r_fixed"] = r_fixed[method.split("-")[0]]
        return make_estimator(method, beacons, sigma_bn, batch=batch, **opts)

    res = OdometryResult(cfg, t_out)
    shape = (n_sig, trials, len(t_out))

    def err_of(xy: Array) -> Array:
        e = np.linalg.norm(xy - pos_t[:, None, :], axis=-1)  # (T, B)
        return e.T.reshape(shape)

    arrivals = {s: _arrivals(cfg, ev, s, np.random.default_rng(cfg.seed + 7)) for s in SCENARIOS}
    for scenario in ("in time", "occlusion"):
        order, arrive = arrivals[scenario]
        for m in cfg.methods:
            out = _run(build(m), ev, order, arrive, t_out, fused=False)
            res.errors[(scenario, m)] = err_of(out["xy"])
    pf_opts = PoseFilterOptions(bias_std0=0.02, horizon=cfg.lag_s + cfg.jitter_s + 0.15)
    if cfg.q_v is not None:
        pf_opts.q_v = cfg.q_v
    if cfg.q_w is not None:
        pf_opts.q_w = cfg.q_w
    for scenario in SCENARIOS:
        order, arrive = arrivals[scenario]
        est = FusedEstimator(build(cfg.base), copy.deepcopy(pf_opts))
        jump = {"after": cfg.occlusion_at + cfg.occlusion_s} if scenario == "occlusion" else None
        out = _run(est, ev, order, arrive, t_out, fused=True, jump=jump)
        res.rerun_events += est.pf.reruns
        res.errors[(scenario, FUSED)] = err_of(out["xy"])
        dh = wrap_angle(out["heading"] - head_t[:, None])
        res.heading_errors[scenario] = dh.T.reshape(shape)
        var_h = np.where(np.isfinite(dh), out["P3"][..., 2, 2], np.nan).T.reshape(shape)
        n_f = np.isfinite(var_h).sum(axis=1)
        total = np.where(np.isfinite(var_h), var_h, 0.0).sum(axis=1)
        res.heading_sigma[scenario] = np.where(n_f > 0, np.sqrt(total / np.maximum(n_f, 1)),
                                               np.nan)
        e3 = np.concatenate([out["full"][..., :2] - pos_t[:, None, :],
                             wrap_angle(out["full"][..., 2] - head_t[:, None])[..., None]],
                            axis=-1)  # (T, B, 3)
        p3 = out["P3"]
        with np.errstate(invalid="ignore", divide="ignore"):
            sol = np.linalg.solve(p3, e3[..., None])[..., 0]
        nees = (e3 * sol).sum(axis=-1)
        nees = np.where(np.isfinite(dh), nees, np.nan).T.reshape(shape)
        all_fused = np.isfinite(nees).all(axis=1)
        res.nees[scenario] = np.where(all_fused, np.where(all_fused[:, None, :], nees, 0.0)
                                      .mean(axis=1), np.nan)
        if jump is not None and "sigma" in jump:
            res.jump_sigma = jump["sigma"].reshape(n_sig, trials)
    res.elapsed_s = time.perf_counter() - t0
    return res


def best_bearing_only(res: OdometryResult, si: int) -> tuple[str, float]:
    """The bearing-only method with the lowest mean error in time at σ index si."""
    means = {m: res.mean_error("in time", m, si) for m in res.config.methods}
    best = min(means, key=means.__getitem__)
    return best, means[best]


def targets(res: OdometryResult) -> list[dict[str, Any]]:
    """Each target of issue 15 with its figure per σ: name, σ, value, limit, met."""
    rows: list[dict[str, Any]] = []
    cfg = res.config
    for si, s in enumerate(cfg.sigmas_deg):
        def row(name: str, value: float, limit: float, met: bool, s: float = s) -> None:
            rows.append({"target": name, "sigma_deg": s, "value": value, "limit": limit,
                         "met": bool(met)})

        h = res.heading_rmse_deg("in time", si)
        row(f"heading RMSE (deg), in time, after {cfg.warmup_s:g} s", h, 2.0, h <= 2.0)
        rows.append({"target": f"share of outputs with a heading after {cfg.warmup_s:g} s "
                               "(information: the RMSE is over these)",
                     "sigma_deg": s, "value": res.fused_share("in time", si), "limit": None,
                     "met": None})
        late = res.heading_errors["in time"][si][:, res.times >= SETTLED_S]
        rows.append({"target": f"heading RMSE (deg), in time, after {SETTLED_S:g} s "
                               "(information: the settled track)",
                     "sigma_deg": s, "value": math.degrees(math.sqrt(float(np.nanmean(late**2)))),
                     "limit": None, "met": None})
        best, best_mean = best_bearing_only(res, si)
        ratio = res.mean_error("in time", FUSED, si) / best_mean
        row(f"position mean error fused / best bearing-only ({best})", ratio, 0.7, ratio <= 0.7)
        g_mean, g95 = res.growth(FUSED, si)
        row(f"occlusion {cfg.occlusion_s:g} s: error growth, mean over trials", g_mean, 0.1,
            g_mean <= 0.1)
        row(f"occlusion {cfg.occlusion_s:g} s: error growth, 95th percentile", g95, 0.1,
            g95 <= 0.1)
        if res.jump_sigma is not None:
            j = res.jump_sigma[si]
            worst = float(np.nanmax(j)) if np.isfinite(j).any() else math.nan
            row("re-acquisition jump, worst trial (sigma)", worst, 3.0, worst <= 3.0)
        lag = res.mean_error("lagged", FUSED, si) / res.mean_error("in time", FUSED, si)
        row(f"lagged {cfg.lag_s * 1e3:g}+-{cfg.jitter_s * 1e3:g} ms / in time, mean error",
            lag, 1.1, lag <= 1.1)
        mean_nees, inside, (lo, hi) = res.nees_summary("in time", si)
        row(f"NEES (x,y,heading) over {cfg.trials} trials, time mean (band {lo:.2f}-{hi:.2f})",
            mean_nees, hi, lo <= mean_nees <= hi)
        rows.append({"target": "NEES: share of output times inside the band (information)",
                     "sigma_deg": s, "value": inside, "limit": None, "met": None})
        finite = all(np.isfinite(res.errors[(sc, FUSED)][si][:, res.mask_after_warmup()]).all()
                     for sc in SCENARIOS)
        row("every fused output finite after warm-up", float(finite), 1.0, finite)
    return rows


def format_odometry(res: OdometryResult) -> str:
    """The tables the CLI prints: errors per method and scenario, then the targets."""
    cfg = res.config
    lines = [
        f"odometry study: beacons {'; '.join(f'({x:g},{y:g})' for x, y in cfg.beacons)}  "
        f"path {cfg.path}  speed {cfg.speed:g} u/s  bearings {cfg.rate:g} Hz/beacon (async)  "
        f"trials {cfg.trials}  seed {cfg.seed}",
        f"odometry {cfg.odom_rate:g} Hz, slip {cfg.slip:g} x wheel speed + {cfg.v_sigma:g} u/s, "
        f"track {cfg.track:g}; gyro bias {cfg.gyro_bias_dps:g} deg/s, noise {cfg.gyro_sigma:g} "
        f"rad/s; occlusion {cfg.occlusion_s:g} s from {cfg.occlusion_at:g} s; lag "
        f"{cfg.lag_s * 1e3:g} +- {cfg.jitter_s * 1e3:g} ms; figures after {cfg.warmup_s:g} s",
        "",
        f"{'method':<16} {'σ°':>4} {'mean err':>9} {'occl. mean':>10} {'growth':>8} "
        f"{'lagged':>8} {'heading RMSE°':>14}",
    ]
    lines.append("-" * len(lines[-1]))
    for m in (*cfg.methods, FUSED):
        for si, s in enumerate(cfg.sigmas_deg):
            mean = res.mean_error("in time", m, si)
            occ = res.mean_error("occlusion", m, si)
            g, _ = res.growth(m, si)
            lag = (f"{res.mean_error('lagged', m, si):>8.4f}" if ("lagged", m) in res.errors
                   else f"{'-':>8}")
            head = (f"{res.heading_rmse_deg('in time', si):>14.3f}" if m == FUSED
                    else f"{'-':>14}")
            lines.append(f"{m:<16} {s:>4.1f} {mean:>9.4f} {occ:>10.4f} {g:>8.4f} {lag} {head}")
    lines.append("")
    lines.append("targets (issue 15):")
    for r in targets(res):
        if r["met"] is None:
            lines.append(f"  σ {r['sigma_deg']:g}°  {r['target']:<68} {r['value']:>8.4f}")
            continue
        verdict = "met" if r["met"] else "MISSED"
        lines.append(f"  σ {r['sigma_deg']:g}°  {r['target']:<68} {r['value']:>8.4f}  "
                     f"(limit {r['limit']:g})  {verdict}")
    lines.append(f"\n(re-run events for late inputs: {res.rerun_events}; "
                 f"study took {res.elapsed_s:.1f} s)")
    return "\n".join(lines)


def to_json(res: OdometryResult) -> dict[str, Any]:
    """The ``--json`` document: config, per-method figures and the targets."""
    cfg = res.config
    rows = []
    for m in (*cfg.methods, FUSED):
        for si, s in enumerate(cfg.sigmas_deg):
            rows.append({"method": m, "sigma_deg": s,
                         "mean_error": res.mean_error("in time", m, si),
                         "occlusion_mean_error": res.mean_error("occlusion", m, si),
                         "occlusion_growth": res.growth(m, si)[0]})
    return {"config": cfg.as_dict(), "results": rows, "targets": targets(res),
            "elapsed_s": res.elapsed_s}

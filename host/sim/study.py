"""The Monte-Carlo study: every estimator on the same noisy bearings along a path, per σ.

All σ values and trials run as one batch (B = len(σ) × trials) through the estimators' online
interface, so the study exercises exactly the code the daemon runs. Schedules:
  synchronous  every beacon measures at t_k = k / rate; one estimate per epoch;
  asynchronous beacon i measures at (k + i/N) / rate; one estimate after every bearing.
Errors are |estimate − truth| at each estimate time, pooled over trials and times per σ; a trial
diverges when its second-half mean error exceeds 1 grid unit or is not finite.

With a site (`StudyConfig.site`, host/site.py) the beacons and the default route come from
the site file (σ is still the study's list, the same for every beacon), and a beacon measures
only while it sees the robot (range, field of view, obstacles): at its first measurement time
without sight the estimator is told it lost the robot (`Estimator.lost`), so its last bearing is
never used again. The CRLB at each time is that of the beacons that see the robot then (inf
where fewer than two do; the row's CRLB is the RMS over the times where it is finite, and
`visible_rmse` the method's RMSE over those same times).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import NDArray

from host.estimator import METHODS, calibrate_rc, crlb_rmse, make_estimator, wrap_angle
from host.scene import DEFAULT_PATH, DEFAULT_SPEED, PAPER_BEACONS, Path, parse_path
from host.site import load_site

__all__ = [
    "PAPER_BEACONS",
    "DEFAULT_SIGMAS_DEG",
    "PAPER_TABLE1",
    "StudyConfig",
    "MethodResult",
    "StudyResult",
    "run_study",
]

Array = NDArray[np.float64]

DEFAULT_SIGMAS_DEG = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
#: Seconds a "lap" of a static path lasts.
STATIC_LAP_S = 10.0
DIVERGED_ERROR = 1.0

#: The seed's Table 1 (../shared/reference/paper_table1.json): mean error and std, grid units,
#: one figure per method over σ = 0.5..3.0°.
PAPER_TABLE1: dict[str, tuple[float | None, float | None]] = {
    "mins-fixed": (0.1813, 0.0833),
    "mins-variable": (0.1998, 0.1272),
    "avg-fixed": (0.2817, 0.2245),
    "avg-variable": (0.2518, 0.2738),
    "ekf-angle": (None, None),
}
PAPER_METHODS = ("mins-fixed", "mins-variable", "avg-fixed", "avg-variable")


@dataclass
class StudyConfig:
    """Everything that defines a study run (JSON-serialisable through `as_dict`)."""

    beacons: tuple[tuple[float, float], ...] = PAPER_BEACONS
    path: str = DEFAULT_PATH
    speed: float = DEFAULT_SPEED
    rate: float = 10.0
    laps: float = 1.0
    sigmas_deg: tuple[float, ...] = DEFAULT_SIGMAS_DEG
    trials: int = 200
    seed: int = 0
    methods: tuple[str, ...] = METHODS
    asynchronous: bool = False
    q: float | None = None  # None: each model's default (EstimatorOptions)
    bearing_motion: str = "ct"  # motion model of bearing-filter: "ct" or "cv"
    calib_k: int = 50
    site: str | None = None  # a site file: beacons, σ, visibility (host.site)

    def as_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["beacons"] = [list(b) for b in self.beacons]
        d["sigmas_deg"] = list(self.sigmas_deg)
        d["methods"] = list(self.methods)
        return d


@dataclass
class MethodResult:
    """Figures for one method at one σ (the JSON `results` row)."""

    method: str
    sigma_deg: float
    mean_error: float
    std_error: float
    rmse: float
    diverged_trials: int
    trials: int
    crlb_rmse: float
    visible_rmse: float = math.nan  # RMSE over the times where the CRLB is finite


@dataclass
class StudyResult:
    config: StudyConfig
    results: list[MethodResult]
    times: Array  # (T,) estimate times, s
    truth: Array  # (T, 2)
    sample_tracks: dict[str, Array] = field(default_factory=dict)  # method -> (S, T, 2), trial 0
    errors: dict[str, Array] = field(default_factory=dict)  # method -> (S, trials, T)
    calibration_locations: Array | None = None
    r_fixed: dict[str, Array] = field(default_factory=dict)  # strategy -> (S, 2, 2)
    elapsed_s: dict[str, float] = field(default_factory=dict)
    crlb_t: Array | None = None  # (S, T) the CRLB at each estimate time (inf: < 2 see)
    visible_t: NDArray[np.bool_] | None = None  # (T, N) which beacons see the robot

    def row(self, method: str, sigma_deg: float) -> MethodResult:
        for r in self.results:
            if r.method == method and r.sigma_deg == sigma_deg:
                return r
        raise KeyError((method, sigma_deg))

    def pooled(self, method: str) -> tuple[float, float]:
        """Mean and std of the error pooled over every σ (each σ weighs equally)."""
        e = self.errors[method]
        e = e[np.isfinite(e)]
        return float(e.mean()), float(e.std())

    def ranking_holds(self) -> tuple[bool, int, int]:
        """Does min-S fixed R have the lowest mean error of the paper's four methods?

        Returns (holds on the σ-pooled mean, σ values where it holds, σ values compared).
        """
        have = [m for m in PAPER_METHODS if m in self.errors]
        if "mins-fixed" not in have or len(have) < 2:
            return False, 0, 0
        pooled = {m: self.pooled(m)[0] for m in have}
        holds = min(pooled, key=pooled.__getitem__) == "mins-fixed"
        wins = 0
        for s in self.config.sigmas_deg:
            means = {m: self.row(m, s).mean_error for m in have}
            wins += min(means, key=means.__getitem__) == "mins-fixed"
        return holds, wins, len(self.config.sigmas_deg)


def schedule(n: int, rate: float, duration: float, asynchronous: bool) -> tuple[Array, NDArray]:
    """Measurement events (times (E,), beacon index (E,)), in time order."""
    k = np.arange(int(math.floor(duration * rate + 1e-9)))
    if asynchronous:
        t = (k[:, None] + np.arange(n)[None, :] / n) / rate
    else:
        t = np.broadcast_to(k[:, None] / rate, (len(k), n))
    idx = np.broadcast_to(np.arange(n)[None, :], t.shape)
    return t.reshape(-1).astype(float), idx.reshape(-1).copy()


def _duration(path: Path, cfg: StudyConfig) -> float:
    lap = STATIC_LAP_S if path.kind == "static" else path.lap_time(cfg.speed)
    return cfg.laps * lap


def calibration_locations(path: Path, speed: float, beacons: Array) -> Array:
    """The study's three R_c calibration points: the path at 0, 1/3 and 2/3 of a lap."""
    if path.kind == "static":
        from host.estimator import default_calibration_locations

        return default_calibration_locations(beacons)
    lap = path.lap_time(speed)
    return path.position(np.array([0.0, lap / 3.0, 2.0 * lap / 3.0]), speed)


def run_study(
    cfg: StudyConfig, progress: Callable[[int, int], None] | None = None
) -> StudyResult:
    """Run every method of `cfg` on one shared set of noisy bearings; see the module doc."""
    site = load_site(cfg.site) if cfg.site is not None else None
    beacons = np.asarray(cfg.beacons if site is None else site.positions, dtype=float)
    n = beacons.shape[0]
    path = parse_path(cfg.path)
    sig_deg = np.asarray(cfg.sigmas_deg, dtype=float)
    n_sig, trials = len(sig_deg), int(cfg.trials)
    batch = n_sig * trials
    sigma_b = np.repeat(np.deg2rad(sig_deg), trials)  # (B,), σ-major
    sigma_bn = np.broadcast_to(sigma_b[:, None], (batch, n)).copy()

    t_ev, i_ev = schedule(n, cfg.rate, _duration(path, cfg), cfg.asynchronous)
    if len(t_ev) == 0:
        raise ValueError("the run is too short for a single measurement (raise --laps or --rate)")
    pos_ev = path.position(t_ev, cfg.speed)
    d = pos_ev - beacons[i_ev]
    true_ev = np.arctan2(d[:, 1], d[:, 0])
    rng = np.random.default_rng(cfg.seed)
    noise = rng.standard_normal((len(t_ev), batch))
    noisy = wrap_angle(true_ev[:, None] + sigma_b[None, :] * noise)

    # Estimate after each epoch (sync) or each bearing (async): where the next event is later.
    last_of_time = np.append(t_ev[1:] > t_ev[:-1], True)
    t_est = t_ev[last_of_time]
    truth = path.position(t_est, cfg.speed)
    if site is None:
        seen_ev = np.ones(len(t_ev), dtype=bool)
        vis_est = np.ones((len(t_est), n), dtype=bool)
    else:
        seen_ev = site.visible(pos_ev)[np.arange(len(t_ev)), i_ev]
        vis_est = site.visible(truth)
    # Each event: 1 = a bearing, -1 = the beacon's first time without sight (lost), 0 = none.
    action = np.where(seen_ev, 1, 0)
    if not seen_ev.all():
        was = [True] * n
        for e, (i, seen) in enumerate(zip(i_ev.tolist(), seen_ev.tolist(), strict=True)):
            if not seen and was[i]:
                action[e] = -1
            was[i] = seen
    crlb_t = np.stack([
        crlb_rmse(truth, beacons, np.where(vis_est, s, np.inf)) for s in np.deg2rad(sig_deg)
    ])  # (S, T)
    finite_t = np.isfinite(crlb_t[0])
    crlb = np.array([
        math.sqrt(float(np.mean(c[finite_t] ** 2))) if finite_t.any() else math.inf
        for c in crlb_t
    ])

    locs = calibration_locations(path, cfg.speed, beacons)
    locs_vis = None if site is None else site.visible(locs)
    r_fixed: dict[str, Array] = {}
    for strategy in ("mins", "avg"):
        if any(m.startswith(strategy) and "fixed" in m.split("-") for m in cfg.methods):
            r_fixed[strategy] = np.stack([
                calibrate_rc(beacons, s, locs, cfg.calib_k, cfg.seed + 1, strategy,
                             visible=locs_vis)
                for s in np.deg2rad(sig_deg)
            ])

    result = StudyResult(cfg, [], t_est, truth, calibration_locations=locs, r_fixed=r_fixed,
                         crlb_t=crlb_t, visible_t=vis_est)
    total = len(cfg.methods) * len(t_ev)
    done = 0
    for method in cfg.methods:
        t0 = time.perf_counter()
        opts: dict[str, object] = {"q": cfg.q}
        if method == "bearing-filter":
            opts["motion"] = cfg.bearing_motion
        if "fixed" in method.split("-"):  # mins-fixed, avg-fixed, mins-fixed-int
            opts["r_fixed"] = np.repeat(r_fixed[method.split("-")[0]], trials, axis=0)
        est = make_estimator(method, beacons, sigma_bn, batch=batch, **opts)
        xs = np.zeros((len(t_est), batch, 2))
        valid = np.zeros((len(t_est), batch), dtype=bool)
        k = 0
        for e in range(len(t_ev)):
            a = action[e]
            if a > 0:
                est.observe(t_ev[e], int(i_ev[e]), noisy[e])
            elif a < 0:
                est.lost(int(i_ev[e]))
            if last_of_time[e]:
                out = est.estimate(t_ev[e])
                xs[k] = out.x[:, :2]
                valid[k] = out.valid
                k += 1
            if progress is not None and (e % 64 == 0 or e == len(t_ev) - 1):
                progress(done + e + 1, total)
        done += len(t_ev)
        err = np.linalg.norm(xs - truth[:, None, :], axis=-1)
        started = np.cumsum(valid, axis=0) > 0
        err = np.where(valid, err, np.where(started, np.inf, np.nan))  # (T, B)
        err = err.T.reshape(n_sig, trials, len(t_est))
        result.errors[method] = err
        result.sample_tracks[method] = xs[:, ::trials].transpose(1, 0, 2).copy()
        result.elapsed_s[method] = time.perf_counter() - t0
        half = len(t_est) // 2
        for si, s in enumerate(sig_deg):
            e_s = err[si]
            second = e_s[:, half:]
            with np.errstate(invalid="ignore"):
                sec_mean = np.nanmean(np.where(np.isfinite(second), second, np.inf), axis=1)
            diverged = int(np.sum(~np.isfinite(sec_mean) | (sec_mean > DIVERGED_ERROR)))
            fin = e_s[np.isfinite(e_s)]
            vis_e = e_s[:, finite_t]
            vis_e = vis_e[np.isfinite(vis_e)]
            result.results.append(MethodResult(
                method=method,
                sigma_deg=float(s),
                mean_error=float(fin.mean()) if fin.size else math.nan,
                std_error=float(fin.std()) if fin.size else math.nan,
                rmse=float(np.sqrt(np.mean(fin**2))) if fin.size else math.nan,
                diverged_trials=diverged,
                trials=trials,
                crlb_rmse=float(crlb[si]),
                visible_rmse=float(np.sqrt(np.mean(vis_e**2))) if vis_e.size else math.nan,
            ))
    return result


def format_table(res: StudyResult) -> str:
    """The per-method, per-σ table, the paper comparison and the one-line verdict."""
    cfg = res.config
    lines = []
    mode = "asynchronous" if cfg.asynchronous else "synchronous"
    where = (f"site {cfg.site} ({len(cfg.beacons)} beacons)" if cfg.site else
             f"beacons {'; '.join(f'({x:g},{y:g})' for x, y in cfg.beacons)}")
    lines.append(
        f"{where}  path {cfg.path}  "
        f"speed {cfg.speed:g} u/s  rate {cfg.rate:g} Hz  laps {cfg.laps:g}  {mode}  "
        f"trials {cfg.trials}  seed {cfg.seed}"
    )
    q = "CV 0.02, CT 0.005" if cfg.q is None else f"{cfg.q:g}"
    lines.append(
        f"KF white-acceleration q: {q} u²/s³; bearing-filter motion {cfg.bearing_motion}; "
        f"R_c from {cfg.calib_k} fixes at 3 path points"
    )
    if cfg.site:
        lines.append("errors in grid units; CRLB = bound for one fix from the bearings of the "
                     "beacons that see the robot, RMS over the times at least two do; "
                     "RMSE/CRLB over those times")
    else:
        lines.append("errors in grid units; CRLB = bound for one fix from all bearings at once")
    head = (f"{'method':<15} {'σ°':>4} {'mean':>8} {'std':>8} {'RMSE':>8} {'CRLB':>8} "
            f"{'RMSE/CRLB':>9} {'diverged':>9}")
    lines.append(head)
    lines.append("-" * len(head))
    for m in cfg.methods:
        for s in cfg.sigmas_deg:
            r = res.row(m, s)
            num = r.visible_rmse if cfg.site else r.rmse
            ratio = num / r.crlb_rmse if r.crlb_rmse > 0 else math.nan
            lines.append(
                f"{m:<15} {s:>4.1f} {r.mean_error:>8.4f} {r.std_error:>8.4f} {r.rmse:>8.4f} "
                f"{r.crlb_rmse:>8.4f} {ratio:>9.3f} {r.diverged_trials:>5d}/{r.trials}"
            )
    lines.append("")
    lines.append(
        f"Against the paper's Table 1 (one figure per method; compared with ours pooled over "
        f"σ = {', '.join(f'{s:g}' for s in cfg.sigmas_deg)}°, each σ weighted equally):"
    )
    head2 = (f"{'method':<15} {'ours mean':>10} {'ours std':>9} {'paper mean':>11} "
             f"{'paper std':>10} {'ours/minsF':>11} {'paper/minsF':>12}")
    lines.append(head2)
    lines.append("-" * len(head2))
    base = res.pooled("mins-fixed")[0] if "mins-fixed" in res.errors else math.nan
    paper_base = PAPER_TABLE1["mins-fixed"][0]
    for m in cfg.methods:
        mean, std = res.pooled(m)
        pm, ps = PAPER_TABLE1.get(m, (None, None))
        if m in PAPER_TABLE1:
            paper = (f"{pm:>11.4f} {ps:>10.4f}" if pm is not None
                     else f"{'divergent':>11} {'':>10}")
        else:
            paper = f"{'—':>11} {'—':>10}"
        rel = f"{mean / base:>11.2f}" if math.isfinite(base) else f"{'—':>11}"
        prel = f"{pm / paper_base:>12.2f}" if pm is not None and paper_base else f"{'—':>12}"
        lines.append(f"{m:<15} {mean:>10.4f} {std:>9.4f} {paper} {rel} {prel}")
    lines.append(
        "(The paper does not give its speed, rate, path radius or Q, so absolute errors are not "
        "comparable; the ratios to min-S fixed R and the ranking are.)"
    )
    holds, wins, count = res.ranking_holds()
    if count:
        lines.append("")
        verdict = "HOLDS" if holds else "DOES NOT HOLD"
        have = [m for m in PAPER_METHODS if m in res.errors]
        best = min(have, key=lambda m: res.pooled(m)[0])
        lines.append(
            f"Verdict: the paper's ranking (min-S fixed R best of its four) {verdict} on the "
            f"σ-pooled mean error (best of the four: {best}); min-S fixed R is best at {wins} "
            f"of {count} σ values."
        )
    return "\n".join(lines)


def to_json(res: StudyResult) -> dict[str, object]:
    """The `--json` document: config and one row per method and σ (plus a summary)."""
    holds, wins, count = res.ranking_holds()
    summary = []
    for m in res.config.methods:
        mean, std = res.pooled(m)
        pm, ps = PAPER_TABLE1.get(m, (None, None))
        summary.append({"method": m, "pooled_mean_error": mean, "pooled_std_error": std,
                        "paper_mean_error": pm, "paper_std": ps})
    def clean(row: dict[str, object]) -> dict[str, object]:  # JSON has no NaN / inf
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in row.items()}

    rows = [clean(asdict(r)) for r in res.results]
    if res.config.site is None:  # the paper study's document stays as it was
        for r in rows:
            r.pop("visible_rmse", None)
    config = res.config.as_dict()
    if res.config.site is None:
        config.pop("site", None)
    return {
        "config": config,
        "results": rows,
        "summary": summary,
        "paper_ranking_holds": holds if count else None,
        "calibration_locations": np.asarray(res.calibration_locations).tolist(),
    }


def sigma_list(values: Sequence[float]) -> tuple[float, ...]:
    """Validate a list of σ in degrees (each finite and > 0)."""
    out = tuple(float(v) for v in values)
    if not out or not all(math.isfinite(v) and v > 0 for v in out):
        raise ValueError("every σ must be a finite number > 0 (degrees)")
    return out

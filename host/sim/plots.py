"""PNG figures of the study and of sensitivity maps (matplotlib, the optional [plot] extra)."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from host.estimator import pair_indices, sensitivity_map, validate_beacons
from host.scene import Path, parse_path
from host.site import Site, load_site

if TYPE_CHECKING:
    from host.sim.study import StudyResult

__all__ = [
    "PlotError",
    "plot_error_vs_sigma",
    "plot_trajectories",
    "plot_sensitivity_map",
    "plot_spacing_maps",
    "plot_pair_choice",
    "write_study_plots",
    "static_fix_maps",
    "plot_site_error_map",
    "plot_route_errors",
]

_COLORS = {
    "mins-fixed": "tab:blue",
    "mins-variable": "tab:cyan",
    "avg-fixed": "tab:orange",
    "avg-variable": "tab:brown",
    "ekf-angle": "tab:purple",
    "ml-static": "tab:gray",
    "bearing-filter": "tab:green",
}


class PlotError(RuntimeError):
    """Plotting is unavailable (matplotlib missing)."""


def _plt() -> Any:  # the matplotlib.pyplot module
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:
        raise PlotError("plots need matplotlib: pip install 'optiloc[plot]'") from err
    return plt


def _beacons(ax: Any, beacons: np.ndarray, label: str | None = "beacons") -> None:
    ax.plot(beacons[:, 0], beacons[:, 1], "k^", ms=9, label=label, zorder=5)


def plot_error_vs_sigma(res: StudyResult, out: str) -> None:
    """RMSE and mean error against σ for every method, with the CRLB line."""
    plt = _plt()
    cfg = res.config
    sig = np.asarray(cfg.sigmas_deg)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    crlb = [res.row(cfg.methods[0], s).crlb_rmse for s in sig]
    for m in cfg.methods:
        rmse = [res.row(m, s).rmse for s in sig]
        mean = [res.row(m, s).mean_error for s in sig]
        axes[0].plot(sig, rmse, "o-", color=_COLORS.get(m), label=m)
        axes[1].plot(sig, mean, "o-", color=_COLORS.get(m), label=m)
    axes[0].plot(sig, crlb, "k--", lw=2, label="CRLB (one fix, all bearings)")
    mode = "async" if cfg.asynchronous else "sync"
    for ax, what in zip(axes, ("RMSE", "mean error"), strict=True):
        ax.set_xlabel("bearing noise σ (degrees)")
        ax.set_ylabel(f"position {what} (grid units)")
        ax.grid(alpha=0.3)
        ax.set_xlim(0, sig.max() * 1.05)
        ax.set_ylim(bottom=0)
    axes[0].set_title(f"RMSE vs σ ({cfg.trials} trials, {mode}, {cfg.path})")
    axes[1].set_title("mean position error vs σ")
    axes[0].legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def plot_trajectories(res: StudyResult, out: str, sigma_deg: float | None = None) -> None:
    """Trial 0's estimated track of every method against the truth, at one σ."""
    plt = _plt()
    cfg = res.config
    sig = list(cfg.sigmas_deg)
    s = sig[-1] if sigma_deg is None else sigma_deg
    si = sig.index(s)
    beacons = np.asarray(cfg.beacons, dtype=float)
    n = len(cfg.methods)
    cols = min(4, n)
    rows = (n + cols - 1) // cols
    pts = np.vstack([res.truth, beacons])
    lo, hi = pts.min(axis=0) - 0.6, pts.max(axis=0) + 0.6
    aspect = float((hi[1] - lo[1]) / (hi[0] - lo[0]))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, (3.0 * aspect + 0.9) * rows + 0.5),
                             squeeze=False)
    for k, m in enumerate(cfg.methods):
        ax = axes[k // cols][k % cols]
        track = res.sample_tracks[m][si]
        ax.plot(res.truth[:, 0], res.truth[:, 1], "k-", lw=1.5)
        ax.plot(track[:, 0], track[:, 1], ".-", ms=2, lw=0.7, color=_COLORS.get(m))
        _beacons(ax, beacons, None)
        err = np.linalg.norm(track - res.truth, axis=-1)
        ax.set_title(f"{m}: mean err {np.nanmean(err):.3f}", fontsize=9)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x (grid units)")
        ax.set_ylabel("y (grid units)")
        ax.grid(alpha=0.3)
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].axis("off")
    handles = [
        plt.Line2D([], [], color="k", lw=1.5, label="truth"),
        plt.Line2D([], [], color="0.4", marker=".", lw=0.7, label="estimate (method colour)"),
        plt.Line2D([], [], color="k", marker="^", ls="", ms=8, label="beacons"),
    ]
    fig.legend(handles=handles, loc="lower right", fontsize=9, ncol=1)
    fig.suptitle(f"one trial (seed {cfg.seed}, trial 0) at σ = {s:g}°, grid units")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _grid(
    beacons: np.ndarray, extent: Sequence[float] | None, res: int
) -> tuple[np.ndarray, np.ndarray, Sequence[float]]:
    if extent is None:
        lo, hi = beacons.min(axis=0), beacons.max(axis=0)
        span = max(float(np.max(hi - lo)), 1.0)
        c = (lo + hi) / 2
        extent = (c[0] - span, c[0] + span, c[1] - span, c[1] + span)
    x0, x1, y0, y1 = extent
    return np.linspace(x0, x1, res), np.linspace(y0, y1, res), extent


def _draw_map(ax: Any, fig: Any, beacons: np.ndarray, xs: np.ndarray, ys: np.ndarray, norm: str,
              vmin: float | None, vmax: float | None, title: str) -> None:
    s, _, _ = sensitivity_map(beacons, xs, ys, norm)
    with np.errstate(divide="ignore"):
        ls = np.log10(np.where(np.isfinite(s), s, np.nan))
    if vmin is None:  # auto range: the data's, capped where S is effectively singular
        vmin = float(np.floor(np.nanmin(ls) * 10) / 10)
        vmax = float(min(np.ceil(np.nanpercentile(ls, 99) * 10) / 10, 3.0))
    im = ax.pcolormesh(xs, ys, ls, shading="auto", cmap="viridis_r", vmin=vmin, vmax=vmax)
    step = 0.5 if vmax - vmin > 1.5 else 0.1
    levels = np.arange(np.floor(vmin / step) * step, vmax + 1e-9, step)
    ax.contour(xs, ys, ls, levels=levels, colors="w", linewidths=0.5, alpha=0.7)
    _beacons(ax, beacons)
    ax.set_aspect("equal")
    ax.set_xlabel("x (grid units)")
    ax.set_ylabel("y (grid units)")
    ax.set_title(title, fontsize=10)
    label = "log10 S (grid units / rad)" if norm == "inf" else "log10 ‖J‖_F (grid units / rad)"
    fig.colorbar(im, ax=ax, label=label)


def plot_sensitivity_map(
    beacons: ArrayLike,
    out: str,
    extent: Sequence[float] | None = None,
    norm: str = "inf",
    resolution: int = 300,
    path: Path | None = None,
) -> None:
    """One map of the best pair's sensitivity (log10 S) over a grid, beacons marked."""
    plt = _plt()
    b = validate_beacons(beacons)
    xs, ys, extent = _grid(b, extent, resolution)
    fig, ax = plt.subplots(figsize=(6.4, 5.4))
    what = "S (seed's ∞-norm index)" if norm == "inf" else "‖J‖_F"
    _draw_map(ax, fig, b, xs, ys, norm, None, None, f"min over pairs of {what}")
    if path is not None and path.kind != "static":
        p = path.sample()
        ax.plot(p[:, 0], p[:, 1], "r-", lw=1.2, label=f"path {path.spec}")
        ax.legend(fontsize=8, loc="upper right")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def plot_spacing_maps(
    out: str, spacings: Sequence[float] = (4.0, 10.0), half: float = 10.0
) -> None:
    """The seed's comparison: a two-beacon pair's S for beacon spacings 4 and 10 (same scale)."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(spacings), figsize=(6.2 * len(spacings), 5.2))
    xs = np.linspace(-half, half, 301)
    ys = np.linspace(-half, half, 301)
    for ax, d in zip(np.atleast_1d(axes), spacings, strict=True):
        b = np.array([[-d / 2, 0.0], [d / 2, 0.0]])
        _draw_map(ax, fig, b, xs, ys, "inf", 0.0, 2.5, f"two beacons {d:g} grid units apart")
    fig.suptitle("sensitivity S of a beacon pair (lower is better; singular on the beacons' line)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def plot_pair_choice(
    beacons: ArrayLike, out: str, path: Path | None = None, resolution: int = 300
) -> None:
    """Which pair min-S chooses at every point (colours), the path drawn on top."""
    plt = _plt()
    from matplotlib.colors import ListedColormap

    b = validate_beacons(beacons)
    xs, ys, extent = _grid(b, None, resolution)
    _, idx, pairs = sensitivity_map(b, xs, ys, "inf")
    m = len(pairs)
    palette = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
               "tab:pink", "tab:olive", "tab:cyan", "tab:gray"]
    cmap = ListedColormap([palette[k % len(palette)] for k in range(m)])
    fig, ax = plt.subplots(figsize=(6.6, 5.6))
    shown = np.where(idx >= 0, idx, np.nan)
    ax.pcolormesh(xs, ys, shown, shading="auto", cmap=cmap, vmin=-0.5, vmax=m - 0.5, alpha=0.75)
    for k, (i, j) in enumerate(pair_indices(len(b))):
        ax.plot([], [], "s", color=cmap(k), ms=10, label=f"pair ({i},{j})")
    _beacons(ax, b)
    for k, (x, y) in enumerate(b):
        ax.annotate(f" {k}", (x, y), fontsize=10, fontweight="bold")
    if path is not None and path.kind != "static":
        p = path.sample()
        ax.plot(p[:, 0], p[:, 1], "k-", lw=1.5, label="path")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (grid units)")
    ax.set_ylabel("y (grid units)")
    ax.set_title("pair chosen by minimum sensitivity S")
    ax.legend(fontsize=8, loc="upper right", framealpha=0.9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def write_study_plots(res: StudyResult, out_dir: str) -> list[str]:
    """All study figures into out_dir; returns the files written."""
    os.makedirs(out_dir, exist_ok=True)
    path = parse_path(res.config.path)
    beacons = np.asarray(res.config.beacons, dtype=float)
    if res.config.site is not None:  # a site: its floor maps and the route, not the paper's
        site = load_site(res.config.site)
        sig = res.config.sigmas_deg[0]
        files = {
            "error_vs_sigma.png": lambda f: plot_error_vs_sigma(res, f),
            "site_error_map.png": lambda f: plot_site_error_map(site, f, sig, path),
            "site_route_errors.png": lambda f: plot_route_errors(res, site, f),
        }
    else:
        files = {
            "error_vs_sigma.png": lambda f: plot_error_vs_sigma(res, f),
            "trajectories.png": lambda f: plot_trajectories(res, f),
            "sensitivity_spacing.png": lambda f: plot_spacing_maps(f),
            "pair_choice.png": lambda f: plot_pair_choice(beacons, f, path),
            "sensitivity_map.png": lambda f: plot_sensitivity_map(beacons, f, path=path),
        }
    written = []
    for name, draw in files.items():
        target = os.path.join(out_dir, name)
        draw(target)
        written.append(target)
    return written


# ------------------------------------------------------------------------ a site's error maps
def _draw_site(ax: Any, site: Site, route: Path | None = None) -> None:
    for seg in site.segments:
        ax.plot(seg[:, 0], seg[:, 1], "-", color="0.25", lw=2.0, solid_capstyle="butt")
    b = site.positions
    ax.plot(b[:, 0], b[:, 1], "k^", ms=5, mfc="w", zorder=5)
    if route is not None and route.kind != "static":
        p = route.sample(3000)
        ax.plot(p[:, 0], p[:, 1], "-", color="tab:red", lw=0.6, alpha=0.6)
    x0, x1, y0, y1 = site.floor_extent()
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (grid units)")
    ax.set_ylabel("y (grid units)")


STATIC_DRAWS = 16  # noisy bearing sets per floor cell in the static fix maps


def static_fix_maps(site: Site, sigma_rad: float, step: float = 0.625,
                    draws: int = STATIC_DRAWS,
                    seed: int = 0) -> dict[str, np.ndarray]:
    """Over a grid of the floor: the CRLB of the beacons that see each point, and the RMSE of
    the min-S pair fix and of the ML fix from `draws` noisy bearing sets there (NaN where
    fewer than two beacons see). Returns xs, ys and (H, W) maps 'crlb', 'mins', 'ml', 'seen'."""
    from host.estimator import bearings_to, crlb_rmse, min_s_fix, ml_fix

    x0, x1, y0, y1 = site.floor_extent()
    xs = np.arange(x0 + step / 2, x1, step)
    ys = np.arange(y0 + step / 2, y1, step)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx, gy], axis=-1).reshape(-1, 2)
    b = site.positions
    vis = site.visible(pts)
    seen = vis.sum(axis=1)
    crlb = crlb_rmse(pts, b, np.where(vis, sigma_rad, np.inf))
    rng = np.random.default_rng(seed)
    mins = np.full(len(pts), np.nan)
    ml = np.full(len(pts), np.nan)
    todo = np.flatnonzero(seen >= 2)
    chunk = max(1, 4096 // draws)
    for k in range(0, len(todo), chunk):
        idx = todo[k:k + chunk]
        truth = np.repeat(pts[idx], draws, axis=0)
        th = bearings_to(truth, b) + sigma_rad * rng.standard_normal((len(truth), len(b)))
        th = np.where(np.repeat(vis[idx], draws, axis=0), th, np.nan)
        f, _, _, _, ok = min_s_fix(th, b)
        e = np.where(ok, np.sum((f - truth) ** 2, axis=-1), np.nan).reshape(-1, draws)
        mins[idx] = np.sqrt(np.nanmean(e, axis=1))
        p, _, ok = ml_fix(th, b, np.full(len(b), sigma_rad))
        e = np.where(ok, np.sum((p - truth) ** 2, axis=-1), np.nan).reshape(-1, draws)
        ml[idx] = np.sqrt(np.nanmean(e, axis=1))
    shape = gx.shape
    crlb = np.where(np.isfinite(crlb), crlb, np.nan)
    return {"xs": xs, "ys": ys, "crlb": crlb.reshape(shape), "mins": mins.reshape(shape),
            "ml": ml.reshape(shape), "seen": seen.reshape(shape).astype(float)}


def plot_site_error_map(site: Site, out: str, sigma_deg: float, route: Path | None = None,
                        maps: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """The floor: beacons that see each point, the CRLB there, and how far the min-S pair
    fix and the ML fix are from it (static fixes, RMSE over repeated draws)."""
    plt = _plt()
    from matplotlib.colors import LogNorm

    m = maps if maps is not None else static_fix_maps(site, math.radians(sigma_deg))
    fig, grid = plt.subplots(2, 2, figsize=(14, 12.5))
    axes = grid.reshape(-1)
    xs, ys = m["xs"], m["ys"]
    im = axes[0].pcolormesh(xs, ys, m["seen"], shading="auto", cmap="Blues", vmin=0)
    fig.colorbar(im, ax=axes[0], label="beacons that see the point", shrink=0.85)
    axes[0].set_title(f"{site.name}: how many beacons see each point")
    finite = np.concatenate([v[np.isfinite(v)] for v in (m["crlb"], m["mins"], m["ml"])])
    lo = max(float(np.percentile(finite, 1)), 1e-3)
    hi = float(np.percentile(finite, 99))
    norm = LogNorm(vmin=lo, vmax=hi)
    for ax, key, title in ((axes[1], "crlb", "CRLB of the beacons that see (one fix)"),
                           (axes[2], "mins", "min-S pair fix RMSE"),
                           (axes[3], "ml", "ML fix (all that see) RMSE")):
        im = ax.pcolormesh(xs, ys, m[key], shading="auto", cmap="magma_r", norm=norm)
        ax.set_title(f"{title}, σ = {sigma_deg:g}°")
        fig.colorbar(im, ax=ax, label="grid units", shrink=0.85)
    for ax in axes:
        _draw_site(ax, site, route)
    both = np.isfinite(m["ml"]) & np.isfinite(m["crlb"]) & np.isfinite(m["mins"])
    ratio_ml = float(np.median(m["ml"][both] / m["crlb"][both]))
    ratio_mins = float(np.median(m["mins"][both] / m["crlb"][both]))
    fig.suptitle(f"static fixes over the floor (white: fewer than two beacons see), RMSE of "
                 f"{STATIC_DRAWS} draws per cell\nmedian over the floor of RMSE ÷ CRLB: ML "
                 f"{ratio_ml:.3f}, min-S pair {ratio_mins:.2f}")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return m


def plot_route_errors(res: StudyResult, site: Site, out: str, sigma_deg: float | None = None
                      ) -> None:
    """Every method's mean error (over trials) at each point of the route, beside the CRLB of
    the beacons that see it there: where on the route which method is how good."""
    plt = _plt()
    from matplotlib.colors import LogNorm

    cfg = res.config
    sig = list(cfg.sigmas_deg)
    s = sig[0] if sigma_deg is None else sigma_deg
    si = sig.index(s)
    assert res.crlb_t is not None
    crlb = np.where(np.isfinite(res.crlb_t[si]), res.crlb_t[si], np.nan)
    panels = [("CRLB (beacons that see)", crlb)]
    for m in cfg.methods:
        e = res.errors[m][si]
        with np.errstate(invalid="ignore"):
            panels.append((m, np.nanmean(np.where(np.isfinite(e), e, np.nan), axis=0)))
    vals = np.concatenate([v[np.isfinite(v)] for _, v in panels])
    norm = LogNorm(vmin=max(float(np.percentile(vals, 1)), 1e-3),
                   vmax=float(np.percentile(vals, 99.5)))
    cols = 3
    rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols + 1.5, 5.0 * rows), squeeze=False,
                             layout="constrained")
    route = parse_path(cfg.path)
    sc = None
    for k, (name, v) in enumerate(panels):
        ax = axes[k // cols][k % cols]
        _draw_site(ax, site, None)
        sc = ax.scatter(res.truth[:, 0], res.truth[:, 1], c=v, s=6, cmap="magma_r", norm=norm,
                        zorder=4)
        mean = float(np.nanmean(v))
        ax.set_title(f"{name}: mean {mean:.3f}", fontsize=10)
    for k in range(len(panels), rows * cols):
        axes[k // cols][k % cols].axis("off")
    if sc is not None:
        fig.colorbar(sc, ax=axes, label="error (grid units), mean over trials", shrink=0.6)
    fig.suptitle(f"{site.name}: mean error along the route {route.kind}, σ = {s:g}°, "
                 f"{cfg.trials} trials, {cfg.rate:g} Hz, {cfg.speed:g} u/s")
    fig.savefig(out, dpi=90)
    plt.close(fig)


def _nanmean0(a: np.ndarray) -> np.ndarray:
    """Mean over axis 0 ignoring NaN; NaN (no warning) where a column has no number."""
    n = np.isfinite(a).sum(axis=0)
    total = np.where(np.isfinite(a), a, 0.0).sum(axis=0)
    return np.where(n > 0, total / np.maximum(n, 1), np.nan)


def write_odometry_plots(res: Any, out_dir: str) -> list[str]:
    """The odometry study's figures (host.sim.odometry.OdometryResult) into out_dir."""
    from host.sim.odometry import FUSED

    plt = _plt()
    os.makedirs(out_dir, exist_ok=True)
    cfg = res.config
    t = res.times
    n_sig = len(cfg.sigmas_deg)
    written = []

    fig, axes = plt.subplots(1, n_sig, figsize=(6.2 * n_sig, 4.6), squeeze=False)
    for si, s in enumerate(cfg.sigmas_deg):
        ax = axes[0, si]
        ax.axvspan(cfg.occlusion_at, cfg.occlusion_at + cfg.occlusion_s, color="0.85",
                   label=f"all beacons blind ({cfg.occlusion_s:g} s)")
        for m in (*cfg.methods, FUSED):
            e = res.errors[("occlusion", m)][si]
            mean = _nanmean0(e)
            style = {"color": _COLORS.get(m, "black"), "lw": 2.4 if m == FUSED else 1.2}
            ax.plot(t, mean, label=m if m != FUSED else "pose filter (odometry + gyro)",
                    **style)
        ax.set_yscale("log")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("mean position error (grid units)")
        ax.set_title(f"error through an occlusion, σ = {s:g}°, {cfg.trials} trials")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    target = os.path.join(out_dir, "odometry_occlusion.png")
    fig.savefig(target, dpi=110)
    plt.close(fig)
    written.append(target)

    fig, axes = plt.subplots(1, n_sig, figsize=(6.2 * n_sig, 4.6), squeeze=False)
    for si, s in enumerate(cfg.sigmas_deg):
        ax = axes[0, si]
        for scenario, color in (("occlusion", "tab:gray"), ("lagged", "tab:orange"),
                                ("in time", "tab:red")):
            h = res.heading_errors[scenario][si]
            rmse = np.degrees(np.sqrt(_nanmean0(h**2)))
            label = {"in time": "inputs in time",
                     "lagged": f"inputs {cfg.lag_s * 1e3:g} ± {cfg.jitter_s * 1e3:g} ms late",
                     "occlusion": f"{cfg.occlusion_s:g} s occlusion"}[scenario]
            ax.plot(t, rmse, color=color, lw=1.4, label=f"RMSE over trials, {label}")
        sd = res.heading_sigma.get("in time")
        if sd is not None:
            ax.plot(t, np.degrees(sd[si]), "k--", lw=1.2, label="reported σ (in time, RMS)")
        ax.axhline(2.0, color="tab:green", lw=1, ls=":", label="target 2°")
        ax.axvline(cfg.warmup_s, color="0.5", lw=0.8)
        after = res.heading_errors["in time"][si][:, t >= cfg.warmup_s]
        top = np.degrees(np.sqrt(_nanmean0(after**2)))
        ax.set_ylim(0, max(6.0, 1.2 * float(np.nanmax(top)) if np.isfinite(top).any() else 6.0))
        ax.set_xlabel("time (s)")
        ax.set_ylabel("heading error (degrees)")
        ax.set_title(f"pose filter heading, σ = {s:g}°, gyro bias {cfg.gyro_bias_dps:g}°/s")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    target = os.path.join(out_dir, "odometry_heading.png")
    fig.savefig(target, dpi=110)
    plt.close(fig)
    written.append(target)
    return written

"""`host-sim`: the simulation study, sensitivity maps and the KF benchmark from the command line.

    host-sim study [--beacons "X,Y;X,Y;..." | --site FILE] [--path SPEC] [--speed U_PER_S]
                   [--rate HZ] [--laps N] [--sigma-deg LIST] [--trials N] [--seed N]
                   [--methods LIST] [--async] [--json PATH] [--plots DIR]
    host-sim sensitivity-map [--beacons ...] --out PNG
    host-sim bench [--trials N] [--steps N] [--cost-epochs N] [--cost-numpy]

User errors print one line on stderr and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence

import numpy as np

from host.estimator import METHODS, validate_beacons
from host.scene import DEFAULT_PATH, DEFAULT_SPEED, PathError, parse_path
from host.sim.study import DEFAULT_SIGMAS_DEG, PAPER_BEACONS, StudyConfig

__all__ = ["main", "parse_beacons", "parse_methods", "parse_sigmas"]

NEAR_BEACON = 0.3


class UsageError(Exception):
    """A bad argument: reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def parse_beacons(text: str) -> tuple[tuple[float, float], ...]:
    """'X,Y;X,Y;...' → beacon tuple; at least two, distinct, finite."""
    out = []
    for part in text.split(";"):
        part = part.strip()
        if not part:
            continue
        xy = part.split(",")
        if len(xy) != 2:
            raise UsageError(f"--beacons: {part!r} is not X,Y")
        try:
            x, y = float(xy[0]), float(xy[1])
        except ValueError:
            raise UsageError(f"--beacons: {part!r} is not two numbers") from None
        out.append((x, y))
    try:
        validate_beacons(np.array(out, dtype=float).reshape(-1, 2))
    except ValueError as err:
        raise UsageError(f"--beacons: {err}") from None
    return tuple(out)


def parse_methods(text: str) -> tuple[str, ...]:
    """Comma-separated method names (or 'all')."""
    if text.strip() == "all":
        return METHODS
    names = tuple(m.strip() for m in text.split(",") if m.strip())
    if not names:
        raise UsageError("--methods: empty list")
    for m in names:
        if m not in METHODS:
            raise UsageError(f"--methods: unknown method {m!r} (choose from {', '.join(METHODS)})")
    if len(set(names)) != len(names):
        raise UsageError("--methods: a method is listed twice")
    return names


def parse_sigmas(text: str) -> tuple[float, ...]:
    """Comma-separated σ in degrees, each > 0."""
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise UsageError(f"--sigma-deg: {text!r} is not a list of numbers") from None
    if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
        raise UsageError("--sigma-deg: every σ must be a finite number > 0 (degrees)")
    if len(set(vals)) != len(vals):
        raise UsageError("--sigma-deg: a σ is listed twice")
    return vals


def _positive(name: str, value: float, integer: bool = False) -> None:
    if not (math.isfinite(value) and value > 0) or (integer and value != int(value)):
        kind = "a positive integer" if integer else "a finite number > 0"
        raise UsageError(f"{name} must be {kind}, got {value:g}")


def _beacon_str(b: Sequence[Sequence[float]]) -> str:
    return ";".join(f"{x:g},{y:g}" for x, y in b)


def _build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="host-sim", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)

    s = sub.add_parser("study", help="Monte-Carlo study of every estimator (the paper's Table 1)")
    s.add_argument("--beacons", default=None,
                   help="beacon positions 'X,Y;X,Y;...' (grid units; default the paper's)")
    s.add_argument("--site", default=None,
                   help="a site file (TOML/JSON: beacons, fields of view, ranges, obstacles, "
                        "robot route; host/site.py); the beacons see the robot only where "
                        "the site says ('warehouse': the shipped 32-beacon layout)")
    s.add_argument("--path", default=None,
                   help="circle:CX,CY,R | lissajous:CX,CY,AX,AY,FX,FY | static:X,Y "
                        f"(default {DEFAULT_PATH})")
    s.add_argument("--speed", type=float, default=None,
                   help="robot speed, grid units/s (0.5, or the site's)")
    s.add_argument("--rate", type=float, default=10.0, help="bearings per beacon per second (10)")
    s.add_argument("--laps", type=float, default=1.0, help="laps of the path (1)")
    s.add_argument("--sigma-deg", default=",".join(f"{v:g}" for v in DEFAULT_SIGMAS_DEG),
                   help="bearing noise σ list, degrees (0.5,...,3.0)")
    s.add_argument("--trials", type=int, default=200, help="Monte-Carlo trials per σ (200)")
    s.add_argument("--seed", type=int, default=0, help="random seed (0)")
    s.add_argument("--methods", default="all", help=f"comma list of {', '.join(METHODS)}")
    s.add_argument("--async", dest="asynchronous", action="store_true",
                   help="each beacon measures at its own, evenly phase-shifted times")
    s.add_argument("--q", type=float, default=None,
                   help="white-acceleration density for every KF, u²/s³ (default per model)")
    s.add_argument("--bearing-motion", choices=("ct", "cv"), default="ct",
                   help="motion model of bearing-filter (ct: coordinated turn; cv)")
    s.add_argument("--calib-k", type=int, default=50, help="fixes per R_c calibration point (50)")
    s.add_argument("--json", help="write the results as JSON to this file")
    s.add_argument("--plots", help="write PNG figures into this directory")
    o = s.add_argument_group("--odometry: bearing-only against the pose filter with the "
                             "robot's wheel odometry and gyro (issue 15)")
    o.add_argument("--odometry", action="store_true",
                   help="run the odometry study (σ default 1,3; methods default mins-fixed,"
                        "mins-variable,ekf-angle,bearing-filter)")
    o.add_argument("--odom-rate", type=float, default=50.0, help="odometry and gyro Hz (50)")
    o.add_argument("--slip", type=float, default=0.02,
                   help="wheel-speed noise, fraction of each wheel's speed (0.02)")
    o.add_argument("--track", type=float, default=1.0, help="wheel track, grid units (1)")
    o.add_argument("--gyro-bias-dps", type=float, default=0.5, help="gyro bias, °/s (0.5)")
    o.add_argument("--occlusion", default="10+3", metavar="AT+S",
                   help="all beacons blind from AT s for S s (10+3)")
    o.add_argument("--lag-ms", type=float, default=200.0,
                   help="lagged scenario: inputs this late (200)")
    o.add_argument("--jitter-ms", type=float, default=50.0, help="... ± this, uniform (50)")

    m = sub.add_parser("sensitivity-map", help="draw the min-S map of a beacon layout")
    m.add_argument("--beacons", default=_beacon_str(PAPER_BEACONS))
    m.add_argument("--out", required=True, help="PNG file to write")
    m.add_argument("--extent", help="XMIN,XMAX,YMIN,YMAX (default around the beacons)")
    m.add_argument("--norm", choices=("inf", "frobenius"), default="inf",
                   help="the seed's S (inf) or the Frobenius norm")
    m.add_argument("--resolution", type=int, default=300, help="grid points per side (300)")
    m.add_argument("--path", help="draw this path on the map")

    b = sub.add_parser("bench", help="our batched CV KF vs FilterPy, steps per second")
    b.add_argument("--trials", type=int, default=200)
    b.add_argument("--steps", type=int, default=200)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--cost-epochs", type=int, default=1500,
                   help="epochs timed per method in the estimator cost table (0: skip it)")
    b.add_argument("--cost-numpy", action="store_true",
                   help="also time the numpy path at batch 1 on the same bearings (the ratio)")
    return p


class _Progress:
    """A one-line progress bar on stderr, shown only on a terminal and once a run takes > 1 s."""

    def __init__(self) -> None:
        self.enabled = sys.stderr.isatty()
        self.t0 = time.monotonic()
        self.shown = False

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or time.monotonic() - self.t0 < 1.0:
            return
        frac = done / max(total, 1)
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r  study [{bar:<30}] {100 * frac:5.1f}%")
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\r" + " " * 50 + "\r")
            sys.stderr.flush()


def _cmd_odometry(a: argparse.Namespace) -> int:
    from host.sim import odometry as od

    beacons = parse_beacons(a.beacons)
    try:
        path = parse_path(a.path)
    except PathError as err:
        raise UsageError(f"--path: {err}") from None
    if path.kind == "static":
        raise UsageError("--odometry needs a moving --path (a robot standing still has no "
                         "direction of travel)")
    for name, v in (("--speed", a.speed), ("--rate", a.rate), ("--laps", a.laps),
                    ("--odom-rate", a.odom_rate), ("--track", a.track)):
        _positive(name, v)
    _positive("--trials", a.trials, integer=True)
    for name, v in (("--slip", a.slip), ("--gyro-bias-dps", a.gyro_bias_dps),
                    ("--lag-ms", a.lag_ms), ("--jitter-ms", a.jitter_ms)):
        if not (math.isfinite(v) and v >= 0):
            raise UsageError(f"{name} must be a finite number >= 0")
    at, plus, dur = a.occlusion.partition("+")
    try:
        occ_at, occ_s = float(at), float(dur)
    except ValueError:
        raise UsageError(f"--occlusion wants AT+S in seconds, e.g. 10+3, got {a.occlusion!r}"
                         ) from None
    if not plus or not (math.isfinite(occ_at) and math.isfinite(occ_s)) or occ_at < 0 \
            or occ_s <= 0:
        raise UsageError(f"--occlusion wants AT+S in seconds, e.g. 10+3, got {a.occlusion!r}")
    duration = a.laps * path.lap_time(a.speed)
    if occ_at + occ_s + 1.0 > duration:
        raise UsageError(f"--occlusion {a.occlusion}: the run lasts {duration:.1f} s; the "
                         "beacons must see again at least 1 s before its end")
    default_sig = ",".join(f"{v:g}" for v in DEFAULT_SIGMAS_DEG)
    sigmas = (1.0, 3.0) if a.sigma_deg == default_sig else parse_sigmas(a.sigma_deg)
    methods = od.OdometryConfig.methods if a.methods == "all" else parse_methods(a.methods)
    cfg = od.OdometryConfig(
        beacons=beacons, path=path.spec, speed=a.speed, rate=a.rate, laps=a.laps,
        sigmas_deg=sigmas, trials=a.trials, seed=a.seed, methods=methods,
        odom_rate=a.odom_rate, slip=a.slip, track=a.track, gyro_bias_dps=a.gyro_bias_dps,
        occlusion_at=occ_at, occlusion_s=occ_s, lag_s=a.lag_ms / 1e3,
        jitter_s=a.jitter_ms / 1e3)
    try:
        res = od.run_odometry_study(cfg)
    except ValueError as err:
        raise UsageError(str(err)) from None
    print(od.format_odometry(res))
    if a.json:
        _makedirs_for(a.json)
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(od.to_json(res), fh, indent=1)
        print(f"wrote {a.json}")
    if a.plots:
        from host.sim.plots import write_odometry_plots

        for f in write_odometry_plots(res, a.plots):
            print(f"wrote {f}")
    return 0


def _cmd_study(a: argparse.Namespace) -> int:
    from host.sim.study import format_table, run_study, to_json

    if a.odometry:
        if a.site is not None:
            raise UsageError("--odometry and --site: the odometry study runs on --beacons")
        a.beacons = a.beacons if a.beacons is not None else _beacon_str(PAPER_BEACONS)
        a.path = a.path or DEFAULT_PATH
        a.speed = DEFAULT_SPEED if a.speed is None else a.speed
        return _cmd_odometry(a)

    site = None
    if a.site is not None:
        from host.site import WAREHOUSE, SiteError, load_site

        if a.beacons is not None:
            raise UsageError("--beacons and --site: the site file lists the beacons")
        site_file = WAREHOUSE if a.site == "warehouse" else a.site
        try:
            site = load_site(site_file)
        except SiteError as err:
            raise UsageError(f"--site: {err}") from None
        beacons = tuple((float(x), float(y)) for x, y in site.positions)
    else:
        beacons = parse_beacons(a.beacons if a.beacons is not None else _beacon_str(PAPER_BEACONS))
    path_spec = a.path or (site.path if site is not None and site.path else DEFAULT_PATH)
    try:
        path = parse_path(path_spec)
    except PathError as err:
        raise UsageError(f"--path: {err}") from None
    if a.speed is None:
        a.speed = site.speed if site is not None and site.speed else 0.5
    _positive("--speed", a.speed)
    _positive("--rate", a.rate)
    _positive("--laps", a.laps)
    _positive("--trials", a.trials, integer=True)
    _positive("--calib-k", a.calib_k, integer=True)
    if a.calib_k < 2:
        raise UsageError("--calib-k must be at least 2")
    if a.q is not None and not (math.isfinite(a.q) and a.q >= 0):
        raise UsageError("--q must be a finite number >= 0")
    sigmas = parse_sigmas(a.sigma_deg)
    methods = parse_methods(a.methods)
    if path.kind == "circle" and a.rate * path.lap_time(a.speed) * a.laps < 2:
        raise UsageError("the run is shorter than two measurements: raise --laps or --rate")
    near = path.min_distance_to(np.array(beacons))
    if near < NEAR_BEACON:
        print(f"host-sim: warning: the path passes within {near:.2f} of a beacon "
              f"(bearings are ill-conditioned there)", file=sys.stderr)
    cfg = StudyConfig(
        beacons=beacons, path=path.spec, speed=a.speed, rate=a.rate, laps=a.laps,
        sigmas_deg=sigmas, trials=a.trials, seed=a.seed, methods=methods,
        asynchronous=a.asynchronous, q=a.q, bearing_motion=a.bearing_motion, calib_k=a.calib_k,
        site=None if site is None else site.source,
    )
    progress = _Progress()
    t0 = time.perf_counter()
    try:
        res = run_study(cfg, progress)
    except ValueError as err:
        raise UsageError(str(err)) from None
    finally:
        progress.close()
    elapsed = time.perf_counter() - t0
    print(format_table(res))
    print(f"\nstudy took {elapsed:.1f} s")
    if a.json:
        doc = to_json(res)
        doc["config"]["elapsed_s"] = round(elapsed, 3)  # type: ignore[index]
        _makedirs_for(a.json)
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=1)
        print(f"wrote {a.json}")
    if a.plots:
        from host.sim.plots import write_study_plots

        for f in write_study_plots(res, a.plots):
            print(f"wrote {f}")
    return 0


def _makedirs_for(file: str) -> None:
    d = os.path.dirname(os.path.abspath(file))
    os.makedirs(d, exist_ok=True)


def _cmd_map(a: argparse.Namespace) -> int:
    from host.sim.plots import plot_sensitivity_map

    beacons = parse_beacons(a.beacons)
    extent = None
    if a.extent:
        try:
            extent = [float(v) for v in a.extent.split(",")]
        except ValueError:
            raise UsageError("--extent must be XMIN,XMAX,YMIN,YMAX") from None
        if len(extent) != 4 or not all(math.isfinite(v) for v in extent) or \
                extent[1] <= extent[0] or extent[3] <= extent[2]:
            raise UsageError("--extent must be XMIN,XMAX,YMIN,YMAX with XMIN<XMAX, YMIN<YMAX")
    if not 10 <= a.resolution <= 2000:
        raise UsageError("--resolution must be between 10 and 2000")
    path = None
    if a.path:
        try:
            path = parse_path(a.path)
        except PathError as err:
            raise UsageError(f"--path: {err}") from None
    _makedirs_for(a.out)
    plot_sensitivity_map(np.array(beacons), a.out, extent, a.norm, a.resolution, path)
    print(f"wrote {a.out}")
    return 0


def _cmd_bench(a: argparse.Namespace) -> int:
    from host.sim.bench import run_bench

    _positive("--trials", a.trials, integer=True)
    _positive("--steps", a.steps, integer=True)
    if a.cost_epochs < 0:
        raise UsageError("--cost-epochs must be >= 0")
    res = run_bench(a.trials, a.steps, a.seed)
    print(res.format())
    if a.cost_epochs:
        from host.sim.bench import format_cost, run_cost_bench

        print()
        paths = ("floats", "numpy") if a.cost_numpy else ("floats",)
        print(format_cost(run_cost_bench(epochs=a.cost_epochs, seed=a.seed, paths=paths)))
    return 0 if res.agree else 1


#: Options whose values often start with '-' (negative coordinates), which argparse would
#: otherwise take for an option: `--beacons -3,-3;0,0` is joined to `--beacons=-3,-3;0,0`.
_NEGATIVE_OK = ("--beacons", "--path", "--extent", "--sigma-deg", "--q")


def _join_negative_values(argv: Sequence[str]) -> list[str]:
    out: list[str] = []
    it = iter(argv)
    for tok in it:
        if tok in _NEGATIVE_OK:
            nxt = next(it, None)
            out.append(tok if nxt is None else f"{tok}={nxt}")
        else:
            out.append(tok)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `host-sim`; returns the exit status."""
    parser = _build_parser()
    try:
        a = parser.parse_args(_join_negative_values(sys.argv[1:] if argv is None else argv))
        cmd = {"study": _cmd_study, "sensitivity-map": _cmd_map, "bench": _cmd_bench}[a.cmd]
        return cmd(a)
    except UsageError as err:
        print(f"host-sim: error: {err}", file=sys.stderr)
        return 2
    except Exception as err:  # PlotError and other environment problems: one line, no trace
        from host.sim.plots import PlotError

        if isinstance(err, PlotError):
            print(f"host-sim: error: {err}", file=sys.stderr)
            return 2
        raise
    except KeyboardInterrupt:
        print("host-sim: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # stdout closed early (e.g. piped into head): not an error of ours
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())

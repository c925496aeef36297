"""Daemon on emulated silicon: tracking error and bearings/s through 3 emulated Picos (prints).

    python -m tests.bench.rp2040_daemon_bench [--seconds 5] [--bauds 115200,230400]
                                              [--method mins-fixed] [--max-bringup 20]

For each baud rate: ``sim://?nodes=3&rp2040=1`` (the firmware on MicroPython's rp2 port in
rp2040js) with the daemon's event loop on the emulated clock the loopback publishes; after
every node delivers bearings, a window of ``--seconds`` emulated seconds is measured:

- bearings per node per emulated second, as the daemon's bus master counted them
  (target >= 40/s per node for 3 nodes at 230400, issue 10);
- tracking error: mean |pose - truth| over the window's poses, against the loopback's truth
  at each pose's time; and each beacon's bearing noise (std of bearing - true bearing);
- the same daemon, the same window length and the same emulated-clock mechanism on the CPython
  loopback (the firmware on ``SimBoard``): the target is silicon error / SimBoard error <= 1.2
  (issue 10). The daemon is configured in both runs with the bearing noise a first SimBoard
  run measured (the ``host-sim study`` sigma model: R from sigma); ``host-sim study``
  (run_study: same method, path, speed, the silicon run's bearing rate and measured noise) is
  printed beside it.

Emulated time is deterministic; wall time is not (rp2040js runs 3 Picos at a few percent of
real time on this machine): the wall seconds and the emulation rate are printed. Nothing is
asserted. Without the emulated Pico's images it prints one line saying what is missing.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time
from dataclasses import replace
from typing import Any

import numpy as np

from tests.host.daemon.emurun import run_on_clock, wait_for

TARGET_HZ = 40.0
TARGET_RATIO = 1.2


def _config(url: str, method: str, rate: float, sigma_deg: float | None,
            bus: dict[str, Any] | None = None) -> Any:
    from host.daemon.config import load_config
    from host.loopback.config import DEFAULT_SPEED
    from host.scene import DEFAULT_PATH, parse_path
    from host.sim.study import calibration_locations

    cfg = load_config(None, {"bus.url": url, "server.listen": "127.0.0.1:0", "server.unix": "",
                             "estimator.method": method, "log_level": "error",
                             "bus.reprobe_min_s": 0.1, "bus.reprobe_max_s": 0.5,
                             "bus.rate_hz": rate, **(bus or {})})
    if sigma_deg is not None:
        cfg = replace(cfg, beacons=tuple(replace(b, sigma_rad=math.radians(sigma_deg))
                                         for b in cfg.beacons))
    locs = calibration_locations(parse_path(DEFAULT_PATH), DEFAULT_SPEED,
                                 np.array([b.position for b in cfg.beacons]))
    return replace(cfg, estimator=replace(
        cfg.estimator, options={**cfg.estimator.options, "calib_locations": locs.tolist()}))


def measure(url: str, method: str, seconds: float, max_bringup: float, rate: float,
            sigma_deg: float | None = None, bus: dict[str, Any] | None = None) -> dict:
    """Bring the nodes up, then measure a window of ``seconds`` emulated seconds."""
    cfg = _config(url, method, rate, sigma_deg, bus)
    w_start = time.monotonic()

    async def body(d, sink, loop):
        def tracking() -> bool:
            return all(n["online"] and n["bearings"] > 0 for n in d.nodes_info())

        up = await wait_for(tracking, max_bringup, 0.1)
        t_up = loop.time()
        if not up:
            return {"up": False, "t_up": t_up, "nodes": d.nodes_info()}
        b0 = {n["address"]: n["bearings"] for n in d.nodes_info()}
        p0, s0 = len(sink.poses), len(sink.bearings)
        w0 = time.monotonic()
        t0 = loop.time()
        await asyncio.sleep(seconds)
        t1 = loop.time()
        b1 = {n["address"]: n["bearings"] for n in d.nodes_info()}
        return {"up": True, "t_up": t_up, "wall": time.monotonic() - w0, "emu": t1 - t0,
                "hz": {a: (b1[a] - b0[a]) / (t1 - t0) for a in b1},
                "poses": [p for p, _ in sink.poses[p0:] if not p.reissue],
                "bearings": sink.bearings[s0:], "nodes": d.nodes_info()}

    res, lb, _sel = run_on_clock(url, body, config=cfg)
    res["total_wall"] = time.monotonic() - w_start
    res["stats"] = lb.final_stats
    if not res["up"]:
        return res
    errs = []
    for p in res["poses"]:
        x, y, _, _ = lb.truth(p.time)
        errs.append(math.hypot(p.x - x, p.y - y))
    res["errors"] = np.array(errs)
    beacons = np.array([b.position for b in cfg.beacons])
    resid: dict[int, list[float]] = {}
    for b in res["bearings"]:
        x, y, _, _ = lb.truth(b.t)
        true = math.atan2(y - beacons[b.index, 1], x - beacons[b.index, 0])
        resid.setdefault(b.index, []).append(math.remainder(b.theta - true, 2 * math.pi))
    res["sigma_deg"] = {i: float(np.degrees(np.std(v))) for i, v in sorted(resid.items())}
    return res


def _line(name: str, r: dict) -> str:
    if not r["up"]:
        return (f"{name}: nodes not all tracking after {r['t_up']:.1f} emulated s: "
                + ", ".join(f"{n['address']} {n['phase']} {n['bearings']}" for n in r["nodes"]))
    e = r["errors"]
    hz = ", ".join(f"{a}: {v:.1f}" for a, v in r["hz"].items())
    sig = ", ".join(f"{i + 1}: {v:.3f}" for i, v in r["sigma_deg"].items())
    err = f"mean error {e.mean():.4f} (n = {len(e)})" if len(e) else "no poses"
    return (f"{name}: up after {r['t_up']:.1f} emulated s; window {r['emu']:.1f} emulated s in "
            f"{r['wall']:.0f} wall s (rate {r['emu'] / r['wall']:.3f}x); bearings/s per node "
            f"{hz}; {err}; bearing noise (deg) {sig}; collisions "
            f"{r['stats'].get('collisions', 0)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rp2040_daemon_bench")
    ap.add_argument("--seconds", type=float, default=5.0, help="emulated s measured per run")
    ap.add_argument("--bauds", default="115200,230400")
    ap.add_argument("--method", default="mins-fixed")
    ap.add_argument("--rate", type=float, default=60.0, help="polls per node per second")
    ap.add_argument("--max-bringup", type=float, default=20.0,
                    help="emulated s allowed for every node to deliver bearings")
    ap.add_argument("--poll-rounds", type=int, default=None,
                    help="bus.poll_rounds (protocol v2: bearings per node per POLL)")
    ap.add_argument("--slot-margin-us", type=float, default=None, help="bus.slot_margin_us")
    a = ap.parse_args(sys.argv[1:] if argv is None else argv)
    bus: dict[str, Any] = {}  # more bus.* settings, for every run below
    if a.poll_rounds is not None:
        bus["bus.poll_rounds"] = a.poll_rounds
    if a.slot_margin_us is not None:
        bus["bus.slot_margin_us"] = a.slot_margin_us
    from host.loopback.rp2040.images import missing

    why = missing()
    if why is not None:
        print(f"rp2040_daemon_bench: skipped: emulated Pico: {why}")
        return 0
    from tests.bench.daemon_bench import _study_mean

    for baud in [int(b) for b in a.bauds.split(",") if b.strip()]:
        sim_url = f"sim://?nodes=3&seed=1&baud={baud}&time_scale=1"
        cal = measure(sim_url, a.method, a.seconds, a.max_bringup, a.rate, bus=bus)
        sigma_cfg = None
        if cal["up"] and cal["sigma_deg"]:
            sigma_cfg = float(np.sqrt(np.mean(np.square(list(cal["sigma_deg"].values())))))
            print(f"calibration on SimBoard, {baud} baud: bearing noise {sigma_cfg:.4f} deg; the "
                  f"daemon is configured with it in both runs below", flush=True)
        sil = measure(f"sim://?nodes=3&seed=1&rp2040=1&baud={baud}", a.method, a.seconds,
                      a.max_bringup, a.rate, sigma_cfg, bus)
        print(_line(f"emulated Picos, {baud} baud", sil), flush=True)
        if not sil["up"]:
            continue
        ref = measure(sim_url, a.method, a.seconds, a.max_bringup, a.rate, sigma_cfg, bus)
        print(_line(f"SimBoard (CPython loopback, same clock mechanism), {baud} baud", ref),
              flush=True)
        hz = float(np.mean(list(sil["hz"].values())))
        print(f"bearings/s per node through the daemon (poll rate {a.rate:g}/s), 3 emulated "
              f"Picos at {baud}: min {min(sil['hz'].values()):.1f}, mean {hz:.1f} "
              f"(target >= {TARGET_HZ:g} at 230400)", flush=True)
        e = sil["errors"]
        if not len(e) or not sil["sigma_deg"]:
            print("tracking: no poses in the window")
            continue
        sigma = float(np.sqrt(np.mean(np.square(list(sil["sigma_deg"].values())))))
        study, crlb = _study_mean(a.method, sigma, hz, max(sil["emu"], 5.0))
        line = (f"tracking error, {baud}: silicon {e.mean():.4f}")
        if ref["up"] and len(ref["errors"]):
            line += (f", SimBoard {ref['errors'].mean():.4f}: silicon/SimBoard = "
                     f"{e.mean() / ref['errors'].mean():.2f} (target <= {TARGET_RATIO:g})")
        line += (f"; host-sim study at the silicon's sigma {sigma:.4f} deg and {hz:.1f} Hz: "
                 f"{study:.4f} (CRLB {crlb:.4f}), silicon/study = {e.mean() / study:.2f}")
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

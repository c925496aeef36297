"""Hostless mode on emulated silicon: a Pico as the bus master of three beacon Picos, against
the host daemon on the same world (prints figures, asserts nothing).

    python -m tests.bench.hostless_bench [--seconds 12] [--methods mins-fixed,mins-fixed-int]

1. Hostless: four emulated Picos (rp2040js, the real MicroPython v1.27 rp2 UF2) on one RS-485
   bus at 230400 baud: beacons 1-3 run the node firmware, board 4 the hostless master
   (``firmware.flash --hostless 1,2,3``: firmware/hostless.py, mins-fixed-int with the
   master's integer align, native code), which prints NDJSON POSE lines on its USB serial
   port. From power-on for ``--seconds`` emulated s; measured from 0.5 s after its first pose
   to the end: poses/s (target >= 20) and mean |pose - truth|; the master's own STATS lines
   give what one bearing costs it (reply parsed -> epoch -> POSE line written; target <= 2 ms)
   and its free heap.
2. The host daemon on the same run: its bus core and fusion (the code ``host-daemon
   --replay`` drives) fed every frame the master and the beacons exchanged in that session,
   with each of ``--methods`` and the master's R_c and q: mean error over the same window.
   Target: hostless mean error <= 1.2 x the daemon's. With ``--live-daemon`` also the daemon
   itself on 3 emulated Picos (``sim://?nodes=3&seed=3&rp2040=1&baud=230400``: the same world,
   seed and beacon images; minutes of wall time each).
0. First the same comparison on the CPython loopback (SimBoard nodes; seconds).

Emulated time is deterministic; the wall time is printed (4 emulated Picos run at about 1-2%
of real time here). Without the emulated Pico's images it prints one line and returns.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace

TARGET_RATE = 20.0
TARGET_RATIO = 1.2
URL = "sim://?nodes=3&seed=3&rp2040=1&baud=230400"


def daemon_run(method: str, r: list[list[float]], seconds: float, after_s: float = 0.5,
               max_bringup: float = 12.0, url: str = URL) -> dict:
    """The daemon on 3 emulated Picos: poses from ``after_s`` after its first to the end of
    ``seconds`` emulated s of tracking."""
    import asyncio

    from host.daemon.config import load_config
    from tests.host.daemon.emurun import run_on_clock, wait_for

    cfg = load_config(None, {"bus.url": url, "server.listen": "127.0.0.1:0", "server.unix": "",
                             "estimator.method": method, "log_level": "error",
                             "bus.reprobe_min_s": 0.1, "bus.reprobe_max_s": 0.5,
                             "bus.rate_hz": 50.0})
    cfg = replace(cfg, estimator=replace(cfg.estimator, R=(tuple(r[0]), tuple(r[1])), q=0.02))

    async def body(d, sink, loop):
        up = await wait_for(lambda: len(sink.poses) > 0, max_bringup, 0.05)
        t_first = loop.time()
        if up:
            await asyncio.sleep(seconds)
        return {"up": up, "t_first": t_first, "poses": [p for p, _ in sink.poses
                                                         if not p.reissue]}

    w0 = time.monotonic()
    res, lb, _ = run_on_clock(url, body, config=cfg)
    res["wall"] = time.monotonic() - w0
    if not res["poses"]:
        return res
    t0 = res["poses"][0].time
    sel = [p for p in res["poses"] if p.time >= t0 + after_s]
    errs = []
    for p in sel:
        x, y, _, _ = lb.truth(p.time)
        errs.append(math.hypot(p.x - x, p.y - y))
    span = sel[-1].time - sel[0].time if len(sel) > 1 else 0.0
    res.update(n=len(sel), mean_error=sum(errs) / len(errs) if errs else float("nan"),
               rate=(len(sel) - 1) / span if span > 0 else 0.0, window_s=span,
               stats=lb.final_stats)
    return res


def cpython_figures(sigma_deg: float, methods: list[str], seconds: float = 6.0) -> None:
    """The same comparison on the CPython loopback (SimBoard nodes, seconds of wall time):
    the master on the host side of the bus, and the daemon's core and fusion on the frames it
    exchanged."""
    from tests.firmware.hostless_harness import cpython_run, daemon_replay, fixed_r, parse_poses

    w0 = time.monotonic()
    eng, m, out = cpython_run(seconds=seconds, seed=3, sigma_deg=sigma_deg)
    poses = parse_poses(out.getvalue())
    t0 = poses[0]["time"]
    sel = [p for p in poses if p["time"] >= t0 + 0.5]

    def err(x: float, y: float, t: float) -> float:
        tx, ty, _, _ = eng.world.pose(t)
        return math.hypot(x - tx, y - ty)

    mean = sum(err(p["x"], p["y"], p["time"]) for p in sel) / len(sel)
    rate = (len(sel) - 1) / (sel[-1]["time"] - sel[0]["time"])
    print(f"CPython loopback (SimBoard nodes, 230400 baud, {seconds:g} virtual s, "
          f"{time.monotonic() - w0:.0f} wall s): hostless master {rate:.0f} poses/s, mean error "
          f"{mean:.5f} gu (n = {len(sel)}; hints {m.hints}, timeouts {m.timeouts})", flush=True)
    beacons = [tuple(map(float, b)) for b in eng.world.beacons]
    r = fixed_r(beacons, sigma_deg)
    for method in methods:
        ps = [p for p in daemon_replay(m.board.wire, beacons, r, method, eng.byte_us / 1e6)
              if p.time >= t0 + 0.5]
        if ps:
            e = sum(err(p.x, p.y, p.time) for p in ps) / len(ps)
            print(f"CPython loopback: the daemon's core + fusion, {method}, on the same bus "
                  f"exchange (same R_c, q): mean error {e:.5f} gu (n = {len(ps)}); hostless / "
                  f"daemon = {mean / e:.2f} (target <= {TARGET_RATIO:g})", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hostless_bench")
    ap.add_argument("--seconds", type=float, default=12.0,
                    help="emulated s of the hostless session from power-on")
    ap.add_argument("--methods", default="mins-fixed,mins-fixed-int",
                    help="the daemon's estimators to compare with ('' = none)")
    ap.add_argument("--sigma-deg", type=float, default=0.02,
                    help="bearing noise R_c is computed for (the seed's formula)")
    ap.add_argument("--live-daemon", action="store_true",
                    help="also run the daemon itself on 3 emulated Picos (minutes each)")
    a = ap.parse_args(sys.argv[1:] if argv is None else argv)
    from host.loopback.rp2040.images import missing

    why = missing()
    if why is not None:
        print(f"hostless_bench: skipped: emulated Pico: {why}")
        return 0
    from tests.rp2040.hostless_run import hostless_session, summary

    cpython_figures(a.sigma_deg, [m for m in a.methods.split(",") if m.strip()])
    run = hostless_session(seconds=a.seconds, sigma_deg=a.sigma_deg)
    s = summary(run)
    stats = [json.loads(x) for x in run.master_out.splitlines() if x.startswith('{"class":"STATS"')]
    busy = [x for x in stats if x["bearing_us_mean"] > 0]
    print(f"hostless: 3 beacon Picos + 1 master Pico, 230400 baud, {a.seconds:g} emulated s "
          f"in {run.wall_s:.0f} wall s; R_c from sigma {a.sigma_deg:g} deg = "
          f"{[[f'{v:.3g}' for v in row] for row in run.r]}", flush=True)
    if not s.get("poses"):
        print("hostless: no poses; the master printed:\n" + run.master_out[-2000:])
        return 1
    print(f"hostless: first pose at {s['t_first']:.2f} s of the master's uptime; window "
          f"{s['window_s']:.2f} s: {s['rate']:.1f} poses/s (target >= {TARGET_RATE:g}), "
          f"mean error {s['mean_error']:.5f} gu (n = {s['n']}, {s['ok']} ok)", flush=True)
    if busy:
        mean = sum(x["bearing_us_mean"] for x in busy) / len(busy)
        print(f"hostless master per bearing (reply parsed -> aligned epoch -> POSE line "
              f"written), per STATS second: mean {mean:.0f} us, worst second's max "
              f"{max(x['bearing_us_max'] for x in busy)} us (target <= 2000); the epoch alone "
              f"max {max(x['epoch_us_max'] for x in busy)} us; free heap "
              f"{min(x['mem_free'] for x in busy)}..{max(x['mem_free'] for x in busy)} B; "
              f"last STATS {stats[-1]}", flush=True)
    st = run.stats
    print(f"hostless bus: collisions {st.get('collisions', 0)}, host collisions "
          f"{st.get('host_collisions', 0)}, deaf bytes {st.get('deaf_bytes', 0)}, bytes without "
          f"DE {st.get('tx_without_de', 0)}, master boots {st.get('master_boots')}", flush=True)
    from tests.rp2040.hostless_run import daemon_on_the_same_run

    methods = [m for m in a.methods.split(",") if m.strip()]
    for method in methods:
        d = daemon_on_the_same_run(run, method)
        if d.get("n"):
            print(f"the daemon's bus core + fusion ({method}, R_c and q the master's) on the "
                  f"{d['frames']} frames of this run: mean error {d['mean_error']:.5f} gu "
                  f"(n = {d['n']}); hostless / daemon = {s['mean_error'] / d['mean_error']:.2f} "
                  f"(target <= {TARGET_RATIO:g})", flush=True)
    for method in methods if a.live_daemon else []:
        d = daemon_run(method, run.r, max(1.0, a.seconds - s["t_first"]))
        if not d.get("poses"):
            print(f"daemon {method}: no poses")
            continue
        ratio = s["mean_error"] / d["mean_error"]
        print(f"daemon {method} on the same world (3 emulated Picos, the same R_c and q): "
              f"{d['rate']:.1f} poses/s, mean error {d['mean_error']:.5f} gu (n = {d['n']}, "
              f"{d['wall']:.0f} wall s); hostless / daemon = {ratio:.2f} (target <= "
              f"{TARGET_RATIO:g})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Wire benchmark: bearings/s the daemon gets through the bus, against the wire limit.

    python -m tests.bench.wire_bench [--seconds 8] [--cases 115200x3,1000000x3,...]
                                     [--rounds R] [--margin-us 0]

For each case (baud x nodes on one bus) the daemon runs in this process against a CPython
loopback (``sim://?nodes=N&baud=B``: the real firmware on simulated boards, the bus timed byte
by byte, collisions detected) with protocol version 2, polling as fast as the wire allows
(``bus.rate_hz`` 2000). After every node tracks, it counts the bearing replies (BEARING2, new
measurement or repeat) over the window and prints them beside the wire limit of
host.daemon.wirelimit for the same baud, node count, POLL and the longest BEARING2 (the
size every slot is made for); also the limit for the replies' mean size, new bearings per node
(the sweep's mechanical limit: ~55/s for the default 36-step sector at 2400 steps/s), empty
slots, and the loopback's collision counters. A case whose emulation is heavier than real time
(32 nodes: each node's sweep is emulated sample by sample) runs on the loopback's emulated clock
(``time_scale``), with the daemon's event loop on that clock: then rates are per emulated
second, and the daemon's own processing time is shrunk by the same factor (said in the output).

Targets (issue 14): achieved / limit >= 0.85 in every case; 3 nodes at 115200 >= 100
bearings/s per node or the sweep's mechanical limit, whichever is lower. Printed, not asserted.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from host.daemon.app import Daemon, DaemonSettings
from host.daemon.config import load_config
from host.daemon.link import open_backend
from host.daemon.wirelimit import BEARING2_MAX_BYTES, v1_limit, v2_limit

# (baud, nodes, rounds, time_scale): 32 nodes are emulated slower than real time
CASES = {
    "115200x3": (115200, 3, 2, 0.25),
    "1000000x3": (1_000_000, 3, 8, 0.25),
    "115200x32": (115200, 32, 1, 0.25),
    "1000000x32": (1_000_000, 32, 2, 0.25),
    # the same at time_scale 1: the daemon's own time counts in full
    "115200x3@1": (115200, 3, 2, 1.0),
    "1000000x3@1": (1_000_000, 3, 8, 1.0),
}


def _url(baud: int, nodes: int, time_scale: float | None) -> str:
    url = f"sim://?nodes={nodes}&seed=1&baud={baud}"
    if nodes > 3:  # beacons on a ring around the path, every one in sight of the robot
        url += "&path=circle:0,-2,1.5"
    if time_scale is not None:  # host bytes pass in and out between 100 µs quanta
        url += f"&time_scale={time_scale}&tick_ms=0.1"
    return url


async def _measure(d: Daemon, seconds: float, settle_s: float) -> dict:
    loop = asyncio.get_running_loop()
    bus = d.bus
    assert bus is not None
    t_end = loop.time() + settle_s
    while loop.time() < t_end:  # every node online and tracking
        if all(n.phase == "online" and n.state == 4 for n in bus.nodes):
            break
        await asyncio.sleep(0.1)
    tracking = sum(1 for n in bus.nodes if n.phase == "online" and n.state == 4)
    await asyncio.sleep(0.5)

    def snap():
        return (loop.time(), time.process_time(), time.perf_counter(),
                [n.stats.reports for n in bus.nodes], [n.track.stats.bearings for n in bus.nodes],
                [n.stats.slot_misses for n in bus.nodes], bus.core.matcher.decoder.frames,
                bus.polls)

    a = snap()
    rx0 = bus.core.matcher.stats()
    await asyncio.sleep(seconds)
    b = snap()
    dt = b[0] - a[0]
    reports = [y - x for x, y in zip(a[3], b[3], strict=True)]
    news = [y - x for x, y in zip(a[4], b[4], strict=True)]
    misses = sum(y - x for x, y in zip(a[5], b[5], strict=True))
    return {"dt": dt, "wall": b[2] - a[2], "cpu": b[1] - a[1], "reports": reports, "new": news,
            "misses": misses, "tracking": tracking, "polls": b[7] - a[7],
            "rx0": rx0, "rx1": bus.core.matcher.stats()}


def run_case(name: str, baud: int, nodes: int, rounds: int, time_scale: float | None,
             seconds: float, margin_us: float) -> dict:
    tmp = tempfile.mkdtemp(prefix="optiloc-wire-")
    over = {"bus.url": _url(baud, nodes, time_scale), "bus.rate_hz": 2000.0,
            "bus.poll_rounds": rounds, "bus.slot_margin_us": margin_us,
            "server.listen": "", "server.unix": str(Path(tmp) / "d.sock"),
            "log_level": "warning"}
    cfg = load_config(None, over)
    if nodes != len(cfg.beacons):
        from host.loopback.config import config_from_url
        lbc = config_from_url(cfg.bus.url)
        blist = [{"address": a, "position": list(p)}
                 for a, p in zip(lbc.addresses, lbc.beacons, strict=True)]
        cfg = load_config(None, {**over, "beacons": blist})
    backend = open_backend(cfg.bus.url, cfg.bus.baud, cfg.bus.rs485)
    emulated = getattr(backend, "emulated_clock", False)
    if emulated:
        backend.start_now()

    async def main() -> dict:
        d = Daemon(DaemonSettings(config=cfg, backend=backend))
        await d.start()
        task = asyncio.create_task(d.serve_forever())
        try:
            res = await _measure(d, seconds, 30.0)
            res["schedule"] = d.bus.schedule(d.bus.nodes)
            res["lb"] = d.backend.loopback.stats if d.backend.loopback else {}
        finally:
            d.shutdown()
            await asyncio.wait_for(task, 30)
        return res

    if emulated:
        from host.daemon import emuloop

        loop = emuloop.EmulatedClockLoop(emuloop.EmulatedClock(backend.clock_path))
        with asyncio.Runner(loop_factory=lambda: loop) as runner:
            return runner.run(main())
    return asyncio.run(main())


def report(name: str, baud: int, nodes: int, rounds: int, ts: float | None, r: dict) -> dict:
    sched = r["schedule"]
    dt = r["dt"]
    total = sum(r["reports"]) / dt
    limit = v2_limit(baud, nodes, rounds, BEARING2_MAX_BYTES, sched.request_bytes)
    rx = r["rx1"]
    per_node = [x / dt for x in r["reports"]]
    new = [x / dt for x in r["new"]]
    lb = r.get("lb") or {}
    clock = f"emulated clock x{ts:g} (rates per emulated s)" if ts else "wall clock"
    print(f"{name}: {nodes} nodes at {baud} baud, POLL rounds {rounds}, slot "
          f"{sched.slot_us} us, POLL {sched.request_bytes} B; {clock}; "
          f"{r['tracking']}/{nodes} tracking; window {dt:.2f} s")
    print(f"  achieved {total:8.1f} bearings/s   wire limit {limit:8.1f}/s   "
          f"achieved/limit {total / limit:.3f}  (target >= 0.85)")
    print(f"  per node: median {statistics.median(per_node):.1f}/s (min {min(per_node):.1f}), "
          f"new bearings median {statistics.median(new):.1f}/s (min {min(new):.1f}); "
          f"v1 GET_BEARING limit would be {v1_limit(baud) / nodes:.1f}/s per node")
    print(f"  empty slots {r['misses']}, POLLs {r['polls']}, host rejected frames "
          f"{rx['rejected']}, late {rx['late']}; loopback collisions {lb.get('collisions')}, "
          f"host collisions {lb.get('host_collisions')}, out of turn {lb.get('out_of_turn')}; "
          f"daemon CPU {100 * r['cpu'] / r['wall']:.1f}% of a core; load average "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return {"name": name, "ratio": total / limit, "per_node": statistics.median(per_node),
            "new": statistics.median(new)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--cases", default="115200x3,1000000x3,115200x32,1000000x32,115200x3@1,"
                                       "1000000x3@1")
    ap.add_argument("--rounds", type=int, default=None, help="override POLL rounds")
    ap.add_argument("--margin-us", type=float, default=0.0,
                    help="bus.slot_margin_us (0: the loopback's nodes start on the µs)")
    args = ap.parse_args(argv)
    out = []
    for name in args.cases.split(","):
        baud, nodes, rounds, ts = CASES[name]
        if args.rounds:
            rounds = args.rounds
        r = run_case(name, baud, nodes, rounds, ts, args.seconds, args.margin_us)
        out.append(report(name, baud, nodes, rounds, ts, r))
    print("summary: " + "; ".join(f"{o['name']} {o['ratio']:.3f}" for o in out))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Daemon CPU benchmark: 3 beacons and 32 beacons on two buses, each with 50 watching clients.

    python -m tests.bench.cpu_bench [--seconds 20] [--clients 50] [--cases 3,32x2]
                                    [--time-scale S]

The daemon runs in this process; each bus is a CPython loopback (``sim://``, its own child
process, the real firmware) at 230400 baud with protocol v2; the clients are one child process
(tests.bench.daemon_bench's). Figures: the daemon's process CPU time over the window / the
window's length (one core = 100%), the bearings and poses it handled per second, and the CPU
per 1000 bearings/s, with the load average beside them.

Clocks. On the wall clock (``--time-scale 0``) a loopback that cannot keep real time on a
loaded machine delivers fewer bearings (its lag is printed, and the CPU per 1000 bearings/s
is the figure to read; 16 CPython nodes per loopback do not keep real time on a loaded 2-core
machine). With ``--time-scale S`` the loopback runs on its emulated clock at most S x real
time (with two buses, bus 1's loopback follows bus 0's clock: ``follow=``) and the daemon's
event loop on that clock: the nodes never lag, and the figure is
the daemon's CPU time per emulated second (bearings and poses per emulated second are the
real-time rates) -- an upper bound: the emulated-clock event loop (host.daemon.emuloop) costs
more per turn than asyncio's own.
The 32-beacon site: 16 beacons per bus on a ring of radius 5 around the robot's circle,
alternately on bus 0 and bus 1, addresses 1..16 on each.

Targets (issue 14): <= 15% of a core with 3 nodes and 50 clients, <= 40% with 32 beacons on
two buses. Printed, not asserted.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from host.daemon.app import Daemon, DaemonSettings
from host.daemon.config import config_from_dict

REPO = Path(__file__).resolve().parents[2]
BAUD = 230400


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def site_32x2(clock: str = "", time_scale: float = 0.0) -> tuple[list[dict], list[dict]]:
    """(buses, beacons) of the 32-beacon site on two buses; with ``time_scale`` bus 0's
    loopback publishes its emulated clock at ``clock`` and bus 1's follows it."""
    ring = [(5.0 * math.cos(2 * math.pi * k / 32), -2.0 + 5.0 * math.sin(2 * math.pi * k / 32))
            for k in range(32)]
    buses, beacons = [], []
    for bus in (0, 1):
        mine = [(round(x, 4), round(y, 4)) for k, (x, y) in enumerate(ring) if k % 2 == bus]
        text = ";".join(f"{x},{y}" for x, y in mine)
        url = f"sim://?seed={21 + bus}&baud={BAUD}&beacons={text}"
        if time_scale:
            url += f"&time_scale={time_scale}&clock={clock}" if bus == 0 else f"&follow={clock}"
        buses.append({"url": url})
        beacons += [{"address": a + 1, "position": list(p), "bus": bus}
                    for a, p in enumerate(mine)]
    return buses, beacons


def config_for(case: str, tmp: str, port: int, time_scale: float = 0.0) -> dict:
    data: dict = {"server": {"listen": f"127.0.0.1:{port}", "unix": os.path.join(tmp, "s")},
                  "log_level": "warning", "bus": {"rate_hz": 50.0}}
    if case == "3":
        data["bus"]["url"] = f"sim://?nodes=3&seed=1&baud={BAUD}"
        if time_scale:
            data["bus"]["url"] += f"&time_scale={time_scale}"
    else:
        data["buses"], data["beacons"] = site_32x2(os.path.join(tmp, "clock"), time_scale)
    return data


async def run(case: str, seconds: float, clients: int, cfg: Any = None,
              backend: Any = None, scale: float = 1.0) -> dict:
    d = Daemon(DaemonSettings(config=cfg, backend=backend))
    port = int(cfg.server.listen.rpartition(":")[2])
    tmp = os.path.dirname(cfg.server.unix)
    loop = asyncio.get_running_loop()
    poses = [0]
    d.bearing_hooks.append(lambda b, p: p is not None and poses.__setitem__(0, poses[0] + 1))
    await d.start()
    task = asyncio.create_task(d.serve_forever())
    try:
        t_end = loop.time() + 60
        while loop.time() < t_end:  # every node tracking (or a minute gone)
            if all(n.phase == "online" and n.state == 4 for mb in d.masters for n in mb.nodes):
                break
            await asyncio.sleep(0.2)
        tracking = sum(1 for mb in d.masters for n in mb.nodes
                       if n.phase == "online" and n.state == 4)
        proc = subprocess.Popen([sys.executable, "-m", "tests.bench.daemon_bench", "--client",
                                 str(port), str(clients), str((seconds + 2) / scale + 5),
                                 os.path.join(tmp, "c.npz")], cwd=REPO,
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None
        await asyncio.get_running_loop().run_in_executor(None, proc.stdout.readline)
        await asyncio.sleep(1.0)
        b0 = d.fusion.bearings
        p0 = poses[0]
        cpu0, wall0 = time.process_time(), loop.time()
        await asyncio.sleep(seconds)
        cpu1, wall1 = time.process_time(), loop.time()
        b1, p1 = d.fusion.bearings, poses[0]
        watchers = d.server.stats()["watchers"] if d.server else 0
        lag = []
        for be in d.backends:
            try:
                lag.append(be.loopback.stats.get("max_lag_ms"))
            except Exception as err:  # an overloaded loopback may not answer its control line
                lag.append(f"unknown ({type(err).__name__})")
        online = sum(1 for mb in d.masters for n in mb.nodes if n.phase == "online")
        await asyncio.get_running_loop().run_in_executor(None, proc.wait)
    finally:
        d.shutdown()
        await asyncio.wait_for(task, 30)
    wall = wall1 - wall0
    return {"case": case, "cpu": (cpu1 - cpu0) / wall, "bearings": (b1 - b0) / wall,
            "poses": (p1 - p0) / wall, "tracking": tracking, "beacons": len(cfg.beacons),
            "watchers": watchers, "lag": lag, "wall": wall, "online": online}


def run_case(case: str, seconds: float, clients: int, time_scale: float) -> dict:
    """One case on the wall clock, or (one bus, ``time_scale`` > 0) on the emulated clock."""
    tmp = tempfile.mkdtemp(prefix="optiloc-cpu-")
    emulated = time_scale > 0
    cfg = config_from_dict(config_for(case, tmp, _free_port(), time_scale if emulated else 0.0))
    if not emulated:
        return asyncio.run(run(case, seconds, clients, cfg))
    from host.daemon import emuloop
    from host.daemon.link import open_backend

    backend = open_backend(cfg.bus.url, cfg.bus.baud, cfg.bus.rs485)
    backend.start_now()  # type: ignore[attr-defined]  (bus 1, if any, follows its clock)
    loop = emuloop.EmulatedClockLoop(emuloop.EmulatedClock(backend.clock_path))  # type: ignore
    with asyncio.Runner(loop_factory=lambda: loop) as runner:
        r = runner.run(run(case, seconds, clients, cfg, backend, time_scale))
    r["clock"] = f"emulated clock x{time_scale:g} (per emulated s)"
    return r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--cases", default="3,32x2")
    ap.add_argument("--time-scale", type=float, default=0.0,
                    help="run on the loopbacks' emulated clock at most S x real time "
                         "(0: the wall clock)")
    args = ap.parse_args(argv)
    targets = {"3": 15.0, "32x2": 40.0}
    for case in args.cases.split(","):
        r = run_case(case, args.seconds, args.clients, args.time_scale)
        cpu = 100 * r["cpu"]
        per_k = cpu / (r["bearings"] / 1000) if r["bearings"] else float("nan")
        load = " ".join(f"{v:.2f}" for v in os.getloadavg())
        print(f"{case}: {r['beacons']} beacons ({r['tracking']} tracking) on "
              f"{'two buses' if case != '3' else 'one bus'} at {BAUD} baud, {r['watchers']} "
              f"watching clients, {r['wall']:.0f} s on the {r.get('clock', 'wall clock')}: "
              f"daemon CPU {cpu:.1f}% of a core "
              f"(target <= {targets.get(case, float('nan')):g}%); {r['bearings']:.0f} "
              f"bearings/s, {r['poses']:.0f} poses/s; {per_k:.1f}% per 1000 bearings/s; "
              f"{r['online']} online at the end; loopback max lag {r['lag']} ms; "
              f"load average {load}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Daemon CPU benchmark: 3 beacons and 32 beacons on two buses, each with 50 watching clients.

    python -m tests.bench.cpu_bench [--seconds 20] [--clients 50] [--cases 3,32x2]
                                    [--time-scale S] [--shares] [--profile PATH]
                                    [--coalesce S] [--unix] [--per-reply]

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

Shares (``--shares``): the daemon's CPU time over the window split by where it went, each
category's own (exclusive) thread CPU time (time.thread_time at the entry and exit of the wrapped
functions, nested calls charged to the inner category): the estimator (its observe / estimate /
lost / reset, incl. the HINT's prediction), the pose's JSON line, the fan-out (socket writes
to the clients), the bus (reading, COBS/CRC/decode, matching, the clock map, writing frames),
the fusion glue and sinks, ?NODES / bus bookkeeping, logging; the rest is asyncio's scheduling
and the coroutines' own code. Each wrapped call costs two time.thread_time() calls (a system
call, ~1.7 us here at load 4), charged to the categories: with --shares the total is a little
higher than without. ``daemon CPU without the estimator`` is the total less the estimator's
share (to show the rest independently of the estimator's own speed).

``--coalesce S`` runs with ``server.coalesce_s = S`` (default 0, the daemon's default);
``--publish bearing`` runs with ``estimator.publish = "bearing"`` (a pose per bearing;
the default, the daemon's, is ``cycle``: a pose per POLL); ``--unix`` has the clients
connect to the unix socket instead of TCP (a send to a unix socket costs about half a
loopback TCP send here); ``--per-reply`` runs with ``bus.batch_reads = false`` (the port read
as each POLL reply arrives: one event-loop wake-up per reply; the default reads it once a
POLL's slots are over).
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


def config_for(case: str, tmp: str, port: int, time_scale: float = 0.0,
               coalesce_s: float = 0.0, publish: str = "cycle",
               batch_reads: bool = True) -> dict:
    data: dict = {"server": {"listen": f"127.0.0.1:{port}", "unix": os.path.join(tmp, "s"),
                             "coalesce_s": coalesce_s},
                  "log_level": "warning",
                  "bus": {"rate_hz": 50.0, "batch_reads": batch_reads},
                  "estimator": {"publish": publish}}
    if case == "3":
        data["bus"]["url"] = f"sim://?nodes=3&seed=1&baud={BAUD}"
        if time_scale:
            data["bus"]["url"] += f"&time_scale={time_scale}"
    else:
        data["buses"], data["beacons"] = site_32x2(os.path.join(tmp, "clock"), time_scale)
    return data


class CpuShares:
    """Exclusive thread CPU time per category of the wrapped functions (see the docstring)."""

    def __init__(self) -> None:
        self.acc: dict[str, float] = {}
        self._stack: list[list[Any]] = []  # [category, time the category last resumed]
        self.on = False

    def wrap(self, owner: Any, name: str, key: str) -> None:
        """Replace ``owner.name`` (an instance's or a class's attribute) with a timed call."""
        fn = getattr(owner, name)
        clock, stack, acc = time.thread_time, self._stack, self.acc
        acc.setdefault(key, 0.0)

        def timed(*args: Any, **kw: Any) -> Any:
            if not self.on:
                return fn(*args, **kw)
            now = clock()
            if stack:
                top = stack[-1]
                acc[top[0]] += now - top[1]
            stack.append([key, now])
            try:
                return fn(*args, **kw)
            finally:
                now = clock()
                acc[key] += now - stack.pop()[1]
                if stack:
                    stack[-1][1] = now

        if isinstance(owner, type) and isinstance(owner.__dict__.get(name), staticmethod):
            setattr(owner, name, staticmethod(timed))
        else:
            setattr(owner, name, timed)

    def start(self) -> None:
        for k in self.acc:
            self.acc[k] = 0.0
        self.on = True

    def stop(self) -> dict[str, float]:
        self.on = False
        return dict(self.acc)


def instrument(d: Daemon, shares: CpuShares) -> None:
    """Wrap the daemon's parts (after start()) with ``shares``' categories."""
    import logging

    from host.daemon import buscore, busmaster, server, sinks

    est = d.fusion.est  # type: ignore[union-attr]
    for name in ("observe", "estimate", "lost", "reset"):
        shares.wrap(est, name, "estimator")
    shares.wrap(sinks.Pose, "line", "pose JSON line")
    shares.wrap(server.PoseServer, "_fan_out", "fan-out writes")
    shares.wrap(server.ClientConnection, "send", "fan-out writes")
    shares.wrap(busmaster._BusProtocol, "data_received", "bus rx (decode, match, clock map)")
    shares.wrap(buscore.BusCore, "bearing", "bus rx (decode, match, clock map)")
    for name in ("_send", "schedule", "_hints", "_hint"):
        shares.wrap(busmaster.BusMaster, name, "bus tx (poll, hints, serial write)")
    shares.wrap(d.fusion, "bearing", "fusion glue + sinks")  # type: ignore[arg-type]
    for mb in d.masters:  # the master holds its own bound fusion.hint
        if mb.hint_source is not None:
            shares.wrap(mb, "hint_source", "fusion glue + sinks")
    shares.wrap(d.fusion, "tick", "fusion glue + sinks")  # type: ignore[arg-type]
    shares.wrap(sinks.SinkSet, "pose", "fusion glue + sinks")
    shares.wrap(sinks.SinkSet, "wire", "fusion glue + sinks")
    if d.server is not None:  # the server holds its own bound providers
        shares.wrap(d.server, "nodes_provider", "?NODES / bus bookkeeping")
        shares.wrap(d.server, "bus_provider", "?NODES / bus bookkeeping")
    shares.wrap(logging.Logger, "_log", "logging")


async def run(case: str, seconds: float, clients: int, cfg: Any = None,
              backend: Any = None, scale: float = 1.0, shares: CpuShares | None = None,
              profile: str = "", unix: bool = False) -> dict:
    d = Daemon(DaemonSettings(config=cfg, backend=backend))
    port = int(cfg.server.listen.rpartition(":")[2])
    tmp = os.path.dirname(cfg.server.unix)
    loop = asyncio.get_running_loop()
    await d.start()
    if shares is not None:
        instrument(d, shares)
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
                                 cfg.server.unix if unix else str(port), str(clients),
                                 str((seconds + 2) / scale + 5),
                                 os.path.join(tmp, "c.npz")], cwd=REPO,
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None
        await asyncio.get_running_loop().run_in_executor(None, proc.stdout.readline)
        await asyncio.sleep(1.0)
        b0 = d.fusion.bearings
        p0 = d.fusion.seq  # every pose published, heartbeats included
        if shares is not None:
            shares.start()
        prof = None
        if profile:
            import cProfile

            prof = cProfile.Profile(time.thread_time)
            prof.enable()
        cpu0, wall0 = time.process_time(), loop.time()
        await asyncio.sleep(seconds)
        cpu1, wall1 = time.process_time(), loop.time()
        split = shares.stop() if shares is not None else {}
        if prof is not None:
            prof.disable()
            prof.dump_stats(profile)
        b1, p1 = d.fusion.bearings, d.fusion.seq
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
            "watchers": watchers, "lag": lag, "wall": wall, "online": online,
            "shares": {k: v / wall for k, v in split.items()}}


def run_case(case: str, seconds: float, clients: int, time_scale: float,
             shares: bool = False, profile: str = "", coalesce_s: float = 0.0,
             unix: bool = False, publish: str = "cycle", batch_reads: bool = True) -> dict:
    """One case on the wall clock, or (one bus, ``time_scale`` > 0) on the emulated clock."""
    split = CpuShares() if shares else None
    tmp = tempfile.mkdtemp(prefix="optiloc-cpu-")
    emulated = time_scale > 0
    cfg = config_from_dict(config_for(case, tmp, _free_port(), time_scale if emulated else 0.0,
                                      coalesce_s, publish, batch_reads))
    if not emulated:
        return asyncio.run(run(case, seconds, clients, cfg, shares=split,
                               profile=profile, unix=unix))
    from host.daemon import emuloop
    from host.daemon.link import open_backend

    backend = open_backend(cfg.bus.url, cfg.bus.baud, cfg.bus.rs485)
    backend.start_now()  # type: ignore[attr-defined]  (bus 1, if any, follows its clock)
    loop = emuloop.EmulatedClockLoop(emuloop.EmulatedClock(backend.clock_path))  # type: ignore
    with asyncio.Runner(loop_factory=lambda: loop) as runner:
        r = runner.run(run(case, seconds, clients, cfg, backend, time_scale, split, profile,
                                unix))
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
    ap.add_argument("--shares", action="store_true",
                    help="also print where the daemon's CPU went (wrapped functions' "
                         "exclusive thread CPU time per category)")
    ap.add_argument("--profile", default="",
                    help="cProfile the window (thread CPU time) into PATH.CASE.pstats (the "
                         "profiler's own cost inflates the CPU figure: read the split)")
    ap.add_argument("--coalesce", type=float, default=0.0,
                    help="server.coalesce_s (default 0: the daemon's default, every turn)")
    ap.add_argument("--publish", choices=("cycle", "bearing"), default="cycle",
                    help="estimator.publish (default cycle, the daemon's: a pose per POLL)")
    ap.add_argument("--per-reply", action="store_true",
                    help="bus.batch_reads = false: the port read as each POLL reply arrives "
                         "(default: once a POLL's slots are over, the daemon's default)")
    ap.add_argument("--unix", action="store_true",
                    help="the clients connect to the unix socket (default: TCP on 127.0.0.1)")
    args = ap.parse_args(argv)
    targets = {"3": 15.0, "32x2": 40.0}
    for case in args.cases.split(","):
        r = run_case(case, args.seconds, args.clients, args.time_scale, args.shares,
                     f"{args.profile}.{case}.pstats" if args.profile else "", args.coalesce,
                     args.unix, args.publish, not args.per_reply)
        cpu = 100 * r["cpu"]
        per_k = cpu / (r["bearings"] / 1000) if r["bearings"] else float("nan")
        load = " ".join(f"{v:.2f}" for v in os.getloadavg())
        print(f"{case}: {r['beacons']} beacons ({r['tracking']} tracking) on "
              f"{'two buses' if case != '3' else 'one bus'} at {BAUD} baud, {r['watchers']} "
              f"watching clients ({'unix socket' if args.unix else 'TCP'}), "
              f"{r['wall']:.0f} s on the {r.get('clock', 'wall clock')}: "
              f"daemon CPU {cpu:.1f}% of a core "
              f"(target <= {targets.get(case, float('nan')):g}%); {r['bearings']:.0f} "
              f"bearings/s, {r['poses']:.0f} poses/s; {per_k:.1f}% per 1000 bearings/s; "
              f"{r['online']} online at the end; loopback max lag {r['lag']} ms; "
              f"server.coalesce_s {args.coalesce:g}; estimator.publish {args.publish}; "
              f"bus.batch_reads {str(not args.per_reply).lower()}; "
              f"load average {load}")
        if r["shares"]:
            print_shares(r)
    return 0


def print_shares(r: dict) -> None:
    """The CPU split of one case: % of a core and % of the daemon's CPU per category."""
    total = 100 * r["cpu"]
    split = {k: 100 * v for k, v in r["shares"].items()}
    split["asyncio + coroutines (the rest)"] = total - sum(split.values())
    print(f"  where it went (% of a core / % of the daemon's {total:.1f}%):")
    for k, v in sorted(split.items(), key=lambda kv: -kv[1]):
        print(f"    {k:40s} {v:5.1f}%  {100 * v / total if total else 0:5.1f}%")
    est = split.get("estimator", 0.0)
    print(f"  daemon CPU without the estimator: {total - est:.1f}% of a core")


if __name__ == "__main__":
    sys.exit(main())

"""The fleet example: two sites' daemons on one DDS domain, a third process watching both.

    python -m host.ros2.fleet [--poses 400] [--seconds 120] [--domain 42]

Starts two ``host-daemon --ros2`` processes on emulated sites (``sim://``), one under the ROS
namespace ``site_a`` (robot on a circle), one under ``site_b`` (robot standing at 1, -1), both
on DDS domain ``--domain`` (ROS_DOMAIN_ID), and a third process (``host.ros2.echo``, configured
as a stock Humble node) subscribed to ``/site_a/optiloc/pose``, ``/site_b/optiloc/pose`` and
the un-namespaced ``/optiloc/pose`` (where nothing may arrive). Each site's loopback runs on
its own emulated clock (``time_scale=1``: never ahead of the wall clock, slower when the
machine is busy) and its daemon on that clock, so the bearings and poses are the same however
loaded the host is; only how long it takes varies. It runs until every site has ``--poses``
poses (or for ``--seconds`` of wall time when ``--poses`` is 0; ``--seconds`` is then also
the limit), prints one line a second per site and, at the end, a JSON summary on stdout:

    {"site_a": {"poses": N, "x": [min, max], "y": [min, max], "max_step": m,
                "max_speed": m/s, "in_order": true}, "site_b": {...}, "stray": 0}

(metres; ``max_step`` is the longest jump between consecutive poses on the topic,
``max_speed`` the fastest such jump over its stamps' difference (at least ``MIN_DT_S``),
``in_order`` whether the stamps never go back, ``stray`` the samples on ``/optiloc/pose``).
Exit status 0 when every site got its poses (at least one when ``--poses`` is 0) and no daemon
logged an error.

The same thing by hand, on three terminals (or three hosts with ``ros2.localhost_only =
false``):

    ROS_DOMAIN_ID=42 host-daemon --bus 'sim://?seed=1' --ros2 --ros2-namespace site_a
    ROS_DOMAIN_ID=42 host-daemon --bus 'sim://?seed=2&path=static:1,-1' --ros2 \\
        --ros2-namespace site_b --listen 127.0.0.1:4748 --unix ''
    ROS_DOMAIN_ID=42 ros2 topic echo /site_b/optiloc/pose     # or python -m host.ros2.echo
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any

SITES = {
    "site_a": "sim://?nodes=3&seed=1&path=circle:0,-2,1.5&time_scale=1",
    "site_b": "sim://?nodes=3&seed=2&path=static:1,-1&time_scale=1",
}
#: the topic no site publishes on (each daemon has a namespace)
STRAY = "/optiloc/pose"
MIN_DT_S = 0.05  # s: the shortest time a speed is taken over (poses come at ~80 Hz, some
#                  two with one stamp: two bearings of one instant)


def _daemon(site: str, url: str, domain: int, log: Any) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    return subprocess.Popen(
        [sys.executable, "-m", "host.daemon.cli", "--bus", url, "--ros2",
         "--ros2-namespace", site, "--listen", "127.0.0.1:0", "--unix", "",
         "--log-level", "warning"], env=env, stdout=log, stderr=log)


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _site(lines: list[dict[str, Any]]) -> dict[str, Any]:
    xs = [m["x"] for m in lines]
    ys = [m["y"] for m in lines]
    ts = [m["sec"] + m["nanosec"] * 1e-9 for m in lines]
    pairs = list(zip(xs, ys, ts, xs[1:], ys[1:], ts[1:], strict=False))
    steps = [math.hypot(x1 - x0, y1 - y0) for x0, y0, _, x1, y1, _ in pairs]
    speeds = [d / max(t1 - t0, MIN_DT_S) for d, (_, _, t0, _, _, t1) in zip(steps, pairs,
                                                                          strict=True)]
    return {"poses": len(xs),
            "x": [min(xs), max(xs)] if xs else None,
            "y": [min(ys), max(ys)] if ys else None,
            "max_step": max(steps, default=0.0),
            "max_speed": max(speeds, default=0.0),
            "in_order": all(a <= b for a, b in zip(ts, ts[1:], strict=False))}


def summarise(lines: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {site: _site([m for m in lines if m.get("topic") ==
                                        f"/{site}/optiloc/pose"]) for site in SITES}
    out["stray"] = sum(1 for m in lines if m.get("topic") == STRAY)
    return out


def _read(f: Any) -> list[dict[str, Any]]:
    f.seek(0)
    text = f.read()
    # the watcher may be half-way through a line
    return [json.loads(x) for x in text[:text.rfind("\n") + 1].splitlines() if x.strip()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host.ros2.fleet",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--poses", type=int, default=400,
                    help="stop once every site has N poses (default 400; 0: run --seconds)")
    ap.add_argument("--seconds", type=float, default=120.0,
                    help="wall-time limit (default 120), or how long to run with --poses 0")
    ap.add_argument("--domain", type=int, default=42, help="DDS domain (default 42)")
    args = ap.parse_args(argv)
    if not 0 <= args.domain <= 232 or args.seconds <= 0 or args.poses < 0:
        print("fleet: --domain must be 0..232, --seconds > 0 and --poses >= 0", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="optiloc-fleet-") as tmp:
        echo_out = open(os.path.join(tmp, "echo.jsonl"), "a+")  # noqa: SIM115 - closed below
        # (append: the watcher shares this open file and its offset; our seek and read would
        # move where its next line lands, over one already written)
        logs = open(os.path.join(tmp, "daemons.log"), "w+")  # noqa: SIM115 - closed below
        watcher = subprocess.Popen(
            [sys.executable, "-m", "host.ros2.echo",
             *(f"/{s}/optiloc/pose" for s in SITES), STRAY, "--domain", str(args.domain)],
            stdout=echo_out, stderr=subprocess.DEVNULL)
        daemons = [_daemon(s, url, args.domain, logs) for s, url in SITES.items()]
        procs = [*daemons, watcher]
        shown = 0
        try:
            t_end = time.monotonic() + args.seconds
            while time.monotonic() < t_end:
                time.sleep(1.0)
                if any(p.poll() is not None for p in procs):
                    break
                lines = _read(echo_out)
                for site, s in summarise(lines[shown:]).items():
                    if site in SITES and s["poses"]:
                        print(f"{site}: {s['poses']:4d} poses/s, x {s['x'][1]:+.3f} m, "
                              f"y {s['y'][1]:+.3f} m", file=sys.stderr)
                shown = len(lines)
                totals = summarise(lines)
                if args.poses and all(totals[s]["poses"] >= args.poses for s in SITES):
                    break
        finally:
            _stop(daemons)
            time.sleep(0.5)
            _stop([watcher])
        lines = _read(echo_out)
        echo_out.close()
        logs.seek(0)
        errors = [x for x in logs.read().splitlines() if "ERROR" in x or "Traceback" in x]
        logs.close()
    summary = summarise(lines)
    print(json.dumps(summary))
    for e in errors[:5]:
        print(f"fleet: daemon: {e}", file=sys.stderr)
    want = max(args.poses, 1)
    return 0 if all(summary[s]["poses"] >= want for s in SITES) and not errors else 1


if __name__ == "__main__":
    sys.exit(main())

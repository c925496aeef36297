"""The fleet example: two sites' daemons on one DDS domain, a third process watching both.

    python -m host.ros2.fleet [--seconds 20] [--domain 42]

Starts two ``host-daemon --ros2`` processes on emulated sites (``sim://``), one under the ROS
namespace ``site_a`` (robot on a circle), one under ``site_b`` (robot standing at 1, -1), both
on DDS domain ``--domain`` (ROS_DOMAIN_ID), and a third process (``host.ros2.echo``, configured
as a stock Humble node) subscribed to ``/site_a/optiloc/pose`` and ``/site_b/optiloc/pose``.
It prints one line a second per site and, at the end, a JSON summary on stdout:

    {"site_a": {"poses": N, "x": [min, max], "y": [min, max]}, "site_b": {...}}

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
import os
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any

SITES = {
    "site_a": "sim://?nodes=3&seed=1&path=circle:0,-2,1.5",
    "site_b": "sim://?nodes=3&seed=2&path=static:1,-1",
}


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


def summarise(lines: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for site in SITES:
        xs = [m["x"] for m in lines if m.get("topic") == f"/{site}/optiloc/pose"]
        ys = [m["y"] for m in lines if m.get("topic") == f"/{site}/optiloc/pose"]
        out[site] = {"poses": len(xs),
                     "x": [min(xs), max(xs)] if xs else None,
                     "y": [min(ys), max(ys)] if ys else None}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host.ros2.fleet",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="how long to run (default 20)")
    ap.add_argument("--domain", type=int, default=42, help="DDS domain (default 42)")
    args = ap.parse_args(argv)
    if not 0 <= args.domain <= 232 or args.seconds <= 0:
        print("fleet: --domain must be 0..232 and --seconds > 0", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="optiloc-fleet-") as tmp:
        echo_out = open(os.path.join(tmp, "echo.jsonl"), "w+")  # noqa: SIM115 - closed below
        logs = open(os.path.join(tmp, "daemons.log"), "w+")  # noqa: SIM115 - closed below
        watcher = subprocess.Popen(
            [sys.executable, "-m", "host.ros2.echo",
             *(f"/{s}/optiloc/pose" for s in SITES), "--domain", str(args.domain)],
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
                echo_out.seek(0)
                lines = [json.loads(x) for x in echo_out.read().splitlines() if x.strip()]
                for site, s in summarise(lines[shown:]).items():
                    if s["poses"]:
                        print(f"{site}: {s['poses']:4d} poses/s, x {s['x'][1]:+.3f} m, "
                              f"y {s['y'][1]:+.3f} m", file=sys.stderr)
                shown = len(lines)
        finally:
            _stop(daemons)
            time.sleep(0.5)
            _stop([watcher])
        echo_out.seek(0)
        lines = [json.loads(x) for x in echo_out.read().splitlines() if x.strip()]
        echo_out.close()
        logs.seek(0)
        errors = [x for x in logs.read().splitlines() if "ERROR" in x or "Traceback" in x]
        logs.close()
    summary = summarise(lines)
    print(json.dumps(summary))
    for e in errors[:5]:
        print(f"fleet: daemon: {e}", file=sys.stderr)
    return 0 if all(s["poses"] for s in summary.values()) and not errors else 1


if __name__ == "__main__":
    sys.exit(main())

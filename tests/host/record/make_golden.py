"""Regenerate the golden recordings: ``.venv/bin/python -m tests.host.record.make_golden``.

Each scenario runs the real daemon (bus master, fusion, recorder sink) for a few seconds against
emulated nodes, writes ``golden/NAME.mcap`` (< 200 kB) and then replays it through the daemon's
input path to write ``golden/NAME.poses.jsonl``: the poses that file must produce. Run it again
only when a change to the estimator or the bus master is meant to change the poses, and say so in
the commit. Nodes: the software loopback (``--source loopback``, the default: the real firmware on
emulated boards) or the small fake nodes of tests/host/daemon (``--source fake``).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import random
import sys
import tempfile
from pathlib import Path
from typing import Any

from host.daemon.app import Daemon, DaemonSettings
from host.daemon.config import load_config
from host.record.reader import read_recording
from host.record.replay import replay_poses
from host.record.session import session_from_config
from host.record.writer import Recorder

GOLDEN = Path(__file__).with_name("golden")
BEACONS = [(1, (-3.0, -3.0)), (2, (0.0, 0.0)), (3, (3.0, -3.0))]
SCENARIOS = ("clean", "faults", "dropout", "odometry")
SECONDS = {"clean": 3.0, "faults": 3.0, "dropout": 4.5, "odometry": 4.0}
#: The odometry scenario's robot: the loopback's circle (radius 1.5 at 0.5 grid units/s), its
#: wheel odometry and gyro sent over the pose socket at 50 Hz each, 20-60 ms after measuring.
ODOM_HZ = 50.0
RATE_HZ = 15.0


def pose_record(p: Any) -> dict[str, Any]:
    """Everything a replayed pose must reproduce, at full precision."""
    d = {"time": p.time, "x": p.x, "y": p.y, "vx": p.vx, "vy": p.vy,
         "cov": [c for row in p.cov for c in row],
         "pair": list(p.pair) if p.pair is not None else None, "S": p.S,
         "status": p.status, "beacons": list(p.beacons)}
    if getattr(p, "heading", None) is not None:
        d["heading"] = p.heading
        d["heading_sigma"] = p.heading_sigma
    return d


def write_poses(path: Path, poses: list[Any]) -> None:
    with path.open("w") as fh:
        for p in poses:
            fh.write(json.dumps(pose_record(p), separators=(",", ":")) + "\n")


async def _run_daemon(overrides: dict[str, Any], out: Path, seconds: float, during,
                      robot=None) -> None:
    cfg = load_config(None, overrides)
    holder: dict[str, Any] = {}

    def session() -> dict[str, Any]:
        backend = holder["daemon"].backend
        return session_from_config(cfg, byte_time_s=backend.byte_time_s, source="golden")

    rec = Recorder(out, session, overwrite=True)
    d = Daemon(DaemonSettings(config=cfg, sinks=[rec], serve=robot is not None))
    holder["daemon"] = d
    await d.start()
    task = asyncio.create_task(d.serve_forever())
    sender = asyncio.create_task(robot(d)) if robot is not None else None
    await during(seconds)
    if sender is not None:
        sender.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await sender
    d.shutdown()
    await asyncio.wait_for(task, 10)


async def send_odometry(d: Daemon, seed: int = 7) -> None:
    """The robot: wheel odometry and gyro of the circle, over the pose socket like a robot."""
    from host.client import PoseClient

    rng = random.Random(seed)
    v, w = 0.5, 0.5 / 1.5
    bias = math.radians(0.5)
    async with PoseClient(unix=d.cfg.server.unix) as c:
        while True:
            t = d.clock.now() - rng.uniform(0.02, 0.06)  # measured a little before it is sent
            await c.send_odom(t, v * (1 + 0.02 * rng.gauss(0, 1)), w + 0.01 * rng.gauss(0, 1))
            await c.send_imu(t + 0.005, w + bias + 0.005 * rng.gauss(0, 1))
            await asyncio.sleep(1.0 / ODOM_HZ)


async def record_fake(name: str, out: Path, tmp: str) -> None:
    from tests.host.daemon.fakenode import FakeBus, FakeNode

    nodes = [FakeNode(a, p, seed=7, sigma=0.01, heading=0.0) for a, p in BEACONS]
    bus = FakeBus(nodes, os.path.join(tmp, "bus"), corrupt=0.004 if name == "faults" else 0.0,
                  seed=7)
    bus.start()

    async def during(seconds: float) -> None:
        if name == "dropout":
            await asyncio.sleep(1.2)
            nodes[1].silent = True
            await asyncio.sleep(1.5)
            nodes[1].silent = False
            await asyncio.sleep(seconds - 2.7)
        else:
            await asyncio.sleep(seconds)

    ov = {"bus.url": bus.port, "bus.rate_hz": RATE_HZ, "bus.timeout_ms": 20.0,
          "bus.reprobe_min_s": 0.1, "bus.reprobe_max_s": 0.3, "server.listen": "",
          "server.unix": os.path.join(tmp, "d.sock"), "estimator.max_age_s": 0.4,
          "estimator.stale_after_s": 0.8}
    try:
        await _run_daemon(ov, out, SECONDS[name], during)
    finally:
        bus.close()


async def record_loopback(name: str, out: Path, tmp: str) -> None:
    url = "sim://?seed=7&path=circle:0,-2,1.5&speed=0.5&headings=0,0,0"
    if name == "faults":
        url += "&faults=corrupt=0.004"
    if name == "dropout":
        url += "&faults=silent=2@3.5s+1.5s"  # after bring-up (homing and the first scan)

    async def during(seconds: float) -> None:
        await asyncio.sleep(seconds)

    ov = {"bus.url": url, "bus.rate_hz": RATE_HZ, "server.listen": "",
          "bus.reprobe_min_s": 0.1, "bus.reprobe_max_s": 0.3,
          "server.unix": os.path.join(tmp, "d.sock"), "estimator.max_age_s": 0.4,
          "estimator.stale_after_s": 0.8}
    robot = None
    if name == "odometry":
        ov.update({"inputs.enabled": True, "estimator.method": "bearing-filter"})
        robot = send_odometry
    await _run_daemon(ov, out, SECONDS[name] + 2.0, during, robot)  # + homing, first scan


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", choices=("fake", "loopback"), default="loopback")
    ap.add_argument("--replay-only", action="store_true",
                    help="keep the recordings, write only the poses their replay gives (a "
                         "change to how the daemon's input path reads the same bus bytes)")
    ap.add_argument("names", nargs="*", default=list(SCENARIOS))
    args = ap.parse_args(argv)
    GOLDEN.mkdir(exist_ok=True)
    for name in args.names:
        out = GOLDEN / f"{name}.mcap"
        if not args.replay_only:
            with tempfile.TemporaryDirectory() as tmp:
                rec_fn = record_loopback if args.source == "loopback" else record_fake
                asyncio.run(rec_fn(name, out, tmp))
        rec = read_recording(out)
        poses, stats = asyncio.run(replay_poses(rec))
        write_poses(GOLDEN / f"{name}.poses.jsonl", poses)
        size = out.stat().st_size
        print(f"{name}: {size / 1024:.1f} kB, {rec.counts}, {len(poses)} replayed poses, "
              f"{stats.bearings} bearings")
        if size >= 200 * 1024:
            print(f"{name}: too big for a golden file ({size} bytes)", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

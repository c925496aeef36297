"""Test and bench support: a hostless session on emulated silicon. Four emulated Picos in one
pico.mjs on one RS-485 bus: three beacon nodes (addresses 1-3, the firmware flashed by
``firmware.flash``) and a hostless master (board 4, flashed by ``firmware.flash --hostless
1,2,3``) that polls them and prints NDJSON POSE lines on its USB serial port. Nothing on the
host side of the bus: the engine's host only listens.

    run = hostless_session(seconds=8.0)      # emulated s from power-on
    run.poses, run.errors, run.stats, run.master_out

Each pose's ``time`` is the master's uptime; the master booted at world time 0 (its ``t0``),
so the truth is World.pose(t0 + time).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

MASTER = 4
NODES = (1, 2, 3)
BAUD = 230400


@dataclass
class HostlessRun:
    poses: list[dict] = field(default_factory=list)
    errors: list[float] = field(default_factory=list)
    master_out: str = ""
    stats: dict = field(default_factory=dict)
    wall_s: float = 0.0
    emulated_s: float = 0.0
    r: list[list[float]] = field(default_factory=list)
    sigma_deg: float = 0.0
    beacons: list[tuple[float, float]] = field(default_factory=list)
    first_pose_s: float | None = None
    bus: list[tuple[float, int]] = field(default_factory=list)  # (µs the stop bit ended, byte)
    byte_us: float = 0.0
    t0_s: float = 0.0  # the master's boot, world s
    broken: list[str] = field(default_factory=list)  # USB lines that are not JSON


def master_args(beacons: list[tuple[float, float]], r: list[list[float]],
                rate_hz: int = 50) -> tuple[str, ...]:
    """firmware.flash options of the hostless master for these beacons and R_c (gu²)."""
    # NAME=VALUE: a value that starts with "-" would be taken for an option
    return ("--hostless", ",".join(str(a) for a in NODES),
            "--beacons=" + ";".join(f"{x!r},{y!r}" for x, y in beacons),
            f"--r={r[0][0]!r},{r[0][1]!r},{r[1][1]!r}",
            "--rate", str(rate_hz), "--baud", str(BAUD))


def hostless_session(seconds: float = 8.0, seed: int = 3, sigma_deg: float = 0.02,
                     rate_hz: int = 50, step_us: int = 20_000,
                     rotor0: list[int] | None = None) -> HostlessRun:
    """Power on 3 beacons + the master, run ``seconds`` emulated s, collect the poses.
    rotor0: the beacons' rotors at power-on (steps; default: the seed's, as a ``sim://``
    daemon run of the same seed has them; near 1560 homing is quick)."""
    from host.loopback.config import LoopbackConfig
    from host.loopback.rp2040.engine import Rp2040Engine
    from host.loopback.rp2040.flashing import build_firmware, flash_image
    from tests.firmware.hostless_harness import fixed_r, parse_poses

    build = build_firmware()
    # the world's 4th beacon is board 4's place on the bus: the master, which has no optics
    cfg = LoopbackConfig(nodes=4, addresses=[*NODES, MASTER], virtual_time=True, seed=seed,
                         baud=BAUD)
    from host.loopback.world import World

    beacons = [tuple(map(float, b)) for b in World(cfg).beacons[:3]]
    r = fixed_r(beacons, sigma_deg)
    images = {a: str(flash_image(a, baud=BAUD, build=build, timeout_s=900)) for a in NODES}
    images[MASTER] = str(flash_image(MASTER, build=build, args=master_args(beacons, r, rate_hz),
                                     timeout_s=900))
    eng = Rp2040Engine(cfg, images=images, record=True,
                       rotor0=None if rotor0 is None else [*rotor0, 0])
    run = HostlessRun(r=r, sigma_deg=sigma_deg, beacons=beacons)
    out = bytearray()
    w0 = time.monotonic()
    try:
        end = int(seconds * 1e6)
        while eng.t < end:
            eng.advance_to(min(end, eng.t + step_us))
            out += eng.cdc_take(MASTER)
            eng.take_host_bytes()
            # every byte on the bus as a listener hears it (the daemon replays them below)
            run.bus.extend((e[0], e[3]) for e in eng.events if e[2] == "r")
            eng.events.clear()
        t0 = eng.state(MASTER)["t0"] / 1e6
        run.t0_s = t0
        run.byte_us = eng.byte_us
        run.stats = dict(eng.stats)
        run.stats["master_boots"] = eng.boots[MASTER]
    finally:
        eng.close()
    run.wall_s = time.monotonic() - w0
    run.emulated_s = seconds
    run.master_out = out.decode(errors="replace").replace("\r\n", "\n")
    run.poses = parse_poses(run.master_out, run.broken)
    world = World(cfg)
    for p in run.poses:
        x, y, _, _ = world.pose(t0 + p["time"])
        run.errors.append(math.hypot(p["x"] - x, p["y"] - y))
    if run.poses:
        run.first_pose_s = run.poses[0]["time"]
    return run


def daemon_on_the_same_run(run: HostlessRun, method: str, after_s: float = 0.5,
                           seed: int = 3) -> dict[str, Any]:
    """The host daemon's bus core and fusion (``host-daemon --replay``'s code) on the bytes
    the master exchanged with the beacons in this run, with the master's R_c and q: its mean
    error over the window summary() measures (the same bearings, the same world)."""
    from host.loopback.config import LoopbackConfig
    from host.loopback.world import World
    from tests.firmware.hostless_harness import daemon_replay, frames_on_the_bus

    frames = frames_on_the_bus(run.bus, run.byte_us)
    poses = daemon_replay(frames, run.beacons, run.r, method, run.byte_us / 1e6)
    if not run.poses or not poses:
        return {"n": 0, "poses": len(poses)}
    world = World(LoopbackConfig(nodes=4, seed=seed))
    start = run.t0_s + run.poses[0]["time"] + after_s
    errs = []
    for p in poses:
        if p.time >= start:
            x, y, _, _ = world.pose(p.time)
            errs.append(math.hypot(p.x - x, p.y - y))
    return {"n": len(errs), "poses": len(poses), "frames": len(frames),
            "mean_error": sum(errs) / len(errs) if errs else float("nan")}


def summary(run: HostlessRun, after_s: float = 0.5) -> dict[str, Any]:
    """Poses per second and mean error from ``after_s`` after the first pose to the end."""
    if not run.poses:
        return {"poses": 0}
    t_first = run.poses[0]["time"]
    sel = [(p, e) for p, e in zip(run.poses, run.errors, strict=True)
           if p["time"] >= t_first + after_s]
    if len(sel) < 2:
        return {"poses": len(run.poses), "window": 0}
    span = sel[-1][0]["time"] - sel[0][0]["time"]
    errs = [e for _, e in sel]
    return {"poses": len(run.poses), "window_s": span, "n": len(sel),
            "rate": (len(sel) - 1) / span if span > 0 else 0.0,
            "mean_error": sum(errs) / len(errs), "t_first": t_first,
            "ok": sum(1 for p, _ in sel if p["status"] == "ok")}

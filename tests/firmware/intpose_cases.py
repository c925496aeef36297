"""Seeded integer scenarios for IntPose, shared by the CPython tests, the MicroPython
bit-exactness check and the benchmark: layouts, R, and epochs of (dt_us, bearings, mask).

Every value is a plain int, so a scenario can be written as a Python literal and replayed on
MicroPython. `run(case)` replays one on CPython and returns per-epoch digests (the same
function runs on MicroPython: tests/mp/intpose_mp.py has a copy of `digest_of`).
"""

from __future__ import annotations

import math
import random

from firmware.intpose import IntPose

PAPER = ((-3.0, -3.0), (0.0, 0.0), (3.0, -3.0))
MASK30 = (1 << 30) - 1


def q(v: float, bits: int) -> int:
    return int(round(v * (1 << bits)))


def bau(theta: float) -> int:
    return int(round(theta / (2 * math.pi) * (1 << 24))) & ((1 << 24) - 1)


def rc_of(sig_pos: float, rho: float, ratio: float = 1.0) -> tuple[int, int, int]:
    """A Q22 R with position std sig_pos (x), sig_pos * ratio (y) and correlation rho."""
    sx, sy = sig_pos, sig_pos * ratio
    return q(sx * sx, 22), q(rho * sx * sy, 22), q(sy * sy, 22)


def make_case(kind: str, seed: int, epochs: int = 300) -> dict:
    """One scenario: 'circle' (paper layout, 1°), 'tight' (0.05°, tiny R, 200 Hz: clamped
    gains), 'wide' (4 beacons up to 50 apart, 3°, dropouts, jitter, a long gap and a jump),
    'garbage' (uniform random bearings)."""
    rng = random.Random(seed)
    if kind == "circle":
        beacons = PAPER
        sig = math.radians(1.0)
        r = rc_of(0.05, 0.3)
    elif kind == "tight":  # a tiny R: the first updates' velocity gains pass K_LIM (clamped)
        beacons = PAPER
        sig = math.radians(0.05)
        r = rc_of(0.003, 0.2)
    else:
        cx, cy = rng.uniform(-60, 60), rng.uniform(-60, 60)
        beacons = tuple((cx + rng.uniform(-17, 17), cy + rng.uniform(-17, 17)) for _ in range(4))
        sig = math.radians(3.0)
        r = rc_of(rng.uniform(0.05, 2.0), rng.uniform(-0.9, 0.9), rng.uniform(0.3, 3.0))
    out = []
    t = 0.0
    cxm = sum(b[0] for b in beacons) / len(beacons)
    cym = sum(b[1] for b in beacons) / len(beacons)
    for k in range(epochs):
        if kind == "circle":
            dt = 0.1
        elif kind == "tight":
            dt = 0.005
        else:
            dt = rng.choice([0.02, 0.05, 0.1, 0.1, 0.2, rng.uniform(0.0, 0.3)])
            if k == epochs // 3:
                dt = 1.5  # a gap: the track is dropped and restarts
        t += dt
        if kind == "wide" and k > 2 * epochs // 3:
            cxm2 = cxm + 20.0  # a jump: innovation beyond Y_MAX, restart from the fix
        else:
            cxm2 = cxm
        p = (cxm2 + 8 * math.cos(0.3 * t), cym + 6 * math.sin(0.5 * t))
        th = []
        for bx, by in beacons:
            if kind == "garbage":
                th.append(rng.randrange(1 << 24))
            else:
                th.append(bau(math.atan2(p[1] - by, p[0] - bx) + rng.gauss(0.0, sig)))
        mask = (1 << len(beacons)) - 1
        if kind not in ("circle", "tight") and rng.random() < 0.2:
            mask &= ~(1 << rng.randrange(len(beacons)))
        # the update's H = [I, −G] (an aligned epoch: each bearing turned by its age; the
        # bearings here are of the epoch's time, so G only changes the filter, not the fix)
        age = [rng.choice([0, 0, 5000, 20000, 40000]) for _ in beacons]
        out.append((int(round(dt * 1e6)), th, mask, age))
    return {
        "beacons": [(q(x, 16), q(y, 16)) for x, y in beacons],
        "r": r, "q": q(0.02, 22), "v0var": q(1.0, 22),
        "norm": "fro" if kind == "garbage" else "inf",
        "epochs": out,
    }


def digest_of(ip, h: int) -> int:
    """Fold an IntPose's outputs into a 30-bit digest (the same arithmetic on MicroPython)."""
    vals = [1 if ip.valid else 0, ip.pair_i, ip.pair_j, ip.s, ip.restarts, ip.dropped,
            ip.clamped, ip.g_updates] + ip.x + ip.P
    for v in vals:
        h = (((h << 5) & MASK30) ^ (h >> 25) ^ (v & MASK30)) & MASK30
    return h


def run(case: dict) -> list[int]:
    """Replay a scenario on CPython; one digest per epoch (cumulative)."""
    ip = IntPose(case["beacons"], case["r"], case["q"], case["v0var"], case["norm"])
    h = 0
    out = []
    for dt, th, mask, age in case["epochs"]:
        ip.epoch(dt, th, mask, age)
        h = digest_of(ip, h)
        out.append(h)
    return out

"""Integer estimator (firmware/intpose.py): no overflow in 10**6 random bearing sets, and cost.

1. 10**6 bearing sets, each from its own layout of 3 beacons up to 50 grid units apart
   (anywhere within the 128 gu box), to a point within 60 gu of the layout's centre with
   bearing noise σ in [0, 3°] (one set in ten: uniformly random bearings), go through a
   numpy int64 copy of `IntPose.fix` (pair triangulation, ρ, S, min-S choice, the fix) that
   records the largest |value| of every intermediate; the copy is checked bit for bit against
   `IntPose.fix` on the first 20 000 sets. Overflow = any intermediate ≥ 2**30.
2. The whole pipeline (fix + predict + Joseph update) on checked ints (tests/firmware/
   intpose_check.Small) for 10 000 epochs of random tracks in random layouts.
3. CPython cost per epoch (plain ints, paper layout).
Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from firmware import intpose as I
from firmware.intpose import IntPose
from tests.firmware.intpose_cases import make_case, q, rc_of
from tests.firmware.intpose_check import Small, SmallIntOverflow, checked, small

LIM = 1 << 30
SETS = 10**6
CHUNK = 100_000


class Peak:
    def __init__(self) -> None:
        self.v = 0

    def __call__(self, *arrays: np.ndarray) -> None:
        for a in arrays:
            if a.size:
                m = int(np.abs(a).max())
                if m > self.v:
                    self.v = m


def _isin(a: np.ndarray, tab: np.ndarray, pk: Peak) -> np.ndarray:
    a = a & I.BAU_MASK
    qd = a >> 22
    r = a & (I.QUARTER - 1)
    r = np.where(qd & 1, I.QUARTER - r, r)
    i = r >> 12
    f = r & 4095
    v = tab[i]
    d = (tab[np.minimum(i + 1, 1024)] - v) * f + 2048
    pk(a + I.QUARTER, d)
    v = v + (d >> 12)
    return np.where(qd & 2, -v, v)


def _mul(a: np.ndarray, b: np.ndarray, s: int, pk: Peak) -> np.ndarray:
    hi = (a >> 15) * b
    hs = hi << (15 - s)
    lo = (a & 32767) * b + (1 << (s - 1))
    out = hs + (lo >> s)
    pk(a, hi, hs, lo, out)
    return out


def _ldiv(n: np.ndarray, d: np.ndarray, sh: int, pk: Peak) -> np.ndarray:
    q0 = n // d
    qd = q0 * d
    rem = (n - qd) << sh
    out = (q0 << sh) + rem // d
    pk(q0, qd, n - qd, rem, q0 << sh, out)
    return out


def _isqrt(n: np.ndarray, pk: Peak) -> np.ndarray:
    x = np.full_like(n, 32768)
    done = n < 2
    out = np.where(done, n, 0)
    for _ in range(40):
        if done.all():
            break
        y = (x + n // x) >> 1
        pk(x + n // x)
        stop = ~done & (y >= x)
        out = np.where(stop, x, out)
        done |= stop
        x = np.where(done, x, y)
    assert done.all()
    return out


def _ihypot(a: np.ndarray, b: np.ndarray, pk: Peak) -> np.ndarray:
    e = np.zeros_like(a)
    for _ in range(17):
        big = (a >= 16384) | (b >= 16384)
        if not big.any():
            break
        a = np.where(big, a >> 1, a)
        b = np.where(big, b >> 1, b)
        e = e + big
    sq = a * a + b * b
    pk(a * a, sq)
    r = _isqrt(sq, pk)
    out = r << e
    pk(out)
    return out


def fix_np(bx: np.ndarray, by: np.ndarray, th: np.ndarray, pk: Peak):
    """IntPose.fix (norm inf, every bearing fresh) over a batch: (ok, pi, pj, s, fx, fy)."""
    tab = np.array(I.sin_table(), dtype=np.int64)
    sn = _isin(th, tab, pk)
    c = _isin(th + I.QUARTER, tab, pk)
    n = th.shape[1]
    big = np.int64(1 << 40)
    best_s = np.full(th.shape[0], big)
    best_m = np.full(th.shape[0], -1)
    best_t = np.zeros(th.shape[0], dtype=np.int64)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    for m, (i, j) in enumerate(pairs):
        c1, s1, c2, s2 = c[:, i], sn[:, i], c[:, j], sn[:, j]
        p1, p2 = c1 * s2, s1 * c2
        pk(p1, p2, p1 - p2 + 8192)
        s21 = (p1 - p2 + 8192) >> 14
        ok = s21 != 0
        sd = np.where(ok, s21, 1)
        dx, dy = bx[:, j] - bx[:, i], by[:, j] - by[:, i]
        pk(dx, dy)
        n1 = _mul(dx, s2, 14, pk) - _mul(dy, c2, 14, pk)
        n2 = _mul(dx, s1, 14, pk) - _mul(dy, c1, 14, pk)
        lim = np.abs(sd) << I.T_MAX_SHIFT
        pk(n1, n2, lim)
        ok &= (np.abs(n1) <= lim) & (np.abs(n2) <= lim)
        n1, n2 = np.where(ok, n1, 0), np.where(ok, n2, 0)
        t1, t2 = _ldiv(n1, sd, 14, pk), _ldiv(n2, sd, 14, pk)
        ok &= (t1 > I.R_MIN) & (t2 > I.R_MIN)
        lim = np.abs(sd) << I.RHO_MAX_SHIFT
        pk(lim)
        ok &= (t1 <= lim) & (t2 <= lim)
        t1, t2 = np.where(ok, t1, 0), np.where(ok, t2, 0)
        r1, r2 = np.abs(_ldiv(t1, sd, 10, pk)), np.abs(_ldiv(t2, sd, 10, pk))
        ax = np.maximum(_mul(r1, np.abs(c2), 14, pk), _mul(r2, np.abs(c1), 14, pk))
        ay = np.maximum(_mul(r1, np.abs(s2), 14, pk), _mul(r2, np.abs(s1), 14, pk))
        s = _ihypot(ax, ay, pk)
        # as IntPose.fix: a pair whose larger row norm reaches the best S is not taken
        take = ok & ((best_m < 0) | ((ax < best_s) & (ay < best_s) & (s < best_s)))
        best_s = np.where(take, s, best_s)
        best_m = np.where(take, m, best_m)
        best_t = np.where(take, t1, best_t)
    ok = best_m >= 0
    pi = np.array([p[0] for p in pairs])[np.maximum(best_m, 0)]
    pj = np.array([p[1] for p in pairs])[np.maximum(best_m, 0)]
    rows = np.arange(th.shape[0])
    fx = bx[rows, pi] + _mul(best_t, c[rows, pi], 14, pk)
    fy = by[rows, pi] + _mul(best_t, sn[rows, pi], 14, pk)
    return ok, np.where(ok, pi, -1), np.where(ok, pj, -1), np.where(ok, best_s, -1), fx, fy


def bearing_sets(rng: np.random.Generator, k: int):
    centre = rng.uniform(-90.0, 90.0, (k, 1, 2))
    b = centre + rng.uniform(-17.5, 17.5, (k, 3, 2))
    bq = np.rint(b * 65536).astype(np.int64)
    b = bq / 65536
    ang = rng.uniform(0, 2 * math.pi, k)
    rad = 60.0 * np.sqrt(rng.uniform(0, 1, k))
    p = centre[:, 0] + np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=-1)
    d = p[:, None, :] - b
    th = np.arctan2(d[..., 1], d[..., 0])
    th = th + np.radians(rng.uniform(0, 3.0, (k, 1))) * rng.standard_normal((k, 3))
    bau = np.rint(th / (2 * math.pi) * (1 << 24)).astype(np.int64) & I.BAU_MASK
    garbage = rng.uniform(0, 1, k) < 0.1
    bau[garbage] = rng.integers(0, 1 << 24, (int(garbage.sum()), 3))
    return bq, bau


def part_fixes(rng: np.random.Generator) -> int:
    pk = Peak()
    t0 = time.perf_counter()
    fixes = 0
    for start in range(0, SETS, CHUNK):
        bq, bau = bearing_sets(rng, CHUNK)
        ok, pi, pj, s, fx, fy = fix_np(bq[..., 0], bq[..., 1], bau, pk)
        fixes += int(ok.sum())
        if start == 0:  # the copy is the module: bit for bit on the first 20 000 sets
            for k in range(20_000):
                ip = IntPose([tuple(v) for v in bq[k].tolist()], rc_of(0.1, 0.0), 0, 1 << 22)
                got = ip.fix(bau[k].tolist(), 7)
                want = (bool(ok[k]), int(pi[k]), int(pj[k]), int(s[k]))
                assert (got, ip.pair_i, ip.pair_j, ip.s) == want, (k, got, want)
                if got:
                    assert (ip.fx, ip.fy) == (int(fx[k]), int(fy[k])), k
    dt = time.perf_counter() - t0
    print(f"fix: {SETS} random bearing sets (3 beacons <= 50 gu apart, |c| <= 110 gu, robot "
          f"<= 60 gu from the centre, σ 0-3°, 10% random bearings): {fixes} fixes, largest "
          f"|intermediate| {pk.v} = 2**{math.log2(max(pk.v, 1)):.2f} "
          f"({'no overflow' if pk.v < LIM else 'OVERFLOW'}) in {dt:.1f} s", flush=True)
    return 0 if pk.v < LIM else 1


def part_pipeline(rng: np.random.Generator, epochs: int = 10_000) -> int:
    Small.peak = 0
    t0 = time.perf_counter()
    done = 0
    try:
        while done < epochs:
            bq, _ = bearing_sets(rng, 1)
            beacons = [tuple(v) for v in bq[0].tolist()]
            r = rc_of(float(rng.uniform(0.01, 1.8)), float(rng.uniform(-0.9, 0.9)),
                      float(rng.uniform(0.3, 3.0)))
            ip = checked(IntPose(beacons, r, q(float(rng.uniform(0, 1)), 22), q(1.0, 22)))
            b = bq[0] / 65536
            c = b.mean(axis=0)
            for k in range(100):
                t = 0.1 * k
                p = c + 20 * np.array([math.cos(0.2 * t), math.sin(0.3 * t)])
                d = p - b
                th = np.arctan2(d[:, 1], d[:, 0]) + math.radians(2) * rng.standard_normal(3)
                bau = [small(int(v)) for v in
                       (np.rint(th / (2 * math.pi) * (1 << 24)).astype(np.int64) & I.BAU_MASK)]
                dt = int(rng.choice([20000, 100000, 100000, 300000]))
                ip.epoch(small(dt), bau, small(7))
                done += 1
    except SmallIntOverflow as err:
        print(f"pipeline: OVERFLOW after {done} epochs: {err}")
        return 1
    print(f"pipeline (fix + predict + Joseph update) on checked ints: {done} epochs in "
          f"{done // 100} random layouts, largest |intermediate| {Small.peak} = "
          f"2**{math.log2(max(Small.peak, 1)):.2f}, no overflow "
          f"({time.perf_counter() - t0:.1f} s)")
    return 0


def part_cost() -> None:
    case = make_case("circle", 1, epochs=600)
    ip = IntPose(case["beacons"], case["r"], case["q"], case["v0var"])
    runs = []
    for _ in range(3):
        ip.reset()
        t0 = time.perf_counter()
        for dt, th, mask, *_ in case["epochs"]:
            ip.epoch(dt, th, mask)
        runs.append((time.perf_counter() - t0) / len(case["epochs"]))
    print(f"CPython cost per epoch (3 beacons, fix + predict + update): median of 3 runs "
          f"{sorted(runs)[1] * 1e6:.0f} µs")


def main() -> int:
    rng = np.random.default_rng(2026)
    rc = part_fixes(rng)
    rc |= part_pipeline(rng)
    part_cost()
    return rc


if __name__ == "__main__":
    sys.exit(main())

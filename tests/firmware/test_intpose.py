"""firmware/intpose.py against the float reference: trig, exact helpers, pair fixes and S,
the Kalman filter (predict / Joseph update), the guards, and bad input."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from firmware import intpose as I
from firmware.intpose import IntPose
from host.estimator import kalman
from host.estimator.geometry import bearings_to, triangulate_pairs
from tests.firmware.intpose_cases import PAPER, bau, make_case, q, rc_of, run

R_Q = rc_of(0.05, 0.3)


def _pose(beacons=PAPER, r=R_Q, qq=0.02, v0=1.0, norm="inf") -> IntPose:
    return IntPose([(q(x, 16), q(y, 16)) for x, y in beacons], r, q(qq, 22), q(v0, 22), norm)


def test_sine_table_is_within_half_an_lsb_of_sin():
    t = I.sin_table()
    err = max(abs(t[i] - 16384 * math.sin(math.pi / 2 * i / 1024)) for i in range(1025))
    assert err <= 0.5 + 1e-9 and t[0] == 0 and t[1024] == 16384


def test_isin_icos_within_one_lsb_at_any_angle():
    rng = random.Random(1)
    angles = [0, 1, (1 << 22) - 1, 1 << 22, 1 << 23, 3 << 22, (1 << 24) - 1, 1 << 24, -5]
    angles += [rng.randrange(1 << 24) for _ in range(20000)]
    for a in angles:
        th = a * 2 * math.pi / (1 << 24)
        assert abs(I.isin(a) - 16384 * math.sin(th)) <= 1.0, a
        assert abs(I.icos(a) - 16384 * math.cos(th)) <= 1.0, a


def test_mul_is_the_exact_rounded_product():
    rng = random.Random(2)
    edges = [-(1 << 30), (1 << 30) - 1, 0, -1, 32767, -32768]
    for _ in range(20000):
        a = rng.choice(edges) if rng.random() < 0.1 else rng.randrange(-(1 << 30), 1 << 30)
        b = rng.choice([32767, -32767, 0, 1]) if rng.random() < 0.1 else \
            rng.randrange(-32767, 32768)
        s = rng.randint(1, 15)
        assert I.mul(a, b, s) == (a * b + (1 << (s - 1))) >> s


def test_isqrt_hypot_and_long_division():
    rng = random.Random(3)
    for _ in range(5000):
        n = rng.randrange(1 << 30)
        assert I.isqrt(n) == math.isqrt(n)
        a, b = rng.randrange(1 << 25), rng.randrange(1 << 25)
        assert abs(I.ihypot(a, b) - math.hypot(a, b)) <= math.hypot(a, b) / 4096 + 1  # 2**-12
        d = rng.choice([-1, 1]) * rng.randrange(1, 1 << 14)
        n = rng.randrange(-abs(d) << 14, abs(d) << 14)
        sh = rng.choice([10, 14])
        assert I._ldiv(n, d, sh) == (n << sh) // d


@pytest.mark.parametrize("norm", ["inf", "fro"])
def test_pair_fixes_and_min_s_match_the_float_geometry(norm):
    rng = np.random.default_rng(4)
    b = np.array(PAPER)
    ip = _pose(norm=norm)
    checked = 0
    for _ in range(400):
        p = rng.uniform(-6, 4, 2)
        th = bearings_to(p, b) + rng.normal(0, math.radians(2), 3)
        pf = triangulate_pairs(th[None], b)
        s = pf.s_inf[0] if norm == "inf" else pf.s_fro[0]
        m = int(np.argmin(s))
        ok = ip.fix([bau(v) for v in th], 7)
        if not np.isfinite(s[m]) or s[m] > 4000:
            continue
        s_sorted = np.sort(s)
        if s_sorted[1] < s_sorted[0] * 1.001:
            continue  # a near tie: either pair is right
        assert ok
        assert (ip.pair_i, ip.pair_j) == [(0, 1), (0, 2), (1, 2)][m]
        assert ip.s / 4096 == pytest.approx(s[m], rel=5e-4, abs=2e-3)
        fix = np.array([ip.fx, ip.fy]) / 65536
        err = np.abs(fix - pf.fix[0, m]).max()
        assert err <= 2e-4 * max(1.0, s[m]), (p, err)
        checked += 1
    assert checked > 300


def test_singular_pairs_give_no_fix():
    ip = _pose()
    # parallel rays, robot on the line through beacons 0 and 2 (behind both), on a beacon
    assert not ip.fix([0, 0, 0], 7) and ip.pair_i == -1 and ip.s == -1
    assert not ip.fix([bau(0.0), 0, bau(math.pi)], 5)   # rays point away from each other
    assert not ip.fix([bau(0.3), 0, 0], 1)              # one fresh bearing
    th = bearings_to(np.array([0.0, -3.0 + 1e-7]), np.array(PAPER))
    assert not ip.fix([bau(v) for v in th], 5)           # on the pair's baseline


def _float_track(r, zs, dt, qq=0.02, v0=1.0):
    x = np.zeros((1, 4))
    x[0, :2] = zs[0]
    p = np.zeros((1, 4, 4))
    p[0, :2, :2] = r
    p[0, 2, 2] = p[0, 3, 3] = v0
    out = [(x[0].copy(), p[0].copy())]
    for z in zs[1:]:
        x, p = kalman.predict(x, p, dt, qq)
        x, p = kalman.update_position(x, p, np.asarray(z)[None], r)
        out.append((x[0].copy(), p[0].copy()))
    return out


@pytest.mark.parametrize("rq", [(0.05, 0.3, 1.0), (0.3, -0.8, 0.4), (0.01, 0.0, 2.5)])
def test_kalman_filter_matches_the_float_joseph_filter(rq):
    r_q = rc_of(*rq)
    r = np.array([[r_q[0], r_q[1]], [r_q[1], r_q[2]]]) / (1 << 22)
    rng = np.random.default_rng(5)
    t = np.arange(200) * 0.1
    truth = np.stack([1.5 * np.cos(t / 3), -2 + 1.5 * np.sin(t / 3)], axis=-1)
    zs = truth + rng.multivariate_normal([0, 0], r, size=len(t))
    zq = [(q(a, 16), q(b, 16)) for a, b in zs]
    zs = np.array(zq) / 65536  # the float filter sees the same (quantised) fixes
    ref = _float_track(r, zs, 0.1)
    ip = _pose(r=r_q)
    ip.start(*zq[0])
    worst_x = worst_p = 0.0
    for k in range(1, len(zq)):
        ip.predict(100000)
        assert ip.update(*zq[k])
        x = np.array(ip.x) / 65536
        p = np.array(ip.P).reshape(4, 4) / (1 << 22)
        xr, pr = ref[k]
        worst_x = max(worst_x, np.abs(x[:2] - xr[:2]).max())
        worst_p = max(worst_p, np.abs(p - pr).max() / np.abs(pr).max())
        assert np.all(p == p.T) and np.all(np.linalg.eigvalsh(p) > 0)
    # Q10 gains (half an LSB = 5e-4 of each innovation) move the state by ~2e-3 σ_pos at most
    assert worst_x < 4e-3 * math.sqrt(max(r[0, 0], r[1, 1])) + 5e-5
    assert worst_p < 5e-3


def test_gains_beyond_k_lim_are_clamped_and_p_stays_a_covariance():
    case = make_case("tight", 5)
    ip = IntPose(case["beacons"], case["r"], case["q"], case["v0var"], case["norm"])
    for dt, th, mask, *_ in case["epochs"]:
        ip.epoch(dt, th, mask)
        p = np.array(ip.P, dtype=float).reshape(4, 4)
        assert np.all(np.linalg.eigvalsh(p) > -4.0)  # PSD to a few LSB
    assert ip.clamped > 0 and ip.valid and ip.restarts == 0


def test_guards_drop_after_a_long_gap_and_restart_after_a_jump():
    ip = _pose()
    th = [bau(v) for v in bearings_to(np.array([0.5, -2.0]), np.array(PAPER))]
    ip.epoch(0, th, 7)
    ip.epoch(100000, th, 7)
    assert ip.valid and ip.updates == 1
    ip.predict(I.DT_MAX_US)
    assert not ip.valid and ip.dropped == 1
    ip.epoch(0, th, 7)  # starts again at the fix
    assert ip.valid and abs(ip.x[0] / 65536 - 0.5) < 1e-3
    far = [bau(v) for v in bearings_to(np.array([-30.0, 20.0]), np.array(PAPER))]
    ip.epoch(100000, far, 7)
    assert ip.restarts == 1 and abs(ip.x[0] / 65536 + 30.0) < 0.05 and ip.x[2] == 0


def test_replay_is_deterministic():
    case = make_case("wide", 2)
    assert run(case) == run(case)


@pytest.mark.parametrize("kwargs, msg", [
    ({"beacons": [(0, 0)]}, "at least 2 beacons"),
    ({"beacons": [(0, 0), (0, 0)]}, "duplicate beacons 0 and 1"),
    ({"beacons": [(0, 0), (200 << 16, 0)]}, "within 128 grid units"),
    ({"r": (100, 200, 100)}, "positive definite"),
    ({"r": (40 << 22, 0, 100)}, "at most 32"),
    ({"q": -1}, "q must be"),
    ({"v0var": 0}, "v0var must be"),
    ({"norm": "l2"}, "unknown sensitivity norm"),
])
def test_bad_setup_is_one_clear_value_error(kwargs, msg):
    args = {"beacons": [(0, 0), (1 << 16, 0), (0, 1 << 16)], "r": R_Q, "q": 83886,
            "v0var": 1 << 22, "norm": "inf"}
    args.update(kwargs)
    with pytest.raises(ValueError, match=msg):
        IntPose(args["beacons"], args["r"], args["q"], args["v0var"], args["norm"])


def test_negative_step_is_a_value_error():
    ip = _pose()
    th = [bau(v) for v in bearings_to(np.array([0.5, -2.0]), np.array(PAPER))]
    ip.epoch(0, th, 7)
    with pytest.raises(ValueError, match="dt_us must be >= 0"):
        ip.epoch(-1, th, 7)

"""No steady-state intermediate of IntPose leaves the RP2040's small-int range, for any layout
of beacons up to 50 grid units apart, any R, q and prior within the documented limits, and any
sequence of bearings, masks, steps and alignment ages (the update's H = [I, −G]; property
test; every operation checked by `Small`)."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from firmware.intpose import IntPose
from tests.firmware.intpose_cases import bau, q
from tests.firmware.intpose_check import Small, SmallIntOverflow, checked, small

COORD = st.floats(-110.0, 110.0, allow_nan=False)
OFFSET = st.floats(-17.5, 17.5, allow_nan=False)  # beacons within a 35 × 35 box: ≤ 50 apart


@st.composite
def layouts(draw):
    n = draw(st.integers(2, 5))
    cx, cy = draw(COORD), draw(COORD)
    pts = []
    while len(pts) < n:
        p = (q(cx + draw(OFFSET), 16), q(cy + draw(OFFSET), 16))
        if p not in pts:
            pts.append(p)
    return pts


@st.composite
def covariances(draw):
    sx = draw(st.floats(1e-3, 5.6))        # std, gu: variance up to 31 gu² (< P_LIM)
    sy = draw(st.floats(1e-3, 5.6))
    rho = draw(st.floats(-0.99, 0.99))
    r = (q(sx * sx, 22), q(rho * sx * sy, 22), q(sy * sy, 22))
    if not (r[0] > 0 and r[2] > 0 and r[0] * r[2] > r[1] * r[1]):
        r = (max(r[0], 1), 0, max(r[2], 1))
    return r


@st.composite
def epochs(draw, n):
    """Bearings to a moving point near the layout (noisy), or arbitrary BAU, or garbage."""
    out = []
    for _ in range(draw(st.integers(1, 12))):
        dt = draw(st.sampled_from([0, 1, 5000, 100000, 400000, 999999, 2000000]))
        kind = draw(st.sampled_from(["point", "point", "random"]))
        if kind == "point":
            px, py = draw(COORD), draw(COORD)
            th = [draw(st.integers(-(1 << 30), (1 << 30) - 1)) for _ in range(n)]
            out.append((dt, ("point", px, py, th), draw(st.integers(0, (1 << n) - 1)),
                        draw(ages(n))))
        else:
            th = [draw(st.integers(-(1 << 30), (1 << 30) - 1)) for _ in range(n)]
            out.append((dt, ("random", 0.0, 0.0, th), draw(st.integers(0, (1 << n) - 1)),
                        draw(ages(n))))
    return out


def ages(n):
    """None (no align), or per beacon µs its bearing was turned by (up to past AGE_MAX_US)."""
    one = st.sampled_from([0, 0, 1, 999, 7000, 30000, 150000, 262143, 262144, 999999])
    return st.one_of(st.none(), st.lists(one, min_size=n, max_size=n))


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.large_base_example,
                                 HealthCheck.data_too_large])
@given(data=st.data())
def test_no_intermediate_leaves_the_small_int_range(data):
    beacons = data.draw(layouts())
    r = data.draw(covariances())
    qq = data.draw(st.integers(0, 16 << 22))
    v0 = data.draw(st.integers(1, 32 << 22))
    norm = data.draw(st.sampled_from(["inf", "fro"]))
    try:
        ip = checked(IntPose(beacons, r, qq, v0, norm))
    except ValueError as err:  # R singular at Q22 precision: refused at setup, not our case
        assume("singular" not in str(err))
        raise
    n = len(beacons)
    noise = data.draw(st.floats(0.0, 0.2))  # rad
    for dt, (kind, px, py, raw), mask, age in data.draw(epochs(n)):
        if kind == "point":
            th = [bau(math.atan2(py - by / 65536, px - bx / 65536) + noise * ((v % 2001) - 1000)
                      / 1000) for (bx, by), v in zip(beacons, raw, strict=True)]
        else:
            th = raw  # any int: the module masks it to BAU
        try:
            ip.epoch(small(dt), [small(v) for v in th], small(mask),
                     None if age is None else [small(a) for a in age])
        except SmallIntOverflow as err:
            raise AssertionError(f"overflow with beacons {beacons}, R {r}: {err}") from None
        for v in ip.x + ip.P:
            assert -(1 << 30) <= v < (1 << 30)


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.large_base_example,
                                 HealthCheck.data_too_large])
@given(data=st.data())
def test_the_aligned_update_stays_in_the_small_int_range(data):
    """The H = [I, −G] path on every epoch: a tracked point, every beacon seen, any ages."""
    beacons = data.draw(layouts())
    r = data.draw(covariances())
    try:
        ip = checked(IntPose(beacons, r, data.draw(st.integers(0, 16 << 22)),
                             data.draw(st.integers(1, 32 << 22)), data.draw(st.sampled_from(
                                 ["inf", "fro"]))))
    except ValueError as err:  # R singular at Q22 precision: refused at setup, not our case
        assume("singular" not in str(err))
        raise
    n = len(beacons)
    px, py = data.draw(COORD), data.draw(COORD)
    vx, vy = data.draw(st.floats(-40, 40)), data.draw(st.floats(-40, 40))
    noise = data.draw(st.floats(0.0, 0.05))
    one = st.sampled_from([0, 1, 999, 7000, 30000, 150000, 262143, 262144])
    g0 = ip.g_updates
    for k in range(data.draw(st.integers(2, 10))):
        dt = data.draw(st.sampled_from([1, 1000, 5000, 20000, 100000]))
        px += vx * dt * 1e-6
        py += vy * dt * 1e-6
        th = [bau(math.atan2(py - by / 65536, px - bx / 65536) + noise * (((k * 7 + i) % 11) - 5)
                  / 5) for i, (bx, by) in enumerate(beacons)]
        age = data.draw(st.lists(one, min_size=n, max_size=n))
        try:
            ip.epoch(small(dt), [small(v) for v in th], small((1 << n) - 1),
                     [small(a) for a in age])
        except SmallIntOverflow as err:
            raise AssertionError(f"overflow with beacons {beacons}, R {r}: {err}") from None
        for v in ip.x + ip.P + ip.gm:
            assert -(1 << 30) <= v < (1 << 30)
    assume(ip.g_updates > g0)  # the examples that count took the aligned update


def test_the_checker_catches_an_overflow():
    a = small((1 << 29) + 1)
    try:
        _ = a * 2
    except SmallIntOverflow:
        pass
    else:
        raise AssertionError("Small did not flag 2**30 + 2")
    assert isinstance(a + 1, Small) and isinstance(3 - a, Small) and isinstance(-a, Small)

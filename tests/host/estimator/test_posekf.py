"""The pose filter: late inputs fused at their own time (same numbers as in order), heading
observable with odometry, the fall-back without it, nothing non-finite out, honest covariance."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from host.estimator import make_estimator, wrap_angle
from host.estimator.posekf import FusedEstimator, PoseFilterOptions, motion, to_cartesian
from host.scene import PAPER_BEACONS
from host.sim.odometry import OdometryConfig, _arrivals, _run, chi2_band, draw_events, truth

BEACONS = np.array(PAPER_BEACONS)


def _fused(batch: int = 4, sigma_deg: float = 1.0, **opts) -> FusedEstimator:
    base = make_estimator("bearing-filter", BEACONS, math.radians(sigma_deg), batch=batch)
    return FusedEstimator(base, PoseFilterOptions(**opts))


def _events(trials: int = 4, seed: int = 3, laps: float = 0.5, **cfg):
    c = OdometryConfig(trials=trials, sigmas_deg=(1.0,), seed=seed, laps=laps, **cfg)
    sig = np.full(trials, math.radians(1.0))
    ev = draw_events(c, sig, np.random.default_rng(seed))
    return c, ev


def _feed(est: FusedEstimator, ev, order) -> None:
    for j in order:
        k = ev.kind[j]
        if k == 0:
            est.observe(ev.t[j], int(ev.beacon[j]), ev.a[j])
        elif k == 1:
            est.odom(ev.t[j], ev.a[j], ev.b[j], ev.r[j])
        else:
            est.gyro(ev.t[j], ev.a[j], ev.gyro_var)


def test_motion_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    x = np.array([[0.3, -1.2, 0.7, 0.5, 0.4, 0.01]])
    p = np.eye(6)[None] * 1e-3
    dt = 0.05
    o = PoseFilterOptions(q_v=0, q_w=0, q_b=0, q_pos=0, q_theta=0)
    x1, p1 = motion(x, p, dt, o)
    # P' = F P Fᵀ with P = ε I gives F Fᵀ ε: check F column by column instead
    eps = 1e-6
    f = np.zeros((6, 6))
    for j in range(6):
        d = np.zeros((1, 6))
        d[0, j] = eps
        a, _ = motion(x + d, p, dt, o)
        b, _ = motion(x - d, p, dt, o)
        f[:, j] = (a - b)[0] / (2 * eps)
    assert np.allclose(f @ f.T * 1e-3, p1[0], atol=1e-10)
    assert rng is not None and x1[0, 2] == pytest.approx(0.7 + 0.4 * dt)


def test_cartesian_view_of_the_state():
    x = np.array([[1.0, 2.0, math.pi / 2, 0.5, 0.0, 0.0]])
    p = np.diag([1e-4, 1e-4, 1e-2, 1e-4, 1e-4, 1e-4])[None]
    c, pc = to_cartesian(x, p)
    assert np.allclose(c[0], [1.0, 2.0, 0.0, 0.5], atol=1e-12)
    assert pc[0, 2, 2] == pytest.approx(0.25 * 1e-2)  # heading error moves vx: v² var θ
    assert pc[0, 3, 3] == pytest.approx(1e-4)


def test_late_inputs_give_the_numbers_of_inputs_in_time():
    """History + re-run: odometry and gyro arriving 150-250 ms late, out of order among
    themselves, end up fused exactly as if they had arrived when measured (same start)."""
    from host.scene import parse_path

    c, ev = _events(lag_s=0.2, jitter_s=0.05, laps=0.35)
    in_time, _ = _arrivals(c, ev, "in time", np.random.default_rng(1))
    lagged, _ = _arrivals(c, ev, "lagged", np.random.default_rng(1))
    assert not np.array_equal(in_time, lagged)  # the orders really differ
    pos, head, v, w = truth(parse_path(c.path), np.array([0.5]), c.speed)
    x0 = np.tile([pos[0, 0], pos[0, 1], head[0], v[0], w[0], 0.0], (4, 1)) + 0.01
    p0 = np.broadcast_to(np.diag([1e-3, 1e-3, 1e-2, 1e-2, 1e-2, 4e-4]), (4, 6, 6)).copy()
    filters = []
    for order in (in_time, lagged):
        f = _fused(horizon=0.4).pf
        f.start(0.5, np.ones(4, dtype=bool), x0, p0)
        for j in order:
            if ev.t[j] <= 0.5:
                continue
            k = ev.kind[j]
            if k == 0:
                f.bearing(ev.t[j], int(ev.beacon[j]), ev.a[j])
            elif k == 1:
                f.odom(ev.t[j], ev.a[j], ev.b[j], ev.r[j])
            else:
                f.gyro(ev.t[j], ev.a[j], ev.gyro_var)
        filters.append(f)
    a, b = filters
    assert a.late == 0 and b.late > 100 and b.reruns > 1000 and b.refused == 0
    t_end = float(ev.t.max()) + 0.3
    (xa, pa, va), (xb, pb, vb) = a.estimate(t_end), b.estimate(t_end)
    assert va.all() and vb.all()
    assert np.array_equal(xa, xb) and np.array_equal(pa, pb)  # the same doubles
    # through the wrapper, which starts each track when its inputs have arrived, the start
    # differs a little and the tracks agree to well inside their sigma (seen: up to 0.08 σ)
    wa, wb = _fused(horizon=0.4), _fused(horizon=0.4)
    _feed(wa, ev, in_time)
    _feed(wb, ev, lagged)
    ea, eb = wa.estimate(t_end), wb.estimate(t_end)
    assert ea.fused.all() and eb.fused.all()
    assert (np.abs(ea.full - eb.full)[:, :3] < 0.25 * np.sqrt(
        np.diagonal(ea.full_P, axis1=1, axis2=2))[:, :3]).all()


def test_an_input_older_than_the_history_is_refused():
    est = _fused(batch=1, horizon=0.3)
    r = np.diag([1e-4, 1e-4])
    for k in range(20):
        assert est.odom(k * 0.02, [0.5], [0.1], r)
    assert not est.odom(0.38 - 0.31, [0.5], [0.1], r)  # 0.31 s before the newest: gone
    assert est.pf.refused == 1
    assert est.odom(0.38 - 0.25, [0.5], [0.1], r)  # inside the history: fused late
    assert est.pf.late == 1


def test_heading_becomes_known_with_odometry_and_falls_back_without():
    c, ev = _events(trials=4, laps=0.5)
    order, _ = _arrivals(c, ev, "in time", np.random.default_rng(0))
    est = _fused(batch=4)
    half = np.searchsorted(ev.t[order], 6.0)
    _feed(est, ev, order[:half])
    e = est.estimate(6.0)
    _, head, _, _ = truth(__import__("host.scene", fromlist=["parse_path"]).parse_path(c.path),
                          np.array([6.0]), c.speed)
    assert e.fused.all()
    err = np.abs(wrap_angle(e.heading - head[0]))
    sd = np.sqrt(e.heading_var)
    assert (err < 3.5 * sd).all() and (sd < math.radians(5.0)).all(), (np.degrees(err),
                                                                       np.degrees(sd))
    # bearings only from here: after odom_timeout the estimate is the bearing filter's again
    bearings = [j for j in order[half:] if ev.kind[j] == 0 and ev.t[j] < 7.0]
    _feed(est, ev, bearings)
    e2 = est.estimate(7.0)
    assert not e2.fused.any() and e2.valid.all()
    assert np.array_equal(e2.x, est.base.estimate(7.0).x)
    assert (e2.heading_var >= 1e5).all()


def test_without_any_odometry_it_is_the_wrapped_strategy():
    c, ev = _events(trials=3, laps=0.3)
    order, _ = _arrivals(c, ev, "in time", np.random.default_rng(0))
    fused = _fused(batch=3)
    plain = make_estimator("bearing-filter", BEACONS, math.radians(1.0), batch=3)
    for j in order:
        if ev.kind[j] == 0:
            fused.observe(ev.t[j], int(ev.beacon[j]), ev.a[j])
            plain.observe(ev.t[j], int(ev.beacon[j]), ev.a[j])
    t = float(ev.t.max())
    a, b = fused.estimate(t), plain.estimate(t)
    assert not a.fused.any()
    assert np.array_equal(a.x, b.x) and np.array_equal(a.P, b.P)


_WARM: dict[int, FusedEstimator] = {}


def _warm(batch: int = 2) -> FusedEstimator:
    """A filter with a running track (made once; each example works on a deep copy)."""
    if batch not in _WARM:
        est = _fused(batch=batch, horizon=0.3)
        c, ev = _events(trials=batch, laps=0.25)
        order, _ = _arrivals(c, ev, "in time", np.random.default_rng(0))
        _feed(est, ev, order)
        assert est.pf.current().init.all()
        _WARM[batch] = est
    return copy.deepcopy(_WARM[batch])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(
    st.sampled_from(["bearing", "odom", "gyro", "estimate"]),
    st.floats(-0.4, 0.05),  # time offset from the newest event (late or slightly ahead)
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(0, 2)), min_size=1, max_size=60))
def test_nothing_non_finite_ever_comes_out(ops):
    """Any input sequence, hostile values included (NaN, inf, 1e308 speeds, times out of
    order), leaves every estimate finite."""
    est = _warm()  # a running track, so the hostile inputs hit a running filter
    t = est.pf.newest
    for kind, dt, a, b, i in ops:
        t_ev = t + dt
        if kind == "bearing":
            est.observe(max(t_ev, t), i, [a, b])
        elif kind == "odom":
            var = abs(b) if math.isfinite(b) else 1e-4
            est.odom(t_ev, [a, 0.5], [0.1, a], np.diag([var + 1e-12, 1e-4]))
        elif kind == "gyro":
            est.gyro(t_ev, [a, b], 1e-4)
        t = max(t, t_ev)
        e = est.estimate(t + 0.01)
        for arr in (e.x, e.P, e.heading, e.heading_var, e.full, e.full_P):
            assert np.isfinite(arr).all()


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(
    st.sampled_from(["bearing", "odom", "gyro", "estimate"]),
    st.floats(-0.4, 0.05),
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(0, 2)), min_size=1, max_size=60))
def test_nothing_non_finite_ever_comes_out_of_the_float_path(ops):
    """The same at batch 1, where the filter runs in Python floats."""
    est = _warm(batch=1)
    assert est.pf.scalar
    t = est.pf.newest
    for kind, dt, a, b, i in ops:
        t_ev = t + dt
        if kind == "bearing":
            est.observe(max(t_ev, t), i, [a])
        elif kind == "odom":
            var = abs(b) if math.isfinite(b) else 1e-4
            est.odom(t_ev, [a], [b], np.diag([var + 1e-12, 1e-4]))
        elif kind == "gyro":
            est.gyro(t_ev, [a], b)
        t = max(t, t_ev)
        e = est.estimate(t + 0.01)
        for arr in (e.x, e.P, e.heading, e.heading_var, e.full, e.full_P):
            assert np.isfinite(arr).all()


def test_chi2_band_matches_scipy():
    from scipy.stats import chi2

    for dim, n in ((3, 200), (3, 20), (2, 50)):
        lo, hi = chi2_band(dim, n)
        assert lo == pytest.approx(chi2.ppf(0.025, dim * n) / n, rel=2e-3)
        assert hi == pytest.approx(chi2.ppf(0.975, dim * n) / n, rel=2e-3)


def test_reported_covariance_is_honest_on_seeded_tracks():
    """NEES of (x, y, θ), averaged over 40 seeded trials and the run after warm-up, lies in
    the 95% χ² band of a 40-trial average (the 200-trial study is the benchmark)."""
    trials = 40
    c = OdometryConfig(trials=trials, sigmas_deg=(2.0,), seed=11, laps=0.6)
    sig = np.full(trials, math.radians(2.0))
    ev = draw_events(c, sig, np.random.default_rng(11))
    order, arrive = _arrivals(c, ev, "in time", np.random.default_rng(0))
    from host.scene import parse_path

    path = parse_path(c.path)
    t_out = np.arange(1, int(c.laps * path.lap_time(c.speed) * 10)) / 10
    est = _fused(batch=trials, sigma_deg=2.0)
    out = _run(est, ev, order, arrive, t_out, fused=True)
    pos, head, _, _ = truth(path, t_out, c.speed)
    e3 = np.concatenate([out["full"][..., :2] - pos[:, None, :],
                         wrap_angle(out["full"][..., 2] - head[:, None])[..., None]], axis=-1)
    keep = t_out >= 3.0
    assert np.isfinite(out["heading"][keep]).all()
    sol = np.linalg.solve(out["P3"][keep], e3[keep][..., None])[..., 0]
    nees = (e3[keep] * sol).sum(axis=-1).mean()
    lo, hi = chi2_band(3, trials)
    assert lo <= nees <= hi, (nees, lo, hi)


def test_a_deep_copy_runs_on_independently():
    c, ev = _events(trials=2, laps=0.3)
    order, _ = _arrivals(c, ev, "in time", np.random.default_rng(0))
    est = _fused(batch=2)
    _feed(est, ev, order[: len(order) // 2])
    twin = copy.deepcopy(est)
    _feed(est, ev, order[len(order) // 2:])
    t = float(ev.t.max())
    assert not np.array_equal(est.estimate(t).full, twin.estimate(t).full)


@pytest.mark.parametrize("scenario", ["in time", "lagged", "occlusion"])
def test_the_float_path_at_batch_1_gives_the_numpy_path_numbers(scenario):
    """Batch 1 runs the EKF in Python floats (``scalar``); the numpy batch path on the same
    inputs, late ones and a restart included, gives the same estimates to rounding."""
    c, ev = _events(trials=1, laps=0.6, lag_s=0.2, jitter_s=0.05, occlusion_at=4.0)
    order, _ = _arrivals(c, ev, scenario, np.random.default_rng(2))
    fast = _fused(batch=1, horizon=0.4)
    slow = _fused(batch=1, horizon=0.4, scalar=False)
    assert fast.pf.scalar and not slow.pf.scalar
    compared = 0
    for n, j in enumerate(order):
        for est in (fast, slow):
            _feed(est, ev, [j])
        if n % 7 == 0:
            a, b = fast.estimate(ev.t[j] + 0.01), slow.estimate(ev.t[j] + 0.01)
            assert np.array_equal(a.fused, b.fused)
            np.testing.assert_allclose(a.full, b.full, rtol=0, atol=1e-9)
            np.testing.assert_allclose(a.full_P, b.full_P, rtol=1e-9, atol=1e-12)
            compared += int(a.fused[0])
    assert compared > 50
    assert fast.pf.reruns == slow.pf.reruns and fast.pf.rejected == slow.pf.rejected
    if scenario == "lagged":
        assert fast.pf.late > 100

"""The online strategies: interface, tracking, consistency (NEES), robustness, calibration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from host.estimator import (
    METHODS,
    bearings_to,
    calibrate_rc,
    crlb_rmse,
    default_calibration_locations,
    make_estimator,
    rc_from_fixes,
    wrap_angle,
)
from host.estimator.kalman import ct_predict, cv_process_noise, predict
from host.scene import DEFAULT_PATH, parse_path

PAPER = np.array([[-3.0, -3.0], [0.0, 0.0], [3.0, -3.0]])
SIG = math.radians(1.0)


def _run(est, times: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Feed synchronous epochs theta (T, B, N); return estimates (T, B, 2) and valid (T, B)."""
    xs, valid = [], []
    for k, t in enumerate(times):
        for i in range(theta.shape[2]):
            est.observe(float(t), i, theta[k, :, i])
        e = est.estimate(float(t))
        xs.append(e.x[:, :2])
        valid.append(e.valid)
    return np.array(xs), np.array(valid)


def _circle(n_steps: int = 120, rate: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n_steps) / rate
    return t, parse_path(DEFAULT_PATH).position(t, 0.5)


@pytest.mark.parametrize("method", METHODS)
def test_interface_shapes_and_types_batch_one(method: str) -> None:
    est = make_estimator(method, PAPER, np.full(3, SIG))
    e = est.estimate(0.0)
    assert e.x.shape == (1, 4) and e.P.shape == (1, 4, 4)
    assert e.pair.shape == (1, 2) and e.S.shape == (1,) and e.valid.shape == (1,)
    assert not e.valid[0] and e.S[0] == -1.0 and np.all(e.pair == -1)
    p = np.array([0.5, -2.0])
    th = bearings_to(p, PAPER)
    for i in range(3):
        est.observe(1.0, i, np.array([th[i]]))
    e = est.estimate(1.0)
    assert e.valid.dtype == bool and e.valid[0]
    assert e.pair.dtype.kind == "i"
    # mins-fixed-int: Q14 trig and Q16 positions (firmware/intpose.py) are good to ~3e-5 gu
    tol = 1e-4 if method.endswith("-int") else 1e-6
    np.testing.assert_allclose(e.x[0, :2], p, atol=tol)
    if method.startswith("mins"):
        assert e.S[0] > 0 and set(e.pair[0]) <= {0, 1, 2} and e.pair[0, 0] != e.pair[0, 1]
    pb = est.predict_bearings(1.0)
    assert pb.shape == (1, 3)
    np.testing.assert_allclose(wrap_angle(pb[0] - th), 0.0, atol=tol)
    assert est.predict_bearing_rates(1.0).shape == (1, 3)


@pytest.mark.parametrize("method", METHODS)
def test_noise_free_tracking_follows_the_path(method: str) -> None:
    t, pos = _circle(150)
    th = bearings_to(pos, PAPER)[:, None, :]
    xs, valid = _run(make_estimator(method, PAPER, np.full(3, SIG)), t, th)
    assert valid.all()
    err = np.linalg.norm(xs[:, 0] - pos, axis=-1)
    limit = 1e-6 if method == "ml-static" else 0.12  # filters lag a little on the turn
    assert err[40:].max() < limit


def test_min_s_picks_the_least_sensitive_pair_along_the_path() -> None:
    from host.estimator import triangulate_pairs

    t, pos = _circle(60)
    th = bearings_to(pos, PAPER)
    est = make_estimator("mins-variable", PAPER, np.full(3, SIG))
    pf = triangulate_pairs(th, PAPER)
    pairs = np.array([[0, 1], [0, 2], [1, 2]])
    for k in range(len(t)):
        for i in range(3):
            est.observe(t[k], i, th[k : k + 1, i])
        e = est.estimate(t[k])
        best = int(np.argmin(pf.s_inf[k]))
        assert list(e.pair[0]) == list(pairs[best])
        assert e.S[0] == pytest.approx(pf.s_inf[k, best])


def test_batch_elements_are_independent_and_match_batch_one() -> None:
    rng = np.random.default_rng(4)
    t, pos = _circle(40)
    th = wrap_angle(bearings_to(pos, PAPER)[:, None, :] + SIG * rng.standard_normal((40, 3, 3)))
    for method in ("mins-fixed", "bearing-filter", "ml-static"):
        batched, _ = _run(make_estimator(method, PAPER, np.full(3, SIG), batch=3), t, th)
        for b in range(3):
            single, _ = _run(make_estimator(method, PAPER, np.full(3, SIG)), t, th[:, b : b + 1])
            np.testing.assert_allclose(batched[:, b], single[:, 0], atol=1e-12)


def _cv_or_ct_tracks(motion: str, m: int, steps: int, dt: float, rng, est) -> np.ndarray:
    """Truth drawn from the filter's own model, kept ≥ 0.5 from every beacon."""
    d = 5 if motion == "ct" else 4
    x = np.zeros((m, d))
    x[:, :2] = np.array([0.0, -2.0]) + 0.3 * rng.standard_normal((m, 2))
    x[:, 2:4] = 0.3 * rng.standard_normal((m, 2))
    if d == 5:
        x[:, 4] = 0.25 * rng.standard_normal(m)
    q = np.zeros((d, d))
    q[:4, :4] = cv_process_noise(dt, est.q)
    if d == 5:
        q[4, 4] = est.opts.q_turn * dt
    chol = np.linalg.cholesky(q)
    out = [x]
    for _ in range(steps - 1):
        if d == 5:
            x, _ = ct_predict(x, np.zeros((m, 5, 5)), dt, 0.0, 0.0)
        else:
            x, _ = predict(x, np.zeros((m, 4, 4)), dt, 0.0)
        x = x + rng.standard_normal((m, d)) @ chol.T
        out.append(x)
    tracks = np.array(out)  # (T, m, d)
    dist = np.linalg.norm(tracks[:, :, None, :2] - PAPER[None, None], axis=-1).min(axis=(0, 2))
    return tracks[:, dist > 0.5, :4]


@pytest.mark.parametrize("motion", ["ct", "cv"])
def test_bearing_filter_nees_within_95_percent_band(motion: str) -> None:
    rng = np.random.default_rng(7)
    dt, steps = 0.1, 100
    probe = make_estimator("bearing-filter", PAPER, np.full(3, SIG), motion=motion)
    truth = _cv_or_ct_tracks(motion, 150, steps, dt, rng, probe)
    m = truth.shape[1]
    assert m >= 100
    est = make_estimator("bearing-filter", PAPER, np.full(3, SIG), batch=m, motion=motion)
    anees = []
    for k in range(steps):
        th = wrap_angle(bearings_to(truth[k, :, :2], PAPER) + SIG * rng.standard_normal((m, 3)))
        for i in range(3):
            est.observe(k * dt, i, th[:, i])
        e = est.estimate(k * dt)
        err = e.x - truth[k]
        anees.append(np.mean(np.einsum("bi,bij,bj->b", err, np.linalg.inv(e.P), err)))
    anees = np.array(anees[10:])
    lo, hi = chi2.ppf(0.025, 4 * m) / m, chi2.ppf(0.975, 4 * m) / m
    inside = np.mean((anees >= lo) & (anees <= hi))
    assert inside >= 0.85, (inside, anees.mean(), lo, hi)
    assert lo <= np.median(anees) <= hi


def test_ml_static_rmse_is_near_the_crlb_on_the_path() -> None:
    rng = np.random.default_rng(8)
    t, pos = _circle(100)
    sig = math.radians(2.0)
    th = wrap_angle(bearings_to(pos, PAPER)[:, None, :] + sig * rng.standard_normal((100, 200, 3)))
    xs, _ = _run(make_estimator("ml-static", PAPER, np.full(3, sig), batch=200), t, th)
    rmse = np.sqrt(np.mean(np.sum((xs - pos[:, None]) ** 2, axis=-1)))
    bound = np.sqrt(np.mean(crlb_rmse(pos, PAPER, np.full(3, sig)) ** 2))
    assert rmse == pytest.approx(bound, rel=0.03)


def test_bearing_filter_gates_an_outlier_that_ekf_angle_swallows() -> None:
    t, pos = _circle(60)
    th = bearings_to(pos, PAPER)[:, None, :].copy()
    th[50, 0, 1] += math.radians(40.0)  # a reflection on beacon 1 at step 50
    errs = {}
    for method in ("ekf-angle", "bearing-filter"):
        est = make_estimator(method, PAPER, np.full(3, SIG))
        xs, _ = _run(est, t, th)
        errs[method] = np.linalg.norm(xs[50, 0] - pos[50])
    assert errs["bearing-filter"] < 0.05 < errs["ekf-angle"]


def test_bearing_filter_restarts_after_a_run_of_rejections() -> None:
    est = make_estimator("bearing-filter", PAPER, np.full(3, SIG), reinit_after=5)
    a, b = np.array([0.5, -2.0]), np.array([-1.0, -1.5])
    th_a, th_b = bearings_to(a, PAPER), bearings_to(b, PAPER)
    for k in range(3):
        for i in range(3):
            est.observe(0.1 * k, i, th_a[i : i + 1])
    # the robot is suddenly elsewhere (kidnapped): every bearing is rejected, then it restarts
    for k in range(3, 12):
        for i in range(3):
            est.observe(0.1 * k, i, th_b[i : i + 1])
    e = est.estimate(1.1)
    assert e.valid[0]
    assert np.linalg.norm(e.x[0, :2] - b) < 0.05


def test_asynchronous_and_out_of_order_bearings() -> None:
    path = parse_path(DEFAULT_PATH)
    for method in METHODS:
        est = make_estimator(method, PAPER, np.full(3, SIG))
        last = None
        for k in range(60):
            for i in range(3):
                t = (k + i / 3) / 10.0
                th = bearings_to(path.position(t, 0.5), PAPER)[i]
                est.observe(t, i, np.array([th]))
                last = est.estimate(t)
        # an old bearing arriving late must not break anything
        est.observe(1.0, 0, np.array([0.3]))
        e = est.estimate(6.0)
        assert last is not None and last.valid[0] and e.valid[0]
        truth = path.position((59 + 2 / 3) / 10.0, 0.5)
        assert np.linalg.norm(last.x[0, :2] - truth) < 0.12, method
        assert np.all(np.isfinite(e.x)) and np.all(np.isfinite(e.P))


@pytest.mark.parametrize("method", METHODS)
def test_never_nan_or_inf_on_baselines_beacons_and_random_points(method: str) -> None:
    rng = np.random.default_rng(9)
    pts = [rng.uniform(-6, 4, size=2) for _ in range(40)]
    pts += [b.copy() for b in PAPER]  # on top of each beacon
    pts += [PAPER[0] + s * (PAPER[2] - PAPER[0]) for s in (-0.5, 0.25, 0.5, 1.5)]  # baselines
    pts += [PAPER[0] + s * (PAPER[1] - PAPER[0]) for s in (0.3, 2.0)]
    pts += [PAPER[1] + s * (PAPER[2] - PAPER[1]) for s in (0.6, -1.0)]
    batch = len(pts)
    est = make_estimator(method, PAPER, np.full(3, SIG), batch=batch)
    for k in range(6):
        p = np.array(pts) + 1e-3 * k * (k % 2)  # sit still, or jitter on the line
        th = bearings_to(p, PAPER)
        for i in range(3):
            est.observe(0.1 * k, i, th[:, i])
        e = est.estimate(0.1 * k)
        for arr in (e.x, e.P, e.S, est.predict_bearings(0.1 * k),
                    est.predict_bearing_rates(0.1 * k)):
            assert np.all(np.isfinite(arr))
        assert np.all((e.S == -1.0) | (e.S >= 0))
    assert e.valid[:40].mean() > 0.9


def test_missing_bearings_are_nan() -> None:
    est = make_estimator("mins-fixed", PAPER, np.full(3, SIG), batch=2)
    th = bearings_to(np.array([[0.5, -2.0], [0.5, -2.0]]), PAPER)
    est.observe(0.0, 0, th[:, 0])
    est.observe(0.0, 1, np.array([th[0, 1], np.nan]))
    e = est.estimate(0.0)
    assert list(e.valid) == [True, False]


@pytest.mark.parametrize("kwargs, exc", [
    (dict(method="nope"), ValueError),
    (dict(sigma_rad=np.array([0.01, 0.0, 0.01])), ValueError),
    (dict(sigma_rad=np.array([0.01, 0.01])), ValueError),
    (dict(beacons=np.array([[0.0, 0.0]])), ValueError),
    (dict(beacons=np.array([[0.0, 0.0], [0.0, 0.0]])), ValueError),
    (dict(batch=0), ValueError),
    (dict(bogus=1), TypeError),
    (dict(motion="ct"), ValueError),  # CT is for the bearing filters only
    (dict(norm="l1"), ValueError),
])
def test_bad_arguments(kwargs: dict, exc: type) -> None:
    args = dict(method="mins-fixed", beacons=PAPER, sigma_rad=np.full(3, SIG))
    args.update(kwargs)
    with pytest.raises(exc):
        make_estimator(args.pop("method"), args.pop("beacons"), args.pop("sigma_rad"), **args)


def test_observe_rejects_a_bad_beacon_index() -> None:
    est = make_estimator("ml-static", PAPER, np.full(3, SIG))
    with pytest.raises(IndexError):
        est.observe(0.0, 3, np.array([0.0]))


def test_rc_from_fixes_is_the_seed_formula() -> None:
    fixes = np.array([[[1.0, 2.0], [3.0, 2.0], [2.0, 5.0], [2.0, -1.0]]])
    # errors minus their mean: (-1,0) (1,0) (0,3) (0,-3) -> [[2/4, 0], [0, 18/4]]
    np.testing.assert_allclose(rc_from_fixes(fixes, [[2.0, 2.0]]), [[0.5, 0.0], [0.0, 4.5]])
    two = np.concatenate([fixes, fixes * 2.0])
    expect = (np.array([[0.5, 0.0], [0.0, 4.5]]) + 4 * np.array([[0.5, 0.0], [0.0, 4.5]])) / 2
    np.testing.assert_allclose(rc_from_fixes(two), expect)


def test_calibrate_rc_is_seeded_and_scales_with_sigma_squared() -> None:
    locs = default_calibration_locations(PAPER)
    r1 = calibrate_rc(PAPER, SIG, locs, k=400, seed=3)
    assert np.array_equal(r1, calibrate_rc(PAPER, SIG, locs, k=400, seed=3))
    assert np.all(np.linalg.eigvalsh(r1) > 0)
    r2 = calibrate_rc(PAPER, 2 * SIG, locs, k=400, seed=3)
    assert np.trace(r2) / np.trace(r1) == pytest.approx(4.0, rel=0.05)
    ravg = calibrate_rc(PAPER, SIG, locs, k=400, seed=3, strategy="avg")
    assert ravg.shape == (2, 2) and not np.allclose(ravg, r1)


def test_fixed_methods_use_the_given_r() -> None:
    r = np.array([[0.5, 0.0], [0.0, 0.5]])
    est = make_estimator("mins-fixed", PAPER, np.full(3, SIG), r_fixed=r)
    th = bearings_to(np.array([0.5, -2.0]), PAPER)
    for i in range(3):
        est.observe(0.0, i, th[i : i + 1])
    np.testing.assert_allclose(est.estimate(0.0).P[0, :2, :2], r)


@pytest.mark.parametrize("method", ["mins-fixed", "ekf-angle", "bearing-filter"])
def test_a_robot_unseen_for_hours_is_dropped_not_unbounded(method: str) -> None:
    est = make_estimator(method, PAPER, np.full(3, SIG))
    th = bearings_to(np.array([0.5, -2.0]), PAPER)
    for k in range(5):
        for i in range(3):
            est.observe(0.1 * k, i, th[i : i + 1])
    assert est.estimate(0.4).valid[0]
    # one bearing 3 hours later: the coasted state is lost, nothing huge or inf comes out
    est.observe(3 * 3600.0, 0, th[0:1])
    e = est.estimate(3 * 3600.0)
    assert np.all(np.abs(e.x) < 1e6) and np.all(np.abs(e.P) <= 1e6)
    for i in range(3):
        est.observe(3 * 3600.0 + 0.1, i, th[i : i + 1])
    e = est.estimate(3 * 3600.0 + 0.1)
    assert e.valid[0] and np.linalg.norm(e.x[0, :2] - [0.5, -2.0]) < 1e-3


def test_estimate_far_ahead_is_invalid_not_huge() -> None:
    est = make_estimator("mins-variable", PAPER, np.full(3, SIG))
    th = bearings_to(np.array([0.5, -2.0]), PAPER)
    for i in range(3):
        est.observe(0.0, i, th[i : i + 1])
    assert est.estimate(1.0).valid[0]
    e = est.estimate(1e5)
    assert not e.valid[0] and np.all(np.abs(e.P) <= 1e6) and np.all(e.x == 0)
    assert est.estimate(1.0).valid[0]  # a look ahead changes nothing


def _staggered(rate: float, seconds: float, sigma: float, seed: int,
               drop: tuple[int, float, float] | None = None):
    """Beacon i measures at (k + i/3) / rate along the default path; `drop` = (beacon, from,
    to) silences one beacon for a while. Returns events (t, i, θ) and the path."""
    path = parse_path(DEFAULT_PATH)
    rng = np.random.default_rng(seed)
    events = []
    for k in range(int(seconds * rate)):
        for i in range(3):
            t = (k + i / 3) / rate
            if drop is not None and drop[0] == i and drop[1] <= t < drop[2]:
                continue
            th = bearings_to(path.position(t, 0.5), PAPER)[i] + sigma * rng.standard_normal()
            events.append((t, i, th))
    return events, path


def _mean_error(est, events, path, skip_s: float = 2.0) -> float:
    errs = []
    for t, i, th in events:
        est.observe(t, i, np.array([th]))
        e = est.estimate(t)
        if t >= skip_s:
            assert e.valid[0]
            errs.append(np.linalg.norm(e.x[0, :2] - path.position(t, 0.5)))
    return float(np.mean(errs))


@pytest.mark.parametrize("method", ["mins-fixed", "mins-variable"])
def test_aligned_bearings_remove_the_asynchrony_error(method: str) -> None:
    # near noise-free bearings at 50 Hz, staggered by a third of a period: the unaligned fix
    # mixes positions up to 13 ms apart (0.5 u/s: ~4 mm); referred to one time it does not
    sig = math.radians(0.01)
    events, path = _staggered(50.0, 20.0, sig, seed=11)
    err = {}
    for align in (False, True):
        est = make_estimator(method, PAPER, np.full(3, sig), max_age=0.15, align=align)
        err[align] = _mean_error(est, events, path)
    assert err[True] < 0.35 * err[False], err


def test_alignment_stays_stable_while_a_beacon_ages_out() -> None:
    # Beacon 2 goes silent just before the robot crosses the line of beacons 0 and 2 (y = -3),
    # with an almost noise-free R: its last bearing grows to max_age old while its pair stays
    # the least sensitive. Aligning with the filter's own velocity without modelling that in
    # the update runs away here (~1 u; 0.7 u seen live); as measured it lags (~0.05 u).
    sig = math.radians(0.01)
    path = parse_path(DEFAULT_PATH)
    ts = np.arange(0.0, 20.0, 1e-3)
    pos = path.position(ts, 0.5)
    t_cross = float(ts[(np.abs(pos[:, 1] + 3.0) < 2e-3) & (pos[:, 0] > 0)][0])
    events, _ = _staggered(55.0, 20.0, sig, seed=12, drop=(2, t_cross - 0.3, t_cross + 0.4))
    est = make_estimator("mins-fixed", PAPER, np.full(3, sig), max_age=0.15)
    worst = 0.0
    for t, i, th in events:
        est.observe(t, i, np.array([th]))
        e = est.estimate(t)
        if t >= 2.0:
            assert e.valid[0]
            worst = max(worst, float(np.linalg.norm(e.x[0, :2] - path.position(t, 0.5))))
    assert worst < 0.01


def test_synchronous_epochs_are_the_same_aligned_or_not() -> None:
    rng = np.random.default_rng(13)
    t, pos = _circle(60)
    th = wrap_angle(bearings_to(pos, PAPER)[:, None, :] + SIG * rng.standard_normal((60, 2, 3)))
    for method in ("mins-fixed", "mins-variable", "avg-fixed", "avg-variable"):
        a, _ = _run(make_estimator(method, PAPER, np.full(3, SIG), batch=2, align=True), t, th)
        b, _ = _run(make_estimator(method, PAPER, np.full(3, SIG), batch=2, align=False), t, th)
        np.testing.assert_array_equal(a, b)

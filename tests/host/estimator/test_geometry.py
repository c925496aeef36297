"""Geometry: pair triangulation, analytic Jacobian, S, the CRLB and sensitivity maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from host.estimator import (
    bearings_to,
    crlb_covariance,
    crlb_rmse,
    ml_fix,
    pair_indices,
    sensitivity,
    sensitivity_map,
    triangulate_pairs,
    validate_beacons,
    wrap_angle,
)

PAPER = np.array([[-3.0, -3.0], [0.0, 0.0], [3.0, -3.0]])


@pytest.mark.parametrize("phi_deg", range(0, 360, 15))
def test_triangulation_exact_for_every_pair_orientation(phi_deg: int) -> None:
    rng = np.random.default_rng(phi_deg)
    phi = math.radians(phi_deg)
    b1 = np.array([0.7, -1.2])
    b2 = b1 + 3.0 * np.array([math.cos(phi), math.sin(phi)])
    beacons = np.stack([b1, b2])
    pts = rng.uniform(-6, 6, size=(200, 2))
    # keep points clearly off the pair's line and away from the beacons
    u = (b2 - b1) / 3.0
    rel = pts - b1
    off = np.abs(rel[:, 0] * u[1] - rel[:, 1] * u[0])
    pts = pts[off > 0.2]
    pf = triangulate_pairs(bearings_to(pts, beacons), beacons)
    assert not pf.singular.any()
    np.testing.assert_allclose(pf.fix[:, 0], pts, atol=1e-9)


def test_triangulation_uses_the_general_form_not_the_seeds_x_axis_form() -> None:
    # A vertical pair: the seed's |V1| = d sin θ2 / sin(θ2 − θ1) would be wrong here.
    beacons = np.array([[0.0, 0.0], [0.0, 4.0]])
    p = np.array([[3.0, 2.5]])
    th = bearings_to(p, beacons)
    naive = 4.0 * math.sin(th[0, 1]) / math.sin(th[0, 1] - th[0, 0])
    assert abs(naive - math.hypot(3.0, 2.5)) > 0.5
    np.testing.assert_allclose(triangulate_pairs(th, beacons).fix[0, 0], p[0], atol=1e-12)


def test_analytic_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(3)
    beacons = np.array([[-2.0, 0.5], [1.5, -1.0], [0.5, 3.0], [-1.0, -3.0]])
    pairs = pair_indices(4)
    pts = rng.uniform(-4, 4, size=(300, 2))
    th = bearings_to(pts, beacons)
    pf = triangulate_pairs(th, beacons, pairs)
    h = 1e-6
    for m, (i, j) in enumerate(pairs):
        ok = ~pf.singular[:, m] & (pf.s_fro[:, m] < 200)
        for col, k in ((0, i), (1, j)):
            tp, tm = th.copy(), th.copy()
            tp[:, k] += h
            tm[:, k] -= h
            fd = (triangulate_pairs(tp, beacons, pairs).fix[:, m]
                  - triangulate_pairs(tm, beacons, pairs).fix[:, m]) / (2 * h)
            np.testing.assert_allclose(pf.jac[ok, m, :, col], fd[ok], rtol=1e-5, atol=1e-6)


def test_sensitivity_hand_computed_symmetric_case() -> None:
    # Beacons (±1, 0), robot (0, 1): J = [[-1, -1], [1, -1]] -> S = sqrt(1 + 1), ||J||_F = 2.
    beacons = np.array([[-1.0, 0.0], [1.0, 0.0]])
    pf = triangulate_pairs(bearings_to(np.array([[0.0, 1.0]]), beacons), beacons)
    np.testing.assert_allclose(pf.jac[0, 0], [[-1.0, -1.0], [1.0, -1.0]], atol=1e-12)
    assert pf.s_inf[0, 0] == pytest.approx(math.sqrt(2.0), abs=1e-12)
    assert pf.s_fro[0, 0] == pytest.approx(2.0, abs=1e-12)


def test_sensitivity_hand_computed_far_case() -> None:
    # Robot (0, 2): dn/dθ1 = (-5/4, 5/2), dn/dθ2 = (-5/4, -5/2) -> S = sqrt((5/4)² + (5/2)²).
    beacons = np.array([[-1.0, 0.0], [1.0, 0.0]])
    pf = triangulate_pairs(bearings_to(np.array([[0.0, 2.0]]), beacons), beacons)
    np.testing.assert_allclose(pf.jac[0, 0], [[-1.25, -1.25], [2.5, -2.5]], atol=1e-12)
    assert pf.s_inf[0, 0] == pytest.approx(math.sqrt(1.25**2 + 2.5**2), abs=1e-12)
    assert sensitivity(pf.jac[0, 0], "inf") == pytest.approx(pf.s_inf[0, 0])
    assert sensitivity(pf.jac[0, 0], "frobenius") == pytest.approx(math.sqrt(2 * 1.25**2
                                                                             + 2 * 2.5**2))


def test_frobenius_is_the_pair_rmse_per_radian() -> None:
    beacons = np.array([[-1.0, 0.0], [1.0, 0.0]])
    p = np.array([[0.3, 1.4]])
    th = bearings_to(p, beacons)
    pf = triangulate_pairs(th, beacons)
    rng = np.random.default_rng(5)
    sig = 1e-4
    noisy = th + sig * rng.standard_normal((20000, 2))
    fixes = triangulate_pairs(noisy, beacons).fix[:, 0]
    rmse = np.sqrt(np.mean(np.sum((fixes - p) ** 2, axis=-1)))
    assert rmse / sig == pytest.approx(pf.s_fro[0, 0], rel=0.03)


@pytest.mark.parametrize("p", [(0.0, 0.0), (-0.5, 0.0), (2.5, 0.0), (-7.0, 0.0),
                               (-1.0, 0.0), (1.0, 0.0)])
def test_singular_geometry_gives_inf_and_no_nan(p: tuple[float, float]) -> None:
    beacons = np.array([[-1.0, 0.0], [1.0, 0.0]])
    pf = triangulate_pairs(bearings_to(np.array([p]), beacons), beacons)
    assert pf.singular[0, 0]
    assert math.isinf(pf.s_inf[0, 0]) and math.isinf(pf.s_fro[0, 0])
    assert np.all(np.isfinite(pf.fix)) and np.all(np.isfinite(pf.jac))


def test_rays_meeting_behind_a_beacon_are_singular() -> None:
    beacons = np.array([[-1.0, 0.0], [1.0, 0.0]])
    th = np.array([[math.radians(135.0), math.radians(45.0)]])  # diverging rays
    assert triangulate_pairs(th, beacons).singular[0, 0]


def test_missing_bearings_make_their_pairs_singular() -> None:
    th = bearings_to(np.array([[0.5, -2.0]]), PAPER)
    th[0, 1] = np.nan
    pf = triangulate_pairs(th, PAPER)
    assert list(pf.singular[0]) == [True, False, True]  # pairs (0,1), (0,2), (1,2)


def test_crlb_hand_case() -> None:
    # Two beacons at distance 1 seeing the origin at right angles: J = I/σ², RMSE = σ√2.
    beacons = np.array([[-1.0, 0.0], [0.0, -1.0]])
    sig = 0.01
    cov = crlb_covariance(np.zeros(2), beacons, np.full(2, sig))
    np.testing.assert_allclose(cov, sig**2 * np.eye(2), rtol=1e-12)
    assert crlb_rmse(np.zeros(2), beacons, np.full(2, sig)) == pytest.approx(sig * math.sqrt(2))


def test_crlb_is_inf_where_all_bearings_are_parallel() -> None:
    beacons = np.array([[-1.0, 0.0], [1.0, 0.0]])
    assert math.isinf(crlb_rmse(np.array([3.0, 0.0]), beacons, np.full(2, 0.01)))


def test_crlb_matches_monte_carlo_of_ml_fix() -> None:
    rng = np.random.default_rng(11)
    sig = np.radians(1.5)
    for p in (np.array([0.4, -1.7]), np.array([-1.2, -2.9]), np.array([1.0, -0.8])):
        th = bearings_to(p, PAPER)
        noisy = wrap_angle(th + sig * rng.standard_normal((6000, 3)))
        est, _, ok = ml_fix(noisy, PAPER, np.full(3, sig))
        assert ok.all()
        emp = np.cov((est - p).T)
        bound = crlb_covariance(p, PAPER, np.full(3, sig))
        assert np.trace(emp) == pytest.approx(np.trace(bound), rel=0.06)
        np.testing.assert_allclose(np.mean(est, axis=0), p, atol=4 * math.sqrt(np.trace(bound)
                                                                               / 6000) + 2e-3)


@pytest.mark.parametrize("sig_deg", [0.5, 2.0, 5.0])
def test_the_settled_step_leaves_the_fix_far_inside_its_sigma(
        sig_deg: float, monkeypatch: pytest.MonkeyPatch) -> None:
    """mlfix.SETTLED ends the Gauss–Newton steps at a step under 0.01 σ: the fix is where the
    steps down to what the cost resolves (SETTLED = 0) take it, within 1% of its σ, and its
    covariance (the information where that step began) within 1% of its trace; on the paper's
    triangle and a 32-beacon ring."""
    from host.estimator import mlfix

    rng = np.random.default_rng(int(sig_deg * 10))
    a = 2 * np.pi * np.arange(32) / 32
    ring = np.stack([5 * np.cos(a), 5 * np.sin(a)], axis=1)
    sig = math.radians(sig_deg)
    for beacons, pts in ((PAPER, rng.uniform([-2.5, -2.8], [2.5, -0.3], size=(1500, 2))),
                         (ring, rng.uniform(-3, 3, size=(1500, 2)))):
        th = wrap_angle(bearings_to(pts, beacons) + sig * rng.standard_normal((1500,
                                                                              len(beacons))))
        p1, c1, ok1 = ml_fix(th, beacons, np.full(len(beacons), sig))
        monkeypatch.setattr(mlfix, "SETTLED", 0.0)
        p0, c0, ok0 = ml_fix(th, beacons, np.full(len(beacons), sig))
        monkeypatch.undo()
        assert ok1.sum() > 1400 and (ok1 == ok0).all()
        d = (p1 - p0)[ok0]
        m = np.sqrt(np.einsum("ni,nij,nj->n", d, np.linalg.inv(c0[ok0]), d))
        assert m.max() < 0.01
        rel = np.abs(c1 - c0)[ok0].max(axis=(1, 2)) / np.trace(c0[ok0], axis1=1, axis2=2)
        assert rel.max() < 0.01


def test_sensitivity_map_marks_beacons_and_picks_the_min_pair() -> None:
    xs = np.linspace(-3, 3, 7)
    ys = np.linspace(-3, 0, 4)
    s_min, idx, pairs = sensitivity_map(PAPER, xs, ys)
    assert s_min.shape == idx.shape == (4, 7)
    # (0, 0) and (-3, -3), (3, -3) are grid points: on a beacon the remaining pair is used
    assert np.all(np.isfinite(s_min[1:, :][idx[1:, :] >= 0]))
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx, gy], -1).reshape(-1, 2)
    pf = triangulate_pairs(bearings_to(pts, PAPER), PAPER, pairs)
    flat_idx = idx.reshape(-1)
    for k in np.flatnonzero(flat_idx >= 0):
        assert pf.s_inf[k, flat_idx[k]] == pytest.approx(np.min(pf.s_inf[k]))
    two = np.array([[-1.0, 0.0], [1.0, 0.0]])
    s2, i2, _ = sensitivity_map(two, np.array([-1.0, 0.0, 2.0]), np.array([0.0, 1.0]))
    assert np.all(i2[0] == -1) and np.all(np.isinf(s2[0]))  # whole row on the baseline
    assert np.all(i2[1] == 0) and np.all(np.isfinite(s2[1]))


def test_seed_claim_lowest_sensitivity_on_the_perpendicular_bisector() -> None:
    beacons = np.array([[-2.0, 0.0], [2.0, 0.0]])
    xs = np.linspace(-4, 4, 161)
    s, _, _ = sensitivity_map(beacons, xs, np.array([2.0]))
    assert abs(xs[np.argmin(s[0])]) < 0.06


@pytest.mark.parametrize("bad", [[[0.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]], [[0, 0], [np.nan, 1]],
                                 [0.0, 1.0]])
def test_validate_beacons_rejects(bad: list) -> None:
    with pytest.raises(ValueError):
        validate_beacons(bad)

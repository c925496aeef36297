"""mins-fixed-int through the estimator interface and the study: it tracks like mins-fixed
(same epochs, same R_c), validates its input, and its figures sit within 1% of mins-fixed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from host.estimator import METHODS, bearings_to, make_estimator
from host.estimator.intkf import to_bau
from host.sim.cli import main as sim_main
from host.sim.study import StudyConfig, run_study

PAPER = np.array([[-3.0, -3.0], [0.0, 0.0], [3.0, -3.0]])


def test_registered_with_the_other_methods():
    assert "mins-fixed-int" in METHODS


def test_to_bau_wraps_and_rounds():
    th = np.array([0.0, math.pi, -math.pi / 2, 2 * math.pi, np.nan])
    assert to_bau(th).tolist() == [0, 1 << 23, 3 << 22, 0, 0]


def test_tracks_like_mins_fixed_on_the_same_epochs():
    rng = np.random.default_rng(7)
    sig = math.radians(1.0)
    b = 16
    t = np.arange(150) * 0.1
    truth = np.stack([1.5 * np.cos(t / 3), -2 + 1.5 * np.sin(t / 3)], axis=-1)
    th = bearings_to(truth, PAPER)[:, None, :] + rng.normal(0, sig, (len(t), b, 3))
    ests = {m: make_estimator(m, PAPER, sig, batch=b) for m in ("mins-fixed", "mins-fixed-int")}
    out = {}
    for m, est in ests.items():
        xs = []
        for k, tk in enumerate(t):
            for i in range(3):
                est.observe(float(tk), i, th[k, :, i])
            e = est.estimate(float(tk))
            assert e.valid.all()
            xs.append(e.x.copy())
        out[m] = np.array(xs)
        pb = est.predict_bearings(float(t[-1]) + 0.05)
        assert pb.shape == (b, 3) and np.all(np.isfinite(pb))
    diff = np.abs(out["mins-fixed"] - out["mins-fixed-int"])
    # Nearly always the same pair and the same state to Q16 / Q10-gain precision; where two
    # pairs' S are within the integer S's 2**-12 the other pair may be taken (a fix of the same
    # quality, a few hundredths away).
    assert np.percentile(diff[..., :2], 99) < 2e-3 and np.percentile(diff[..., 2:], 99) < 1e-2
    assert diff[..., :2].max() < 0.05
    err_f = np.linalg.norm(out["mins-fixed"][..., :2] - truth[:, None], axis=-1).mean()
    err_i = np.linalg.norm(out["mins-fixed-int"][..., :2] - truth[:, None], axis=-1).mean()
    assert abs(err_i - err_f) <= 0.01 * err_f
    c = ests["mins-fixed-int"].counters()
    assert c["updates"] == b * (len(t) - 1) and c["dropped"] == c["restarts"] == 0


def test_study_mean_error_within_one_percent_of_mins_fixed():
    cfg = StudyConfig(methods=("mins-fixed", "mins-fixed-int"), trials=8,
                      sigmas_deg=(0.5, 3.0), laps=0.5)
    res = run_study(cfg)
    for s in cfg.sigmas_deg:
        f, i = res.row("mins-fixed", s), res.row("mins-fixed-int", s)
        assert i.diverged_trials == 0
        assert abs(i.mean_error - f.mean_error) <= 0.01 * f.mean_error, (s, f, i)


def test_rejects_beacons_beyond_its_range():
    far = np.array([[0.0, 0.0], [200.0, 0.0], [0.0, 5.0]])
    with pytest.raises(ValueError, match="within 128 grid units"):
        make_estimator("mins-fixed-int", far, 0.01)


def test_aligns_only_when_asked():
    assert not make_estimator("mins-fixed-int", PAPER, 0.01)._align
    assert make_estimator("mins-fixed-int", PAPER, 0.01, align=True)._align


def test_cli_study_accepts_the_method(capsys):
    rc = sim_main(["study", "--methods", "mins-fixed-int", "--trials", "2", "--laps", "0.2",
                   "--sigma-deg", "1"])
    out = capsys.readouterr().out
    assert rc == 0 and "mins-fixed-int" in out


def test_the_daemon_builds_it():
    import dataclasses

    from host.daemon.config import Config
    from host.daemon.fusion import build_estimator

    cfg = Config()
    cfg = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator,
                                                                 method="mins-fixed-int"))
    assert build_estimator(cfg).method == "mins-fixed-int"



def _int_over_float(sigma_deg: float, align: bool) -> float:
    """Mean position error of mins-fixed-int over mins-fixed (both aligned, or neither): one
    bearing per epoch at 150 epochs/s (round-robin, as on the bus), a robot at 5 gu/s on a
    circle, 8 tracks."""
    rng = np.random.default_rng(7)
    sig = math.radians(sigma_deg)
    t = np.arange(300) / 150
    truth = np.stack([1.5 * np.cos(t * 10 / 3), -2 + 1.5 * np.sin(t * 10 / 3)], axis=-1)
    th = bearings_to(truth, PAPER)[:, None, :] + rng.normal(0, sig, (len(t), 8, 3))
    err = {}
    for m in ("mins-fixed", "mins-fixed-int"):
        est = make_estimator(m, PAPER, sig, batch=8, align=align)
        xs = []
        for k, tk in enumerate(t):
            est.observe(float(tk), k % 3, th[k, :, k % 3])
            xs.append(est.estimate(float(tk)).x[:, :2].copy())
        err[m] = np.linalg.norm(np.array(xs)[100:] - truth[100:, None], axis=-1).mean()
    return err["mins-fixed-int"] / err["mins-fixed"]


@pytest.mark.parametrize("sigma_deg", [0.2, 0.02])
def test_the_integers_cost_nothing_with_precise_bearings(sigma_deg):
    """Session 12 measured (the same epochs, mins-fixed without align): 0.999 at 0.2°, 0.992 at
    0.02° — Q22 covariances, Q16 positions and Q14 trig lose nothing even where R_c is ~8 LSB."""
    assert _int_over_float(sigma_deg, align=False) <= 1.05


@pytest.mark.parametrize("sigma_deg", [0.2, 0.02])
def test_aligned_it_tracks_like_aligned_mins_fixed(sigma_deg):
    """Both aligned: the hostless master's align (the track's bearing rate × age) and the
    update's H = [I, −G] (firmware/intpose.py update_g). Session 12: without them the integer
    estimator was 1.03x aligned mins-fixed at 0.2°, 2.68x at 0.02° (a strict xfail then);
    with them 1.000x and 0.945x (with the align but H = [I, 0]: 1.011x, 0.970x)."""
    est = make_estimator("mins-fixed-int", PAPER, math.radians(sigma_deg), batch=1, align=True)
    assert est._align
    assert _int_over_float(sigma_deg, align=True) <= 1.05

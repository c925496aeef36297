"""firmware.peak: centre, time, amplitude, width and flags of lobes in synthetic sweeps."""

from __future__ import annotations

import math
import random

import pytest

from firmware.peak import F_MISS, PRIME, PeakDetector
from protocol import messages as M

SIGMA = 2.67  # beam sigma in samples (the SimBoard default at 1600 steps/turn)


def sweep(det: PeakDetector, n: int, lobes=((40.3, 300.0),), noise: float = 0.0,
          seed: int = 0, t0: int = 1000, dt: int = 417, base: float = 3.0,
          sat_at: float | None = None, period: int = 0) -> bool:
    rng = random.Random(seed)
    det.begin()
    for i in range(n):
        v = base
        for c, a in lobes:
            v += a * math.exp(-((i - c) ** 2) / (2 * SIGMA * SIGMA))
        sat = 0
        if sat_at is not None and v >= sat_at:
            v, sat = sat_at, 1
        v += rng.gauss(0.0, noise)
        det.add(int(round(v)), (t0 + i * dt) & M.TICKS_MASK, sat)
    return det.finish(period)


def primed(noise: float = 2.0, seed: int = 1) -> PeakDetector:
    """A detector that has seen a couple of sweeps (its noise estimate has settled)."""
    det = PeakDetector(2000)
    for k in range(3):
        sweep(det, 80, noise=noise, seed=seed + 100 + k)
    return det


@pytest.mark.parametrize("frac", [0.0, 0.1, 0.25, 0.37, 0.5, 0.63, 0.75, 0.9])
def test_noise_free_centre_within_a_hundredth_of_a_step(frac: float) -> None:
    det = primed(noise=0.0)
    c = 35.0 + frac
    assert sweep(det, 80, lobes=((c, 300.0),))
    assert abs(det.centre_q8 / 256 - c) < 0.01
    assert det.flags == M.Q_OK
    # the time at the centre, interpolated between the samples' times
    assert abs(det.t - (1000 + c * 417)) < 417 * 0.02
    assert 0.97 * 300 <= det.amp <= 302  # the highest sample: up to half a step off-peak
    assert abs(det.width - 2.355 * SIGMA) <= 1.5  # FWHM in samples


def test_centre_near_either_end_of_a_short_sweep() -> None:
    det = primed(noise=0.0)
    for c in (11.7, 24.3):  # 36-sample sweep, lobe window close to an end
        assert sweep(det, 36, lobes=((c, 300.0),))
        assert abs(det.centre_q8 / 256 - c) < 0.05


def test_noise_statistics_at_20_db() -> None:
    # SNR 20 dB on the difference: amplitude / sigma = 10
    errs = []
    det = primed(noise=30.0)
    for k in range(300):
        c = 30.0 + (k % 10) / 10
        assert sweep(det, 70, lobes=((c, 300.0),), noise=30.0, seed=k)
        errs.append(det.centre_q8 / 256 - c)
    m = sum(errs) / len(errs)
    sd = math.sqrt(sum((e - m) ** 2 for e in errs) / len(errs))
    assert abs(m) < 0.05 and sd < 0.4


def test_threshold_follows_the_noise() -> None:
    quiet = primed(noise=1.0)
    loud = primed(noise=20.0)
    assert loud.threshold() > 5 * quiet.threshold() - 20
    assert abs(loud.mad16 / 16 * 1.2533 - 20.0) < 4.0  # MAD -> sigma
    assert loud.fixed_thr == 0
    loud.fixed_thr = 500
    assert loud.threshold() == (loud.base16 >> 4) + 500


def test_no_lobe_no_bearing_and_spikes_ignored() -> None:
    det = primed(noise=2.0)
    assert not sweep(det, 80, lobes=(), noise=2.0)
    assert det.flags == M.Q_NONE and det.steer_q8 == -1
    det.begin()
    for i in range(80):
        det.add(900 if i == 40 else 3, i * 400, 0)  # a one-sample spike
    assert not det.finish()
    assert det.spikes >= 1


def test_saturated_lobe_is_flagged_and_centred() -> None:
    det = primed(noise=1.0)
    assert sweep(det, 80, lobes=((41.6, 5000.0),), noise=1.0, sat_at=4000.0)
    assert det.flags & M.Q_SATURATED
    assert abs(det.centre_q8 / 256 - 41.6) < 0.05


def test_two_lobes_are_flagged_multiple_and_the_stronger_chosen() -> None:
    det = primed(noise=1.0)
    assert sweep(det, 100, lobes=((25.2, 300.0), (70.0, 200.0)), noise=1.0)
    assert det.flags & M.Q_MULTIPLE
    assert abs(det.centre_q8 / 256 - 25.2) < 0.1
    # a much weaker second lobe (below half) is not "multiple"
    assert sweep(det, 100, lobes=((25.2, 300.0), (70.0, 100.0)), noise=1.0)
    assert not det.flags & M.Q_MULTIPLE


def test_the_same_lobe_at_both_ends_of_a_full_sweep_is_one_target() -> None:
    det = primed(noise=1.0)
    period = 200
    assert sweep(det, 240, lobes=((15.0, 300.0), (15.0 + period, 300.0)), noise=1.0,
                 period=period)
    assert not det.flags & M.Q_MULTIPLE
    assert sweep(det, 240, lobes=((15.0, 300.0), (15.0 + period, 300.0)), noise=1.0)
    assert det.flags & M.Q_MULTIPLE  # without the period they are two


def test_weak_lobe_is_flagged_weak() -> None:
    det = primed(noise=10.0)
    hits = weak = 0
    for k in range(40):
        if sweep(det, 80, lobes=((40.0, 60.0),), noise=10.0, seed=k):  # 6 sigma
            hits += 1
            weak += bool(det.flags & M.Q_WEAK)
    assert hits >= 10 and weak >= 0.8 * hits


def test_clipped_lobe_is_not_a_bearing_but_steers() -> None:
    det = primed(noise=1.0)
    assert not sweep(det, 40, lobes=((38.0, 300.0),), noise=1.0)
    assert det.clipped and det.steer_q8 >= 30 * 256  # toward the end that cut it


def test_lobe_centre_time_across_the_ticks_wrap() -> None:
    det = primed(noise=0.0)
    t0 = M.TICKS_MASK - 30 * 417  # the clock wraps in the middle of the lobe
    assert sweep(det, 80, lobes=((30.5, 300.0),), t0=t0)
    expect = (t0 + int(30.5 * 417)) & M.TICKS_MASK
    diff = ((det.t - expect + (1 << 29)) & M.TICKS_MASK) - (1 << 29)
    assert abs(diff) < 10


def test_overflowing_sweep_is_reported() -> None:
    det = PeakDetector(50)
    det.begin()
    for i in range(60):
        det.add(3, i, 0)
    assert det.overflow and det.n == 50


def test_integers_stay_small_for_the_widest_lobe() -> None:
    # the largest sums a 12-bit lobe can produce must stay below 2**30 (MicroPython small ints)
    det = primed(noise=0.0)
    big = []
    orig = det._centroid

    def watch(c, half, base):
        big.append(max(abs(v) for v in det.val[:det.n]) * (2 * half + 1) * (2 * half + 1))
        return orig(c, half, base)

    det._centroid = watch
    assert sweep(det, 200, lobes=((100.0, 8000.0),), sat_at=4095.0)
    assert big and max(big) < (1 << 30)


# ---------------------------------------------------------------- off-on-off triplets

def sweep3(det: PeakDetector, n: int, lobe=(40.3, 300.0), noise: float = 0.0, seed: int = 0,
           ambient=lambda t: 400.0, dt: int = 417, gap: int = 50, background=lambda i: 0.0,
           rail: float = 4095.0, miss=frozenset()) -> bool:
    """A sweep of off-on-off triplets: readings ``gap`` µs apart, ambient(t_us) light; the
    samples in ``miss`` are never read (the node was busy: ``add(0, t, F_MISS)``)."""
    rng = random.Random(seed)
    det.begin()

    def reading(x: float) -> int:
        return max(0, min(int(round(min(x, rail) + rng.gauss(0.0, noise))), 4095))

    for i in range(n):
        t = 1000 + i * dt
        if i in miss:
            det.add(0, (t + gap) & M.TICKS_MASK, F_MISS)
            continue
        s = background(i)
        if lobe is not None:
            s += lobe[1] * math.exp(-((i - lobe[0]) ** 2) / (2 * SIGMA * SIGMA))
        off1 = reading(ambient(t))
        on = reading(ambient(t + gap) + s)
        off2 = reading(ambient(t + 2 * gap))
        det.add3(off1, on, off2, (t + gap) & M.TICKS_MASK)
    return det.finish()


def primed3(noise: float = 2.0, **kw) -> PeakDetector:
    det = PeakDetector(2000)
    for k in range(3):
        sweep3(det, 80, lobe=None, noise=noise, seed=100 + k, **kw)
    return det


def test_a_linear_ambient_ramp_cancels_exactly() -> None:
    # 2 counts/µs (a 1000-count 100 Hz flicker at its steepest is 0.63): an on-off pair 50 µs
    # apart would be 100 counts off; the triplet's mean of the two offs is exact
    def ramp(t: float) -> float:  # rising through each step's triplet, back down between
        return 1000.0 + 2.0 * ((t - 1000) % 417)

    det = primed3(noise=0.0, ambient=ramp)
    assert sweep3(det, 80, ambient=ramp)
    assert abs(det.centre_q8 / 256 - 40.3) < 0.02
    assert 295 <= det.amp <= 302 and det.flags == M.Q_OK


def test_a_light_edge_between_readings_is_dropped_and_interpolated() -> None:
    # a PWM edge in one triplet: j = off2 - off1 jumps by 500; that sample is disturbed,
    # interpolated, and the lobe is still centred
    edge_t = 1000 + 39 * 417 + 70  # between the on and the second off of sample 39

    def light(t: float) -> float:
        return 400.0 + (500.0 if t >= edge_t and t < edge_t + 300 else 0.0)

    det = primed3(noise=1.0)
    assert sweep3(det, 80, noise=1.0, ambient=light, seed=7)
    assert det.flg[39] & 4 and det.disturbed >= 1
    assert abs(det.centre_q8 / 256 - 40.3) < 0.1
    # the same edge with the test switched off (an on-off-like error of -250 counts) would
    # split the lobe: the interpolated value sits between its neighbours
    assert min(det.val[38], det.val[40]) - 5 <= det.val[39] <= max(det.val[38], det.val[40]) + 5


def test_pwm_edges_while_priming_do_not_blind_the_detector() -> None:
    # 20 % 1 kHz PWM of 1000 counts from the first sample on: the noise estimate must stay at
    # the 2-count noise, or the threshold would rise above any lobe
    def pwm(t: float) -> float:
        return 400.0 + (1000.0 if (t % 1000.0) < 200.0 else 0.0)

    det = PeakDetector(2000)
    for k in range(4):
        sweep3(det, 200, lobe=None, noise=2.0, ambient=pwm, seed=k, dt=417)
    sigma_d = math.sqrt(1.5) * 2.0
    assert det.mad16 / 16 * 1.2533 < 1.5 * sigma_d, det.mad16
    assert det.jthr < 100, det.jthr
    assert sweep3(det, 80, noise=2.0, ambient=pwm, seed=9)
    assert abs(det.centre_q8 / 256 - 40.3) < 0.15


def test_a_missed_weak_lobe_does_not_inflate_the_noise() -> None:
    # a lobe at 4 sigma of d (below the 5-sigma threshold) in every 36-sample sector: the
    # noise estimate must not count it as noise (which would raise the threshold for good)
    noise = 10.0
    sigma_d = math.sqrt(1.5) * noise
    det = primed3(noise=noise)
    hits = 0
    for k in range(30):
        hits += sweep3(det, 36, lobe=(18.0, 4.0 * sigma_d), noise=noise, seed=200 + k)
    est = det.mad16 / 16 * 1.2533
    assert est < 1.15 * sigma_d, (est, sigma_d, hits)


def test_the_baseline_is_local_to_the_lobe() -> None:
    # a background that steps up by 30 counts half way round (the LED lighting a wall),
    # below the threshold: the lobe's baseline is its flanks' mean, so its amplitude is
    # right; the mean of the sweep outside the lobe would be 15 counts off
    det = primed3(noise=10.0)
    for k in range(3):
        assert sweep3(det, 200, lobe=(150.3, 300.0), noise=10.0, seed=k,
                      background=lambda i: 30.0 if i >= 100 else 0.0)
        assert abs(det.amp - 300) <= 8 + 10, det.amp  # the highest sample: noise on top
        assert abs(det.centre_q8 / 256 - 150.3) < 0.3
    det._outside_sum(140, 160, det.thr)
    assert 10 <= det._osum / det._ocnt <= 20  # the sweep's mean: the old baseline
    assert abs(det._flank_base(130, 170) - 30) <= 6


def test_the_rail_is_a_setting_and_ambient_saturation_is_flagged() -> None:
    det = primed3(noise=1.0)
    det.sat_level = 2990  # the amplifier saturates at 3000, below the ADC's top
    assert sweep3(det, 80, lobe=(40.3, 5000.0), noise=1.0, rail=3000.0)
    assert det.flags & M.Q_SATURATED and not det.flags & M.Q_AMBIENT
    assert abs(det.centre_q8 / 256 - 40.3) < 0.1
    # ambient light at the rail: the LED-off readings too
    det = primed3(noise=1.0, ambient=lambda t: 2700.0)
    det.sat_level = 2990
    assert sweep3(det, 80, lobe=(40.3, 600.0), noise=1.0, rail=3000.0,
                  ambient=lambda t: 2700.0 + (400.0 if 1000 + 38 * 417 < t < 1000 + 43 * 417
                                              else 0.0))
    assert det.flags & M.Q_AMBIENT and det.amb_samples > 0


def test_pwm_locked_to_the_step_rate_is_never_a_lobe() -> None:
    # 1 kHz PWM and a step every 1000 µs: the rising edge falls inside every triplet (between
    # the on and the second off reading); each j is the same, but it must not become the
    # reference: every sample is disturbed, none is a +-500-count "signal"
    def pwm(t: float) -> float:
        return 400.0 + (1000.0 if 75.0 <= (t % 1000.0) < 275.0 else 0.0)

    det = primed3(noise=2.0)
    for k in range(4):
        assert not sweep3(det, 120, lobe=None, noise=2.0, ambient=pwm, dt=1000, seed=k)
        assert det.disturbed >= 110
        assert max(abs(det.val[i]) for i in range(det.n)) < 20
    assert det.mad16 / 16 * 1.2533 < 4.0 and det.threshold() - (det.base16 >> 4) < 20


def test_samples_never_read_are_interpolated_and_flagged_missed_not_disturbed() -> None:
    # a node too busy for some of its sample slots (the Pico's loop): those samples are
    # interpolated like disturbed ones, but the bearing says MISSED, not DISTURBED (which
    # says the light jumped), and they do not count as disturbed
    det = primed3(noise=1.0)
    assert sweep3(det, 80, noise=1.0, seed=3, miss={38, 40, 41})
    assert det.flags & M.Q_MISSED and not det.flags & M.Q_DISTURBED
    assert det.missed == 3 and det.disturbed == 0
    assert abs(det.centre_q8 / 256 - 40.3) < 0.3
    # far from the lobe they leave its flags alone
    assert sweep3(det, 80, noise=1.0, seed=4, miss={5, 6, 70})
    assert det.flags == M.Q_OK and det.missed == 3


def test_pwm_with_missed_samples_is_flagged_for_each_cause() -> None:
    # 20 % 1 kHz PWM (its phase against the sweep differs from sweep to sweep) and every 3rd
    # slot missed (the Pico at stride 2 misses about that many): the lobe is still found and
    # centred; the PWM edges count as disturbed, the missed slots as missed, and a sweep with
    # more than half its samples unusable that way is not taken for "mostly disturbed"
    # (which would restart the reference)
    def pwm(phase: float):
        return lambda t: 400.0 + (1000.0 if ((t + phase) % 1000.0) < 200.0 else 0.0)

    det = primed3(noise=2.0, ambient=pwm(0.0))
    miss = frozenset(range(1, 80, 3))
    errs = []
    disturbed = 0
    for k in range(20):
        assert sweep3(det, 80, noise=2.0, ambient=pwm(137.0 * k), seed=20 + k, dt=833,
                      miss=miss)
        assert det.missed == len(miss)
        assert det.disturbed < 80 - len(miss)
        disturbed += det.disturbed
        errs.append(det.centre_q8 / 256 - 40.3)
    assert disturbed > 20 * 5  # about a fifth of the triplets read hold an edge
    # the same sweeps without the missed slots: sd 0.05 sample; with them 0.13 (interpolated)
    assert abs(sum(errs) / len(errs)) < 0.1
    assert math.sqrt(sum(e * e for e in errs) / len(errs)) < 0.25, errs


def test_priming_takes_the_median_change_of_the_triplets_read_only() -> None:
    # the first sweep's disturbance threshold is the median |change of off2 - off1| of its
    # first PRIME triplets; a missed sample has no change and must not enter the median as 0
    # (with a third of them missed, the threshold would sit too low)
    rng = random.Random(5)
    det = PeakDetector(200)
    det.begin()
    js = []
    for i in range(PRIME):
        if i % 3 == 1:
            det.add(0, i, F_MISS)
            continue
        off1 = 400 + round(rng.gauss(0.0, 6.0))
        on = 400 + round(rng.gauss(0.0, 6.0))
        off2 = 400 + round(rng.gauss(0.0, 6.0))
        js.append(off2 - off1)
        det.add3(off1, on, off2, i)
    changes = sorted([0] + [abs(b - a) for a, b in zip(js[:-1], js[1:], strict=True)])
    assert det.jmad16 == (changes[len(changes) >> 1] * 16 * 247) >> 8
    assert det.missed == PRIME - len(js)


def test_priming_with_every_other_slot_missed() -> None:
    # a busy node (the emulated Pico, main.py's node) can miss every other sample slot for a
    # while: the noise's first differences then pair each sample with the next one read, and
    # the detector primes in its first PRIME slots (it stayed blind otherwise: no two samples
    # read in a row, no MAD, the threshold at 32767 for every sweep after)
    det = PeakDetector(2000)
    sweep3(det, 80, lobe=None, noise=2.0, seed=3, miss=frozenset(range(1, 80, 2)))
    assert det.mad16 >= 0
    ref = primed3()
    assert 0.6 * ref.mad16 <= det.mad16 <= 1.6 * ref.mad16  # the same noise, 2 counts
    assert sweep3(det, 80, noise=2.0, seed=4, miss=frozenset(range(1, 80, 2)))
    assert abs(det.centre_q8 / 256 - 40.3) < 0.3


def test_priming_tries_again_when_its_first_slots_were_not_read() -> None:
    # the first PRIME slots of the first sweep all but missed (the node busy at the sweep's
    # start): the next PRIME samples prime it, in the same sweep
    det = PeakDetector(2000)
    miss = frozenset(range(PRIME - 2))
    sweep3(det, 2 * PRIME + 8, lobe=None, noise=2.0, seed=5, miss=miss)
    assert det.mad16 >= 0 and det.thr < 32767
    assert sweep3(det, 80, noise=2.0, seed=6)
    assert abs(det.centre_q8 / 256 - 40.3) < 0.1


@pytest.mark.parametrize("phase", [0.0, 100.0, 175.0, 350.0, 375.0, 600.0])
def test_a_pwm_edge_in_the_last_priming_triplet_is_not_the_reference(phase: float) -> None:
    # a fresh node's first sweep under 20 % 1 kHz PWM, a slot every 833 µs (the Pico at
    # stride 2): at these phases the 32nd triplet holds an edge. Its off2 - off1 (+-1000)
    # once became the reference: every steady triplet after it "disturbed", the edges' +-500
    # accepted, and a false lobe found with no target at all (the emulated Pico's first
    # bearings under PWM were 100-600 steps off). The reference now starts from the median.
    def pwm(t: float) -> float:
        return 400.0 + (1000.0 if ((t + phase) % 1000.0) < 200.0 else 0.0)

    det = PeakDetector(2000)
    assert not sweep3(det, 400, lobe=None, noise=2.0, ambient=pwm, seed=1, dt=833)
    assert det.disturbed < 0.35 * det.n  # the edges' share of the triplets (~0.24 here)
    assert abs(det._jref4 >> 2) < 20
    # and it still sees a lobe (the PWM's phase against the sweep moves on from sweep to
    # sweep; at some phases every lobe sample near the top holds an edge)
    found = []
    for k in range(4):
        if sweep3(det, 80, noise=2.0, seed=2 + k, dt=833,
                  ambient=lambda t, k=k: pwm(t + 211.0 * (k + 1))):
            found.append(det.centre_q8 / 256 - 40.3)
    assert len(found) >= 3 and max(abs(e) for e in found) < 0.5, found

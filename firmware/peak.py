"""Integer peak detection over one sweep of off-on-off photodiode samples.

Per step (``add3``, allocation-free, a few integer operations) the sweep takes three
readings, LED off, on, off, equally spaced in time, and stores

    d = on - (off1 + off2) / 2          (rounded; counts)

which cancels any ambient light that changes linearly over the triplet. A mains lamp's
flicker A sin(wt), readings D apart, leaves A (1 - cos wD) <= A (wD)^2 / 2 in d: 0.5 count
(100 Hz) or 0.7 count (120 Hz) for A = 1000 counts and D = 50 µs, where a single off-on
pair D apart keeps A w D, up to 31 (100 Hz) or 38 (120 Hz) counts. The noise is lower too:
var(d) = 1.5 sigma^2 against 2 sigma^2 for on - off.

A square edge (PWM-dimmed lighting) between two readings is not linear: it leaves +-J/2 in d.
It also shows in j = off2 - off1, which a smooth light changes only slowly from step to step:
a triplet whose j differs from the reference (an exponential average, weight 1/2, of the
accepted triplets' j: one noisy reference does not reject the next two) by more than
``jthr`` (3.2 sigma of that difference: 4 x its mean absolute value over past sweeps,
counted up to 2 jthr so the estimate is not cut short, which also follows a strong
flicker's curvature; at least 5 sigma of d from the noise estimate) is DISTURBED: it starts
no lobe, and its value is interpolated between its good neighbours. An edge too small to
trip it leaves at most jthr / 2 (about 2.3 sigma of d), under half the detection threshold.
A disturbed j never becomes the reference (the reference carries over from sweep to sweep;
after a sweep that was mostly disturbed it restarts at 0, a steady light's j): PWM locked to
the step rate, an edge in every triplet, leaves every sample disturbed (no bearing, never a
false one). A flicker that starts suddenly is followed as the threshold adapts to it (its
changes up to 2 jthr enter the statistics). False alarms on Gaussian noise: under 0.01 % of
the triplets (SimBoard, noise 2 and 23.6 counts).

Lobes: runs of samples above a noise-derived threshold (a run may dip below it for up to GAP
samples; a run shorter than MIN_RUN is a spike, not a lobe). At the end of the sweep
(``finish``): pick the strongest run, estimate its centre, timestamp it, and update the noise
estimate from the samples outside the lobe.

Centre estimate: an iterated, windowed centroid of the baseline-subtracted samples. The
window has a fixed half-width (from the run's width) and is re-centred on the previous
estimate with fractional edge weights, so it is symmetric about the centre to 1/256 sample.
Why a centroid and not a 3-point parabolic fit: the beam spans several steps (the default
sim beam has sigma = 2.7 steps), so the centroid uses every sample of the lobe and its noise
variance is several times lower than a fit through the top three samples; it is unbiased
for any symmetric beam profile (a parabola is exact only for a parabolic or, on the log of
the samples, a Gaussian top, and a log needs floats); a flat, saturated top does not
disturb it; and it needs only integer sums and one division.

Baseline: local, the mean of the two flanks' means (up to FLANK good samples either side of
the lobe's exclusion zone), so a background that varies around the turn does not bias it;
one flank if the other is cut off, else the smoothed sweep baseline.

Noise: the mean absolute deviation (MAD, 0.80 sigma for Gaussian noise) from the first
differences of the samples outside the lobe (|d[i+1] - d[i]| / sqrt 2: blind to a baseline
that drifts over the turn), subsampled to at most NOISE_SAMPLES per sweep, smoothed over
sweeps. A sweep with no lobe excludes the same zone around its largest sample, so a weak
lobe missed below the threshold does not inflate the noise (which would raise the threshold
and hide it for good). The detection threshold is baseline + K_THR * MAD (5 sigma) unless
CONFIG sets a fixed height ("thr"), and never below FLOOR counts.

Quality flags (protocol.messages Q_*), over the centroid's window: WEAK if the peak is below
8 sigma, SATURATED if an LED-on reading hit ``sat_level`` (the amplifier's rail, a setting:
it may be below the ADC's top), AMBIENT if an LED-off reading did, or read 0 (ambient light
saturates, or a flicker deeper than the light's mean: the difference is clipped there),
DISTURBED if two or more samples were interpolated
(one may be the noise's ~0.15 % false alarm rate of the 3.2-sigma test), MISSED if a sample
was never read (``add(0, t, F_MISS)``: the node was busy at that step; interpolated like a
disturbed one, but neither counted as disturbed nor in the disturbance statistics), MULTIPLE if
another lobe (not the same target seen again where a full sweep overlaps itself) reaches
half the chosen peak.

Integer ranges are kept inside MicroPython's small ints (|x| < 2**30) for samples up to
12 bits, lobes up to MAX_WINDOW samples wide. Positions here are sample indices; the caller
maps them to steps (``pos = start + direction * index``).
"""

try:
    from array import array
except ImportError:  # pragma: no cover
    array = None

from firmware.peakbase import (  # the constants' home: firmware.peakbase
    EDGE_EXTRA,
    F_AMB,
    F_DIST,
    F_GONE,
    F_MISS,
    F_SAT,
    FLANK,
    FLOOR,
    GAP,
    ITERATIONS,
    JFLOOR,
    MAX_RUNS,
    MAX_WINDOW,
    NOISE_SAMPLES,
    PRIME,
    XHALF,
    PeakSamples,
)
from protocol.messages import (
    Q_AMBIENT,
    Q_DISTURBED,
    Q_MISSED,
    Q_MULTIPLE,
    Q_NONE,
    Q_SATURATED,
    Q_WEAK,
)
from protocol.ticks import TICKS_MASK, const, ticks_diff

# the noise's first differences: a sample and the next one read, at most this many on
_PAIR_GAP = const(3)

# PeakDetector.h, the per-sample state of a primed sweep for firmware.fastpeak's machine code
# (the attributes of the same names are the truth outside a sweep: begin() loads them,
# finish() and the next begin() store them back)
_H_N = const(0)
_H_CAP = const(1)
_H_GOOD = const(2)
_H_VMAX = const(3)
_H_IMAX = const(4)
_H_OPEN = const(5)
_H_BELOW = const(6)
_H_CS = const(7)
_H_CE = const(8)
_H_CP = const(9)
_H_CDIP = const(10)
_H_CMUL = const(11)
_H_BASE = const(12)
_H_THR = const(13)
_H_JTHR = const(14)
_H_JCUT = const(15)
_H_JREF4 = const(16)
_H_JSUM = const(17)
_H_JCNT = const(18)
_H_SATL = const(19)
_H_NSAT = const(20)
_H_NAMB = const(21)
_H_NDIST = const(22)
_H_NDTOT = const(23)
_H_NMISS = const(24)
_H_LEN = const(25)
_H_NAMES = ("n", "capacity", "_good", "_vmax", "_imax", "_open", "_below", "_cs", "_ce", "_cp",
            "_cdip", "_cmul", "_base", "thr", "jthr", "_jcut", "_jref4", "_jsum", "_jcnt",
            "sat_level", "saturated_samples", "amb_samples", "disturbed", "disturbed_total",
            "missed")

try:  # machine code where the port has a native emitter (never on CPython, WebAssembly)
    from firmware.fastpeak import add_slot as _add_slot_native
except (ImportError, SyntaxError, ValueError):
    _add_slot_native = None


def _zeros(code, n):
    if array is not None:
        return array(code, [0] * n)
    return [0] * n


class PeakDetector(PeakSamples):
    """Detector state for sweeps of up to ``capacity`` samples; all buffers made here.

    Feed ``add3(off1, on, off2, t)`` per step (or ``add(d, t, flags)`` with a ready
    difference). After finish(): ``found`` (a usable bearing), ``centre_q8`` (sample index
    * 256), ``t`` (ticks at the centre), ``amp`` (counts), ``width`` (FWHM, samples),
    ``flags`` (Q_*), ``steer_q8`` (centre of the strongest lobe even if it was cut by the
    sweep's end, -1 if none), ``clipped`` (the strongest lobe touched the sweep's end).
    Per sweep: ``saturated_samples``, ``amb_samples``, ``disturbed``, ``missed`` (counts of
    flagged samples). ``sat_level``: a reading at or above it is at the rail (counts).
    """

    def __init__(self, capacity):
        self.capacity = capacity
        self.val = _zeros("h", capacity)
        self.tim = _zeros("i", capacity)
        self.flg = bytearray(capacity)
        self._pe = _zeros("h", PRIME)  # first sweep: |change of off2 - off1| per sample
        self._ps = _zeros("h", PRIME)  # and a copy to sort (its median)
        self._pj = _zeros("h", PRIME)  # and off2 - off1 itself (the reference's start)
        self._rs = _zeros("h", MAX_RUNS)   # run start index
        self._re = _zeros("h", MAX_RUNS)   # run end index (last sample above threshold)
        self._rp = _zeros("h", MAX_RUNS)   # run peak value
        self._rmul = bytearray(MAX_RUNS)  # the run has two maxima (merged lobes)
        self.base16 = 0     # baseline, counts * 16
        self.mad16 = -1     # noise MAD, counts * 16 (-1: not measured yet)
        self.jmad16 = -1    # mean |change of off2 - off1| of accepted steps, counts * 16
        self.fixed_thr = 0  # CONFIG "thr": fixed threshold height (0 = from the noise)
        self.sat_level = 4087
        self.thr = FLOOR
        self.jthr = 32767
        self._jcut = 65534
        self._jvalid = 0  # the reference is set (by the first triplet ever)
        self._jref4 = 0   # the reference off2 - off1 (an average of accepted ones), * 4
        self.n = 0
        self.overflow = False
        self.spikes = 0
        self.saturated_samples = 0
        self.amb_samples = 0
        self.disturbed = 0
        self.disturbed_total = 0  # since boot
        self.missed = 0  # samples of this sweep added as F_MISS
        self._xhalf = XHALF
        # called between the parts of the priming pass (ms on a board): Node.feed, which
        # tops the step queue up and sends a POLL slot's reply that is due (None: nothing)
        self.feed = None
        self._osum = 0  # results of _outside_sum (attributes, not a tuple: no allocation)
        self._ocnt = 0
        self._wkf = 0   # the centroid window's first and last sample
        self._wkl = -1
        # finish_begin/finish_more's state between parts: the part to do next (0: none),
        # the chosen run, the period, the lobe's zone, half-width, baseline, centroid ok
        self._fpart = 0
        self._fbest = -1
        self._fperiod = 0
        self._flo = 0
        self._fhi = 0
        self._fhalf = 0
        self._fbase = 0
        self._fok = False
        # the per-sample path in machine code (firmware.fastpeak), for primed sweeps
        self._native = _add_slot_native
        self.h = _zeros("i", _H_LEN)
        self._fast = False  # this sweep's state is in h (begin() .. finish())
        self._reset_result()
        self.begin()

    def _reset_result(self):
        self.found = False
        self.centre_q8 = 0
        self.t = 0
        self.amp = 0
        self.width = 0
        self.flags = Q_NONE
        self.steer_q8 = -1
        self.clipped = False

    def threshold(self):
        """Threshold (counts, absolute) used for the next sweep."""
        h = self.fixed_thr
        if h <= 0:
            h = FLOOR
            if self.mad16 > 0:
                k = (self.mad16 * 25) >> 6  # 6.25 MAD = 5 sigma, in counts
                if k > h:
                    h = k
        return (self.base16 >> 4) + h

    def jump_threshold(self):
        """Largest accepted change of off2 - off1 from one step to the next (counts)."""
        if self.mad16 < 0:
            return 32767  # not primed: nothing is rejected yet
        h = JFLOOR
        k = (self.mad16 * 25) >> 6  # 5 sigma of d = 3 sigma of the change
        if k > h:
            h = k
        if self.jmad16 > 0:
            k = self.jmad16 >> 2  # 4 mean |change| = 3.2 sigma (Gaussian)
            if k > h:
                h = k
        return h

    def begin(self):
        """Start a sweep."""
        if self._fast:
            self._store()  # a sweep dropped without finish(): its counts are the truth
        if self.n > 16 and self.disturbed * 2 > self.n:
            # most of the last sweep was disturbed: start the reference again from a steady
            # light's j (0), never from a measured one (PWM locked to the step rate would
            # put an edge in every triplet, and that j must not become the reference)
            self._jref4 = 0
        self.n = 0
        self.overflow = False
        self.last_end = -1  # end index of the last lobe closed in this sweep
        self._nruns = 0
        self._open = False
        self._below = 0
        self._cs = 0
        self._ce = 0
        self._cp = 0
        self._cdip = 0
        self._cmul = 0
        self._base = self.base16 >> 4
        self.saturated_samples = 0
        self.amb_samples = 0
        self.disturbed = 0
        self.missed = 0
        self._good = -1   # index of the last good (not disturbed) sample
        self._imax = -1   # index of the largest good sample
        self._vmax = -32768
        self._jsum = 0
        self._jcnt = 0
        self.thr = self.threshold() if self.mad16 >= 0 else 32767
        self.jthr = self.jump_threshold()
        self._jcut = self.jthr << 1
        if self._native is not None and self.mad16 >= 0 and self._jvalid:
            self._load()

    def _load(self):
        """This sweep's per-sample state into h, for the machine code (by name: the code of
        25 attribute copies each way cost the heap 2.5 KB of native code, once a sweep)."""
        h = self.h
        for i in range(_H_LEN):
            h[i] = getattr(self, _H_NAMES[i])
        h[_H_OPEN] = 1 if self._open else 0
        h[_H_CAP] = self.capacity
        self._fast = True

    def _store(self):
        """h back into the attributes (the sweep's end, or the plain path takes over)."""
        h = self.h
        for i in range(_H_LEN):
            if i < _H_BASE or i > _H_JCUT and i != _H_SATL:  # the rest are read only
                setattr(self, _H_NAMES[i], h[i])
        self._open = h[_H_OPEN] != 0
        self._fast = False

    def count(self):
        """Samples of this sweep so far (n, wherever the sweep's state is)."""
        return self.h[_H_N] if self._fast else self.n

    def add_slot(self, off1, on, off2, t, missed):
        """A sample slot: ``missed`` slots that passed unseen (``add(0, t, F_MISS)`` each),
        then the slot's triplet (``add3``). In machine code for a primed sweep where the port
        has it (firmware.fastpeak: 153 -> 56 µs a slot on the emulated Pico, firmware/README.md)."""
        if self._fast:
            r = self._native(self.h, self.val, self.tim, self.flg, off1, on, off2, t, missed)
            if r == 0:
                return
            h = self.h
            if r == 2:  # the open run ended with this sample
                self._close_run(h[_H_CS], h[_H_CE], h[_H_CP], h[_H_CMUL])
                return
            self._store()  # the sweep is full: the plain path (it counts the overflow)
        while missed > 0:  # (no range object: allocation-free on MicroPython)
            self.add(0, t, F_MISS)
            missed -= 1
        self.add3(off1, on, off2, t)

    def _update_jumps(self):
        """Smooth this sweep's mean |change of off2 - off1| into jmad16."""
        c = self._jcnt
        if c < 8:
            return
        m16 = (self._jsum << 4) // c
        if self.jmad16 < 0:
            self.jmad16 = m16
        else:
            self.jmad16 += (m16 - self.jmad16) >> 2

    def finish(self, period=0):
        """End the sweep: fill the result attributes; returns found.

        period: samples per full turn when the sweep overlaps itself (a full scan), so that
        the same lobe seen at both ends is not taken for a second target; 0 otherwise.
        In one call; ``finish_begin`` and ``finish_more`` are the same work in parts.
        """
        self.finish_begin(period)
        while self.finish_more():
            pass
        return self.found

    def finish_begin(self, period=0):
        """The first part of finish(): the sweep's state back, the strongest run chosen.
        ``finish_more()`` then does the rest a part a call (the baseline and the centroid;
        the noise update and the flags) and says whether parts are left, so that a caller
        with other work (firmware.sweeps on a board whose loop serves the bus between them:
        a sector sweep's finish cost ~1.2 ms in one piece on the emulated Pico, a full one
        ~3 ms) can do it in between. ``found`` is False until the last part."""
        if self._fast:
            self._store()
        if self._open:
            self._close()
        self._reset_result()
        n = self.n
        g = self._good
        if 0 <= g < n - 1:  # disturbed samples at the end: hold the last good one
            v = self.val[g]
            for k in range(g + 1, n):
                self.val[k] = v
        self._update_jumps()
        nr = self._nruns
        best = -1
        best_clipped = True
        for j in range(nr):
            cl = self._rs[j] <= GAP or self._re[j] >= n - 1 - GAP
            if best < 0 or (best_clipped and not cl) or (
                    cl == best_clipped and self._rp[j] > self._rp[best]):
                best = j
                best_clipped = cl
        self._fbest = best
        self._fperiod = period
        self._fpart = 3
        if best >= 0:
            self.clipped = best_clipped
            self._fpart = 1

    def finish_more(self):
        """The next part of the sweep's end (after finish_begin); True while parts are left."""
        part = self._fpart
        if part == 1:  # the baseline under the lobe and the centroid
            best = self._fbest
            best_clipped = self.clipped
            n = self.n
            rs = self._rs[best]
            re = self._re[best]
            half = ((re - rs + 1) >> 1) + EDGE_EXTRA
            if half > MAX_WINDOW:
                half = MAX_WINDOW
            c = (rs + re) << 7  # run midpoint, q8
            self.steer_q8 = c
            if best_clipped:
                # the lobe's centre is at or beyond the end where the sweep cut it
                if rs <= GAP and re < n - 1 - GAP:
                    self.steer_q8 = rs << 8
                elif re >= n - 1 - GAP and rs > GAP:
                    self.steer_q8 = re << 8
            lo = rs - half - GAP
            hi = re + half + GAP
            self._xhalf = ((re - rs + 1) >> 1) + half + GAP
            base = self._flank_base(lo, hi)
            ok = False
            if not best_clipped:
                ok = self._centroid(c, half, base)
            self._flo = lo
            self._fhi = hi
            self._fhalf = half
            self._fbase = base
            self._fok = ok
            self._fpart = 2
            return True
        self._fpart = 0
        if part == 3:
            # no lobe: leave out the zone around the largest sample all the same (a weak
            # lobe below the threshold must not count as noise)
            m = self._imax
            if m >= 0:
                self._update_noise(m - self._xhalf, m + self._xhalf)
            else:
                self._update_noise(-1, -1)
            return False
        if part != 2:
            return False
        self._update_noise(self._flo, self._fhi)
        if not self._fok:
            return False
        best = self._fbest
        half = self._fhalf
        base = self._fbase
        period = self._fperiod
        rs = self._rs[best]
        nr = self._nruns
        self.steer_q8 = self.centre_q8
        flags = 0
        if self._rmul[best]:
            flags |= Q_MULTIPLE
        flg = self.flg
        nd = 0
        nm = 0
        for k in range(self._wkf, self._wkl + 1):
            f = flg[k]
            if f:
                if f & F_SAT:
                    flags |= Q_SATURATED
                if f & F_AMB:
                    flags |= Q_AMBIENT
                if f & F_DIST:
                    nd += 1
                if f & F_MISS:
                    nm += 1
        if nd >= 2:  # one is the noise's ~0.15 % false alarm, interpolated at no cost
            flags |= Q_DISTURBED
        if nm:
            flags |= Q_MISSED
        if self.mad16 > 0 and (self.amp << 4) < 10 * self.mad16:  # < 8 sigma
            flags |= Q_WEAK
        bp = self._rp[best]
        for j in range(nr):
            if j == best or 2 * (self._rp[j] - base) < bp - base:
                continue
            sep = self._rs[j] - rs
            if sep < 0:
                sep = -sep
            if period > 0:
                dup = sep - period
                if dup < 0:
                    dup = -dup
                if dup <= half + GAP:
                    continue  # the same lobe, seen again across the sweep's overlap
            flags |= Q_MULTIPLE
        self.flags = flags
        self.found = True
        return False

    def _flank_base(self, lo, hi):
        """The local baseline: mean of the two flanks' means (up to FLANK good samples at
        most thr just outside [lo, hi]); one flank if the other is cut; else the smoothed."""
        val = self.val
        flg = self.flg
        thr = self.thr
        sl = 0
        cl = 0
        k = lo - 1
        stop = lo - FLANK
        if stop < 0:
            stop = 0
        while k >= stop:
            v = val[k]
            if v <= thr and not flg[k] & F_GONE:
                sl += v
                cl += 1
            k -= 1
        sr = 0
        cr = 0
        k = hi + 1
        stop = hi + FLANK
        if stop > self.n - 1:
            stop = self.n - 1
        while k <= stop:
            v = val[k]
            if v <= thr and not flg[k] & F_GONE:
                sr += v
                cr += 1
            k += 1
        if cl >= 3 and cr >= 3:
            return (sl * cr + sr * cl) // (2 * cl * cr)
        if cl >= 3:
            return sl // cl
        if cr >= 3:
            return sr // cr
        return self.base16 >> 4

    def _outside_sum(self, lo, hi, thr):
        """Sum and count (self._osum, self._ocnt) of up to NOISE_SAMPLES good samples outside
        [lo, hi] and at most thr; returns the sampling step used."""
        n = self.n
        outside = n - (hi - lo + 1) if lo >= 0 and hi < n else n
        step = outside // NOISE_SAMPLES + 1
        s = 0
        cnt = 0
        val = self.val
        flg = self.flg
        i = 0
        while i < n:
            if lo <= i <= hi:
                i = hi + 1
                continue
            v = val[i]
            if v <= thr and not flg[i] & F_GONE:
                s += v
                cnt += 1
            i += step
        self._osum = s
        self._ocnt = cnt
        return step

    def _update_noise(self, lo, hi, thr=None, replace=False):
        """Baseline (mean) and MAD (from first differences) of up to NOISE_SAMPLES good
        samples outside [lo, hi], at most thr."""
        n = self.n
        if n < 8:
            return
        if thr is None:
            thr = self.thr
        step = self._outside_sum(lo, hi, thr)
        cnt = self._ocnt
        if cnt < 8:
            return
        b16 = (self._osum << 4) // cnt
        val = self.val
        flg = self.flg
        a = 0
        na = 0
        i = 0
        last = n - 1
        while i < last:
            if lo - 1 <= i <= hi:
                i = hi + 1
                continue
            v = val[i]
            if v <= thr and not flg[i] & F_GONE:
                # with the next sample read, up to _PAIR_GAP on: missed slots between (a busy
                # node misses every other one at times) leave the spread of the difference
                # as it is (independent noise), and without them the node could stay unprimed
                j = i + 1
                while j < n and flg[j] & F_GONE and j - i < _PAIR_GAP:
                    j += 1
                if j < n and not flg[j] & F_GONE and not lo <= j <= hi:
                    w = val[j]
                    if w <= thr:
                        dv = w - v
                        a += dv if dv >= 0 else -dv
                        na += 1
            i += step
        if na < 8:
            return
        m16 = ((a << 4) // na * 181) >> 8  # |difference| / sqrt(2): one sample's MAD
        if replace or self.mad16 < 0:
            self.base16 = b16
            self.mad16 = m16
        else:
            self.base16 += (b16 - self.base16) >> 2
            self.mad16 += (m16 - self.mad16) >> 2

    def _centroid(self, c, half, base):
        """Iterated windowed centroid from c (q8); sets centre_q8, t, amp, width."""
        n = self.n
        val = self.val
        w0 = (half << 8) + 128
        top = (n << 8) - 128
        w = w0
        for _ in range(ITERATIONS):
            # the window, shrunk symmetrically where the sweep ends
            w = w0
            if c + 128 < w:
                w = c + 128
            if top - c < w:
                w = top - c
            if w < 640:
                return False  # not even 2.5 samples each side
            lo = c - w
            hi = c + w
            kf = ((lo - 128) >> 8) + 1
            kl = ((hi + 383) >> 8) - 1
            if kl >= n:
                kl = n - 1
            if kl - kf < 2:
                return False
            wf = (kf << 8) + 128 - lo
            if wf > 256:
                wf = 256
            wl = hi - (kl << 8) + 128
            if wl > 256:
                wl = 256
            m0 = ((val[kf] - base) * wf) >> 8
            sl = ((val[kl] - base) * wl) >> 8
            m0 += sl
            m1 = sl * (kl - kf)
            for k in range(kf + 1, kl):
                s = val[k] - base
                m0 += s
                m1 += s * (k - kf)
            if m0 <= 0:
                return False
            q = m1 // m0
            r = m1 - q * m0
            cn = ((kf + q) << 8) + ((r << 8) // m0)
            dc = cn - c
            c = cn
            if -2 <= dc <= 2:
                break
        if c + 128 < w:
            w = c + 128
        if top - c < w:
            w = top - c
        lo = c - w
        hi = c + w
        kf = ((lo - 128) >> 8) + 1
        kl = ((hi + 383) >> 8) - 1
        if kl >= n:
            kl = n - 1
        if kf < 0:
            kf = 0
        amp = 0
        for k in range(kf, kl + 1):
            s = val[k] - base
            if s > amp:
                amp = s
        width = 0
        for k in range(kf, kl + 1):
            if 2 * (val[k] - base) >= amp:
                width += 1
        i0 = c >> 8
        frac = c & 0xFF
        tim = self.tim
        t0 = tim[i0]
        if frac and i0 + 1 < n:
            t0 = (t0 + ((ticks_diff(tim[i0 + 1], t0) * frac) >> 8)) & TICKS_MASK
        self.centre_q8 = c
        self.t = t0
        self.amp = amp
        self.width = width
        self._wkf = kf
        self._wkl = kl
        return True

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

GAP = const(2)            # samples a lobe may dip below the threshold without ending
MIN_RUN = const(2)        # shorter runs are spikes
MAX_RUNS = const(8)       # runs remembered per sweep (the weakest is forgotten first)
MAX_WINDOW = const(60)    # largest centroid half-width, samples
EDGE_EXTRA = const(2)     # window half-width = half the run width + this
FLOOR = const(6)          # lowest threshold height above the baseline, counts
JFLOOR = const(8)         # lowest disturbance threshold (change of off2 - off1), counts
FLANK = const(8)          # samples per flank for the local baseline
XHALF = const(16)         # exclusion half-width around a sweep's maximum before any lobe
NOISE_SAMPLES = const(64)  # samples used for the noise estimate per sweep
PRIME = const(32)         # first sweep: samples that set the noise before detection starts
ITERATIONS = const(4)

# per-sample flags (PeakDetector.flg)
F_SAT = const(1)    # the LED-on reading was at the rail
F_AMB = const(2)    # an LED-off reading was at a rail (sat_level or 0)
F_DIST = const(4)   # disturbed: the ambient light jumped within the triplet (interpolated)
F_MISS = const(8)   # missed: no readings at this step, the node was busy (interpolated)
F_GONE = const(12)  # F_DIST | F_MISS: no reading to use here


def _zeros(code, n):
    if array is not None:
        return array(code, [0] * n)
    return [0] * n


class PeakDetector:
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
        self._osum = 0  # results of _outside_sum (attributes, not a tuple: no allocation)
        self._ocnt = 0
        self._wkf = 0   # the centroid window's first and last sample
        self._wkl = -1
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

    def _prime(self):
        # first sweep ever: the disturbance threshold from the median change of off2 - off1
        # and the reference from the median off2 - off1 (PWM edges among the first samples
        # must set neither), the samples whose off2 - off1 is over the threshold from the
        # reference marked disturbed; then baseline and MAD from the rest, then again
        # without the samples above 10 sigma (a lobe among them would inflate the noise)
        k = self.n
        pe = self._pe
        pj = self._pj
        flg = self.flg
        # median |x| * 1.18 = mean |x| (Gaussian), * 0.82: against the average reference
        # (sqrt(1 + 1/3) / sqrt(2) of the spread against the last triplet)
        self.jmad16 = (self._median_read(pe, k) * 16 * 247) >> 8
        # the reference from the median off2 - off1, not the last triplet's: a PWM edge in
        # the last one would make its +-J the reference, every steady triplet after it
        # "disturbed" and the edges' +-J/2 the accepted samples (false lobes)
        self._jref4 = self._median_read(pj, k) << 2
        h = self.jmad16 >> 2
        if h < JFLOOR:
            h = JFLOOR
        self._jsum = 0
        self._jcnt = 0
        ref = self._jref4 >> 2
        for i in range(k):
            if flg[i] & F_MISS:
                continue
            # each triplet against the reference (a change against the one before would
            # flag the steady triplet after an edge, and never an edge in the first one)
            e = pj[i] - ref
            if e < 0:
                e = -e
            if e > h:
                flg[i] |= F_DIST
                self.disturbed += 1
                self.disturbed_total += 1
            if e <= h << 1:
                self._jsum += e
                self._jcnt += 1
        self._refill()
        self._update_noise(-1, -1, 32767, True)
        self.thr = (self.base16 >> 4) + ((self.mad16 * 25) >> 5) + FLOOR
        self._update_noise(-1, -1, self.thr, True)
        self.thr = self.threshold()
        self.jthr = self.jump_threshold()
        self._jcut = self.jthr << 1

    def _median_read(self, src, k):
        """Median of src[i] over the first k samples that were read (a missed sample has no
        triplet); 0 if none was. Insertion sort into _ps, once per boot (priming)."""
        ps = self._ps
        flg = self.flg
        m = 0
        for i in range(k):
            if flg[i] & F_MISS:
                continue
            v = src[i]
            j = m
            while j > 0 and ps[j - 1] > v:
                ps[j] = ps[j - 1]
                j -= 1
            ps[j] = v
            m += 1
        return ps[m >> 1] if m else 0

    def _refill(self):
        """Interpolate every disturbed sample so far between its good neighbours (priming:
        they were marked afterwards); the largest good sample found again."""
        val = self.val
        flg = self.flg
        g = -1
        self._vmax = -32768
        self._imax = -1
        for i in range(self.n):
            if flg[i] & F_GONE:
                continue
            d = val[i]
            if g < i - 1:
                self._fill(g, i, d)
            g = i
            if d > self._vmax:
                self._vmax = d
                self._imax = i
        self._good = g

    def add3(self, off1, on, off2, t):
        """One step's triplet of readings (counts): LED off, on, off; t = the on reading's
        ticks. Flags the rail and a jump of the ambient light (see the module docstring)."""
        f = 0
        sl = self.sat_level
        if on >= sl:
            f = F_SAT
        if off1 >= sl or off2 >= sl or off1 <= 0 or off2 <= 0:
            f |= F_AMB  # at either rail: the difference is clipped
        j = off2 - off1
        if not self._jvalid:
            self._jref4 = j << 2
            self._jvalid = 1
        e = j - (self._jref4 >> 2)
        if e < 0:
            e = -e
        if self.mad16 < 0:  # priming: every change kept for the median (see _prime),
            i = self.n      # against the last triplet only (an edge spoils two, not more)
            if i < PRIME:
                self._pe[i] = e
                self._pj[i] = j
            self._jref4 = j << 2
        else:
            if e <= self._jcut:  # the statistics: cut at 2 jthr (~6 sigma), not biased
                self._jsum += e
                self._jcnt += 1
            if e > self.jthr:
                f |= F_DIST  # the reference stays: a disturbed j never becomes it
            else:
                self._jref4 += ((j << 2) - self._jref4) >> 1
        self.add((on + on - off1 - off2 + 1) >> 1, t, f)

    def add(self, d, t, f=0):
        """One sample: d = LED-on minus LED-off (counts), t = ticks, f = F_* flags (1: the
        LED-on reading was at the rail)."""
        i = self.n
        if i >= self.capacity:
            self.overflow = True
            return
        val = self.val
        self.tim[i] = t
        self.flg[i] = f
        self.n = i + 1
        if f:
            if f & F_SAT:
                self.saturated_samples += 1
            if f & F_AMB:
                self.amb_samples += 1
            if f & F_GONE:
                if f & F_DIST:
                    self.disturbed += 1
                    self.disturbed_total += 1
                else:
                    self.missed += 1
                val[i] = self._base  # a placeholder until the next good sample
                if i == PRIME - 1 and self.mad16 < 0:
                    self._prime()
                return
        val[i] = d
        g = self._good
        if g < i - 1:
            self._fill(g, i, d)
        self._good = i
        if d > self._vmax:
            self._vmax = d
            self._imax = i
        if i == PRIME - 1 and self.mad16 < 0:
            self._prime()
        if d > self.thr:
            if self._open:
                self._below = 0
                self._ce = i
                if d > self._cp:
                    self._cp = d
                self._valley(d)
            else:
                self._open = True
                self._below = 0
                self._cs = i
                self._ce = i
                self._cp = d
                self._cdip = 0
                self._cmul = 0
        elif self._open:
            self._valley(d)
            self._below += 1
            if self._below > GAP:
                self._close()

    def _fill(self, g, i, d):
        """Disturbed samples g+1 .. i-1: linear between the good samples g and i (value d);
        before the first good sample, d itself."""
        val = self.val
        if g < 0:
            for k in range(i):
                val[k] = d
            return
        v0 = val[g]
        span = i - g
        dv = d - v0
        for k in range(1, span):
            val[g + k] = v0 + (dv * k) // span

    def _valley(self, d):
        # a fall below 30 % of the run's peak, then a rise above 70 % of it: two lobes
        # merged into one run (hysteresis wide enough that noise on a skirt does not trip it)
        h = d - self._base
        p = self._cp - self._base
        if self._cdip:
            if 10 * h > 7 * p:
                self._cmul = 1
        elif 10 * h < 3 * p:
            self._cdip = 1

    def _close(self):
        self._open = False
        if self._ce - self._cs + 1 < MIN_RUN:
            self.spikes += 1
            return
        self.last_end = self._ce
        k = self._nruns
        if k >= MAX_RUNS:
            # full: replace the weakest if this one is stronger
            w = 0
            for j in range(1, MAX_RUNS):
                if self._rp[j] < self._rp[w]:
                    w = j
            if self._rp[w] >= self._cp:
                return
            k = w
        else:
            self._nruns = k + 1
        self._rs[k] = self._cs
        self._re[k] = self._ce
        self._rp[k] = self._cp
        self._rmul[k] = self._cmul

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
        """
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
        if best < 0:
            # no lobe: leave out the zone around the largest sample all the same (a weak
            # lobe below the threshold must not count as noise)
            m = self._imax
            if m >= 0:
                self._update_noise(m - self._xhalf, m + self._xhalf)
            else:
                self._update_noise(-1, -1)
            return False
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
        self.clipped = best_clipped
        lo = rs - half - GAP
        hi = re + half + GAP
        self._xhalf = ((re - rs + 1) >> 1) + half + GAP
        base = self._flank_base(lo, hi)
        ok = False
        if not best_clipped:
            ok = self._centroid(c, half, base)
        self._update_noise(lo, hi)
        if not ok:
            return False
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
        return True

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
            w = val[i + 1]
            if v <= thr and w <= thr and not (flg[i] | flg[i + 1]) & F_GONE:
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

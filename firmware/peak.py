"""Integer peak detection over one sweep of LED-on minus LED-off photodiode samples.

Per sample (``add``, allocation-free, a few integer operations): store the sample and its
time, and track runs of samples above a noise-derived threshold (a run may dip below it for
up to GAP samples; a run shorter than MIN_RUN is a spike, not a lobe). At the end of the
sweep (``finish``): pick the strongest run, estimate its centre, timestamp it, and update the
noise estimate from the samples outside the lobe.

Centre estimate: an iterated, windowed centroid of the baseline-subtracted samples. The
window has a fixed half-width (from the run's width) and is re-centred on the previous
estimate with fractional edge weights, so it is symmetric about the centre to 1/256 sample.
Why a centroid and not a 3-point parabolic fit: the beam spans several steps (the default
sim beam has sigma = 2.7 steps), so the centroid uses every sample of the lobe and its noise
variance is several times lower than a fit through the top three samples; it is unbiased
for any symmetric beam profile (a parabola is exact only for a parabolic or, on the log of
the samples, a Gaussian top, and a log needs floats); a flat, saturated top does not
disturb it; and it needs only integer sums and one division.

Noise: the baseline (mean) and noise (mean absolute deviation, MAD) of the samples outside
the lobe window, subsampled to at most NOISE_SAMPLES per sweep, are smoothed over sweeps.
The detection threshold is baseline + K_THR * MAD (5 sigma for Gaussian noise, MAD = 0.80
sigma) unless CONFIG sets a fixed height ("thr"), and never below FLOOR counts.

Quality flags (protocol.messages Q_*): WEAK if the peak is below 8 sigma, SATURATED if an
LED-on reading in the lobe hit the ADC's top, MULTIPLE if another lobe (not the same target
seen again where a full sweep overlaps itself) reaches half the chosen peak.

Integer ranges are kept inside MicroPython's small ints (|x| < 2**30) for samples up to
12 bits, lobes up to MAX_WINDOW samples wide. Positions here are sample indices; the caller
maps them to steps (``pos = start + direction * index``).
"""

try:
    from array import array
except ImportError:  # pragma: no cover
    array = None

from protocol.messages import Q_MULTIPLE, Q_NONE, Q_SATURATED, Q_WEAK
from protocol.ticks import TICKS_MASK, const, ticks_diff

GAP = const(2)            # samples a lobe may dip below the threshold without ending
MIN_RUN = const(2)        # shorter runs are spikes
MAX_RUNS = const(8)       # runs remembered per sweep (the weakest is forgotten first)
MAX_WINDOW = const(60)    # largest centroid half-width, samples
EDGE_EXTRA = const(2)     # window half-width = half the run width + this
FLOOR = const(6)          # lowest threshold height above the baseline, counts
NOISE_SAMPLES = const(64)  # samples used for the noise estimate per sweep
PRIME = const(32)         # first sweep: samples that set the noise before detection starts
ITERATIONS = const(4)


def _zeros(code, n):
    if array is not None:
        return array(code, [0] * n)
    return [0] * n


class PeakDetector:
    """Detector state for sweeps of up to ``capacity`` samples; all buffers made here.

    After finish(): ``found`` (a usable bearing), ``centre_q8`` (sample index * 256),
    ``t`` (ticks at the centre), ``amp`` (counts), ``width`` (FWHM, samples), ``flags``
    (Q_*), ``steer_q8`` (centre of the strongest lobe even if it was cut by the sweep's end,
    -1 if none), ``clipped`` (the strongest lobe touched the sweep's end).
    """

    def __init__(self, capacity):
        self.capacity = capacity
        self.val = _zeros("h", capacity)
        self.tim = _zeros("i", capacity)
        self._rs = _zeros("h", MAX_RUNS)   # run start index
        self._re = _zeros("h", MAX_RUNS)   # run end index (last sample above threshold)
        self._rp = _zeros("h", MAX_RUNS)   # run peak value
        self._rsat = bytearray(MAX_RUNS)
        self._rmul = bytearray(MAX_RUNS)  # the run has two maxima (merged lobes)
        self.base16 = 0     # baseline, counts * 16
        self.mad16 = -1     # noise MAD, counts * 16 (-1: not measured yet)
        self.fixed_thr = 0  # CONFIG "thr": fixed threshold height (0 = from the noise)
        self.thr = FLOOR
        self.n = 0
        self.overflow = False
        self.spikes = 0
        self.saturated_samples = 0
        self._osum = 0  # results of _outside_sum (attributes, not a tuple: no allocation)
        self._ocnt = 0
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

    def begin(self):
        """Start a sweep."""
        self.n = 0
        self.overflow = False
        self.last_end = -1  # end index of the last lobe closed in this sweep
        self._nruns = 0
        self._open = False
        self._below = 0
        self._cs = 0
        self._ce = 0
        self._cp = 0
        self._csat = 0
        self._cdip = 0
        self._cmul = 0
        self._base = self.base16 >> 4
        self.saturated_samples = 0
        self.thr = self.threshold() if self.mad16 >= 0 else 32767

    def _prime(self):
        # first sweep ever: baseline and MAD from the samples so far, then again without the
        # samples above 10 sigma (a lobe among them would inflate the noise)
        self._update_noise(-1, -1, 32767, True)
        self.thr = (self.base16 >> 4) + ((self.mad16 * 25) >> 5) + FLOOR
        self._update_noise(-1, -1, self.thr, True)
        self.thr = self.threshold()

    def add(self, d, t, sat):
        """One sample: d = LED-on minus LED-off (counts), t = ticks, sat = 1 if clipped."""
        i = self.n
        if i >= self.capacity:
            self.overflow = True
            return
        self.val[i] = d
        self.tim[i] = t
        self.n = i + 1
        if sat:
            self.saturated_samples += 1
        if i == PRIME - 1 and self.mad16 < 0:
            self._prime()
        if d > self.thr:
            if self._open:
                self._below = 0
                self._ce = i
                if d > self._cp:
                    self._cp = d
                if sat:
                    self._csat = 1
                self._valley(d)
            else:
                self._open = True
                self._below = 0
                self._cs = i
                self._ce = i
                self._cp = d
                self._csat = sat
                self._cdip = 0
                self._cmul = 0
        elif self._open:
            self._valley(d)
            self._below += 1
            if self._below > GAP:
                self._close()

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
        self._rsat[k] = self._csat
        self._rmul[k] = self._cmul

    def finish(self, period=0):
        """End the sweep: fill the result attributes; returns found.

        period: samples per full turn when the sweep overlaps itself (a full scan), so that
        the same lobe seen at both ends is not taken for a second target; 0 otherwise.
        """
        if self._open:
            self._close()
        self._reset_result()
        n = self.n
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
        base = self._outside_base(rs - half - GAP, re + half + GAP)
        ok = False
        if not best_clipped:
            ok = self._centroid(c, half, base)
        self._update_noise(rs - half - GAP, re + half + GAP)
        if not ok:
            return False
        self.steer_q8 = self.centre_q8
        flags = 0
        if self._rsat[best]:
            flags |= Q_SATURATED
        if self._rmul[best]:
            flags |= Q_MULTIPLE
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

    def _outside_sum(self, lo, hi, thr):
        """Sum and count (self._osum, self._ocnt) of up to NOISE_SAMPLES samples outside
        [lo, hi] and at most thr; returns the sampling step used."""
        n = self.n
        outside = n - (hi - lo + 1) if lo >= 0 and hi < n else n
        step = outside // NOISE_SAMPLES + 1
        s = 0
        cnt = 0
        val = self.val
        i = 0
        while i < n:
            if lo <= i <= hi:
                i = hi + 1
                continue
            v = val[i]
            if v <= thr:
                s += v
                cnt += 1
            i += step
        self._osum = s
        self._ocnt = cnt
        return step

    def _outside_base(self, lo, hi):
        """Mean of up to NOISE_SAMPLES samples outside [lo, hi] and below the threshold."""
        self._outside_sum(lo, hi, self.thr)
        if self._ocnt < 8:
            return self.base16 >> 4
        return self._osum // self._ocnt

    def _update_noise(self, lo, hi, thr=None, replace=False):
        """Baseline and MAD of up to NOISE_SAMPLES samples outside [lo, hi], at most thr."""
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
        a = 0
        i = 0
        while i < n:
            if lo <= i <= hi:
                i = hi + 1
                continue
            v = val[i]
            if v <= thr:
                dv = (v << 4) - b16
                a += dv if dv >= 0 else -dv
            i += step
        m16 = a // cnt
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
        return True

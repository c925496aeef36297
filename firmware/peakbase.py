"""The peak detector's constants and its plain per-sample path: ``add3`` and ``add`` and what
they call (the fill of interpolated samples, a lobe's run and valley, its close, the first
sweep's priming), the reference the machine code of firmware.fastpeak is held to. The
algorithm is drawn in firmware.peak's docstring; firmware.peak.PeakDetector (the per-sweep
part, native code on the board) inherits these. Native code on the board too (as bytecode
each call's frame took a heap block: firmware/build.py), where they run only in the first
sweep (the priming), an overflowing one and a lobe's close; everything on CPython and the
WebAssembly port.
"""

from protocol.ticks import const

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
# (a power of 2: priming that finds too few samples read tries again on the next PRIME)
ITERATIONS = const(4)

# per-sample flags (PeakDetector.flg)
F_SAT = const(1)    # the LED-on reading was at the rail
F_AMB = const(2)    # an LED-off reading was at a rail (sat_level or 0)
F_DIST = const(4)   # disturbed: the ambient light jumped within the triplet (interpolated)
F_MISS = const(8)   # missed: no readings at this step, the node was busy (interpolated)
F_GONE = const(12)  # F_DIST | F_MISS: no reading to use here


class PeakSamples:
    """PeakDetector's per-sample methods (its state: firmware.peak.PeakDetector)."""

    def _prime(self):
        # first sweep ever: the disturbance threshold from the median change of off2 - off1
        # and the reference from the median off2 - off1 (PWM edges among the first samples
        # must set neither), the samples whose off2 - off1 is over the threshold from the
        # reference marked disturbed; then baseline and MAD from the rest, then again
        # without the samples above 10 sigma (a lobe among them would inflate the noise).
        # The triplets are the last PRIME (w0 ..); if too few samples were read for the MAD
        # (the node was busy: missed slots), mad16 stays -1 and the next PRIME try again
        # (a node whose every sweep began busy stayed blind otherwise)
        k = self.n
        w0 = k - PRIME
        feed = self.feed  # the node's, between the parts (it takes ms: the step queue)
        pe = self._pe
        pj = self._pj
        flg = self.flg
        # median |x| * 1.18 = mean |x| (Gaussian), * 0.82: against the average reference
        # (sqrt(1 + 1/3) / sqrt(2) of the spread against the last triplet)
        self.jmad16 = (self._median_read(pe, w0) * 16 * 247) >> 8
        if feed is not None:
            feed()
        # the reference from the median off2 - off1, not the last triplet's: a PWM edge in
        # the last one would make its +-J the reference, every steady triplet after it
        # "disturbed" and the edges' +-J/2 the accepted samples (false lobes)
        self._jref4 = self._median_read(pj, w0) << 2
        if feed is not None:
            feed()
        h = self.jmad16 >> 2
        if h < JFLOOR:
            h = JFLOOR
        self._jsum = 0
        self._jcnt = 0
        ref = self._jref4 >> 2
        for i in range(w0, k):
            if flg[i] & F_MISS:
                continue
            # each triplet against the reference (a change against the one before would
            # flag the steady triplet after an edge, and never an edge in the first one)
            e = pj[i - w0] - ref
            if e < 0:
                e = -e
            if e > h:
                flg[i] |= F_DIST
                self.disturbed += 1
                self.disturbed_total += 1
            if e <= h << 1:
                self._jsum += e
                self._jcnt += 1
        if feed is not None:
            feed()
        self._refill()
        if feed is not None:
            feed()
        lo = -1 if w0 == 0 else 0  # the noise from this window's samples alone
        hi = w0 - 1
        self._update_noise(lo, hi, 32767, True)
        if self.mad16 < 0:
            return
        if feed is not None:
            feed()
        self.thr = (self.base16 >> 4) + ((self.mad16 * 25) >> 5) + FLOOR
        self._update_noise(lo, hi, self.thr, True)
        self.thr = self.threshold()
        self.jthr = self.jump_threshold()
        self._jcut = self.jthr << 1

    def _median_read(self, src, w0):
        """Median of src[i] over the PRIME samples from w0 that were read (a missed sample has
        no triplet); 0 if none was. Insertion sort into _ps, at priming."""
        ps = self._ps
        flg = self.flg
        m = 0
        for i in range(PRIME):
            if flg[w0 + i] & F_MISS:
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
            i = self.n & (PRIME - 1)  # against the last triplet only (an edge spoils two)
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
                if self.mad16 < 0 and i & (PRIME - 1) == PRIME - 1:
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
        if self.mad16 < 0 and i & (PRIME - 1) == PRIME - 1:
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
        self._close_run(self._cs, self._ce, self._cp, self._cmul)

    def _close_run(self, cs, ce, cp, cmul):
        """Record the run cs..ce (peak cp, two maxima: cmul) that has just ended."""
        if ce - cs + 1 < MIN_RUN:
            self.spikes += 1
            return
        self.last_end = ce
        k = self._nruns
        if k >= MAX_RUNS:
            # full: replace the weakest if this one is stronger
            w = 0
            for j in range(1, MAX_RUNS):
                if self._rp[j] < self._rp[w]:
                    w = j
            if self._rp[w] >= cp:
                return
            k = w
        else:
            self._nruns = k + 1
        self._rs[k] = cs
        self._re[k] = ce
        self._rp[k] = cp
        self._rmul[k] = cmul

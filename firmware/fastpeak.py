"""Native (``@micropython.viper``) per-sample path of firmware.peak.PeakDetector: a slot's
missed samples and its off-on-off triplet (``add`` of each, ``add3``'s ambient-jump test, the
fill of interpolated samples, the open lobe's run and valley), with typed pointers into the
detector's buffers and its hot state (``PeakDetector.h``, the _H_* indices of firmware.peak).
Only boards with a native emitter load this module (the rp2 port, from the ``-march=armv6m``
.mpy that `make firmware` builds); everywhere else the import fails and the detector keeps its
plain methods (firmware.peakbase), which are the reference: tests/firmware/test_viper_twins.py
runs this source on CPython (pointer stand-ins) and tests/rp2040/test_rp2040_fastpeak.py the
machine code on the emulated Pico against them.

Only a primed detector's sweep comes here (PeakDetector.begin: after the first sweep's
priming), so neither the priming nor the reference's start is handled. Returns 0 (done),
1 (nothing done: the sweep would overflow; the detector's plain path takes over) or 2 (done,
and the open run has just ended: the caller records it, PeakDetector._close_run).

The _H_* indices, as literals (viper needs them so: a constant imported from another module
is a Python object): 0 n, 1 capacity, 2 good, 3 vmax, 4 imax, 5 open, 6 below, 7 cs, 8 ce,
9 cp, 10 cdip, 11 cmul, 12 base, 13 thr, 14 jthr, 15 jcut, 16 jref4, 17 jsum, 18 jcnt,
19 sat_level, 20 saturated, 21 ambient, 22 disturbed, 23 disturbed_total, 24 missed.
``val`` is an array('h') (a ptr16 reads it unsigned: sign-extended here), ``tim`` 'i', ``flg``
a bytearray.
"""

import micropython


@micropython.viper
def add_slot(h, val, tim, flg, off1: int, on: int, off2: int, t: int, missed: int) -> int:
    H = ptr32(h)  # noqa: F821 - viper's pointer types
    V = ptr16(val)  # noqa: F821
    T = ptr32(tim)  # noqa: F821
    F = ptr8(flg)  # noqa: F821
    n = H[0]
    if n + missed + 1 > H[1]:
        return 1
    base = H[12]
    # the slots that passed unseen: add(0, t, F_MISS) each (a placeholder value)
    while missed > 0:
        T[n] = t
        F[n] = 8
        V[n] = base
        n += 1
        H[24] += 1
        missed -= 1
    # add3: the rails, the ambient jump j = off2 - off1 against the reference
    f = 0
    sl = H[19]
    if on >= sl:
        f = 1
    if off1 >= sl or off2 >= sl or off1 <= 0 or off2 <= 0:
        f |= 2
    j = off2 - off1
    jref4 = H[16]
    e = j - (jref4 >> 2)
    if e < 0:
        e = 0 - e
    if e <= H[15]:
        H[17] += e
        H[18] += 1
    if e > H[14]:
        f |= 4
    else:
        H[16] = jref4 + (((j << 2) - jref4) >> 1)
    d = (on + on - off1 - off2 + 1) >> 1
    # add(d, t, f)
    i = n
    T[i] = t
    F[i] = f
    H[0] = i + 1
    if f:
        if f & 1:
            H[20] += 1
        if f & 2:
            H[21] += 1
        if f & 12:
            if f & 4:
                H[22] += 1
                H[23] += 1
            else:
                H[24] += 1
            V[i] = base
            return 0
    V[i] = d
    g = H[2]
    if g < i - 1:
        # _fill: the samples since the last good one, linear from it to d
        if g < 0:
            k = 0
            while k < i:
                V[k] = d
                k += 1
        else:
            v0 = int(V[g])
            if v0 >= 32768:
                v0 -= 65536
            span = i - g
            dv = d - v0
            k = 1
            while k < span:
                x = dv * k
                if x >= 0:
                    q = x // span
                else:
                    q = 0 - ((span - 1 - x) // span)  # floor, as Python's //
                V[g + k] = v0 + q
                k += 1
    H[2] = i
    if d > H[3]:
        H[3] = d
        H[4] = i
    if d > H[13]:
        if H[5]:
            H[6] = 0
            H[8] = i
            if d > H[9]:
                H[9] = d
        else:
            H[5] = 1
            H[6] = 0
            H[7] = i
            H[8] = i
            H[9] = d
            H[10] = 0
            H[11] = 0
            return 0
    elif H[5] == 0:
        return 0
    # _valley(d) of the open run
    hh = d - base
    p = H[9] - base
    if H[10]:
        if 10 * hh > 7 * p:
            H[11] = 1
    elif 10 * hh < 3 * p:
        H[10] = 1
    if d <= H[13]:
        b = H[6] + 1
        H[6] = b
        if b > 2:  # GAP
            H[5] = 0
            return 2
    return 0

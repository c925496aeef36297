"""The paper's estimator in integers: min-S pair triangulation and a constant-velocity Kalman
filter with fixed R (Joseph form), for CPython, MicroPython and a Pico. No floats, no numpy.

    ip = IntPose(beacons_q16, r_q22, q_q22, v0var_q22)   # setup (may allocate, big ints ok)
    ip.epoch(dt_us, bearings_bau, fresh_mask)             # steady state: small ints only
    ip.valid, ip.x[0], ip.x[1]                            # pose, Q16 grid units
    ip.pair_i, ip.pair_j, ip.s                            # chosen pair and its S (Q12)

One epoch = predict the state dt_us ahead, triangulate every pair of fresh bearings, take the
pair with the least sensitivity S, and feed its fix to the filter (or start the filter from it).

Formats (Qn = value * 2**n; "gu" = grid units; BAU = binary angle units, a turn = 2**24):

    quantity                     format      range enforced               |int| bound
    bearing θ                    BAU         [0, 2**24)  (masked)          2**24
    sin, cos (table + interp.)   Q14         [-1, 1]                       2**14
    beacon / fix / state x, y    Q16 gu      beacons |c| <= 128 gu         2**23 / 2**25
    D = B2 - B1                  Q16 gu      |D| <= 362 gu                 2**25
    sin(θ2 - θ1) = u1 x u2       Q14         products Q28, |.| <= 2**29    2**14
    t1, t2 (ray lengths)         Q16 gu      0 < t <= T_MAX = 256 gu       2**24
    ρ = t / sin(θ2 - θ1)         Q12 gu/rad  |ρ| <= RHO_MAX = 4096         2**24
    Jacobian entries, S          Q12 gu/rad  <= sqrt(2) RHO_MAX            2**25
    velocity vx, vy              Q16 gu/s    |v| <= V_LIM = 64 gu/s        2**22
    dt                           Q15 s       0 < dt < 1 s (DT_MAX_US)      2**15
    P (every entry), R, q        Q22         diag P <= P_LIM = 32 (gu, s)  2**27 (2**29 in
                                                                           predict)
    gain k                       Q10 1/s     |k| <= K_LIM = 16             2**14
    innovation y                 Q16 gu      |y| <= Y_MAX = 16 gu          2**20

Where could 32 bits (a MicroPython small int: -2**30 .. 2**30 - 1 on the RP2040) overflow,
and what stops it:
- Products of a Q16/Q22 value (up to 2**30) with a Q14/Q10 factor (< 2**15) would; they go
  through `mul`, which splits the first factor into 15-bit halves: two products < 2**30 each,
  and the result is exactly round(a * b / 2**s) (the same integer a big-int product gives).
- Ratios (t = (D x u) / sin, ρ = t / sin) are long divisions in two steps (integer part, then
  the remainder scaled), after a comparison that bounds the quotient (T_MAX, RHO_MAX): a pair
  beyond either bound is singular (rays nearly parallel, fix too far), like S > S_MAX in the
  float code. t <= R_MIN (fix on or behind a beacon) is singular too.
- S = hypot of two Q12 values: both are shifted right until below 2**14 before squaring.
- The Kalman filter: every P entry obeys |P_ij| <= sqrt(P_ii P_jj) <= P_LIM (P is PSD) after
  the guard at the end of predict, which drops the track (valid = False, restart from the next
  fix) when a diagonal entry passes P_LIM, a position passes X_LIM or a speed V_LIM, or when
  dt >= 1 s. From a guarded P and dt < 1 s, predict stays below (sqrt(P00) + sqrt(P22))**2
  <= 4 P_LIM = 2**29. The update is two scalar updates (R = L D L^T, pivoted so |l| <= 1:
  the measurements z_a and z_b - l z_a are independent with variances d0, d1). For a scalar
  update with g = P h and s = h^T P h + d, the optimal gain k* = g / s gives |k*_i g_j| <=
  sqrt(P_ii P_jj), so every term of the Joseph form (I - k h^T) P (I - k h^T)^T + d k k^T is
  bounded by 2 P_LIM. A gain is clamped to K_LIM (only ever smaller in magnitude than k*,
  which keeps those bounds, and the Joseph form stays the exact covariance of the gain used,
  and no diagonal entry can grow). An innovation beyond Y_MAX restarts the track from the fix.
- An aligned fix (epoch's ``age``, session 12) updates with h = e_a − l e_o − G_a v: |G| <=
  G_LIM = 0.125 s (else the plain update), so |h|_1 <= 2.25, |g_i| <= 2.25 P_LIM and
  s <= 6.07 P_LIM < 2**30; the ages (< AGE_MAX_US, Q15 s < 2**13) keep G's products < 2**27.
- Tables and constants are built from integers once (setup may use big ints); the steady
  state uses small ints only and allocates nothing (tested with micropython.heap_lock() on the
  WebAssembly port, whose small ints are 31-bit like the RP2040's, and on the emulated Pico).
  Checked on CPython too: tests/firmware/test_intpose_ranges.py runs every operation on ints
  that fail outside -2**30 .. 2**30 - 1 (hypothesis), tests/bench/intpose_bench.py 10**6
  bearing sets. The largest intermediate seen is 2**29.
The board's hot path (fix, predict, _scalar, _scalar_g) has `mul` written out in place and
the updates unrolled; the comments there give the measured cost.
Same inputs give the same integers on CPython and MicroPython: only +, -, *, //, >>, &, and
comparisons of ints, whose semantics (floor division, arithmetic shift) the two share.
"""

from array import array

from protocol.ticks import const

BAU_BITS = const(24)
BAU_MASK = const((1 << 24) - 1)
QUARTER = const(1 << 22)            # BAU in a quarter turn
_TBITS = const(10)                  # table: 2**10 intervals per quarter turn
_FBITS = const(12)                  # BAU per table interval: 2**12
_FMASK = const((1 << 12) - 1)
ONE14 = const(1 << 14)              # 1.0 in Q14
POS_Q = const(16)                   # positions, Q16 grid units
P_Q = const(22)                     # covariances, Q22
S_Q = const(12)                     # ρ, Jacobian, S: Q12 grid units per radian
K_Q = const(10)                     # gains, Q10
COORD_LIM = const(128 << 16)        # |beacon coordinate| <= 128 gu
T_MAX_SHIFT = const(10)             # |t| <= |sin| << 10 (Q16 / Q14): t <= 256 gu
RHO_MAX_SHIFT = const(14)           # |t| <= |sin| << 14: |ρ| <= 4096 gu/rad
R_MIN = const(64)                   # a fix closer than 1/1024 gu to a beacon is singular
P_LIM = const(32 << 22)             # 32 gu², (gu/s)² or gu²/s: a track beyond is dropped
X_LIM = const(512 << 16)            # |x|, |y| <= 512 gu
V_LIM = const(64 << 16)             # |vx|, |vy| <= 64 gu/s
Y_MAX = const(16 << 16)             # |innovation| <= 16 gu, else restart from the fix
K_LIM = const(16383)                # |gain| < 16 /s (Q10)
DT_MAX_US = const(999000)           # a step of 1 s or more drops the track
G_LIM = const(2048)                 # |G| entries <= 0.125 s (Q14): else the fix goes in plain
AGE_MAX_US = const(262144)          # an older aligned bearing: the fix goes in plain

# π * 2**60, to build the table from integers alone (the same on every interpreter).
_PI_Q60 = 3622009729038561421
_SIN = None


def _build_table():
    """sin(π/2 · i / 1024) in Q14 for i = 0..1024, by a Taylor series in Q60 integers."""
    t = array("h", [0] * ((1 << _TBITS) + 1))
    for i in range((1 << _TBITS) + 1):
        x = _PI_Q60 * i >> (_TBITS + 1)        # Q60 radians, <= π/2
        x2 = x * x >> 60
        term = x
        acc = x
        for n in range(1, 12):                 # x**23 / 23! < 2**-60 for x <= π/2
            term = -term * x2 // ((2 * n) * (2 * n + 1)) >> 60
            acc += term
        t[i] = (acc + (1 << 45)) >> 46
    return t


def sin_table():
    """The quarter-wave Q14 sine table (built on first use)."""
    global _SIN
    if _SIN is None:
        _SIN = _build_table()
    return _SIN


def isin(a):
    """sin of a BAU angle, Q14 (table of 1025 points, linear interpolation)."""
    tab = _SIN
    a &= BAU_MASK
    q = a >> 22
    r = a & (QUARTER - 1)
    if q & 1:
        r = QUARTER - r
    i = r >> _FBITS
    f = r & _FMASK
    v = tab[i]
    if f:
        v += ((tab[i + 1] - v) * f + (1 << (_FBITS - 1))) >> _FBITS
    return -v if q & 2 else v


def icos(a):
    """cos of a BAU angle, Q14."""
    return isin(a + QUARTER)


def mul(a, b, s):
    """round(a * b / 2**s) for |a| < 2**30, |b| < 2**15, 1 <= s <= 15, without a product
    of more than 30 bits (a is split into a >> 15 and its low 15 bits)."""
    return (((a >> 15) * b) << (15 - s)) + (((a & 32767) * b + (1 << (s - 1))) >> s)


def isqrt(n, x=32768):
    """floor(sqrt(n)) for 0 <= n < 2**30 (Newton from x, which must be >= sqrt(n))."""
    if n < 2:
        return n
    while True:
        y = (x + n // x) >> 1
        if y >= x:
            return x
        x = y


def ihypot(a, b):
    """sqrt(a² + b²) for 0 <= a, b < 2**30: both shifted below 2**14 first (13-bit precision
    at worst)."""
    e = 0
    while a >= 16384 or b >= 16384:
        a >>= 1
        b >>= 1
        e += 1
    # max + min / 2 >= hypot: Newton starts within 12% and takes 2-3 steps
    return isqrt(a * a + b * b, (a + (b >> 1) if a >= b else b + (a >> 1)) + 1) << e


def _ldiv(n, d, sh):
    """floor(n * 2**sh / d) exactly, in two steps (integer part, then the remainder scaled):
    with 0 < |d| <= 2**14 and |n / d| <= 2**14 (the callers check it first) nothing passes
    2**28."""
    q0 = n // d
    return (q0 << sh) + (((n - q0 * d) << sh) // d)


class IntPose:
    """Min-S pair fix → constant-velocity Kalman filter, fixed R, all in integers.

    th passed to fix()/epoch() may hold any small ints (masked to BAU); dt_us >= 0.
    beacons: list of (x, y) Q16 grid units (N >= 2, distinct, |coordinate| <= 128 gu).
    r: (r00, r01, r11) the fixed R_c, Q22 gu² (positive definite, diagonal <= P_LIM).
    q: white-acceleration density, Q22 gu²/s³ (0 <= q <= 16 gu²/s³).
    v0var: prior velocity variance per axis at a track's start, Q22 (gu/s)² (<= P_LIM).
    norm: "inf" (the seed's S) or "fro" (Frobenius norm of the pair's Jacobian).

    After epoch(): valid, x (list [x, y, vx, vy], Q16), P (flat 4×4 list, Q22), pair_i,
    pair_j (-1 if no fix this epoch), s (Q12, -1 if none), and counters: restarts (innovation
    beyond Y_MAX), dropped (guard), clamped (gains clamped to K_LIM).
    """

    def __init__(self, beacons, r, q, v0var, norm="inf"):
        sin_table()
        n = len(beacons)
        if n < 2:
            raise ValueError("need at least 2 beacons")
        bx = []
        by = []
        for b in beacons:
            x, y = int(b[0]), int(b[1])
            if not (-COORD_LIM <= x <= COORD_LIM and -COORD_LIM <= y <= COORD_LIM):
                raise ValueError("beacon coordinates must be within 128 grid units of 0")
            for k in range(len(bx)):
                if bx[k] == x and by[k] == y:
                    raise ValueError("duplicate beacons %d and %d" % (k, len(bx)))
            bx.append(x)
            by.append(y)
        if norm not in ("inf", "fro"):
            raise ValueError("unknown sensitivity norm %r (inf or fro)" % (norm,))
        self.fro = norm == "fro"
        self.n = n
        self.bx = bx
        self.by = by
        pi = []
        pj = []
        for i in range(n):
            for j in range(i + 1, n):
                pi.append(i)
                pj.append(j)
        self.pi = pi
        self.pj = pj
        self.m = len(pi)
        # D = B2 − B1 of every pair, split into 15-bit halves once (for the inlined mul)
        self.dxh = [(bx[pj[m]] - bx[pi[m]]) >> 15 for m in range(len(pi))]
        self.dxl = [(bx[pj[m]] - bx[pi[m]]) & 32767 for m in range(len(pi))]
        self.dyh = [(by[pj[m]] - by[pi[m]]) >> 15 for m in range(len(pi))]
        self.dyl = [(by[pj[m]] - by[pi[m]]) & 32767 for m in range(len(pi))]
        r00, r01, r11 = int(r[0]), int(r[1]), int(r[2])
        if not (r00 > 0 and r11 > 0 and r00 * r11 > r01 * r01):
            raise ValueError("R must be positive definite")
        if r00 > P_LIM or r11 > P_LIM:
            raise ValueError("R's variances must be at most 32 gu² (Q22 %d)" % P_LIM)
        # R = L D Lᵀ, pivoted so the larger variance goes first and |l| <= 1.
        if r00 >= r11:
            a, raa, rbb = 0, r00, r11
        else:
            a, raa, rbb = 1, r11, r00
        self.ia = a
        self.ib = 1 - a
        num = r01 << 14
        self.lq = (num + raa // 2) // raa if num >= 0 else -((-num + raa // 2) // raa)
        self.d0 = raa
        self.d1 = rbb - mul(r01, self.lq, 14)
        if self.d1 <= 0:
            raise ValueError("R is too close to singular for Q22")
        self.r = (r00, r01, r11)
        q, v0var = int(q), int(v0var)
        if not (0 <= q <= (16 << 22)):
            raise ValueError("q must be within 0..16 gu²/s³")
        if not (0 < v0var <= P_LIM):
            raise ValueError("v0var must be within (0, 32] (gu/s)²")
        self.q = q
        self.v0var = v0var
        # per-epoch scratch, allocated once
        self.c = [0] * n
        self.sn = [0] * n
        self.x = [0, 0, 0, 0]
        self.P = [0] * 16
        self.gm = [0] * 4           # G (update_g), Q14 s
        self.reset()

    def reset(self):
        """Forget the track."""
        self.valid = False
        self.pair_i = -1
        self.pair_j = -1
        self.s = -1
        self.fx = 0
        self.fy = 0
        self.restarts = 0
        self.dropped = 0
        self.clamped = 0
        self.updates = 0
        self.g_updates = 0          # of them with H = [I, −G] (epoch's age)
        for i in range(4):
            self.x[i] = 0
        for i in range(16):
            self.P[i] = 0

    # -- triangulation ------------------------------------------------------------------------
    def fix(self, th, fresh):
        """Min-S pair fix from bearings th (N BAU ints) where bit i of `fresh` is set.

        Sets fx, fy (Q16), s (Q12) and pair_i, pair_j; returns True if some pair is
        non-singular (pair -1 and s -1 otherwise)."""
        # Board hot path: `mul(a, b, s)` written out in place (the same integers), the
        # baselines' halves precomputed, sin and cos from one quadrant decomposition. Measured
        # on the emulated Pico (tests/bench/intpose_pico_bench.py, bytecode): one epoch took
        # 5345 µs with mul calls, 3487 µs with fix and predict written out, 2718 µs with the
        # update unrolled too; 1703 µs as native code (mpy-cross -X emit=native).
        c = self.c
        sn = self.sn
        tab = _SIN
        for i in range(self.n):
            if (fresh >> i) & 1:
                # isin(a) and icos(a) = isin(a + QUARTER) from one quadrant decomposition
                a = th[i] & BAU_MASK
                q = a >> 22
                r = a & (QUARTER - 1)
                if q & 1:
                    r = QUARTER - r
                j = r >> _FBITS
                f = r & _FMASK
                v = tab[j]
                if f:
                    v += ((tab[j + 1] - v) * f + (1 << (_FBITS - 1))) >> _FBITS
                r = QUARTER - r
                j = r >> _FBITS
                f = r & _FMASK
                w = tab[j]
                if f:
                    w += ((tab[j + 1] - w) * f + (1 << (_FBITS - 1))) >> _FBITS
                sn[i] = -v if q & 2 else v
                c[i] = -w if (q + 1) & 2 else w
        best = -1
        best_s = 0
        best_t = 0
        pi = self.pi
        pj = self.pj
        dxh = self.dxh
        dxl = self.dxl
        dyh = self.dyh
        dyl = self.dyl
        fro = self.fro
        for m in range(self.m):
            i = pi[m]
            j = pj[m]
            if not ((fresh >> i) & 1 and (fresh >> j) & 1):
                continue
            c1 = c[i]
            s1 = sn[i]
            c2 = c[j]
            s2 = sn[j]
            s21 = (c1 * s2 - s1 * c2 + 8192) >> 14      # sin(θ2 − θ1), Q14
            if s21 == 0:
                continue
            xh = dxh[m]
            xl = dxl[m]
            yh = dyh[m]
            yl = dyl[m]
            # D × u2 = t1 sin(θ2 − θ1) and D × u1 = t2 sin(θ2 − θ1), Q16 (D = B2 − B1)
            n1 = (((xh * s2) << 1) + ((xl * s2 + 8192) >> 14)
                  - ((yh * c2) << 1) - ((yl * c2 + 8192) >> 14))
            n2 = (((xh * s1) << 1) + ((xl * s1 + 8192) >> 14)
                  - ((yh * c1) << 1) - ((yl * c1 + 8192) >> 14))
            sa = s21 if s21 > 0 else -s21
            lim = sa << T_MAX_SHIFT
            if n1 > lim or n1 < -lim or n2 > lim or n2 < -lim:
                continue
            q0 = n1 // s21                              # t = n / sin, Q16 (see _ldiv)
            t1 = (q0 << 14) + (((n1 - q0 * s21) << 14) // s21)
            q0 = n2 // s21
            t2 = (q0 << 14) + (((n2 - q0 * s21) << 14) // s21)
            if t1 <= R_MIN or t2 <= R_MIN:
                continue
            lim = sa << RHO_MAX_SHIFT
            if t1 > lim or t2 > lim:
                continue
            q0 = t1 // s21                              # ρ = t / sin, Q12 gu/rad
            r1 = (q0 << 10) + (((t1 - q0 * s21) << 10) // s21)
            q0 = t2 // s21
            r2 = (q0 << 10) + (((t2 - q0 * s21) << 10) // s21)
            if r1 < 0:
                r1 = -r1
            if r2 < 0:
                r2 = -r2
            if fro:                                     # |∂n/∂θ1| = ρ1, |∂n/∂θ2| = ρ2
                s = ihypot(r1, r2)
            else:
                # ∂n/∂θ1 = ρ1 u2, ∂n/∂θ2 = −ρ2 u1: the seed's inf-norm rows
                h1 = r1 >> 15
                l1 = r1 & 32767
                h2 = r2 >> 15
                l2 = r2 & 32767
                v = c2 if c2 > 0 else -c2
                ax = ((h1 * v) << 1) + ((l1 * v + 8192) >> 14)
                v = c1 if c1 > 0 else -c1
                v = ((h2 * v) << 1) + ((l2 * v + 8192) >> 14)
                if v > ax:
                    ax = v
                v = s2 if s2 > 0 else -s2
                ay = ((h1 * v) << 1) + ((l1 * v + 8192) >> 14)
                v = s1 if s1 > 0 else -s1
                v = ((h2 * v) << 1) + ((l2 * v + 8192) >> 14)
                if v > ay:
                    ay = v
                if best >= 0 and (ax >= best_s or ay >= best_s):
                    continue  # S >= max(ax, ay) (to ihypot's truncation): not taken
                s = ihypot(ax, ay)
            if best < 0 or s < best_s:
                best = m
                best_s = s
                best_t = t1
        if best < 0:
            self.pair_i = -1
            self.pair_j = -1
            self.s = -1
            return False
        i = pi[best]
        self.pair_i = i
        self.pair_j = pj[best]
        self.s = best_s
        self.fx = self.bx[i] + mul(best_t, c[i], 14)
        self.fy = self.by[i] + mul(best_t, sn[i], 14)
        return True

    # -- Kalman filter ------------------------------------------------------------------------
    def predict(self, dt_us):
        """Constant-velocity prediction dt_us ahead; the guard may drop the track."""
        if not self.valid or dt_us == 0:
            return
        if dt_us < 0:
            raise ValueError("dt_us must be >= 0")
        if dt_us >= DT_MAX_US:
            self._drop()
            return
        f = (dt_us * 512 + 7812) // 15625               # dt, Q15 s (2**15 / 10**6 = 512/15625)
        x = self.x
        P = self.P
        # mul(a, f, 15) written out: (a >> 15) * f + (((a & 32767) * f + 16384) >> 15)
        v = x[2]
        x[0] += (v >> 15) * f + (((v & 32767) * f + 16384) >> 15)
        v = x[3]
        x[1] += (v >> 15) * f + (((v & 32767) * f + 16384) >> 15)
        v = self.q
        qc = (v >> 15) * f + (((v & 32767) * f + 16384) >> 15)       # q dt
        t2 = (qc >> 15) * f + (((qc & 32767) * f + 16384) >> 15)     # q dt²
        qb = (t2 + 1) >> 1                                            # q dt² / 2
        qa = ((t2 >> 15) * f + (((t2 & 32767) * f + 16384) >> 15) + 1) // 3   # q dt³ / 3
        p22 = P[10]
        p23 = P[11]
        p33 = P[15]
        p02 = P[2]
        p12 = P[6]
        p13 = P[7]
        n02 = p02 + (p22 >> 15) * f + (((p22 & 32767) * f + 16384) >> 15)
        n03 = P[3] + (p23 >> 15) * f + (((p23 & 32767) * f + 16384) >> 15)
        n12 = p12 + (p23 >> 15) * f + (((p23 & 32767) * f + 16384) >> 15)
        n13 = p13 + (p33 >> 15) * f + (((p33 & 32767) * f + 16384) >> 15)
        n00 = (P[0] + (p02 >> 15) * f + (((p02 & 32767) * f + 16384) >> 15)
               + (n02 >> 15) * f + (((n02 & 32767) * f + 16384) >> 15) + qa)
        n01 = (P[1] + (p12 >> 15) * f + (((p12 & 32767) * f + 16384) >> 15)
               + (n03 >> 15) * f + (((n03 & 32767) * f + 16384) >> 15))
        n11 = (P[5] + (p13 >> 15) * f + (((p13 & 32767) * f + 16384) >> 15)
               + (n13 >> 15) * f + (((n13 & 32767) * f + 16384) >> 15) + qa)
        n02 += qb
        n13 += qb
        P[0] = n00
        P[1] = P[4] = n01
        P[2] = P[8] = n02
        P[3] = P[12] = n03
        P[5] = n11
        P[6] = P[9] = n12
        P[7] = P[13] = n13
        P[10] = p22 + qc
        P[15] = p33 + qc
        if (n00 > P_LIM or n11 > P_LIM or P[10] > P_LIM or P[15] > P_LIM
                or x[0] > X_LIM or x[0] < -X_LIM or x[1] > X_LIM or x[1] < -X_LIM
                or x[2] > V_LIM or x[2] < -V_LIM or x[3] > V_LIM or x[3] < -V_LIM):
            self._drop()

    def _drop(self):
        self.valid = False
        self.dropped += 1

    def start(self, fx, fy):
        """Start the track at the fix (Q16) with P = diag(R, v0var, v0var)."""
        x = self.x
        P = self.P
        x[0] = fx
        x[1] = fy
        x[2] = 0
        x[3] = 0
        for i in range(16):
            P[i] = 0
        r = self.r
        P[0] = r[0]
        P[1] = P[4] = r[1]
        P[5] = r[2]
        P[10] = P[15] = self.v0var
        self.valid = True

    def update(self, fx, fy):
        """Kalman update with the fix (Q16): two scalar Joseph-form updates. Returns False
        (and restarts the track at the fix) if an innovation exceeds Y_MAX."""
        a = self.ia
        b = self.ib
        za = fx if a == 0 else fy
        zb = fy if a == 0 else fx
        if not self._scalar(a, b, 0, za, self.d0):
            self.restarts += 1
            self.start(fx, fy)
            return False
        lq = self.lq
        if not self._scalar(b, a, lq, zb - mul(za, lq, 14), self.d1):
            self.restarts += 1
            self.start(fx, fy)
            return False
        self.updates += 1
        return True

    def _scalar(self, a, o, lq, z, d):
        """Update with the scalar z = hᵀx + noise of variance d, h = e_a − lq e_o (lq Q14).

        Joseph form: B = (I − k hᵀ) P = P − k gᵀ (g = P h), P⁺ = B (I − k hᵀ)ᵀ + d k kᵀ
        = B + (d k − B h) kᵀ, only the upper triangle computed (P⁺ is symmetric)."""
        # Board hot path, unrolled, every mul(a, b, s) written out in place (the same
        # integers): 3487 -> 2718 µs per epoch on the emulated Pico against 4 × 4 loops with
        # mul calls (see fix()).
        P = self.P
        x = self.x
        if lq:
            v = x[o]
            y = z - x[a] + ((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)
            v = P[o]
            g0 = P[a] - ((((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)))
            v = P[4 + o]
            g1 = P[4 + a] - ((((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)))
            v = P[8 + o]
            g2 = P[8 + a] - ((((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)))
            v = P[12 + o]
            g3 = P[12 + a] - ((((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)))
            ga = g1 if a else g0
            go = g1 if o else g0
            s = ga - (((go >> 15) * lq << 1) + (((go & 32767) * lq + 8192) >> 14)) + d
        else:
            y = z - x[a]
            g0 = P[a]
            g1 = P[4 + a]
            g2 = P[8 + a]
            g3 = P[12 + a]
            ga = g1 if a else g0
            go = 0
            s = ga + d
        if y > Y_MAX or y < -Y_MAX:
            return False
        # k = g / s in Q10: s normalised into [2**14, 2**15), g shifted alike
        sh = 0
        sn = s
        while sn >= 32768:
            sn >>= 1
            sh += 1
        while sn < 16384:
            sn <<= 1
            sh -= 1
        if (g0 if g0 >= 0 else -g0) >> 4 >= s:       # |k| >= 16: clamped
            k0 = K_LIM if g0 > 0 else -K_LIM
            self.clamped += 1
        elif sh >= 0:
            k0 = ((((g0 >> sh) << 11) // sn) + 1) >> 1
        else:
            k0 = ((((g0 << -sh) << 11) // sn) + 1) >> 1
        if (g1 if g1 >= 0 else -g1) >> 4 >= s:       # |k| >= 16: clamped
            k1 = K_LIM if g1 > 0 else -K_LIM
            self.clamped += 1
        elif sh >= 0:
            k1 = ((((g1 >> sh) << 11) // sn) + 1) >> 1
        else:
            k1 = ((((g1 << -sh) << 11) // sn) + 1) >> 1
        if (g2 if g2 >= 0 else -g2) >> 4 >= s:       # |k| >= 16: clamped
            k2 = K_LIM if g2 > 0 else -K_LIM
            self.clamped += 1
        elif sh >= 0:
            k2 = ((((g2 >> sh) << 11) // sn) + 1) >> 1
        else:
            k2 = ((((g2 << -sh) << 11) // sn) + 1) >> 1
        if (g3 if g3 >= 0 else -g3) >> 4 >= s:       # |k| >= 16: clamped
            k3 = K_LIM if g3 > 0 else -K_LIM
            self.clamped += 1
        elif sh >= 0:
            k3 = ((((g3 >> sh) << 11) // sn) + 1) >> 1
        else:
            k3 = ((((g3 << -sh) << 11) // sn) + 1) >> 1
        yh = y >> 15
        yl = y & 32767
        x[0] += (yh * k0 << 5) + ((yl * k0 + 512) >> 10)
        x[1] += (yh * k1 << 5) + ((yl * k1 + 512) >> 10)
        x[2] += (yh * k2 << 5) + ((yl * k2 + 512) >> 10)
        x[3] += (yh * k3 << 5) + ((yl * k3 + 512) >> 10)
        gah = ga >> 15
        gal = ga & 32767
        goh = go >> 15
        gol = go & 32767
        dh = d >> 15
        dl = d & 32767
        # e = d k − B h, with B_ia = P_ia − k_i g_a (and B_io = P_io − k_i g_o)
        if lq:
            v = P[o] - ((goh * k0 << 5) + ((gol * k0 + 512) >> 10))
            e0 = ((dh * k0 << 5) + ((dl * k0 + 512) >> 10) - P[a]
                  + ((gah * k0 << 5) + ((gal * k0 + 512) >> 10))
                  + (((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)))
            v = P[4 + o] - ((goh * k1 << 5) + ((gol * k1 + 512) >> 10))
            e1 = ((dh * k1 << 5) + ((dl * k1 + 512) >> 10) - P[4 + a]
                  + ((gah * k1 << 5) + ((gal * k1 + 512) >> 10))
                  + (((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)))
            v = P[8 + o] - ((goh * k2 << 5) + ((gol * k2 + 512) >> 10))
            e2 = ((dh * k2 << 5) + ((dl * k2 + 512) >> 10) - P[8 + a]
                  + ((gah * k2 << 5) + ((gal * k2 + 512) >> 10))
                  + (((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)))
            v = P[12 + o] - ((goh * k3 << 5) + ((gol * k3 + 512) >> 10))
            e3 = ((dh * k3 << 5) + ((dl * k3 + 512) >> 10) - P[12 + a]
                  + ((gah * k3 << 5) + ((gal * k3 + 512) >> 10))
                  + (((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)))
        else:
            e0 = ((dh * k0 << 5) + ((dl * k0 + 512) >> 10) - g0
                  + ((gah * k0 << 5) + ((gal * k0 + 512) >> 10)))
            e1 = ((dh * k1 << 5) + ((dl * k1 + 512) >> 10) - g1
                  + ((gah * k1 << 5) + ((gal * k1 + 512) >> 10)))
            e2 = ((dh * k2 << 5) + ((dl * k2 + 512) >> 10) - g2
                  + ((gah * k2 << 5) + ((gal * k2 + 512) >> 10)))
            e3 = ((dh * k3 << 5) + ((dl * k3 + 512) >> 10) - g3
                  + ((gah * k3 << 5) + ((gal * k3 + 512) >> 10)))
        g0h = g0 >> 15
        g0l = g0 & 32767
        e0h = e0 >> 15
        e0l = e0 & 32767
        g1h = g1 >> 15
        g1l = g1 & 32767
        e1h = e1 >> 15
        e1l = e1 & 32767
        g2h = g2 >> 15
        g2l = g2 & 32767
        e2h = e2 >> 15
        e2l = e2 & 32767
        g3h = g3 >> 15
        g3l = g3 & 32767
        e3h = e3 >> 15
        e3l = e3 & 32767
        # P⁺_ij = B_ij + e_i k_j = P_ij − g_j k_i + e_i k_j
        v = (P[0] - ((g0h * k0 << 5) + ((g0l * k0 + 512) >> 10)) + (e0h * k0 << 5)
             + ((e0l * k0 + 512) >> 10))
        P[0] = v
        v = (P[1] - ((g1h * k0 << 5) + ((g1l * k0 + 512) >> 10)) + (e0h * k1 << 5)
             + ((e0l * k1 + 512) >> 10))
        P[1] = P[4] = v
        v = (P[2] - ((g2h * k0 << 5) + ((g2l * k0 + 512) >> 10)) + (e0h * k2 << 5)
             + ((e0l * k2 + 512) >> 10))
        P[2] = P[8] = v
        v = (P[3] - ((g3h * k0 << 5) + ((g3l * k0 + 512) >> 10)) + (e0h * k3 << 5)
             + ((e0l * k3 + 512) >> 10))
        P[3] = P[12] = v
        v = (P[5] - ((g1h * k1 << 5) + ((g1l * k1 + 512) >> 10)) + (e1h * k1 << 5)
             + ((e1l * k1 + 512) >> 10))
        P[5] = v
        v = (P[6] - ((g2h * k1 << 5) + ((g2l * k1 + 512) >> 10)) + (e1h * k2 << 5)
             + ((e1l * k2 + 512) >> 10))
        P[6] = P[9] = v
        v = (P[7] - ((g3h * k1 << 5) + ((g3l * k1 + 512) >> 10)) + (e1h * k3 << 5)
             + ((e1l * k3 + 512) >> 10))
        P[7] = P[13] = v
        v = (P[10] - ((g2h * k2 << 5) + ((g2l * k2 + 512) >> 10)) + (e2h * k2 << 5)
             + ((e2l * k2 + 512) >> 10))
        P[10] = v
        v = (P[11] - ((g3h * k2 << 5) + ((g3l * k2 + 512) >> 10)) + (e2h * k3 << 5)
             + ((e2l * k3 + 512) >> 10))
        P[11] = P[14] = v
        v = (P[15] - ((g3h * k3 << 5) + ((g3l * k3 + 512) >> 10)) + (e3h * k3 << 5)
             + ((e3l * k3 + 512) >> 10))
        P[15] = v
        return True

    # -- one epoch ----------------------------------------------------------------------------
    def epoch(self, dt_us, th, fresh, age=None):
        """Predict dt_us ahead, fix from the fresh bearings, update (or start). Returns True
        when a fix was used (pair_i, pair_j, s describe it).

        ``age``: per beacon, µs its bearing in ``th`` was measured before the epoch and then
        turned to the epoch's time along the track (the caller's align: θ + age · ∂θ/∂p · v,
        v the filter's velocity); None or 0 where it was not. Then the fix is p − G v + G v̂
        and the update takes H = [I, −G] (the daemon's mins-fixed, host/estimator/single.py):
        the filter sees its own velocity error in the turn."""
        self.predict(dt_us)
        if not self.fix(th, fresh):
            return False
        if self.valid:
            if age is not None and self._g_of(age):
                self.update_g(self.fx, self.fy)
            else:
                self.update(self.fx, self.fy)
        else:
            self.start(self.fx, self.fy)
        return True

    def _g_of(self, age):
        """G of the chosen pair (i, j) for these ages, Q14 s, into self.gm (g00 g01 g10 g11):
        G = Σ_n age_n J[:, n] h_nᵀ with J[:, i] = ρ_i u_j, J[:, j] = −ρ_j u_i (fix()) and h_n
        = perp_n / t_n (perp = (−sin, cos)), so G = (a_i u_j perp_iᵀ − a_j u_i perp_jᵀ) /
        sin(θ_j − θ_i) (equal ages give a·I). False if both ages are 0 (G = 0) or an entry
        passes G_LIM (a near-parallel pair with an old bearing: the fix goes in plain)."""
        i = self.pair_i
        j = self.pair_j
        ai = age[i]
        aj = age[j]
        if ai <= 0 and aj <= 0:
            return False
        if ai < 0:
            ai = 0
        if aj < 0:
            aj = 0
        if ai >= AGE_MAX_US or aj >= AGE_MAX_US:
            return False
        ai = (ai * 512 + 7812) // 15625              # Q15 s, < 2**13
        aj = (aj * 512 + 7812) // 15625
        c = self.c
        sn = self.sn
        ci = c[i]
        si = sn[i]
        cj = c[j]
        sj = sn[j]
        s21 = (ci * sj - si * cj + 8192) >> 14       # sin(θ_j − θ_i), Q14
        if s21 == 0:
            return False
        lim = G_LIM * (s21 if s21 > 0 else -s21)     # |N| << 14 <= G_LIM |s21|
        # N = a_i u_j perp_iᵀ − a_j u_i perp_jᵀ (perp = (−sin, cos)): Q28 products to Q14,
        # times Q15 s (each < 2**27), to Q14 s; then G = N / sin(θ_j − θ_i)
        n00 = (aj * ((ci * sj + 8192) >> 14) - ai * ((cj * si + 8192) >> 14) + 16384) >> 15
        n01 = (ai * ((cj * ci + 8192) >> 14) - aj * ((ci * cj + 8192) >> 14) + 16384) >> 15
        n10 = (aj * ((si * sj + 8192) >> 14) - ai * ((sj * si + 8192) >> 14) + 16384) >> 15
        n11 = (ai * ((sj * ci + 8192) >> 14) - aj * ((si * cj + 8192) >> 14) + 16384) >> 15
        if ((n00 if n00 >= 0 else -n00) << 14 > lim or (n01 if n01 >= 0 else -n01) << 14 > lim
                or (n10 if n10 >= 0 else -n10) << 14 > lim
                or (n11 if n11 >= 0 else -n11) << 14 > lim):
            return False
        gm = self.gm
        gm[0] = (n00 << 14) // s21
        gm[1] = (n01 << 14) // s21
        gm[2] = (n10 << 14) // s21
        gm[3] = (n11 << 14) // s21
        return True

    def update_g(self, fx, fy):
        """update() with H = [I, −G] (G in self.gm, from _g_of): the same two scalar updates
        of the LDL-decorrelated fix, each h with velocity terms."""
        a = self.ia
        b = self.ib
        gm = self.gm
        za = fx if a == 0 else fy
        zb = fy if a == 0 else fx
        # row a of H: e_a − G_a v; row b − l row a: e_b − l e_a − (G_b − l G_a) v
        ga0 = gm[2 * a]
        ga1 = gm[2 * a + 1]
        lq = self.lq
        if not self._scalar_g(a, b, 0, za, self.d0, -ga0, -ga1):
            self.restarts += 1
            self.start(fx, fy)
            return False
        hb0 = -(gm[2 * b] - mul(ga0, lq, 14))
        hb1 = -(gm[2 * b + 1] - mul(ga1, lq, 14))
        if not self._scalar_g(b, a, lq, zb - mul(za, lq, 14), self.d1, hb0, hb1):
            self.restarts += 1
            self.start(fx, fy)
            return False
        self.updates += 1
        self.g_updates += 1
        return True

    def _scalar_g(self, a, o, lq, z, d, h2, h3):
        """_scalar for h = e_a − lq e_o + h2 e_2 + h3 e_3 (lq, h2, h3 Q14; h2, h3 in s,
        |h2|, |h3| <= G_LIM). Joseph form for any gain k, as algebra gives it for a general h:
        with g = P h and s = hᵀ P h + d, B h = g − k (s − d), so P⁺ = P − k gᵀ + e kᵀ with
        e = k s − g. Bounds (P guarded, |P_ij| <= P_LIM): |h|_1 <= 2.25, so |g_i| <= 2.25
        P_LIM and s <= 6.07 P_LIM < 2**30; |k_i s| <= |g_i| (k = g / s, or clamped smaller);
        |k_i g_j| <= sqrt(P_ii P_jj) as in _scalar. Innovation y: z − x_a + lq x_o (the
        aligned fix's −G v̂ + G v̂ cancel at the estimate)."""
        # every mul(a, b, s) written out in place (the same integers; firmware.build compiles
        # this module to native code, where a call to mul costs more than its arithmetic)
        P = self.P
        x = self.x
        y = z - x[a]
        if lq:
            v = x[o]
            y += ((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)
        if y > Y_MAX or y < -Y_MAX:
            return False
        v = P[2]
        w = P[3]
        g0 = (P[0 + a] + ((v >> 15) * h2 << 1) + (((v & 32767) * h2 + 8192) >> 14)
              + ((w >> 15) * h3 << 1) + (((w & 32767) * h3 + 8192) >> 14))
        v = P[6]
        w = P[7]
        g1 = (P[4 + a] + ((v >> 15) * h2 << 1) + (((v & 32767) * h2 + 8192) >> 14)
              + ((w >> 15) * h3 << 1) + (((w & 32767) * h3 + 8192) >> 14))
        v = P[10]
        w = P[11]
        g2 = (P[8 + a] + ((v >> 15) * h2 << 1) + (((v & 32767) * h2 + 8192) >> 14)
              + ((w >> 15) * h3 << 1) + (((w & 32767) * h3 + 8192) >> 14))
        v = P[14]
        w = P[15]
        g3 = (P[12 + a] + ((v >> 15) * h2 << 1) + (((v & 32767) * h2 + 8192) >> 14)
              + ((w >> 15) * h3 << 1) + (((w & 32767) * h3 + 8192) >> 14))
        if lq:
            v = P[0 + o]
            g0 -= ((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)
            v = P[4 + o]
            g1 -= ((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)
            v = P[8 + o]
            g2 -= ((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)
            v = P[12 + o]
            g3 -= ((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)
        ga = g1 if a else g0
        v = g2
        w = g3
        s = (ga + ((v >> 15) * h2 << 1) + (((v & 32767) * h2 + 8192) >> 14)
             + ((w >> 15) * h3 << 1) + (((w & 32767) * h3 + 8192) >> 14) + d)
        if lq:
            v = g1 if o else g0
            s -= ((v >> 15) * lq << 1) + (((v & 32767) * lq + 8192) >> 14)
        if s < d:
            s = d  # hᵀPh >= 0: rounding only
        sh = 0
        sn = s
        while sn >= 32768:
            sn >>= 1
            sh += 1
        while sn < 16384:
            sn <<= 1
            sh -= 1
        yh = y >> 15
        yl = y & 32767
        sh_ = s >> 15
        sl = s & 32767
        gi = g0
        if (gi if gi >= 0 else -gi) >> 4 >= s:  # |k| >= 16: clamped
            k0 = K_LIM if gi > 0 else -K_LIM
            self.clamped += 1
        elif sh >= 0:
            k0 = ((((gi >> sh) << 11) // sn) + 1) >> 1
        else:
            k0 = ((((gi << -sh) << 11) // sn) + 1) >> 1
        x[0] += (yh * k0 << 5) + ((yl * k0 + 512) >> 10)
        v = (sh_ * k0 << 5) + ((sl * k0 + 512) >> 10) - gi     # e_0 = k_0 s − g_0
        e0h = v >> 15
        e0l = v & 32767
        gi = g1
        if (gi if gi >= 0 else -gi) >> 4 >= s:  # |k| >= 16: clamped
            k1 = K_LIM if gi > 0 else -K_LIM
            self.clamped += 1
        elif sh >= 0:
            k1 = ((((gi >> sh) << 11) // sn) + 1) >> 1
        else:
            k1 = ((((gi << -sh) << 11) // sn) + 1) >> 1
        x[1] += (yh * k1 << 5) + ((yl * k1 + 512) >> 10)
        v = (sh_ * k1 << 5) + ((sl * k1 + 512) >> 10) - gi     # e_1 = k_1 s − g_1
        e1h = v >> 15
        e1l = v & 32767
        gi = g2
        if (gi if gi >= 0 else -gi) >> 4 >= s:  # |k| >= 16: clamped
            k2 = K_LIM if gi > 0 else -K_LIM
            self.clamped += 1
        elif sh >= 0:
            k2 = ((((gi >> sh) << 11) // sn) + 1) >> 1
        else:
            k2 = ((((gi << -sh) << 11) // sn) + 1) >> 1
        x[2] += (yh * k2 << 5) + ((yl * k2 + 512) >> 10)
        v = (sh_ * k2 << 5) + ((sl * k2 + 512) >> 10) - gi     # e_2 = k_2 s − g_2
        e2h = v >> 15
        e2l = v & 32767
        gi = g3
        if (gi if gi >= 0 else -gi) >> 4 >= s:  # |k| >= 16: clamped
            k3 = K_LIM if gi > 0 else -K_LIM
            self.clamped += 1
        elif sh >= 0:
            k3 = ((((gi >> sh) << 11) // sn) + 1) >> 1
        else:
            k3 = ((((gi << -sh) << 11) // sn) + 1) >> 1
        x[3] += (yh * k3 << 5) + ((yl * k3 + 512) >> 10)
        v = (sh_ * k3 << 5) + ((sl * k3 + 512) >> 10) - gi     # e_3 = k_3 s − g_3
        e3h = v >> 15
        e3l = v & 32767
        # P⁺_ij = P_ij − k_i g_j + e_i k_j (upper triangle; P⁺ is symmetric)
        v = g0
        v = (P[0] - (((v >> 15) * k0 << 5) + (((v & 32767) * k0 + 512) >> 10))
             + (e0h * k0 << 5) + ((e0l * k0 + 512) >> 10))
        P[0] = v
        v = g1
        v = (P[1] - (((v >> 15) * k0 << 5) + (((v & 32767) * k0 + 512) >> 10))
             + (e0h * k1 << 5) + ((e0l * k1 + 512) >> 10))
        P[1] = P[4] = v
        v = g2
        v = (P[2] - (((v >> 15) * k0 << 5) + (((v & 32767) * k0 + 512) >> 10))
             + (e0h * k2 << 5) + ((e0l * k2 + 512) >> 10))
        P[2] = P[8] = v
        v = g3
        v = (P[3] - (((v >> 15) * k0 << 5) + (((v & 32767) * k0 + 512) >> 10))
             + (e0h * k3 << 5) + ((e0l * k3 + 512) >> 10))
        P[3] = P[12] = v
        v = g1
        v = (P[5] - (((v >> 15) * k1 << 5) + (((v & 32767) * k1 + 512) >> 10))
             + (e1h * k1 << 5) + ((e1l * k1 + 512) >> 10))
        P[5] = v
        v = g2
        v = (P[6] - (((v >> 15) * k1 << 5) + (((v & 32767) * k1 + 512) >> 10))
             + (e1h * k2 << 5) + ((e1l * k2 + 512) >> 10))
        P[6] = P[9] = v
        v = g3
        v = (P[7] - (((v >> 15) * k1 << 5) + (((v & 32767) * k1 + 512) >> 10))
             + (e1h * k3 << 5) + ((e1l * k3 + 512) >> 10))
        P[7] = P[13] = v
        v = g2
        v = (P[10] - (((v >> 15) * k2 << 5) + (((v & 32767) * k2 + 512) >> 10))
             + (e2h * k2 << 5) + ((e2l * k2 + 512) >> 10))
        P[10] = v
        v = g3
        v = (P[11] - (((v >> 15) * k2 << 5) + (((v & 32767) * k2 + 512) >> 10))
             + (e2h * k3 << 5) + ((e2l * k3 + 512) >> 10))
        P[11] = P[14] = v
        v = g3
        v = (P[15] - (((v >> 15) * k3 << 5) + (((v & 32767) * k3 + 512) >> 10))
             + (e3h * k3 << 5) + ((e3l * k3 + 512) >> 10))
        P[15] = v
        return True

"""Node clock to host clock: unwrap each node's µs counter and map it onto host time.

Every reply carries ``now``, the node's µs counter when the reply was built. The host knows that
moment lies between the end of its request on the wire (``lo``) and the arrival of the reply's
last byte less the reply's own time on the wire (``hi``). Each round trip bounds the node's
clock offset; bounds collected in one-second buckets give a drift (least squares over the
buckets' centres) and, corrected for that drift, the tightest interval over the last buckets,
whose midpoint is the offset. A round trip that contradicts the model (a reboot, a counter that
jumped) resets it. A bearing's lobe-centre time ``t`` is mapped through the same model, so every
bearing enters the estimator at its measurement time in host seconds.

Host time is ``HostClock.now()``: Unix seconds, advancing with the running event loop's
``loop.time()`` (the daemon's one clock; on an emulated clock, host.daemon.emuloop, it runs at
the emulation's pace and host time is the clock's Unix epoch plus emulated seconds), so a
wall-clock step does not make time run backwards inside the daemon. The wrapped tick arithmetic
is protocol/ticks.py's.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from protocol.ticks import TICKS_PERIOD, ticks_diff

DEFAULT_WRAP_BITS = TICKS_PERIOD.bit_length() - 1  # node µs counters wrap at 2**30


class HostClock:
    """Unix time that advances with the event loop's ``time()`` (immune to wall-clock steps).

    ``mono`` gives the loop's time (default: the running loop's, looked up at first use); the
    Unix time of that first use anchors the mapping. A loop with a ``unix_epoch`` (the Unix time
    of its time 0: an emulated clock, host.daemon.emuloop) anchors it instead, so host time is
    that epoch plus emulated seconds.
    """

    def __init__(self, mono: Callable[[], float] | None = None) -> None:
        self._mono = mono
        self._epoch: float | None = None
        self._mono0: float | None = None
        self._unix0 = 0.0

    def mono(self) -> float:
        """The loop's time now (seconds, arbitrary origin)."""
        if self._mono is None:
            loop = asyncio.get_running_loop()
            self._mono = loop.time
            self._epoch = getattr(loop, "unix_epoch", None)
        return self._mono()

    def _anchor(self) -> float:
        if self._mono0 is None:
            self._mono0 = self.mono()
            self._unix0 = time.time() if self._epoch is None else self._epoch + self._mono0
        return self._mono0

    def now(self) -> float:
        return self.from_mono(self.mono())

    def from_mono(self, mono: float) -> float:
        mono0 = self._anchor()
        return self._unix0 + (mono - mono0)

    def to_mono(self, t: float) -> float:
        mono0 = self._anchor()
        return mono0 + (t - self._unix0)


@dataclass
class _Bucket:
    n0: float  # node seconds at the bucket's first sample
    n_sum: float = 0.0
    count: int = 0
    hi: float = float("inf")  # min over samples of (hi - n): upper bound of the offset
    lo: float = float("-inf")  # max over samples of (lo - n): lower bound of the offset

    @property
    def n_mid(self) -> float:
        return self.n_sum / self.count if self.count else self.n0


class NodeClock:
    """Maps one node's wrapping µs counter to host seconds.

    Parameters
    ----------
    wrap_bits : the counter wraps at ``2**wrap_bits`` µs; only protocol/ticks.py's period (30).
    bucket_s : length of a bounds bucket (node seconds).
    buckets : how many buckets are kept for the drift fit (window = buckets * bucket_s).
    tolerance_s : how far a round trip may fall outside the model before the model resets.
    """

    def __init__(self, wrap_bits: int = DEFAULT_WRAP_BITS, bucket_s: float = 1.0,
                 buckets: int = 30, tolerance_s: float = 0.005) -> None:
        if wrap_bits != DEFAULT_WRAP_BITS:
            raise ValueError(f"wrap_bits={wrap_bits}: node counters wrap at 2**30 "
                             "(protocol/ticks.py)")
        self.bucket_s = bucket_s
        self.max_buckets = buckets
        self.tolerance_s = tolerance_s
        self.resets = 0
        self.samples = 0
        self.reset()

    def reset(self) -> None:
        """Forget everything (node rebooted, or its counter jumped)."""
        self._last_ticks: int | None = None
        self._unwrapped = 0  # µs, node counter unwrapped, relative to the first sample
        self._buckets: deque[_Bucket] = deque()
        self.skew = 0.0  # host seconds per node second, minus one
        self.offset = 0.0  # host = n + offset + skew * (n - anchor)
        self.anchor = 0.0
        self.synced = False

    # ---------------------------------------------------------------- unwrapping
    def _unwrap(self, ticks: int) -> int:
        ticks %= TICKS_PERIOD
        if self._last_ticks is None:
            self._last_ticks = ticks
            self._unwrapped = 0
            return 0
        d = ticks_diff(ticks, self._last_ticks)  # negative: a little backwards (earlier)
        self._last_ticks = ticks
        self._unwrapped += d
        return self._unwrapped

    # ---------------------------------------------------------------- the model
    def predict(self, n: float) -> float:
        """Host seconds for unwrapped node seconds ``n``."""
        return n + self.offset + self.skew * (n - self.anchor)

    def observe(self, now_ticks: int, lo: float, hi: float) -> float:
        """Add one round trip: ``now_ticks`` was read by the node between host ``lo`` and ``hi``.

        Returns the host time of ``now_ticks``. Resets the model first if this round trip
        contradicts it (the caller may treat ``resets`` going up as a hint the node rebooted).
        """
        if hi < lo:
            hi = lo
        n = self._unwrap(now_ticks) * 1e-6
        if self.synced:
            h = self.predict(n)
            if h < lo - self.tolerance_s or h > hi + self.tolerance_s:
                self.resets += 1
                self.reset()
                n = self._unwrap(now_ticks) * 1e-6
        self.samples += 1
        b = self._buckets[-1] if self._buckets else None
        if b is None or n - b.n0 >= self.bucket_s or n < b.n0:
            b = _Bucket(n0=n)
            self._buckets.append(b)
            if len(self._buckets) > self.max_buckets:
                self._buckets.popleft()
            self._fit_skew()
        b.n_sum += n
        b.count += 1
        b.hi = min(b.hi, hi - n)
        b.lo = max(b.lo, lo - n)
        self._fit_offset(n)
        self.synced = True
        return self.predict(n)

    def _fit_skew(self) -> None:
        full = [b for b in self._buckets if b.count and b.hi >= b.lo]
        if len(full) < 4 or full[-1].n_mid - full[0].n_mid < 3.0:
            return
        xs = [b.n_mid for b in full]
        ys = [(b.hi + b.lo) / 2 for b in full]
        mx = sum(xs) / len(xs)
        my = sum(ys) / len(ys)
        sxx = sum((x - mx) ** 2 for x in xs)
        if sxx <= 0:
            return
        skew = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx
        if abs(skew) < 1e-3:  # 1000 ppm: anything larger is not a crystal, ignore it
            self.skew = skew

    def _fit_offset(self, n: float) -> None:
        hi = float("inf")
        lo = float("-inf")
        for b in list(self._buckets)[-3:]:
            corr = self.skew * (b.n_mid - n)
            hi = min(hi, b.hi - corr)
            lo = max(lo, b.lo - corr)
        # Bounds that cross (by less than the reset tolerance) come from drift inside a bucket
        # or a drift not yet fitted: their midpoint is still the best estimate.
        self.anchor = n
        self.offset = (hi + lo) / 2 if lo > float("-inf") else hi

    def to_host(self, now_ticks_unwrapped_host: float, now_ticks: int, ticks: int) -> float:
        """Host time of node ``ticks``, given that ``now_ticks`` maps to host ``now_host``."""
        dt = ticks_diff(now_ticks, ticks) * 1e-6
        return now_ticks_unwrapped_host - dt * (1.0 + self.skew)

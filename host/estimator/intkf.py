"""mins-fixed-int: the integer pipeline (firmware/intpose.py) behind the estimator interface.

Each batch element is one `IntPose`, fed the same epochs as mins-fixed: the latest fresh
bearing of every beacon, converted to binary angle units (a turn = 2**24), with the step in
whole µs. Beacons go in as Q16 grid units, R_c and q as Q22; the state comes back from Q16 /
Q22 to floats only to fill the `Estimate`. Where estimate(t) asks for a time after the last
epoch, the prediction to t is the float CV model on the integer state (the board's own
output is the epoch's state, or `IntPose.x` advanced by its velocity).

Differences from mins-fixed, by design of the integer format (firmware/intpose.py): bearings
as measured unless `align=True` is asked (then the hostless master's align: the track's
bearing rate × age, and the update's H = [I, −G] from the ages), only the `inf` and
`frobenius` norms, a track is dropped past 32 gu² (not `lost_var`) or after a step of 1 s,
and beacons must lie within 128 grid units of the origin.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from firmware.intpose import BAU_MASK, P_Q, POS_Q, S_Q, IntPose
from host.estimator.estimators import (
    EXTRA_METHODS,
    EpochEstimator,
    Estimator,
    EstimatorOptions,
)

__all__ = ["IntPairKF", "to_bau", "to_q"]

Array = NDArray[np.float64]
_BAU_PER_RAD = (1 << 24) / (2.0 * math.pi)


def to_q(v: float, q: int) -> int:
    """round(v * 2**q) as a Python int."""
    return int(round(float(v) * (1 << q)))


def to_bau(theta: Array) -> NDArray[np.int64]:
    """Bearings in radians → binary angle units in [0, 2**24) (NaN → 0)."""
    th = np.where(np.isfinite(theta), theta, 0.0)
    return np.rint(th * _BAU_PER_RAD).astype(np.int64) & BAU_MASK


class IntPairKF(EpochEstimator):
    """The integer min-S pair → CV Kalman filter, one IntPose per batch element."""

    method = "mins-fixed-int"

    def __init__(self, beacons: Array, sigma: Array, batch: int, opts: EstimatorOptions,
                 r_fixed: Array) -> None:
        if np.any(np.abs(beacons) > 128.0):
            raise ValueError("mins-fixed-int: beacon coordinates must be within 128 grid units")
        self._align = bool(opts.align)  # None (the default) and False: as measured
        norm = "inf" if opts.norm == "inf" else "fro"
        r = np.broadcast_to(np.asarray(r_fixed, dtype=float), (batch, 2, 2))
        q = 0.02 if opts.q is None else float(opts.q)
        bq = [(to_q(x, POS_Q), to_q(y, POS_Q)) for x, y in beacons]
        self._nodes = []
        for b in range(batch):
            rq = (to_q(r[b, 0, 0], P_Q), to_q(r[b, 0, 1], P_Q), to_q(r[b, 1, 1], P_Q))
            self._nodes.append(IntPose(bq, rq, to_q(q, P_Q), to_q(opts.v0_std**2, P_Q), norm))
        self._t_us: int | None = None
        super().__init__(beacons, sigma, batch, opts)

    def reset(self) -> None:
        super().reset()
        for node in getattr(self, "_nodes", ()):
            node.reset()
        self._t_us = None

    def _flush(self, t: float) -> None:
        t_us = int(round(t * 1e6))
        dt_us = 0
        if self._t_us is None or self.t is None:
            self._t_us, self.t = t_us, t
        elif t_us > self._t_us:
            dt_us = t_us - self._t_us
            self._t_us, self.t = t_us, t
        th = self._fresh_bearings(self.t)
        have = np.isfinite(th)
        fresh = (have * (1 << np.arange(self.n))).sum(axis=-1).tolist()
        if not self._align:
            for node, row, mask in zip(self._nodes, to_bau(th).tolist(), fresh, strict=True):
                node.epoch(dt_us, row, mask)
        else:
            # the hostless master's align (firmware/hostless.py): a bearing age s old turned
            # by the track's rate (d × v) / |d|² at the state before this epoch, and its age
            # to the update (H = [I, −G])
            age = np.where(have, self.t - self.latest_t, 0.0)
            for b, node in enumerate(self._nodes):
                row = th[b].copy()
                ages = [0] * self.n
                if node.valid:
                    x = np.array(node.x, dtype=float) / (1 << POS_Q)
                    d = x[:2] - self.beacons
                    rate = (d[:, 0] * x[3] - d[:, 1] * x[2]) / (d * d).sum(axis=-1)
                    late = have[b] & (age[b] > 0)
                    row = np.where(late, row + age[b] * rate, row)
                    ages = [int(round(a * 1e6)) if ok else 0 for a, ok in zip(age[b], late,
                                                                               strict=True)]
                node.epoch(dt_us, to_bau(row).tolist(), fresh[b], ages)
        self._sync()

    def _sync(self) -> None:
        """Copy every node's integer state into the float arrays the interface reads."""
        nodes = self._nodes
        self.x = np.array([nd.x for nd in nodes], dtype=float) / (1 << POS_Q)
        self.P = np.array([nd.P for nd in nodes], dtype=float).reshape(-1, 4, 4) / (1 << P_Q)
        self.init = np.array([nd.valid for nd in nodes], dtype=bool)
        used = np.array([nd.pair_i >= 0 for nd in nodes], dtype=bool)
        pair = np.array([(nd.pair_i, nd.pair_j) for nd in nodes], dtype=np.int64)
        s = np.array([nd.s for nd in nodes], dtype=float) / (1 << S_Q)
        self.pair = np.where(used[:, None], pair, self.pair)
        self.S = np.where(used, s, self.S)

    def counters(self) -> dict[str, int]:
        """Summed guard counters of every element: restarts, dropped, clamped, updates."""
        return {k: sum(getattr(nd, k) for nd in self._nodes)
                for k in ("restarts", "dropped", "clamped", "updates")}


def make_int_estimator(beacons: Array, sigma: Array, batch: int, opts: EstimatorOptions,
                       r_fixed: Array) -> Estimator:
    """Build mins-fixed-int (called by make_estimator)."""
    return IntPairKF(beacons, sigma, batch, opts, r_fixed)


EXTRA_METHODS["mins-fixed-int"] = make_int_estimator

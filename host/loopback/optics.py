"""What the optics model predicts for a bearing's noise: sigma of the firmware's lobe centre.

The simboard's photodiode (firmware/simboard.py) returns ``ambient + A exp(-d^2 / 2 beam^2)``
with ``A = amplitude / range^2``, Gaussian noise of ``noise`` counts per reading, quantised to
integers and clipped at saturation. The firmware (firmware/peak.py) takes one off-on-off
triplet per step, ``d = on - (off1 + off2) / 2`` rounded to a count (its rounding: 1/16
count^2), and estimates the lobe centre with an iterated windowed centroid:
window half-width ``w = (run length >> 1) + EDGE_EXTRA + 1/2`` samples, where the run is the
samples above ``max(FLOOR, 5 sigma_d)``, with fractional weights at the window's edges.

Linearised about the truth, the centroid's error is ``sum u_k x_k n_k / sum u_k s_k`` (u the
window weights, x the sample offsets, s the noise-free signal, n the noise, whose variance is
1.5 readings' ``noise^2 + 1/12`` (the on reading and half of each off), or 0.5 readings' where
the LED-on reading saturates), and
re-centring the window on the estimate divides it by ``1 - G'`` (G' = how much the centroid
follows a shift of its window). This is averaged over the sampling phase. Everything it does
not model (the robot moving during a sweep, the sweep's speed ramp, the baseline estimate,
integer rounding) shows up as a difference between this figure and the measured one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["OpticsModel"]

_R0 = 0.2  # table of sigma over log range: 0.2 .. 0.2 * e**(_NTAB * _DLOG) = ~25 grid units
_DLOG = 0.01
_NTAB = 500


@dataclass
class OpticsModel:
    """The simboard's optics and the detector's window rule, in steps and counts."""

    beam_rad: float
    amplitude: float
    ambient: float
    noise: float
    saturation: float
    spt: int
    floor: float = 6.0
    edge_extra: int = 2
    k_sigma: float = 6.25 * math.sqrt(2.0 / math.pi)  # the detector's 6.25 MAD, in sigmas

    @classmethod
    def from_config(cls, noise: float | None = None, optics: dict | None = None) -> OpticsModel:
        """The model of a loopback node: SimBoard defaults, then the loopback's overrides."""
        from firmware import peak
        from firmware.simboard import SimBoard

        kw = dict(optics or {})
        if noise is not None:
            kw["noise"] = noise
        b = SimBoard(seed=0, **kw)
        return cls(beam_rad=b.beam_rad, amplitude=b.amplitude, ambient=b.ambient,
                   noise=b.noise, saturation=b.saturation, spt=b.spt,
                   floor=float(peak.FLOOR), edge_extra=int(peak.EDGE_EXTRA))

    @property
    def step_rad(self) -> float:
        return 2.0 * math.pi / self.spt

    def sigma_rad(self, rng: float) -> float:
        """Predicted sigma (radians) of one bearing at range ``rng`` (grid units), from a
        table over log range (1% apart, linear in between: error < 0.3% relative)."""
        table = self.__dict__.get("_table")
        if table is None:
            table = self.__dict__["_table"] = [
                self.sigma_steps(_R0 * math.exp(k * _DLOG)) * self.step_rad
                for k in range(_NTAB + 1)]
        u = math.log(max(rng, _R0) / _R0) / _DLOG
        k = min(int(u), _NTAB - 1)
        f = min(u - k, 1.0)
        return table[k] + (table[k + 1] - table[k]) * f

    def sigma_steps(self, rng: float, phases: int = 32) -> float:
        beam = self.beam_rad / self.step_rad  # beam sigma in steps
        amp = self.amplitude / max(rng, 0.2) ** 2
        var_q = self.noise ** 2 + 1.0 / 12.0  # one reading: noise + quantisation
        var_d = 1.5 * var_q + 1.0 / 16.0  # on - (off1 + off2) / 2, rounded to a count
        sd = math.sqrt(var_d)
        thr = max(self.floor, self.k_sigma * sd)
        span = int(8 * beam) + 64
        total = 0.0
        for p in range(phases):
            phi = (p + 0.5) / phases
            run_lo = run_hi = None
            for k in range(-span, span + 1):  # the run: samples above the threshold
                x = k - phi
                v = min(self.ambient + amp * math.exp(-x * x / (2 * beam * beam)),
                        self.saturation) - self.ambient
                if v > thr:
                    run_hi = k
                    if run_lo is None:
                        run_lo = k
            if run_lo is None or run_hi is None:
                return math.inf  # no lobe: no bearing
            w = ((run_hi - run_lo + 1) >> 1) + self.edge_extra + 0.5
            xs = [k - phi for k in range(-int(w) - 2, int(w) + 3)]
            mean_on = [self.ambient + amp * math.exp(-x * x / (2 * beam * beam)) for x in xs]
            s = [min(mo, self.saturation) - self.ambient for mo in mean_on]
            var = [(0.5 * var_q + 1.0 / 16.0 if mo >= self.saturation else var_d)
                   for mo in mean_on]

            def g(c0: float, xs: list[float] = xs, s: list[float] = s, w: float = w) -> float:
                m0 = m1 = 0.0
                for x, v in zip(xs, s, strict=True):
                    u = min(max(w + 0.5 - abs(x - c0), 0.0), 1.0)
                    m0 += u * v
                    m1 += u * x * v
                return m1 / m0

            h = 1e-3
            follow = (g(h) - g(-h)) / (2 * h)  # G'
            num = den = 0.0
            for x, v, vv in zip(xs, s, var, strict=True):
                u = min(max(w + 0.5 - abs(x), 0.0), 1.0)
                num += u * u * x * x * vv
                den += u * v
            total += num / (den * den) / (1.0 - follow) ** 2
        return math.sqrt(total / phases)

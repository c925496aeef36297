"""Fault specs for the loopback: parse ``--faults`` strings and draw the faults they ask for.

Grammar (items separated by commas, whitespace ignored, times in ``s``/``ms``/``us``, a bare
number is seconds; ``@T`` is when, relative to the moment the spec is applied; ``+D`` for how
long, forever when omitted)::

    corrupt=P          flip one random bit in each bus byte with probability P (both directions)
    drop=P             lose each bus byte with probability P (both directions)
    split=P[/D]        split a node's reply in two with probability P, the tail D later (5ms)
    noise=R            bursts of 1-8 random bytes on the line between frames, R per second
    silent=A[@T][+D]   node A hears and says nothing from T for D (its firmware keeps running)
    reboot=A@T         node A resets at T: firmware state lost, new boot id, ~0.2 s to boot
    hide=A[@T][+D]     the robot is invisible to node A (occluded) from T for D
    vanish=T[+D]       the port vanishes at T: pty closed, reopened under the same link D later
                       (1s when omitted; in virtual time bytes are lost for D)
    flicker=C[/HZ][@T][+D]
                       the room's lamps flicker on every node's photodiode: a sinusoid of C
                       ADC counts peak at HZ (100; 120 for 60 Hz mains) from T for D (a lamp
                       flickers by at most its mean light: keep C below the optics' ambient)
    pwm=C[/DUTY[/HZ]][@T][+D]
                       PWM-dimmed lighting on every node's photodiode: C counts while on, for
                       DUTY (0..1, default 0.2) of each period at HZ (default 1000)

Example: ``corrupt=0.001,split=0.2/10ms,silent=2@5s+3s,reboot=3@20s,vanish=30s+2s``,
``flicker=1000/100,pwm=300/0.2/1000@10s+5s``.
``parse_faults`` raises ``ValueError`` with one line naming the bad item.
"""

from __future__ import annotations

import random
import re
from dataclasses import dataclass, field

__all__ = ["FaultPlan", "FaultInjector", "LightFault", "TimedFault", "parse_faults",
           "parse_duration"]

_DUR = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(us|ms|s|min)?\s*$")
_SCALE = {None: 1.0, "s": 1.0, "ms": 1e-3, "us": 1e-6, "min": 60.0}


def parse_duration(text: str, what: str = "time") -> float:
    """Seconds from ``"2"``, ``"2s"``, ``"500ms"``, ``"300us"`` or ``"1min"``."""
    m = _DUR.match(text)
    if not m:
        raise ValueError(f"bad {what} {text!r} (expected e.g. 2s, 500ms, 1.5)")
    return float(m.group(1)) * _SCALE[m.group(2)]


@dataclass(frozen=True)
class TimedFault:
    """One scheduled fault: ``kind`` on node ``addr`` (0 = the port) from ``start`` for
    ``duration`` seconds (None = for good), times relative to when the plan is applied."""

    kind: str
    addr: int
    start: float
    duration: float | None


@dataclass(frozen=True)
class LightFault:
    """Lighting on every node's photodiode from ``start`` for ``duration`` seconds (None: for
    good): ``kind`` "flicker" (``level`` counts peak at ``hz``) or "pwm" (``level`` counts
    while on, ``duty`` of each period at ``hz``)."""

    kind: str
    level: float
    hz: float
    duty: float
    start: float
    duration: float | None

    def board_kw(self, on: bool = True) -> dict[str, float]:
        """SimBoard.set_light keyword arguments that switch this light on (or off)."""
        if self.kind == "flicker":
            return {"flicker": self.level if on else 0.0, "flicker_hz": self.hz}
        return {"pwm": self.level if on else 0.0, "pwm_duty": self.duty, "pwm_hz": self.hz}


@dataclass
class FaultPlan:
    """Everything a fault spec asks for. Rates are per byte (corrupt, drop), per reply (split)
    or per second (noise)."""

    corrupt: float = 0.0
    drop: float = 0.0
    split: float = 0.0
    split_delay: float = 0.005
    noise: float = 0.0
    timed: list[TimedFault] = field(default_factory=list)
    light: list[LightFault] = field(default_factory=list)
    spec: str = ""

    @property
    def addresses(self) -> set[int]:
        return {f.addr for f in self.timed if f.kind != "vanish"}


def _prob(key: str, text: str) -> float:
    try:
        p = float(text)
    except ValueError:
        raise ValueError(f"fault {key}={text}: expected a probability 0..1") from None
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"fault {key}={text}: probability must be within 0..1")
    return p


def _addr(key: str, text: str) -> int:
    if not text.strip().isdigit():
        raise ValueError(f"fault {key}={text}: expected a node address 1..254")
    a = int(text)
    if not 1 <= a <= 254:
        raise ValueError(f"fault {key}={text}: node address must be within 1..254")
    return a


def _when(key: str, value: str, need_addr: bool, need_start: bool) -> TimedFault:
    """``A[@T][+D]`` (need_addr) or ``T[+D]`` (the port)."""
    body, plus, dur_text = value.partition("+")
    duration = parse_duration(dur_text, f"duration in {key}={value}") if plus else None
    if need_addr:
        addr_text, at, start_text = body.partition("@")
        addr = _addr(key, addr_text)
        if need_start and not at:
            raise ValueError(f"fault {key}={value}: needs a time, e.g. {key}={addr_text}@10s")
        start = parse_duration(start_text, f"time in {key}={value}") if at else 0.0
    else:
        addr = 0
        start = parse_duration(body.lstrip("@"), f"time in {key}={value}")
    if key == "reboot" and plus:
        raise ValueError(f"fault {key}={value}: a reboot has no duration")
    if key == "vanish" and duration is None:
        duration = 1.0
    if duration is not None and duration < 0:
        raise ValueError(f"fault {key}={value}: negative duration")
    return TimedFault(key, addr, start, duration)


def _number(key: str, text: str, what: str, lo: float, hi: float) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"fault {key}: expected a number for {what}, got {text!r}") from None
    if not (lo <= v <= hi):
        raise ValueError(f"fault {key}: {what} {text} must be within {lo:g}..{hi:g}")
    return v


def _light(key: str, value: str) -> LightFault:
    """``C[/HZ][@T][+D]`` (flicker) or ``C[/DUTY[/HZ]][@T][+D]`` (pwm)."""
    body, plus, dur_text = value.partition("+")
    body, at, start_text = body.partition("@")
    duration = parse_duration(dur_text, f"duration in {key}={value}") if plus else None
    start = parse_duration(start_text, f"time in {key}={value}") if at else 0.0
    parts = body.split("/")
    item = f"{key}={value}"
    level = _number(item, parts[0], "counts", 0.0, 4095.0)
    if key == "flicker":
        if len(parts) > 2:
            raise ValueError(f"fault {item}: expected flicker=COUNTS[/HZ]")
        hz = _number(item, parts[1], "frequency (Hz)", 1.0, 10000.0) if len(parts) > 1 \
            else 100.0
        return LightFault(key, level, hz, 0.0, start, duration)
    if len(parts) > 3:
        raise ValueError(f"fault {item}: expected pwm=COUNTS[/DUTY[/HZ]]")
    duty = _number(item, parts[1], "duty", 0.0, 1.0) if len(parts) > 1 else 0.2
    hz = _number(item, parts[2], "frequency (Hz)", 1.0, 1e6) if len(parts) > 2 else 1000.0
    return LightFault(key, level, hz, duty, start, duration)


def parse_faults(spec: str | None) -> FaultPlan:
    """Parse a fault spec (grammar in the module docstring); ``""``/None means no faults."""
    plan = FaultPlan(spec=(spec or "").strip())
    for raw in (spec or "").split(","):
        item = raw.strip()
        if not item:
            continue
        key, eq, value = item.partition("=")
        key, value = key.strip().lower(), value.strip()
        if not eq or not value:
            raise ValueError(f"fault {item!r}: expected KIND=VALUE (e.g. corrupt=0.01)")
        if key in ("corrupt", "drop"):
            setattr(plan, key, _prob(key, value))
        elif key == "split":
            p, slash, d = value.partition("/")
            plan.split = _prob(key, p)
            if slash:
                plan.split_delay = parse_duration(d, f"delay in split={value}")
        elif key == "noise":
            try:
                plan.noise = float(value)
            except ValueError:
                raise ValueError(f"fault noise={value}: expected bursts per second") from None
            if plan.noise < 0:
                raise ValueError(f"fault noise={value}: rate must be >= 0")
        elif key in ("silent", "hide"):
            plan.timed.append(_when(key, value, need_addr=True, need_start=False))
        elif key == "reboot":
            plan.timed.append(_when(key, value, need_addr=True, need_start=True))
        elif key == "vanish":
            plan.timed.append(_when(key, value, need_addr=False, need_start=True))
        elif key in ("flicker", "pwm"):
            plan.light.append(_light(key, value))
        else:
            raise ValueError(
                f"unknown fault {key!r} (known: corrupt, drop, split, noise, silent, reboot, "
                "hide, vanish, flicker, pwm)"
            )
    return plan


class FaultInjector:
    """Applies a plan's byte-level faults to bus traffic and counts what it did.

    Deterministic for a given seed and traffic. ``counts`` maps fault kind to the number of
    bytes (corrupt, drop), replies (split) or bursts (noise) affected.
    """

    def __init__(self, plan: FaultPlan, seed: int) -> None:
        self.plan = plan
        self.rng = random.Random(seed)
        self.counts: dict[str, int] = {}

    def count(self, kind: str, n: int = 1) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + n

    def garble(self, data: bytes) -> bytes:
        """Corrupt and drop bytes per the plan (identity, and cheap, when both rates are 0)."""
        p_c, p_d = self.plan.corrupt, self.plan.drop
        if not data or (p_c <= 0.0 and p_d <= 0.0):
            return data
        rnd = self.rng.random
        out = bytearray()
        for b in data:
            if p_d and rnd() < p_d:
                self.count("drop")
                continue
            if p_c and rnd() < p_c:
                b ^= 1 << self.rng.randrange(8)
                self.count("corrupt")
            out.append(b)
        return bytes(out)

    def split_point(self, data: bytes) -> int | None:
        """Where to split a node reply (None: deliver whole)."""
        if self.plan.split <= 0.0 or len(data) < 2 or self.rng.random() >= self.plan.split:
            return None
        self.count("split")
        return self.rng.randrange(1, len(data))

    def next_noise_gap(self) -> float | None:
        """Seconds until the next noise burst (exponential), None when noise is off."""
        if self.plan.noise <= 0.0:
            return None
        return self.rng.expovariate(self.plan.noise)

    def noise_burst(self) -> bytes:
        self.count("noise")
        n = self.rng.randint(1, 8)
        return bytes(self.rng.randrange(256) for _ in range(n))

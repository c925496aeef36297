"""Small-int checking for firmware/intpose.py on CPython: an int whose every result must fit a
MicroPython small int on the RP2040 (-2**30 .. 2**30 - 1), and helpers to run IntPose on it.

`checked(ip)` turns every integer an IntPose holds into `Small`; from then on each +, -, *,
//, %, >>, <<, & and unary op of the steady state (fix, predict, update) either yields a
`Small` within range or raises `SmallIntOverflow` naming the operation. (Ints read from the
sine table are plain but within ±2**14, and anything combined with a `Small` is checked.)
"""

from __future__ import annotations

import operator

LO, HI = -(1 << 30), (1 << 30) - 1


class SmallIntOverflow(AssertionError):
    """A steady-state intermediate left the small-int range."""


class Small(int):
    """An int that checks every arithmetic result against the small-int range."""

    peak = 0  # largest |value| produced so far (class-wide)

    def __repr__(self) -> str:
        return f"Small({int(self)})"


def _wrap(name: str, op, reflected: bool = False):
    def method(self, other):
        if not isinstance(other, int) or isinstance(other, bool) and False:
            return NotImplemented
        a, b = (int(other), int(self)) if reflected else (int(self), int(other))
        r = op(a, b)
        if not LO <= r <= HI:
            raise SmallIntOverflow(f"{name}({a}, {b}) = {r} leaves the small-int range")
        m = r if r >= 0 else -r
        if m > Small.peak:
            Small.peak = m
        return Small(r)

    return method


for _name, _op in [("add", operator.add), ("sub", operator.sub), ("mul", operator.mul),
                   ("floordiv", operator.floordiv), ("mod", operator.mod),
                   ("rshift", operator.rshift), ("lshift", operator.lshift),
                   ("and", operator.and_), ("or", operator.or_)]:
    setattr(Small, f"__{_name}__", _wrap(_name, _op))
    setattr(Small, f"__r{_name}__", _wrap(_name, _op, reflected=True))


def _unary(name: str, op):
    def method(self):
        r = op(int(self))
        if not LO <= r <= HI:
            raise SmallIntOverflow(f"{name}({int(self)}) leaves the small-int range")
        return Small(r)

    return method


Small.__neg__ = _unary("neg", operator.neg)
Small.__abs__ = _unary("abs", abs)
Small.__pos__ = _unary("pos", operator.pos)


def small(v: int) -> Small:
    """v as a checked int (raises if it is already out of range)."""
    if not LO <= int(v) <= HI:
        raise SmallIntOverflow(f"{v} is not a small int")
    return Small(int(v))


def checked(ip):
    """Make every integer state and constant of IntPose `ip` a Small (in place); returns ip."""
    for name, v in list(vars(ip).items()):
        if isinstance(v, bool):
            continue
        if isinstance(v, int):
            setattr(ip, name, small(v))
        elif isinstance(v, list):
            for i, e in enumerate(v):
                if isinstance(e, int) and not isinstance(e, bool):
                    v[i] = small(e)
        elif isinstance(v, tuple) and all(isinstance(e, int) for e in v):
            setattr(ip, name, tuple(small(e) for e in v))
    return ip

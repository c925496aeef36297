"""Node clock arithmetic, the one home for it: µs ticks modulo 2**30 (MicroPython's
``time.ticks_us()`` period), and the ``const()`` shim. Firmware, protocol and host import
these; MicroPython-compatible (small ints only, nothing allocated).

    ticks_diff(a, b)   signed a - b in [-2**29, 2**29), like time.ticks_diff
    ticks_add(t, d)    t + d modulo 2**30, like time.ticks_add
"""

try:
    from micropython import const
except ImportError:  # CPython
    def const(x):
        return x

TICKS_PERIOD = const(1 << 30)
TICKS_MASK = const((1 << 30) - 1)
TICKS_HALF = const(1 << 29)


def ticks_diff(a, b):
    """Signed difference a - b of two tick values, in [-2**29, 2**29)."""
    return ((a - b + TICKS_HALF) & TICKS_MASK) - TICKS_HALF


def ticks_add(t, d):
    """The tick value d µs after t (d may be negative)."""
    return (t + d) & TICKS_MASK

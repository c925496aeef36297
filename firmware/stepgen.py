"""The step generator's queue as the node sees it: when each queued STEP edge happens.

A step generator (PIO state machine 0 on the Pico, firmware/board.py; a virtual one in
firmware/simboard.py) takes queued steps one after another: a step's rising edge comes as
soon as the step before it has run out (at once if the generator is idle), then the
generator waits that step's ``after_us``. So the edge times of the queued steps follow from
the push times and the intervals alone:

    edge_i = max(push_time_i, edge_(i-1) + after_(i-1))

``StepQueue`` keeps them in a preallocated ring of ``depth`` entries (the FIFO's depth): the
board pushes, and retires entries as its generator reports steps taken. Times are ticks
(µs modulo 2**30, protocol.ticks). Nothing here allocates after __init__; MicroPython and
CPython alike.
"""

try:
    from array import array
except ImportError:  # pragma: no cover
    array = None

from protocol.ticks import TICKS_MASK, const, ticks_diff

DEPTH = const(8)  # the PIO's TX FIFO joined (2 x 4 words)
# an edge further "ahead" than this on the wrapped clock is one long past (8 steps of the
# slowest profile take < 0.1 s)
HORIZON_US = const(1 << 21)

# StepQueue.s, the queue's state: the oldest entry's index, entries queued, free_at, busy
# (free_at is still ahead: else the generator idles at its pull), the newest retired edge,
# the ring's depth, the steps retired so far (the generator's rising edges, mod 2**30).
# firmware.steprun (and its viper twin, firmware.faststep) index it too.
Q_HEAD = const(0)
Q_N = const(1)
Q_FREE = const(2)
Q_BUSY = const(3)
Q_LAST = const(4)
Q_DEPTH = const(5)
Q_TAKEN = const(6)
Q_LEN = const(7)


class StepQueue:
    """Edge times of the queued steps, oldest first.

    ``n`` entries are queued (their edges may be due already: the owner retires them);
    ``free_at`` is when the generator can take the next step (the last edge + its interval);
    ``last_edge`` the edge time of the newest retired step; ``taken`` counts the retired
    steps (mod 2**30: the generator's owner keeps it). The state is one int array
    (``s``, Q_HEAD..Q_TAKEN) and the ring another (``ring``: the edge times, then the DIR
    levels, ``depth`` each), so a batch of pushes can run in machine code (firmware.steprun).
    """

    def __init__(self, depth=DEPTH):
        self.depth = depth
        self.s = array("i", [0] * Q_LEN) if array is not None else [0] * Q_LEN
        self.s[Q_DEPTH] = depth
        self.ring = array("i", [0] * (2 * depth)) if array is not None else [0] * (2 * depth)

    # the state's fields by name (the hot paths index self.s)
    @property
    def head(self):
        return self.s[Q_HEAD]

    @property
    def n(self):
        return self.s[Q_N]

    @property
    def free_at(self):
        return self.s[Q_FREE]

    @property
    def last_edge(self):
        return self.s[Q_LAST]

    @property
    def taken(self):
        return self.s[Q_TAKEN]

    @taken.setter
    def taken(self, v):
        self.s[Q_TAKEN] = v

    def push(self, now, dir_level, after_us):
        """Queue a step pushed at ``now``; returns its edge time (firmware.steprun.run_steps
        pushes a batch the same way)."""
        s = self.s
        edge = now
        if s[Q_BUSY]:
            f = s[Q_FREE]
            # ticks_diff(f, now) in (0, HORIZON): the same as f - now wrapped to [0, 2**30)
            # being there, as HORIZON < 2**29 (no call: a Python call costs ~20 µs there)
            d = (f - now) & TICKS_MASK
            if 0 < d < HORIZON_US:
                edge = f
        else:
            s[Q_BUSY] = 1
        n = s[Q_N]
        depth = self.depth
        i = s[Q_HEAD] + n
        if i >= depth:
            i -= depth
        r = self.ring
        r[i] = edge
        r[depth + i] = dir_level
        s[Q_N] = n + 1
        s[Q_FREE] = (edge + after_us) & TICKS_MASK
        return edge

    def head_edge(self):
        """Edge time of the oldest queued step (the next to be taken); n must be > 0."""
        return self.ring[self.s[Q_HEAD]]

    def edge_at(self, i):
        """Edge time of the i-th queued step after the oldest (0 <= i < n)."""
        i += self.s[Q_HEAD]
        if i >= self.depth:
            i -= self.depth
        return self.ring[i]

    def head_dir(self):
        return self.ring[self.depth + self.s[Q_HEAD]]

    def retire(self):
        """The oldest queued step has been taken."""
        s = self.s
        h = s[Q_HEAD]
        s[Q_LAST] = self.ring[h]
        h += 1
        s[Q_HEAD] = 0 if h >= self.depth else h
        s[Q_N] -= 1

    def expire(self, now):
        """Forget free_at once it has passed (called on every look at the queue: a time
        remembered across the clock's wrap would read as ahead)."""
        s = self.s
        if s[Q_BUSY] and s[Q_N] == 0:
            d = ticks_diff(s[Q_FREE], now)
            if not 0 < d < HORIZON_US:
                s[Q_BUSY] = 0

    def retire_n(self, k):
        """The k oldest queued steps have been taken (one call for a pass's worth)."""
        s = self.s
        h = s[Q_HEAD] + k - 1
        d = self.depth
        if h >= d:
            h -= d
        s[Q_LAST] = self.ring[h]
        h += 1
        s[Q_HEAD] = h - d if h >= d else h
        s[Q_N] -= k

    def due(self, now):
        """True if the oldest queued step's edge is at or before ``now``."""
        s = self.s
        if s[Q_N] == 0:
            return False
        d = ticks_diff(self.ring[s[Q_HEAD]], now)
        return not 0 < d < HORIZON_US

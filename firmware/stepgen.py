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
_HORIZON_US = const(1 << 21)


class StepQueue:
    """Edge times of the queued steps, oldest first.

    ``n`` entries are queued (their edges may be due already: the owner retires them);
    ``free_at`` is when the generator can take the next step (the last edge + its interval);
    ``last_edge`` the edge time of the newest retired step.
    """

    def __init__(self, depth=DEPTH):
        self.depth = depth
        self._edge = array("l", [0] * depth) if array is not None else [0] * depth
        self._dir = bytearray(depth)
        self.head = 0
        self.n = 0
        self.free_at = 0
        self._busy = False  # free_at is still ahead (else the generator idles at its pull)
        self.last_edge = 0

    def push(self, now, dir_level, after_us):
        """Queue a step pushed at ``now``; returns its edge time.

        Two steps a sample slot on the Pico's hot path (rp2040_bench step_costs): no call
        and the fewest attribute accesses (each costs µs in native code on the rp2 port)."""
        edge = now
        if self._busy:
            f = self.free_at
            # ticks_diff(f, now) in (0, HORIZON): the same as f - now wrapped to [0, 2**30)
            # being there, as HORIZON < 2**29 (no call: a Python call costs ~20 µs there)
            d = (f - now) & TICKS_MASK
            if 0 < d < _HORIZON_US:
                edge = f
        else:
            self._busy = True
        n = self.n
        i = self.head + n
        if i >= self.depth:
            i -= self.depth
        self._edge[i] = edge
        self._dir[i] = dir_level
        self.n = n + 1
        self.free_at = (edge + after_us) & TICKS_MASK
        return edge

    def head_edge(self):
        """Edge time of the oldest queued step (the next to be taken); n must be > 0."""
        return self._edge[self.head]

    def edge_at(self, i):
        """Edge time of the i-th queued step after the oldest (0 <= i < n)."""
        i += self.head
        if i >= self.depth:
            i -= self.depth
        return self._edge[i]

    def head_dir(self):
        return self._dir[self.head]

    def retire(self):
        """The oldest queued step has been taken."""
        h = self.head
        self.last_edge = self._edge[h]
        h += 1
        self.head = 0 if h >= self.depth else h
        self.n -= 1

    def expire(self, now):
        """Forget free_at once it has passed (called on every look at the queue: a time
        remembered across the clock's wrap would read as ahead)."""
        if self._busy and self.n == 0:
            d = ticks_diff(self.free_at, now)
            if not 0 < d < _HORIZON_US:
                self._busy = False

    def retire_n(self, k):
        """The k oldest queued steps have been taken (one call for a pass's worth)."""
        h = self.head + k - 1
        d = self.depth
        if h >= d:
            h -= d
        self.last_edge = self._edge[h]
        h += 1
        self.head = h - d if h >= d else h
        self.n -= k

    def due(self, now):
        """True if the oldest queued step's edge is at or before ``now``."""
        if self.n == 0:
            return False
        d = ticks_diff(self._edge[self.head], now)
        return not 0 < d < _HORIZON_US

"""Native (``@micropython.viper``) twin of firmware.steprun.run_steps: a batch of the planner's
steps pushed onto the step queue and written into the PIO's TX FIFO, with typed pointers into
the Stepper's and the StepQueue's int arrays (no attribute access, no call per step). Only
boards with a native emitter load this module (the rp2 port, from the ``-march=armv6m`` .mpy
that `make firmware` builds); everywhere else the import fails and steprun's plain loop runs
(same results: tests/rp2040/test_rp2040_steprun.py compares the two on the emulated Pico).

The indices are firmware.stepper's S_* and firmware.stepgen's Q_* (viper needs them as
literals here: a constant imported from another module is a Python object). ``txf`` is the
address of the state machine's TX FIFO register (0: no FIFO); the caller guarantees the room
(``room`` is clamped to the queue's free entries, and the queue holds at least the FIFO's
words), so no write finds the FIFO full.
"""

import micropython
from micropython import const

_MASK = const(0x3FFFFFFF)  # protocol.ticks.TICKS_MASK
_HORIZON = const(2097152)  # firmware.stepgen.HORIZON_US (1 << 21)
_OVERHEAD = const(7)  # firmware.steprun.STEP_OVERHEAD


@micropython.viper
def run_steps(s, table, qs, ring, room: int, now: int, txf: int) -> int:
    st = ptr32(s)  # noqa: F821 - viper's pointer types
    tb = ptr32(table)  # noqa: F821
    q = ptr32(qs)  # noqa: F821
    r = ptr32(ring)  # noqa: F821
    fifo = ptr32(txf)  # noqa: F821
    pos = st[0]
    tgt = st[1]
    lvl = st[2]
    mv = st[3]
    dr = st[4]
    dl = st[5]
    top = st[6]
    inv = st[7]
    head = q[0]
    n = q[1]
    free = q[2]
    busy = q[3]
    depth = q[5]
    if room > depth - n:
        room = depth - n
    done = 0
    while done < room:
        d = tgt - pos
        if mv == 0:
            if d == 0:
                break
            if d > 0:
                mv = 1
            else:
                mv = -1
            if mv != dr:
                dr = mv
                dl = inv
                if mv > 0:
                    dl = 1 ^ inv
            lvl = 0
        ahead = d
        if mv < 0:
            ahead = 0 - d
        brake = 0
        if ahead <= 0:
            if lvl == 0:
                if ahead == 0:
                    mv = 0
                    break
                mv = 0 - mv
                dr = mv
                dl = inv
                if mv > 0:
                    dl = 1 ^ inv
                ahead = 0 - ahead
            else:
                brake = 1
        itv = tb[lvl]
        edge = now
        if busy:
            dd = (free - now) & _MASK
            if dd > 0 and dd < _HORIZON:
                edge = free
        else:
            busy = 1
        i = head + n
        if i >= depth:
            i -= depth
        r[i] = edge
        r[depth + i] = dl
        n += 1
        free = (edge + itv) & _MASK
        if txf:
            x = itv - _OVERHEAD
            if x < 0:
                x = 0
            fifo[0] = (x << 1) | dl
        pos += mv
        done += 1
        if brake:
            lvl -= 1
        elif ahead == 1 and lvl == 0:
            mv = 0
        elif ahead - 1 <= lvl:
            if lvl > 0:
                lvl -= 1
        elif lvl < top:
            lvl += 1
    st[0] = pos
    st[2] = lvl
    st[3] = mv
    st[4] = dr
    st[5] = dl
    q[1] = n
    q[2] = free
    q[3] = busy
    return done


@micropython.viper
def retire_pulled(qs, ring, flevel: int, shift: int) -> int:
    """steprun.retire_pulled with the FIFO's level read from the PIO's FLEVEL register at
    ``flevel`` (the state machine's TX field at bit ``shift``)."""
    q = ptr32(qs)  # noqa: F821
    r = ptr32(ring)  # noqa: F821
    lv = ptr32(flevel)  # noqa: F821
    n = q[1]
    k = n - ((lv[0] >> shift) & 0xF)
    if k > 0:
        depth = q[5]
        h = q[0] + k - 1
        if h >= depth:
            h -= depth
        q[4] = r[h]
        h += 1
        if h >= depth:
            h -= depth
        q[0] = h
        n -= k
        q[1] = n
        q[6] = (q[6] + k) & _MASK
    return n

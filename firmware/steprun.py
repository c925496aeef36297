"""A batch of queued steps: the planner's next ``room`` steps (firmware.stepper's trapezoidal
profile), each pushed onto the step generator's queue (firmware.stepgen) and, on the Pico,
written into the PIO's TX FIFO (firmware.board) — the sweep's refill in one call.

    run_steps(s, table, qs, ring, room, now, put)  -> steps queued (0: at rest)
    retire_pulled(qs, ring, level)                 -> steps still queued


``s`` is a Stepper's state (``Stepper.s``, S_POS..S_INV), ``table`` its ramp table, ``qs`` and
``ring`` a StepQueue's state and ring (``StepQueue.s`` / ``.ring``), ``now`` the push time of
the batch (ticks), ``put`` the FIFO's put (one word per step: ``(after_us - STEP_OVERHEAD) << 1
| DIR level``) or None. The result is what ``room`` calls of ``Stepper.step()`` with the
generator's ``pulse`` would leave, stopping at the first that takes no step, with every push
at ``now`` (a refill's pushes are ~100 µs apart, each behind the one before it: their edges
are the same).

Why: one step through Stepper.step -> StepGen.pulse -> StepQueue.push -> sm.put cost 118 µs of
native code on the emulated Pico, nearly all attribute traffic and calls (firmware/README.md,
"Steps and samples in viper"). On a port with a native emitter (rp2) ``run_steps_native`` is
firmware.faststep's viper twin of this loop (typed pointers into the same arrays, the FIFO
register written directly); CPython, the WebAssembly port and SimBoard run this one, and
tests/firmware/test_steprun.py holds it to Stepper.step, tests/rp2040 the twin to it.
"""

from firmware.stepgen import Q_BUSY, Q_DEPTH, Q_FREE, Q_HEAD, Q_LAST, Q_N, Q_TAKEN
from firmware.stepper import S_DIR, S_DLV, S_INV, S_LVL, S_MOV, S_POS, S_TGT, S_TOP
from protocol.ticks import TICKS_MASK, const

STEP_OVERHEAD = const(7)  # PIO cycles (µs) of a word besides its wait (board.STEP_PROGRAM)
_HORIZON_US = const(1 << 21)  # as firmware.stepgen's HORIZON_US

try:  # machine code where the port has a native emitter (never on CPython, WebAssembly)
    from firmware.faststep import retire_pulled as retire_pulled_native
    from firmware.faststep import run_steps as run_steps_native
except (ImportError, SyntaxError, ValueError):
    run_steps_native = retire_pulled_native = None


def retire_pulled(qs, ring, level):
    """The generator's sync: ``level`` words are still in its FIFO, so the queued steps
    before them have been pulled (their edges are out): retire them (StepQueue.retire_n)
    and count them in Q_TAKEN. Returns how many are still queued. (The viper twin reads the
    level from the PIO's FLEVEL register itself: ``retire_pulled_native(qs, ring, addr,
    shift)``.)"""
    n = qs[Q_N]
    k = n - level
    if k > 0:
        depth = qs[Q_DEPTH]
        h = qs[Q_HEAD] + k - 1
        if h >= depth:
            h -= depth
        qs[Q_LAST] = ring[h]
        h += 1
        qs[Q_HEAD] = h - depth if h >= depth else h
        n -= k
        qs[Q_N] = n
        qs[Q_TAKEN] = (qs[Q_TAKEN] + k) & TICKS_MASK
    return n


def run_steps(s, table, qs, ring, room, now, put):
    """Queue up to ``room`` steps of the profile (see the module's docstring)."""
    pos = s[S_POS]
    tgt = s[S_TGT]
    lvl = s[S_LVL]
    mv = s[S_MOV]
    dr = s[S_DIR]
    dl = s[S_DLV]
    top = s[S_TOP]
    head = qs[Q_HEAD]
    n = qs[Q_N]
    free = qs[Q_FREE]
    busy = qs[Q_BUSY]
    depth = qs[Q_DEPTH]
    if room > depth - n:
        room = depth - n
    done = 0
    while done < room:
        d = tgt - pos
        if mv == 0:
            if d == 0:
                break
            mv = 1 if d > 0 else -1
            if mv != dr:
                dr = mv
                dl = (1 if mv > 0 else 0) ^ s[S_INV]
            lvl = 0
        ahead = d if mv > 0 else -d
        brake = False
        if ahead <= 0:
            if lvl == 0:
                if ahead == 0:
                    mv = 0
                    break
                mv = -mv
                dr = mv
                dl = (1 if mv > 0 else 0) ^ s[S_INV]
                ahead = -ahead
            else:
                brake = True
        itv = table[lvl]
        # StepQueue.push(now, dl, itv)
        edge = now
        if busy:
            if 0 < ((free - now) & TICKS_MASK) < _HORIZON_US:
                edge = free
        else:
            busy = 1
        i = head + n
        if i >= depth:
            i -= depth
        ring[i] = edge
        ring[depth + i] = dl
        n += 1
        free = (edge + itv) & TICKS_MASK
        if put is not None:
            x = itv - STEP_OVERHEAD
            put(((x if x > 0 else 0) << 1) | dl)
        pos += mv
        done += 1
        if brake:
            lvl -= 1
        elif ahead == 1 and lvl == 0:
            mv = 0  # arrived, at the start speed: at rest (the next round breaks)
        elif ahead - 1 <= lvl:
            if lvl > 0:
                lvl -= 1
        elif lvl < top:
            lvl += 1
    s[S_POS] = pos
    s[S_LVL] = lvl  # 0 whenever mv is (the profile stops at level 0)
    s[S_MOV] = mv
    s[S_DIR] = dr
    s[S_DLV] = dl
    qs[Q_N] = n
    qs[Q_FREE] = free
    qs[Q_BUSY] = busy
    return done

"""Firmware cost per poll, measured inside MicroPython: the WebAssembly port (from
tests/bench/firmware_bench.py), or a board: `mpremote connect PORT mount . run
tests/bench/fw_port_bench_mp.py` from the repository (`mount .` provides firmware/simboard.py,
which is not flashed).

A MicroPython module with one test function (the harness's calling convention); it prints
"@@bench name value" lines.
"""

import math
import time
from array import array

from firmware.node import Node
from protocol import messages as M
from protocol.frames import encode_frame

MP_TIMEOUT = 300
SPT = 1600
MASK = (1 << 30) - 1


def _report(name, value):
    print(f"@@bench {name} {value}")


def _profile():
    prof = array("h", [0] * SPT)
    for k in range(SPT):
        d = (k - 523.3 + SPT / 2) % SPT - SPT / 2
        prof[k] = int(330 * math.exp(-d * d / (2 * 2.67 * 2.67)) + 0.5)
    return prof


def _to_tracking(node, board, t):
    for _ in range(60000):
        d = node.due_in_us()
        t = (t + (d if d > 0 else 1)) & MASK
        board.now_us = t
        node.poll(t)
        if node.state == M.ST_TRACKING and node.bearings >= 3:
            break
    return t


def _measure(node, board, t, polls, get_bearing_every=0, flen=0):
    """Total µs for polls (timed as a whole: the WebAssembly port's ticks_us has 1 ms
    resolution, too coarse for one poll)."""
    t0 = time.ticks_us()
    for i in range(polls):
        d = node.due_in_us()
        t = (t + (d if d > 0 else 1)) & MASK
        board.now_us = t
        if get_bearing_every and i % get_bearing_every == 0:
            board.uart.release(flen)
        node.poll(t)
    return time.ticks_diff(time.ticks_us(), t0), t


def _sweep_end_us(node, board, t, reps=200):
    """µs for one tracking sweep's end: the peak fit over its stored samples (timed by
    repeating finish() on a completed sweep, restoring the detector's state each time)."""
    pk = node.peak
    out = []
    orig = node.sweeper.done

    def timed(now):
        if not out and not node.sweeper.full:
            keep = (pk.n, pk._nruns, pk._open, pk._below, pk._cs, pk._ce, pk._cp, pk._csat,
                    pk._cdip, pk._cmul, pk.base16, pk.mad16)
            t0 = time.ticks_us()
            for _ in range(reps):
                (pk.n, pk._nruns, pk._open, pk._below, pk._cs, pk._ce, pk._cp, pk._csat,
                 pk._cdip, pk._cmul, pk.base16, pk.mad16) = keep
                pk.finish(0)
            out.append(time.ticks_diff(time.ticks_us(), t0) / reps)
            (pk.n, pk._nruns, pk._open, pk._below, pk._cs, pk._ce, pk._cp, pk._csat,
             pk._cdip, pk._cmul, pk.base16, pk.mad16) = keep
        orig(now)

    node.sweeper.done = timed
    while not out:
        d = node.due_in_us()
        t = (t + (d if d > 0 else 1)) & MASK
        board.now_us = t
        node.poll(t)
    node.sweeper.done = orig
    return out[0], t


def test_bench_poll_cost():
    from firmware.simboard import ReplayBoard

    rx = bytearray()
    for i in range(400):
        rx.extend(encode_frame(5, 0, i & 0xFF, M.GET_BEARING, {}))
    flen = len(encode_frame(5, 0, 1, M.GET_BEARING, {}))
    board = ReplayBoard(_profile(), rx)
    node = Node(board, 5, {"auto_scan": True})
    t = _to_tracking(node, board, 1000)
    n = 2000
    s0 = node.sweeps
    b0 = node.bearings
    runs = []
    for _ in range(7):  # the median of 7 runs: the machine may be busy with other work
        total, t = _measure(node, board, t, n)
        runs.append(total / n)
    runs.sort()
    _report("replay_us_per_poll", f"{runs[3]:.1f}")
    _report("replay_us_per_poll_min", f"{runs[0]:.1f}")
    us, t = _sweep_end_us(node, board, t)
    _report("sweep_end_us", f"{us:.0f}")
    _report("replay_sweeps", node.sweeps - s0)
    _report("replay_bearings", node.bearings - b0)
    total, t = _measure(node, board, t, n, get_bearing_every=40, flen=flen)
    _report("replay_with_requests_us_per_poll", f"{total / n:.1f}")
    try:
        from firmware.simboard import SimBoard
    except ImportError:
        return
    sb = SimBoard(seed=1, target=lambda t_us: (1.1, 3.0))
    node = Node(sb, 5, {"auto_scan": True})
    t = _to_tracking(node, sb, 1000)
    total, t = _measure(node, sb, t, n)
    _report("simboard_us_per_poll", f"{total / n:.1f}")


if __name__ == "__main__":  # mpremote run (with `mount .`) on a board
    test_bench_poll_cost()

"""The firmware's steady state allocates nothing: the TRACKING loop under heap_lock().

MicroPython only (driven by tests/firmware/test_alloc_on_micropython.py). The board is
ReplayBoard: the photodiode returns precomputed integer samples from preallocated arrays
and the UART reads preloaded request frames, so only firmware code is measured. Inside the
locked loop the node steps, samples with the LED on and off, detects peaks at every sweep's
end, plans the next sweep, and answers GET_BEARING (and HINT) requests into its
preallocated frame buffer; any allocation raises MemoryError and fails the test. The
ambient light jumps by 300 counts twice per cycle of the replayed noise (a light switched on
and off between two readings), so the detector's disturbed-sample path (rejection and
interpolation) runs inside the locked loop too.
"""

import gc
import math
from array import array

import micropython

from firmware.node import Node
from firmware.simboard import ReplayBoard
from protocol import messages as M
from protocol.frames import FrameDecoder, encode_frame

MP_DIRS = ("protocol", "firmware")
MP_TIMEOUT = 120

SPT = 1600
MASK = (1 << 30) - 1
CENTRE = 123.4       # steps: where the replayed lobe is
SIGMA = 2.67         # steps
AMP = 330            # counts
REQ_EVERY_US = 20000
ITERATIONS = 3000


def _profile():
    prof = array("h", [0] * SPT)
    for k in range(SPT):
        d = (k - CENTRE + SPT / 2) % SPT - SPT / 2
        prof[k] = int(AMP * math.exp(-d * d / (2 * SIGMA * SIGMA)) + 0.5)
    return prof


def _noise(n, sigma, seed, jump=300, lit=600):
    """n readings' noise; the first ``lit`` of them with ``jump`` counts more light."""
    import random

    random.seed(seed)
    out = array("h", [0] * n)
    for i in range(n):
        u1 = random.random() or 1e-9
        u2 = random.random()
        out[i] = int(round(sigma * math.sqrt(-2 * math.log(u1)) * math.cos(2 * math.pi * u2)))
        if i < lit:
            out[i] += jump
    return out


def _requests(n):
    """n request frames: GET_BEARING, with a HINT (at the lobe) every fifth; before each,
    the bus traffic of other nodes (a request to node 6, node 7's BEARING reply)."""
    rx = bytearray()
    lens = array("h", [0] * n)
    hint = int(CENTRE / SPT * (1 << 24))
    others = encode_frame(6, 0, 1, M.GET_BEARING, {}) + encode_frame(
        0, 7, 1, M.BEARING, {M.F_ANGLE: 1, M.F_TIME: 2, M.F_NOW: 3, M.F_AMP: 4, M.F_WIDTH: 5,
                             M.F_QUAL: 0, M.F_MSEQ: 6, M.F_STATE: M.ST_TRACKING})
    for i in range(n):
        if i % 5 == 4:
            f = encode_frame(5, 0, i & 0xFF, M.HINT, {M.F_ANGLE: hint, M.F_RATE: 0})
        else:
            f = encode_frame(5, 0, i & 0xFF, M.GET_BEARING, {})
        rx.extend(others)
        rx.extend(f)
        lens[i] = len(others) + len(f)
    return rx, lens


def _locked_loop(node, board, uart, lens, t, iterations):
    """The measured loop; returns (error, t, polls, requests released)."""
    nreq = 0
    acc = 0
    polls = 0
    micropython.heap_lock()
    try:
        for _ in range(iterations):
            d = node.due_in_us()
            if d <= 0:
                d = 1
            t = (t + d) & MASK
            acc += d
            if acc >= REQ_EVERY_US and nreq < len(lens):
                acc -= REQ_EVERY_US
                uart.release(lens[nreq])
                nreq += 1
            board.now_us = t
            node.poll(t)
            polls += 1
        err = 0
    except MemoryError:
        err = 1
    micropython.heap_unlock()
    return err, t, polls, nreq


def test_tracking_loop_allocates_nothing():
    rx, lens = _requests(120)
    board = ReplayBoard(_profile(), rx, ambient=400, noise=_noise(1021, 2, 3))
    node = Node(board, 5, {"auto_scan": True})
    uart = board.uart
    t = MASK - 500000  # the clock wraps during the locked loop
    board.now_us = t
    for _ in range(40000):  # boot, home (no switch: index), scan, acquire
        d = node.due_in_us()
        t = (t + (d if d > 0 else 1)) & MASK
        board.now_us = t
        node.poll(t)
        if node.state == M.ST_TRACKING and node.bearings >= 3:
            break
    assert node.state == M.ST_TRACKING, node.state
    b0 = node.bearings
    sweeps0 = node.sweeps
    dist0 = node.sweeper.peak.disturbed_total
    gc.collect()
    before = gc.mem_alloc()
    err, t, polls, nreq = _locked_loop(node, board, uart, lens, t, ITERATIONS)
    after = gc.mem_alloc()
    print("heap_lock loop: %d polls, %d sweeps, %d bearings, %d requests, mem_alloc %d -> %d"
          % (polls, node.sweeps - sweeps0, node.bearings - b0, nreq, before, after))
    assert err == 0, "the TRACKING loop allocated (MemoryError under heap_lock)"
    # the light's jumps were seen (and dropped) inside the locked loop
    assert node.sweeper.peak.disturbed_total - dist0 >= 5
    assert polls >= 1000  # (mem_alloc moves by the result tuple, made after heap_unlock)
    assert node.sweeps - sweeps0 >= 50 and node.bearings - b0 >= 50
    assert node.err["late"] == 0 and node.err["lost"] == 0
    # the other nodes' frames (a request to node 6, node 7's reply) were skipped unread
    reader = node.commands.reader
    assert reader.skipped == 2 * nreq and reader.frames == nreq
    assert reader.errors["crc"] == 0 and reader.discarded == 0
    # every request was answered once, in order, with a good bearing
    frames = FrameDecoder().feed(bytes(uart.tx[:uart.tx_n]))
    assert len(frames) == nreq >= 40, (len(frames), nreq)
    for i, f in enumerate(frames):
        assert f.seq == i & 0xFF and f.payload[M.F_STATE] == M.ST_TRACKING
        if i % 5 == 4:
            assert f.kind == M.HINT_ACK
        else:
            assert f.kind == M.BEARING and f.payload[M.F_QUAL] == M.Q_OK, (i, f.payload)
            err_steps = f.payload[M.F_ANGLE] * SPT / (1 << 24) - CENTRE
            assert abs(err_steps) < 0.5, err_steps
    assert board.de.value() == 0 or not uart.txdone()

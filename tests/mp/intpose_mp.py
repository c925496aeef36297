"""MicroPython half of the integer estimator's checks (template, not collected by itself).

tests/firmware/test_intpose_on_micropython.py writes `intpose_vectors.py` (scenarios made on
CPython and the digests CPython computed for them) next to a copy of this file named
test_intpose_mp.py, and runs it on the MicroPython WebAssembly port, whose small ints are
31-bit like the RP2040's: the heap_lock test therefore shows that the steady state never
leaves the small-int range (a bigger intermediate would allocate a big int).
"""

import gc
import time

import intpose_vectors as V
import micropython

from firmware.intpose import IntPose

MP_DIRS = ("protocol", "firmware")
MP_TIMEOUT = 300
MASK30 = (1 << 30) - 1


def digest_of(ip, h):
    vals = [1 if ip.valid else 0, ip.pair_i, ip.pair_j, ip.s, ip.restarts, ip.dropped,
            ip.clamped, ip.g_updates] + ip.x + ip.P
    for v in vals:
        h = (((h << 5) & MASK30) ^ (h >> 25) ^ (v & MASK30)) & MASK30
    return h


def _make(case):
    return IntPose(case["beacons"], case["r"], case["q"], case["v0var"], case["norm"])


def test_bit_exact_with_cpython():
    for name, case, want in V.CASES:
        ip = _make(case)
        h = 0
        for k, ep in enumerate(case["epochs"]):
            ip.epoch(ep[0], ep[1], ep[2], ep[3])
            h = digest_of(ip, h)
            assert h == want[k], "%s: epoch %d differs from CPython" % (name, k)


def test_steady_state_allocates_nothing():
    for name, case, _ in V.CASES:
        ip = _make(case)
        eps = case["epochs"]
        ip.epoch(eps[0][0], eps[0][1], eps[0][2], eps[0][3])  # the first epoch starts the track
        gc.collect()
        before = gc.mem_alloc()
        n = 0
        micropython.heap_lock()
        try:
            for k in range(1, len(eps)):
                ep = eps[k]
                ip.epoch(ep[0], ep[1], ep[2], ep[3])
                n += 1
        finally:
            micropython.heap_unlock()
        assert n == len(eps) - 1, name
        assert gc.mem_alloc() == before, name


def test_cost_per_epoch():
    name, case, _ = V.CASES[0]
    ip = _make(case)
    eps = case["epochs"]
    t0 = time.ticks_us()
    for ep in eps:
        ip.epoch(ep[0], ep[1], ep[2], ep[3])
    us = time.ticks_diff(time.ticks_us(), t0)
    print("intpose on the WebAssembly port: %d us per epoch (%s, %d epochs)"
          % (us // len(eps), name, len(eps)))
    assert ip.valid and ip.updates == len(eps) - 1

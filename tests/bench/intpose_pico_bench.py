"""The integer estimator on the emulated Pico (real MicroPython v1.27 rp2 UF2 in rp2040js,
125 MHz cycle model): µs per epoch (three bearings → min-S fix → predict + Joseph update, the
pose), RAM of one IntPose, and whether the steady state allocates (heap_lock). Prints figures.

    python -m tests.bench.intpose_pico_bench        (also run by `make bench`)

The module's source goes over the raw REPL (no flashing); the epochs are the paper-layout
scenario of tests/firmware/intpose_cases.py, and the digest of the run is compared with
CPython's, so the figure is for the same integers.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from host.loopback.rp2040.images import missing
from tests.firmware.intpose_cases import make_case, run

SRC = Path(__file__).resolve().parents[2] / "firmware" / "intpose.py"
EPOCHS = 120

_BENCH = """
import gc, time, micropython
MASK30 = (1 << 30) - 1
def digest_of(ip, h):
    vals = [1 if ip.valid else 0, ip.pair_i, ip.pair_j, ip.s, ip.restarts, ip.dropped,
            ip.clamped] + ip.x + ip.P
    for v in vals:
        h = (((h << 5) & MASK30) ^ (h >> 25) ^ (v & MASK30)) & MASK30
    return h
gc.collect()
m0 = gc.mem_alloc()
ip = IntPose(CASE["beacons"], CASE["r"], CASE["q"], CASE["v0var"], CASE["norm"])
gc.collect()
m1 = gc.mem_alloc()
eps = CASE["epochs"]
h = 0
for ep in eps:
    ip.epoch(ep[0], ep[1], ep[2])
    h = digest_of(ip, h)
ip.reset()
ts = [0] * len(eps)
gc.collect()
free0 = gc.mem_free()
micropython.heap_lock()
locked_ok = 1
try:
    for k in range(len(eps)):
        ep = eps[k]
        t0 = time.ticks_us()
        ip.epoch(ep[0], ep[1], ep[2])
        ts[k] = time.ticks_diff(time.ticks_us(), t0)
except MemoryError:
    locked_ok = 0
micropython.heap_unlock()
free1 = gc.mem_free()
ts.sort()
print("RESULT", h, ts[len(ts) // 2], ts[len(ts) * 9 // 10], ts[-1], m1 - m0, locked_ok,
      free0 - free1, gc.mem_free())
"""


def main() -> int:
    why = missing()
    if why:
        print(f"intpose on the emulated Pico: skipped ({why})")
        return 0
    from host.loopback.config import LoopbackConfig
    from host.loopback.rp2040.engine import Rp2040Engine

    case = make_case("circle", 1, epochs=EPOCHS)
    want = run(case)[-1]
    src = SRC.read_text()
    code = src + "\nsin_table()\nCASE = " + repr(case) + "\n" + _BENCH
    cfg = LoopbackConfig(nodes=1, virtual_time=True, noise=0.0, speed=0.0)
    t0 = time.perf_counter()
    eng = Rp2040Engine(cfg, images={1: None}, record=False)
    try:
        eng.advance_to(300_000)
        out = eng.exec(1, code, timeout_us=120_000_000)
    finally:
        eng.close()
    line = next((ln for ln in out.splitlines() if ln.startswith("RESULT")), None)
    if line is None:
        print(f"intpose on the emulated Pico: no result; output {out[-500:]!r}")
        return 1
    h, p50, p90, pmax, ram, locked, lost, free = (int(v) for v in line.split()[1:])
    same = "the same integers as CPython" if h == want else "DIFFERENT integers from CPython"
    print(f"intpose on the emulated Pico (MicroPython 1.27 rp2, rp2040js cycle model), "
          f"{EPOCHS} epochs of the paper circle, 3 beacons: one epoch (fix + predict + update, "
          f"the pose) median {p50} µs, p90 {p90} µs, max {pmax} µs (target <= 2000 µs); "
          f"one IntPose {ram} bytes of heap (plus the 2 KiB sine table); steady state under "
          f"heap_lock: {'no allocation' if locked and lost == 0 else 'ALLOCATES'}; {same}; "
          f"free heap {free} bytes; {time.perf_counter() - t0:.0f} s wall")
    return 0 if h == want and locked else 1


if __name__ == "__main__":
    sys.exit(main())

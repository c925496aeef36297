"""The integer estimator on the emulated Pico (real MicroPython v1.27 rp2 UF2 in rp2040js,
125 MHz cycle model): µs per epoch (three bearings → min-S fix → predict + Joseph update, the
pose), RAM of one IntPose, and whether the steady state allocates (heap_lock). Prints figures.

    python -m tests.bench.intpose_pico_bench        (also run by `make bench`)

firmware/intpose.py, unchanged, runs twice: compiled to bytecode by mpy-cross here, and as
firmware/build.py ships it (build/firmware/firmware/intpose.mpy: `-march=armv6m -X
emit=native`, machine code for the Cortex-M0+, the same MicroPython integer semantics) —
both written to the board's file system over the raw REPL and imported. The epochs are the
paper-layout scenario of tests/firmware/intpose_cases.py; each run's digest is compared with
CPython's, so both figures are for the same integers.
"""

from __future__ import annotations

import base64
import shutil
import subprocess
import sys
import tempfile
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
            ip.clamped, ip.g_updates] + ip.x + ip.P
    for v in vals:
        h = (((h << 5) & MASK30) ^ (h >> 25) ^ (v & MASK30)) & MASK30
    return h
def go(mod):
    gc.collect()
    m0 = gc.mem_alloc()
    mod.sin_table()
    gc.collect()
    m1 = gc.mem_alloc()
    c = CASE
    ip = mod.IntPose(c["beacons"], c["r"], c["q"], c["v0var"], c["norm"])
    gc.collect()
    m2 = gc.mem_alloc()
    eps = c["epochs"]
    h = 0
    for ep in eps:
        ip.epoch(ep[0], ep[1], ep[2], ep[3])
        h = digest_of(ip, h)
    ip.reset()
    ts = [0] * len(eps)
    gc.collect()
    before = gc.mem_alloc()
    micropython.heap_lock()
    ok = 1
    try:
        for k in range(len(eps)):
            ep = eps[k]
            t0 = time.ticks_us()
            ip.epoch(ep[0], ep[1], ep[2], ep[3])
            ts[k] = time.ticks_diff(time.ticks_us(), t0)
    except MemoryError:
        ok = 0
    micropython.heap_unlock()
    grew = gc.mem_alloc() - before
    ts.sort()
    print("RESULT", h, ts[len(ts) // 2], ts[len(ts) * 9 // 10], ts[-1], m1 - m0, m2 - m1, ok,
          grew)
"""


def _compile(tmp: Path, name: str, extra: list[str]) -> bytes:
    shutil.copy(SRC, tmp / f"{name}.py")
    subprocess.run([sys.executable, "-m", "mpy_cross", "-march=armv6m", *extra, f"{name}.py"],
                   cwd=tmp, check=True, capture_output=True)
    return (tmp / f"{name}.mpy").read_bytes()


def main() -> int:
    why = missing()
    if why:
        print(f"intpose on the emulated Pico: skipped ({why})")
        return 0
    from host.loopback.config import LoopbackConfig
    from host.loopback.rp2040.engine import Rp2040Engine

    case = make_case("circle", 1, epochs=EPOCHS)
    want = run(case)[-1]
    tmp = Path(tempfile.mkdtemp(prefix="intpose_pico_"))
    from host.loopback.rp2040.flashing import build_firmware

    shipped = build_firmware() / "firmware" / "intpose.mpy"
    builds = {"ipb": ("bytecode .mpy", _compile(tmp, "ipb", [])),
              "ipn": ("native .mpy as firmware/build.py ships it (-X emit=native)",
                      shipped.read_bytes())}
    shutil.rmtree(tmp)
    cfg = LoopbackConfig(nodes=1, virtual_time=True, noise=0.0, speed=0.0)
    t0 = time.perf_counter()
    eng = Rp2040Engine(cfg, images={1: None}, record=False)
    outs = {}
    try:
        eng.advance_to(300_000)
        pkg = SRC.parents[1] / "protocol"  # intpose imports protocol.ticks (the const shim)
        files = {f"protocol/{n}": (pkg / n).read_text() for n in ("__init__.py", "ticks.py")}
        eng.exec(1, "import os\ntry:\n    os.mkdir('protocol')\nexcept OSError:\n    pass\n"
                    + "".join(f"f = open({k!r}, 'w')\nf.write({v!r})\nf.close()\n"
                              for k, v in files.items()),
                 timeout_us=60_000_000)
        for name, (_, data) in builds.items():
            b64 = base64.b64encode(data).decode()
            eng.exec(1, f"import binascii\nf = open('{name}.mpy', 'wb')\n"
                        f"f.write(binascii.a2b_base64('{b64}'))\nf.close()\n",
                     timeout_us=60_000_000)
        eng.exec(1, "CASE = " + repr(case) + "\n" + _BENCH, timeout_us=60_000_000)
        for name in builds:
            outs[name] = eng.exec(1, f"import {name}\ngo({name})\n", timeout_us=120_000_000)
    finally:
        eng.close()
    rc = 0
    for name, (label, data) in builds.items():
        line = next((ln for ln in outs[name].splitlines() if ln.startswith("RESULT")), None)
        if line is None:
            print(f"intpose on the emulated Pico, {label}: no result: {outs[name][-300:]!r}")
            rc = 1
            continue
        h, p50, p90, pmax, tab, ram, locked, grew = (int(v) for v in line.split()[1:])
        same = "the same integers as CPython" if h == want else "DIFFERENT integers from CPython"
        alloc = "no allocation" if locked and grew == 0 else "ALLOCATES"
        print(f"intpose on the emulated Pico (MicroPython 1.27 rp2, rp2040js cycle model), "
              f"{label}, {len(data)} bytes: one epoch of 3 bearings (min-S fix + predict + "
              f"Joseph update, the pose), {EPOCHS} epochs of the paper circle: median {p50} µs, "
              f"p90 {p90} µs, max {pmax} µs (target <= 2000 µs); heap: sine table {tab} B, one "
              f"IntPose {ram} B; steady state under heap_lock: {alloc}; {same}")
        rc |= 0 if h == want and locked else 1
    print(f"({time.perf_counter() - t0:.0f} s wall)")
    return rc


if __name__ == "__main__":
    sys.exit(main())

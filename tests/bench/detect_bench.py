"""Benchmark: detection that ambient light cannot fool (issue 13). Prints figures; asserts nothing.

    python -m tests.bench.detect_bench              (also run by `make bench`)
    python -m tests.bench.detect_bench --quick      fewer bearings and sweeps
    python tests/bench/detect_bench.py --root DIR --json   the same on another firmware tree

Figures, on SimBoard (CPython) with a board's timing (each ADC reading 20 µs, the LED settle
wait 30 µs, so an LED-on reading comes 50 µs after the LED-off one as on the Pico):
- bearing sigma and bias (steps, one static target at range 3, 20 dB SNR: lobe amplitude /
  sigma of an on-off difference = 10) without flicker and under 1000-count mains flicker at
  100 and 120 Hz (ambient 1500 counts, so the flicker never drives the photodiode to 0);
  target: sigma under 100 Hz flicker <= 1.2x the flicker-free sigma;
- the same under 1000-count 20 %-duty 1 kHz PWM lighting ("PWM");
- false bearings with the robot hidden under 20 %-duty 1 kHz PWM lighting over N full sweeps
  (target: none in 1000), for PWM amplitudes of 20 and 1000 counts (noise 2 counts), and the
  detection threshold the detector ends with (a threshold inflated by the PWM edges is blind:
  the 20 dB lobe is 333 counts).
Each figure for the firmware as it is and for today's detector before issue 13 (the tree at
BEFORE_REF, with this tree's SimBoard put in it so that it sees the same light): "before".
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
BEFORE_REF = "f274895"  # main before issue 13's detector (one off/on pair per step)

SPT = 1600
STEP_RAD = 2 * math.pi / SPT
BAU_RAD = 2 * math.pi / (1 << 24)
TIMING = {"settle_us": 30, "adc_us": 20}


def _node(board_kw: dict, seed: int):
    from firmware.node import Node
    from firmware.simboard import SimBoard

    board = SimBoard(seed=seed, **board_kw)
    return board, Node(board, 5, {"auto_scan": True})


def _run(board, node, us: int, clock: list, until=None) -> bool:
    end = clock[0] + us
    while clock[0] < end:
        clock[0] += max(node.due_in_us(), 1)
        board.now_us = clock[0] & ((1 << 30) - 1)
        node.poll(board.now_us)
        if until is not None and until():
            return True
    return False


def sigma(flicker: float, hz: float, n: int, seed: int = 21, pwm: float = 0.0) -> dict:
    """Bias and sigma (steps) of n bearings of a static target at 20 dB SNR."""
    from firmware.simboard import SimBoard

    rng = 3.0
    amp = 3000.0 / (rng * rng)
    ang = 0.4321
    kw = dict(TIMING, target=lambda t: (ang, rng), noise=SimBoard.noise_for_snr(20.0, amp),
              ambient=1500.0)
    if flicker:
        kw.update(flicker=flicker, flicker_hz=hz)
    if pwm:
        kw.update(pwm=pwm, pwm_duty=0.2, pwm_hz=1000.0)
    board, node = _node(kw, seed)
    clock = [0]
    _run(board, node, 6_000_000, clock, lambda: node.state == 4 and node.bearings >= 3)
    errs = []
    last = node.bearings
    lost0 = node.err["lost"]
    t0 = clock[0]
    while len(errs) < n and clock[0] - t0 < 60_000_000:
        if _run(board, node, 1_000_000, clock, lambda last=last: node.bearings != last):
            last = node.bearings
            e = (node.b_angle * BAU_RAD - ang + math.pi) % (2 * math.pi) - math.pi
            errs.append(e / STEP_RAD)
    if len(errs) < 2:
        return {"n": len(errs), "bias": math.nan, "sd": math.nan, "lost": node.err["lost"]}
    m = sum(errs) / len(errs)
    sd = math.sqrt(sum((e - m) ** 2 for e in errs) / len(errs))
    return {"n": len(errs), "bias": m, "sd": sd, "lost": node.err["lost"] - lost0,
            "worst": max(abs(e) for e in errs)}


def hidden(pwm: float, sweeps: int, noise: float = 2.0, seed: int = 5) -> dict:
    """Bearings published with no target in view under 20 % 1 kHz PWM light."""
    kw = dict(TIMING, target=None, noise=noise, ambient=400.0, pwm=pwm, pwm_duty=0.2,
              pwm_hz=1000.0)
    board, node = _node(kw, seed)
    clock = [0]
    _run(board, node, 6_000_000, clock, lambda: node.state == 3)  # homed, SCANNING
    s0, b0 = node.sweeps, node.bearings
    t0 = time.perf_counter()
    while node.sweeps - s0 < sweeps:
        _run(board, node, 1_000_000, clock)
    pk = node.sweeper.peak
    return {"sweeps": node.sweeps - s0, "false": node.bearings - b0,
            "thr": pk.threshold() - (pk.base16 >> 4), "wall_s": time.perf_counter() - t0}


def figures(quick: bool, sweeps: int) -> dict:
    n = 60 if quick else 210
    out = {"sigma": {}, "hidden": {}}
    for name, fl, hz in (("none", 0.0, 100.0), ("100Hz", 1000.0, 100.0),
                         ("120Hz", 1000.0, 120.0)):
        out["sigma"][name] = sigma(fl, hz, n)
    out["sigma"]["PWM"] = sigma(0.0, 0.0, n, pwm=1000.0)  # 1000 counts, 20 %, 1 kHz
    # 20 counts: an edge about the size of the disturbance threshold at this noise (2 counts
    # a reading), the hardest case for the jump test; 1000: bright PWM lighting
    for pwm in (20.0, 1000.0):
        out["hidden"][str(int(pwm))] = hidden(pwm, sweeps)
    return out


def _pico_node(flicker: float, pwm: float, record: bool = False, hidden: bool = False,
               rotor0: int = 1560):
    """One emulated Pico node (address 1) brought up to SCANNING under the room light (1500
    counts ambient, 100 Hz flicker and 20 % 1 kHz PWM of the given heights), a static robot
    at 20 dB SNR (or hidden), its rotor starting at step ``rotor0``: (engine, probe, link, the
    robot's true stepper angle)."""
    from firmware.simboard import SimBoard
    from host.loopback.config import LoopbackConfig
    from host.loopback.probe import BusProbe
    from host.loopback.rp2040.engine import Rp2040Engine
    from host.loopback.rp2040.flashing import flash_image
    from host.loopback.rp2040.link import EmuLink, boot_nodes, bring_up
    from host.loopback.world import World

    probe_cfg = LoopbackConfig(nodes=1, virtual_time=True, speed=0.0)
    ang, rng = World(probe_cfg).stepper_view(0, 0.0)
    noise = SimBoard.noise_for_snr(20.0, 3000.0 / (rng * rng))
    optics = {"ambient": 1500.0, "flicker": flicker, "flicker_hz": 100.0, "pwm": pwm,
              "pwm_duty": 0.2, "pwm_hz": 1000.0}
    cfg = LoopbackConfig(nodes=1, virtual_time=True, speed=0.0, noise=noise, optics=optics)
    eng = Rp2040Engine(cfg, images={1: str(flash_image(1))}, record=record, rotor0=[rotor0])
    try:
        if hidden:
            eng.world.hidden.add(0)
        link = EmuLink(eng, step_us=200)
        probe = BusProbe(link.transact)
        boot_nodes(eng)
        bring_up(eng, probe, link)
    except BaseException:
        eng.close()
        raise
    return eng, probe, link, ang


def pico_sigma(flicker: float, n: int, pwm: float = 0.0) -> dict:
    """The same on the emulated Pico (the firmware on MicroPython's rp2 port in rp2040js):
    one node, a static robot, its photodiode under the room light; n bearings' errors
    against the world's truth."""
    from protocol import messages as m

    t0 = time.perf_counter()
    eng, probe, link, ang = _pico_node(flicker, pwm)
    try:
        errs: list[float] = []
        seen: set[int] = set()
        end = eng.t + 60_000_000
        while len(errs) < n and eng.t < end:
            f = probe.get_bearing(1)
            link.wait(0.01)
            if f is None or f.kind != m.BEARING:
                continue
            p = f.payload
            if p[m.F_QUAL] & m.Q_NONE or p[m.F_MSEQ] in seen:
                continue
            seen.add(p[m.F_MSEQ])
            e = (p[m.F_ANGLE] * BAU_RAD - ang + math.pi) % (2 * math.pi) - math.pi
            errs.append(e / STEP_RAD)
        emu_s = eng.t / 1e6
    finally:
        eng.close()
    if len(errs) < 2:
        return {"n": len(errs), "bias": math.nan, "sd": math.nan, "lost": -1}
    mean = sum(errs) / len(errs)
    sd = math.sqrt(sum((e - mean) ** 2 for e in errs) / len(errs))
    return {"n": len(errs), "bias": mean, "sd": sd, "lost": -1, "emu_s": emu_s,
            "wall_s": time.perf_counter() - t0}


def pico_hidden(pwm: float, seconds: float, rotor0: int = 1560, wall_s: float = math.inf
                ) -> dict:
    """False bearings on the emulated Pico with the robot hidden (no LED return) under 20 %
    1 kHz PWM light of ``pwm`` counts, over ``seconds`` emulated s of SCANNING (or until
    ``wall_s`` of wall time, whichever ends first): each bearing the node publishes (a new
    measurement sequence number without Q_NONE) is false. Sweeps counted as full turns of the
    rotor (its STEP edges / steps a turn). Another ``rotor0`` (the rotor's start) is another
    trial: the PWM edges fall at other rotor angles (README: two runs, 1560 and 400)."""
    from protocol import messages as m

    t0 = time.perf_counter()
    eng, probe, link, _ = _pico_node(0.0, pwm, record=True, hidden=True, rotor0=rotor0)
    try:
        start = eng.t
        steps = 0
        false: set[int] = set()
        while eng.t < start + seconds * 1e6 and time.perf_counter() - t0 < wall_s:
            f = probe.get_bearing(1)
            link.wait(0.05)
            if f is not None and f.kind == m.BEARING and not f.payload[m.F_QUAL] & m.Q_NONE:
                false.add(f.payload[m.F_MSEQ])
            steps += sum(1 for e in eng.events if e[2] == "S")
            eng.events.clear()
        emu_s = (eng.t - start) / 1e6
    finally:
        eng.close()
    return {"false": len(false), "sweeps": steps / SPT, "emu_s": emu_s,
            "wall_s": time.perf_counter() - t0}


def pico_figures(n: int) -> dict | None:
    from host.loopback.rp2040.images import missing

    if missing():
        return None
    return {"sigma": {"none": pico_sigma(0.0, n), "100Hz": pico_sigma(1000.0, n),
                      "PWM": pico_sigma(0.0, n, pwm=1000.0)}, "hidden": {}}


# sampling schemes per step: (name, reading offsets in units of the reading spacing, LED on
# at each reading, weight of each reading in d); every scheme cancels a constant light and
# the last two also a linear one
SCHEMES = (
    ("pair off-on (before)", (0, 1), (0, 1), (-1.0, 1.0)),
    ("triplet off-on-off", (0, 1, 2), (0, 1, 0), (-0.5, 1.0, -0.5)),
    ("chopped 2 pairs", (0, 1, 2, 3, 4), (0, 1, 0, 1, 0), (-0.25, 0.5, -0.5, 0.5, -0.25)),
)


def schemes(steps: int = 200_000, spacing_us: float = 50.0, seed: int = 3) -> list[dict]:
    """Per-step errors of d for each scheme, from its weights (numpy, no detector): the
    noise (sigma of one reading = 1), the residual of a 1000-count 100/120 Hz flicker, and
    the share of steps a 1000-count 20 % 1 kHz PWM edge falls inside (each leaves up to half
    its height in d unless rejected)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    t0 = rng.uniform(0.0, 1.0, steps)  # each step's start, s (random phase against the light)
    out = []
    for name, offs, _leds, w in SCHEMES:
        wv = np.asarray(w)
        ts = t0[:, None] + np.asarray(offs)[None, :] * spacing_us * 1e-6
        row = {"scheme": name, "reads": len(offs),
               "noise": float(np.sqrt(np.sum(wv * wv)))}
        for hz in (100.0, 120.0):
            res = (1000.0 * np.sin(2 * np.pi * hz * ts)) @ wv
            row[f"flicker{int(hz)}"] = float(np.sqrt(np.mean(res * res)))
        lit = ((ts * 1000.0) % 1.0 < 0.2).astype(float)
        hit = np.any(lit != lit[:, :1], axis=1)
        row["pwm_hit"] = float(np.mean(hit))
        res = (1000.0 * lit) @ wv
        row["pwm_rms"] = float(np.sqrt(np.mean(res * res)))
        out.append(row)
    return out


def _before_tree(tmp: str) -> str | None:
    """BEFORE_REF's firmware and protocol, with this tree's SimBoard (its light models)."""
    try:
        data = subprocess.run(["git", "-C", str(REPO), "archive", BEFORE_REF, "firmware",
                               "protocol"], check=True, capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    subprocess.run(["tar", "-x", "-C", tmp], input=data, check=True)
    sim = (REPO / "firmware" / "simboard.py").read_text()
    (Path(tmp) / "firmware" / "simboard.py").write_text(sim)
    return tmp


def _print(label: str, f: dict) -> None:
    s = f["sigma"]
    base = s["none"]["sd"]
    for name, r in s.items():
        ratio = r["sd"] / base if base else math.nan
        print(f"  {label:6s} light {name:5s}: {r['n']:3d} bearings, bias {r['bias']:+.3f} step,"
              f" sigma {r['sd']:.3f} step ({ratio:.2f}x flicker-free), lost {r['lost']}")
    for pwm, r in f["hidden"].items():
        print(f"  {label:6s} hidden robot, PWM {pwm:>4s} counts 20% 1 kHz: {r['false']} false "
              f"bearings in {r['sweeps']} sweeps, detection threshold {r['thr']} counts above "
              f"the baseline ({r['wall_s']:.0f} s)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--root", help="firmware tree to measure (default: this one)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON only")
    ap.add_argument("--no-before", action="store_true", help="skip today's-detector figures")
    ap.add_argument("--sweeps", type=int, default=0, help="hidden-robot sweeps (1000)")
    ap.add_argument("--no-pico", action="store_true", help="skip the emulated-Pico figures")
    ns = ap.parse_args(argv if argv is not None else [])
    quick = ns.quick or os.environ.get("OPTILOC_BENCH_QUICK") == "1"
    sweeps = ns.sweeps or (100 if quick else 1000)
    if ns.json:
        print(json.dumps(figures(quick, sweeps)))
        return 0
    print("sampling schemes, per step (readings 50 µs apart; sigma of one reading = 1):")
    print("  scheme                reads  noise of d  flicker residual rms 100/120 Hz (1000 "
          "counts)  PWM 1000 counts 20% 1 kHz: steps hit, rms in d")
    for r in schemes(50_000 if quick else 200_000):
        print(f"  {r['scheme']:21s} {r['reads']:5d}  {r['noise']:10.3f}  "
              f"{r['flicker100']:8.2f} / {r['flicker120']:.2f}{'':27s}"
              f"{100 * r['pwm_hit']:5.1f} %, {r['pwm_rms']:.0f} counts")
    print("detection under flicker and PWM light (SimBoard, CPython; ADC 20 µs, settle 30 µs)")
    after = figures(quick, sweeps)
    _print("after", after)
    s = after["sigma"]
    ratio = s["100Hz"]["sd"] / s["none"]["sd"]
    false = sum(r["false"] for r in after["hidden"].values())
    print(f"  target sigma(100 Hz, 1000 counts) <= 1.2x flicker-free: {ratio:.2f}x "
          f"({'met' if ratio <= 1.2 else 'MISSED'}); no false bearing with PWM: {false} "
          f"({'met' if false == 0 else 'MISSED'})")
    if not ns.no_pico:
        t0 = time.perf_counter()
        pico = pico_figures(30 if quick else 100)
        if pico is None:
            print("  emulated Pico: skipped (no rp2 UF2 / boot ROM / rp2040js here)")
        else:
            print(f"emulated Pico (MicroPython v1.27.0 rp2 in rp2040js; its own ADC and settle "
                  f"timing; {time.perf_counter() - t0:.0f} s wall):")
            _print("pico", pico)
            ps = pico["sigma"]
            print(f"  pico target sigma(100 Hz) <= 1.2x flicker-free: "
                  f"{ps['100Hz']['sd'] / ps['none']['sd']:.2f}x")
    if ns.no_before:
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        root = _before_tree(tmp)
        if root is None:
            print(f"  before: {BEFORE_REF} not in this repository's history: skipped")
            return 0
        # today's detector fails fast: a fifth of the sweeps shows it
        cmd = [sys.executable, str(Path(__file__).resolve()), "--root", root, "--json",
               "--sweeps", str(max(sweeps // 5, 20))]
        if quick:
            cmd.append("--quick")
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=root)
        if r.returncode:
            print(f"  before: failed: {r.stderr.strip()[-300:]}")
            return 1
        _print("before", json.loads(r.stdout))
    return 0


if __name__ == "__main__":
    if "--root" in sys.argv:
        sys.path.insert(0, sys.argv[sys.argv.index("--root") + 1])
    else:
        sys.path.insert(0, str(REPO))
    sys.exit(main(sys.argv[1:]))

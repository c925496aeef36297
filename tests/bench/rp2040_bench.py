"""Benchmark: the firmware on the emulated Pico (real MicroPython rp2 UF2 in rp2040js, 125 MHz
cycle model), against issue 10's targets. Prints figures; asserts nothing about timings.

    python -m tests.bench.rp2040_bench          (also run by `make bench`)
    OPTILOC_RP2040_BENCH_S=2.0                  emulated seconds of tracking per run
    OPTILOC_RP2040_STEP_PIO=0                   the instrumented loop without the PIO step
                                                generator (Python steps: the "before")

Figures: per poll() cost (median/p99 µs, SCANNING and TRACKING, with and without other nodes'
traffic: an instrumented main loop run over the raw REPL, timing each poll with ticks_us);
STEP period error while answering requests (p50/p99/max µs, cruise steps of full sweeps);
request -> reply (last stop bit of the request to the first start bit of the reply, p50/p99);
DE release after the reply's last stop bit (p50/p99/max); bearings/s per node (one node alone,
3 nodes at 115200 and 230400, a host polling GET_BEARING round robin with a HINT every 5th
poll); free heap over the instrumented run (its slope) and the worst gc.collect() pause; the
instrumented loop from SCANNING on under micropython.heap_lock() (how long, and where it
allocated if it did; the free heap is sampled only before: gc.mem_free() holds the loop ~8 ms,
longer than the queued steps last, so a sample while the motor sweeps is an underrun the bench
itself makes).
Targets: no step delayed > 50 µs by UART traffic; DE released <= 1 byte time after the last
stop bit; request -> reply p99 <= 2 ms; >= 40 bearings/s per node for 3 nodes at 230400.
Issue 13: steps from the PIO step generator (the harness's PIO timing model): no underrun,
the refill margin (steps still queued when Python comes back), missed sample slots; >= 50
bearings/s from one node, >= 45/s per node for 3 nodes at 230400; in TRACKING >= 30% of the
CPU idle (polls with nothing due vs working ones); the hot loops plain vs viper; free heap
flat. The PIO program's own timing (period error p99 <= 2 µs) is proven in a cycle-accurate
PIO model: tests/firmware/test_step_pio.py.
"""

from __future__ import annotations

import math
import os
import sys
import time

from host.loopback.rp2040.images import missing

NOMINAL_US = 1e6 / 2400
_RUN_S = float(os.environ.get("OPTILOC_RP2040_BENCH_S", "1.5"))
SETTLE_S = 3.0  # the longest a run waits for every node to be TRACKING before its window
# 0: the instrumented loop steps from Python (the firmware before the PIO step generator)
_STEP_PIO = os.environ.get("OPTILOC_RP2040_STEP_PIO", "1") != "0"
# 1: the instrumented loop also says what its long passes (> 2 ms) did and which of them the
# underruns followed (a few attribute reads a poll: its CPU idle figures are then a little low)
_DIAG = os.environ.get("OPTILOC_RP2040_DIAG", "0") == "1"


def _engine(nodes: int, baud: int, record: bool = True):
    from host.loopback.config import LoopbackConfig
    from host.loopback.rp2040.engine import Rp2040Engine
    from host.loopback.rp2040.flashing import flash_image

    cfg = LoopbackConfig(nodes=nodes, virtual_time=True, baud=baud)
    addrs = list(cfg.addresses or [])
    images = {a: str(flash_image(a, baud=baud)) for a in addrs}
    return Rp2040Engine(cfg, images=images, record=record, rotor0=[1560] * nodes)


def _hint(probe, world, i: int, a: int, t: float) -> None:
    def ang(tt: float) -> float:
        x, y = world.position(tt)
        bx, by = world.beacons[i]
        return math.atan2(y - by, x - bx) - world.headings[i]

    rate = math.remainder(ang(t + 0.01) - ang(t - 0.01), 2 * math.pi) / 0.02
    probe.hint(a, math.remainder(ang(t), 2 * math.pi), rate)


def track(eng, seconds: float, foreign: bool = False) -> dict:
    """Bring the nodes up (home, SCAN, HINT), then poll round robin for ``seconds``;
    figures from the recorded events."""
    from host.loopback.probe import BusProbe
    from host.loopback.rp2040 import measure as M
    from host.loopback.rp2040.link import EmuLink, boot_nodes, bring_up
    from protocol import messages as m

    link = EmuLink(eng, step_us=200)
    probe = BusProbe(link.transact)
    boot_nodes(eng)
    bring_up(eng, probe, link)
    for i, a in enumerate(eng.addresses):
        _hint(probe, eng.world, i, a, link.now)
        link.wait(0.001)
    seen: dict[int, set[int]] = {a: set() for a in eng.addresses}
    states: dict[int, int] = {}
    k = 0

    def one_round() -> None:
        nonlocal k
        for i, a in enumerate(eng.addresses):
            if k % 5 == 0:
                _hint(probe, eng.world, i, a, link.now)
                link.wait(0.0005)
            f = probe.get_bearing(a)
            link.wait(0.0005)  # the host's guard time between transactions
            if f is not None and f.kind == m.BEARING:
                p = f.payload
                states[a] = p[m.F_STATE]
                if not p[m.F_QUAL] & m.Q_NONE:
                    seen[a].add(p[m.F_MSEQ])
        k += 1

    _settle(eng, one_round, states)
    seen = {a: set() for a in eng.addresses}
    n0 = len(eng.events)
    t_start = eng.t
    end = eng.t + int(seconds * 1e6)
    while eng.t < end:
        one_round()
    dur = (eng.t - t_start) / 1e6
    ev = eng.events[n0:]
    steps = []
    de = []
    held = []
    local = []
    for i in range(len(eng.addresses)):
        steps += [abs(x) for x in M.cruise_period_errors(ev, i, NOMINAL_US)]
        de += M.de_release(ev, i)
        held += M.stalls(ev, i, 1e6 / 1000)  # settings.DEFAULTS["start_speed"]
        local += M.local_period_errors(ev, i)
    rr = M.request_reply_gaps(ev)
    return {
        "seconds": dur,
        "bearings_per_s": {a: len(s) / dur for a, s in seen.items()},
        "states": {a: m.STATE_NAMES[s] for a, s in states.items()},
        "step_err": (M.pct(steps, 50), M.pct(steps, 99), max(steps) if steps else math.nan,
                     len(steps)),
        "step_local": (M.pct(local, 50), M.pct(local, 99), max(local) if local else math.nan,
                       len(local)),
        "stalls": (len(held), max(held) if held else 0.0,
                   sum(len(r) for i in range(len(eng.addresses)) for r in M.step_runs(ev, i))),
        "req_reply": (M.pct(rr, 50), M.pct(rr, 99), len(rr)),
        "de": (M.pct(de, 50), M.pct(de, 99), max(de) if de else math.nan, len(de)),
        "answered": probe.answered, "sent": probe.sent,
        "counters": {k2: eng.counters.get(k2, 0) for k2 in
                     ("collisions", "host_collisions", "deaf_bytes", "tx_without_de")},
    }


def _settle(eng, one_round, states: dict[int, int], limit_s: float = SETTLE_S) -> None:
    """Before a window: the same traffic (``one_round``) until every node's last reply said
    TRACKING (a node still acquiring would count its full sweeps against the tracking
    figures: 0.25 s of node 3's window, session 13), for at most ``limit_s``."""
    from protocol import messages as m

    end = eng.t + int(limit_s * 1e6)
    while eng.t < end and not (len(states) == len(eng.addresses) and all(
            v == m.ST_TRACKING for v in states.values())):
        one_round()


def poll_v2(eng, seconds: float, first_us: int, late_us: int, rounds: int) -> dict:
    """Protocol v2 on the emulated bus: bring the nodes up (home, SCAN, HINT), then a scripted
    host POLLs them back to back for ``seconds`` as the daemon's bus master does (slots from
    host.daemon.wirelimit.poll_schedule for ``first_us``/``late_us``/``rounds``, the next POLL
    a guard time after the last slot, a HINTS broadcast every 5th POLL). Figures: BEARING2
    replies per node and per second, against the wire limit (wirelimit.v2_limit for the same
    baud, nodes, rounds and POLL size, every slot made for the longest BEARING2); how late each
    reply started in its slot (its first start bit against the slot's start counted from the
    POLL's last stop bit, from the recorded events); slots left empty."""
    from host.daemon.wirelimit import BEARING2_MAX_BYTES, guard_s, poll_schedule, v2_limit
    from host.loopback.probe import BusProbe
    from host.loopback.rp2040.link import EmuLink, boot_nodes, bring_up
    from protocol import messages as m
    from protocol.frames import FrameDecoder, encode_frame

    link = EmuLink(eng, step_us=200)
    probe = BusProbe(link.transact)
    boot_nodes(eng)
    bring_up(eng, probe, link)
    for i, a in enumerate(eng.addresses):
        _hint(probe, eng.world, i, a, link.now)
        link.wait(0.001)
    addrs = list(eng.addresses)
    baud = eng.cfg.baud
    sched = poll_schedule(baud, addrs, rounds, margin_s=late_us * 1e-6, first_s=first_us * 1e-6)
    guard = int(guard_s(baud) * 1e6) + 1
    dec = FrameDecoder()
    replies = {a: 0 for a in addrs}
    seqs: dict[int, set[int]] = {a: set() for a in addrs}
    states: dict[int, int] = {}
    polls = 0
    seq = 0

    def one_poll() -> None:
        nonlocal polls, seq
        if polls % 5 == 4:  # the HINTs, as the daemon sends them between POLLs
            pl: list[int] = []
            for i, a in enumerate(addrs):
                pl += [a, *_hint_bau(eng.world, i, link.now)]
            data = encode_frame(m.ADDR_BROADCAST, m.ADDR_HOST, seq & 0xFF, m.HINTS, pl)
            seq += 1
            eng.host_write(data)
            eng.advance_to(eng.t + int(len(data) * eng.byte_us) + guard)
        data = encode_frame(m.ADDR_BROADCAST, m.ADDR_HOST, seq & 0xFF, m.POLL, sched.payload)
        seq += 1
        polls += 1
        eng.host_write(data)
        eng.advance_to(eng.t + int(len(data) * eng.byte_us) + sched.first_us
                       + rounds * len(addrs) * sched.slot_us + guard)
        for f in dec.feed(eng.take_host_bytes()):
            if f.kind == m.BEARING2 and f.src in replies:
                replies[f.src] += 1
                p = f.payload
                states[f.src] = p[m.B2_STATE]
                if not p[m.B2_QUAL] & m.Q_NONE:
                    seqs[f.src].add(p[m.B2_MSEQ])

    # before the window: one POLL (the nodes were brought up with v1 requests, and the
    # first POLL turns their stamped reading on, firmware/README.md, as it does once in a
    # daemon's run: its slots may be skipped), then POLLs until every node is TRACKING
    one_poll()
    _settle(eng, one_poll, states)
    replies = {a: 0 for a in addrs}
    seqs = {a: set() for a in addrs}
    polls = 0
    n0 = len(eng.events)
    t_start = eng.t
    end = eng.t + int(seconds * 1e6)
    while eng.t < end:
        one_poll()
    dur = (eng.t - t_start) / 1e6
    ev = eng.events[n0:]
    # each POLL's end, then each node's first byte after it, against its slots' starts
    ends = [e[0] for e in ev if e[1] == -1 and e[2] == "h" and e[3] == 0]
    late: list[float] = []
    for k, te in enumerate(ends):
        nxt = ends[k + 1] if k + 1 < len(ends) else math.inf
        for i in range(len(addrs)):
            starts = [e[0] for e in ev if e[1] == i and e[2] == "T" and te < e[0] < nxt]
            j = i
            for r in range(rounds):
                s0 = te + sched.first_us + (r * len(addrs) + j) * sched.slot_us
                s1 = s0 + sched.slot_us
                mine = [t for t in starts if s0 - 1000 <= t < s1]
                if mine:
                    late.append(mine[0] - s0)
    total = sum(replies.values())
    limit = v2_limit(baud, len(addrs), rounds, BEARING2_MAX_BYTES, sched.request_bytes)
    return {"seconds": dur, "polls": polls, "replies": replies,
            "per_s": {a: v / dur for a, v in replies.items()},
            "new_per_s": {a: len(v) / dur for a, v in seqs.items()},
            "ratio": total / dur / limit, "limit": limit, "slot_us": sched.slot_us,
            # every slot answered: what the schedule's first_us / late_us leave of the limit
            "schedule_max": rounds * len(addrs) * 1e6 / (
                sched.request_bytes * eng.byte_us + sched.first_us
                + rounds * len(addrs) * sched.slot_us + guard_s(baud) * 1e6) / limit,
            "first_us": sched.first_us, "late_us": sched.late_us,
            "request_bytes": sched.request_bytes,
            "late": (M_pct(late, 50), M_pct(late, 99), max(late) if late else math.nan,
                     len(late)),
            "late_min": min(late) if late else math.nan,
            "empty": polls * rounds * len(addrs) - total,
            "states": {a: m.STATE_NAMES[v] for a, v in states.items()},
            "counters": {k2: eng.counters.get(k2, 0) for k2 in
                         ("collisions", "host_collisions", "deaf_bytes", "tx_without_de")}}


def M_pct(values: list[float], q: float) -> float:  # noqa: N802 - measure.pct, imported late
    from host.loopback.rp2040 import measure

    return measure.pct(values, q)


def _hint_bau(world, i: int, t: float) -> tuple[int, int]:
    """A HINTS entry's (angle BAU, rate BAU/s) of beacon ``i`` at ``t`` (as _hint's)."""
    from host.loopback.probe import BAU, rad_to_bau

    def ang(tt: float) -> float:
        x, y = world.position(tt)
        bx, by = world.beacons[i]
        return math.atan2(y - by, x - bx) - world.headings[i]

    rate = math.remainder(ang(t + 0.01) - ang(t - 0.01), 2 * math.pi) / 0.02
    return rad_to_bau(math.remainder(ang(t), 2 * math.pi)), int(round(rate / (2 * math.pi) * BAU))


_POLL_SCRIPT = """
import time, gc, sys, micropython
from array import array
import node_config as cfg
from main import preload
preload()  # the node's modules as main.py loads them (firmware/main.py NODE_MODULES)
from firmware.board import Board
from firmware.node import Node
kw = dict(getattr(cfg, 'BOARD', {}))
kw['step_pio'] = STEP_PIO
b = Board(**kw)
n = Node(b, cfg.ADDRESS, getattr(cfg, 'SETTINGS', None))
H = 250  # 16 µs bins up to 4 ms (8 x 500 B: the firmware since session 14 leaves ~5 KB less)
gc.collect()
SLOT = {2: 0, 3: 1, 4: 2, 5: 3}
hist = []
for _ in range(8):
    hist.append(array('H', bytes(2 * H)))
    gc.collect()
mx = array('l', bytes(4 * 8))
cnt = array('l', bytes(4 * 8))
heap = array('l', bytes(4 * 64))
idle = array('l', bytes(4 * 8))
work = array('l', bytes(4 * 8))
hk = 0
lock = array('l', [-1, 0, -1])  # heap_lock: from (µs into the run), until, MemoryError at
lock_err = None
LOCK_FROM = 3  # ST_SCANNING: the heap is locked from the first poll in SCANNING or later
gc.collect()
tk = time.ticks_us
td = time.ticks_diff
poll = n.poll
DIAG = DIAG_ON
lg = array('l', bytes(4 * 8))    # long polls (> 2 ms) by what they did: bit 0 a sweep ended,
lgmx = array('l', bytes(4 * 8))  # bit 1 a reply went out, bit 2 a frame was read
urc = array('l', bytes(4 * 9))   # underruns, by the last long poll within 4 ms before (8: none)
urs = array('l', bytes(4 * 8))   # underruns by the node's state
sw0 = n.sweeper
rd0 = n.commands.reader
pcat = 8
pend = 0
hd = array('l', bytes(4 * 4))   # the last 4 polls' durations (µs)
hi = 0
# the first 10 underruns: state, the last 4 polls' µs (the one that saw it last), µs since
# the tick before it, then Sweeper.last_underrun (gap, ramp level, steps to go, motion)
ure = array('l', bytes(4 * 100))
uk = 0
t0 = tk()
nxt = 0
while True:
    t = tk()
    el = td(t, t0)
    if el > DUR:
        break
    w = n.due_in_us()
    if lock[0] < 0 and n.state >= LOCK_FROM:
        lock[0] = el
        micropython.heap_lock()
    if DIAG:
        lt0 = n._last_tick
        a0 = n.sweeps
        a1 = n.replies
        a2 = rd0.frames + rd0.skipped
        a3 = sw0.underruns
    try:
        poll(t)
    except MemoryError as e:  # an allocation in the locked steady state: where, then go on
        micropython.heap_unlock()
        lock[2] = el
        lock_err = e
    d = td(tk(), t)
    if DIAG:
        c = (n.sweeps != a0) | ((n.replies != a1) << 1) | ((rd0.frames + rd0.skipped != a2) << 2)
        hd[hi] = d
        hi = (hi + 1) & 3
        if sw0.underruns != a3 and uk < 10:
            ure[uk * 10] = n.state
            for j in range(4):
                ure[uk * 10 + 1 + j] = hd[(hi + j) & 3]
            ure[uk * 10 + 5] = td(t, lt0)
            for j in range(4):
                ure[uk * 10 + 6 + j] = sw0.last_underrun[j]
            uk += 1
        if sw0.underruns != a3:
            urc[pcat if td(t, pend) < 4000 or d > 2000 else 8] += sw0.underruns - a3
            urs[n.state & 7] += sw0.underruns - a3
        if d > 2000:
            pcat = c
            pend = tk()
            lg[c] += 1
            if d > lgmx[c]:
                lgmx[c] = d
    s = SLOT.get(n.state, -1)
    if s >= 0:
        k = s * 2 + ((el // PHASE) & 1)
        if w > 0:
            idle[k] += d
        else:
            work[k] += d
        cnt[k] += 1
        if d > mx[k]:
            mx[k] = d
        j = d >> 4
        if j >= H:
            j = H - 1
        hist[k][j] += 1
    if el >= nxt and hk < 64 and (HEAP_ALL or lock[0] < 0):
        # gc.mem_free() walks the heap's table and held the loop ~8 ms between two polls, longer
        # than the 8 queued steps last: every TRACKING underrun this bench counted (15-17 a
        # run) followed such a gap, and none is left without it; the 2 SCANNING underruns of
        # sessions 12-13 were two samples before a TRACKING lock (8.6 ms since the tick before,
        # the polls around them short). So it is sampled only until the heap is locked, at
        # the first SCANNING poll (from then on any allocation raises MemoryError: the
        # stronger check), and once after the loop; HEAP_ALL (poll_costs(heap_all=True): the
        # allocation test, which counts no underruns) samples all the way
        heap[hk] = gc.mem_free()
        hk += 1
        nxt += DUR // 32
if lock[0] >= 0 and lock[2] < 0:
    micropython.heap_unlock()
lock[1] = el
if hk < 64:
    heap[hk] = gc.mem_free()
    hk += 1
b.de.value(0)
if lock_err is not None:
    sys.print_exception(lock_err)
print('@@lock', lock[0], lock[1], lock[2])
def pc(h, q):
    tot = 0
    for v in h:
        tot += v
    lim = tot * q // 100
    acc = 0
    for i in range(len(h)):
        acc += h[i]
        if acc > lim:
            return 16 * i + 8
    return -1
gcp = 0
for _ in range(3):
    t = tk()
    gc.collect()
    d = td(tk(), t)
    if d > gcp:
        gcp = d
ST = (2, 3, 4, 5)
print('@@poll', [(ST[k >> 1] * 2 + (k & 1), cnt[k], pc(hist[k], 50), pc(hist[k], 99), mx[k])
                 for k in range(8) if cnt[k]])
print('@@heap', list(heap[:hk]), DUR // 32, gcp, gc.mem_free())
from protocol import cobs as K, crc16 as C, frames as F
buf = bytearray(range(1, 58))
enc = bytearray(70)
m = K.encode_into(buf, 0, 57, enc)
dec = bytearray(70)
def tm(f, a, b2, c, d):
    t = tk()
    for _ in range(20):
        f(a, b2, c, d)
    return td(tk(), t) // 20
wr = F.FrameWriter()
def reply(_a, _b, _c, _d):
    wr.begin(0, 5, 1, 0x16)
    wr.map_header(2)
    wr.put_key('a')
    wr.put_int(4200000)
    wr.put_key('t')
    wr.put_int(1041234567)
    return wr.finish()
nat = (tm(C.crc16, buf, 0, 57, 0xFFFF), tm(K.encode_into, buf, 0, 57, enc),
       tm(K.decode_into, enc, 0, m, dec), tm(reply, 0, 0, 0, 0))
same = (C.crc16(buf, 0, 57, 0xFFFF) == C.crc16_py(buf, 0, 57, 0xFFFF))
ok_n = C._native is not None and K._nencode is not None
C._native = None
K._nencode = K._ndecode = None
F.end_frame = F.end_frame_py  # FrameWriter.finish's one call (bound at import)
e2 = bytearray(70)
m2 = K.encode_into(buf, 0, 57, e2)
same = same and m2 == m and e2 == enc
py = (tm(C.crc16, buf, 0, 57, 0xFFFF), tm(K.encode_into, buf, 0, 57, enc),
      tm(K.decode_into, enc, 0, m, dec), tm(reply, 0, 0, 0, 0))
print('@@hot', [ok_n, same, list(py), list(nat)])
print('@@idle', [(ST[k >> 1] * 2 + (k & 1), idle[k], work[k]) for k in range(8) if cnt[k]])
sw = n.sweeper
g = getattr(b, 'stepgen', None)
if DIAG:
    print('@@diag', list(lg), list(lgmx), list(urc), list(urs))
    print('@@ure', [list(ure[k * 10:k * 10 + 10]) for k in range(uk)])
print('@@gen', g is not None, sw.missed_slots, sw.underruns, sw.min_queued, sw.queued_sum,
      sw.refills, g.overflows if g is not None else -1, n.err['late'])
"""


def _stop_main(eng) -> None:
    """Run node 1 to main.py's grace period (before its watchdog starts), stop it there and
    reset it with /BARE on its flash, so main.py builds nothing: the script that runs then
    (raw_start) builds the only Board and Node, with the whole heap (tests/rp2040/grace.py)."""
    from tests.rp2040.grace import make_bare

    buf = bytearray()
    while b"starting in" not in buf and eng.t < 6_000_000:
        eng.advance_to(eng.t + 20_000)
        buf += eng.cdc_take(1)
    make_bare(eng, 1)


def poll_costs(seconds: float, heap_all: bool = False) -> dict:
    """The instrumented main loop on node 1 (115200) while the host drives it; the host puts
    other nodes' traffic (57-byte BEARINGs from nodes 9, 10 and 11 after each of its
    requests) on the bus in odd 200 ms phases. ``heap_all``: sample the free heap all the way
    (32 times), not only until the heap_lock (each sample holds the loop ~8 ms: the step
    queue underruns then)."""
    import ast

    from host.loopback.probe import BusProbe
    from host.loopback.rp2040.link import EmuLink
    from host.loopback.rp2040.repl import raw_finish, raw_start
    from protocol import messages as m
    from protocol.frames import encode_frame

    eng = _engine(1, 115200, record=False)
    try:
        _stop_main(eng)  # the instrumented loop runs instead
        dur_us = int(seconds * 1e6)
        phase_us = 200_000
        code = _POLL_SCRIPT.replace("DUR", str(dur_us)).replace("PHASE", str(phase_us)) \
            .replace("STEP_PIO", "True" if _STEP_PIO else "False") \
            .replace("DIAG_ON", "True" if _DIAG else "False") \
            .replace("HEAP_ALL", "True" if heap_all else "False")
        deadline = eng.t + dur_us + 10_000_000
        out = raw_start(eng, 1, code, deadline)
        t0 = eng.t  # the loop starts about now (node and host share the emulated clock)
        link = EmuLink(eng, step_us=200)
        probe = BusProbe(link.transact)
        # three neighbours' replies (57-byte BEARINGs from nodes 9, 10, 11) per cycle
        foreign = b"".join(encode_frame(0, src, 0x16, m.BEARING, {
            "a": 4200000, "t": 1041234567, "now": 1041236890, "amp": 812, "w": 93206, "q": 0,
            "n": 517, "st": 4}) for src in (9, 10, 11))
        k = 0
        state = None
        while eng.t < t0 + dur_us - 5000:
            odd = ((eng.t - t0) // phase_us) & 1
            f = probe.status(1)
            link.wait(0.001)
            if f is not None:
                state = f.payload.get(m.F_STATE)
            if state == m.ST_IDLE:
                probe.scan(1)
                link.wait(0.001)
            elif state in (m.ST_SCANNING, m.ST_TRACKING, m.ST_LOST) and k % 3 == 0:
                if eng.t - t0 > dur_us // 3:
                    _hint(probe, eng.world, 0, 1, link.now)  # the last two thirds: TRACKING
                    link.wait(0.001)
            probe.get_bearing(1)
            link.wait(0.001)
            if odd:
                eng.host_write(foreign)
                link.wait(0.016)  # 171 bytes at 115200: 14.8 ms on the wire
            else:
                link.wait(0.016)
            k += 1
        text = raw_finish(eng, 1, out, deadline)
    finally:
        eng.close()
    res: dict = {}
    for line in text.splitlines():
        if line.startswith("@@poll "):
            res["poll"] = ast.literal_eval(line[7:])
        elif line.startswith("@@hot "):
            res["hot"] = ast.literal_eval(line[6:])
        elif line.startswith("@@idle "):
            res["idle"] = ast.literal_eval(line[7:])
        elif line.startswith("@@ure "):
            res["ure"] = ast.literal_eval(line[6:])
        elif line.startswith("@@diag "):
            res["diag"] = ast.literal_eval("[" + line[7:].replace("] [", "], [") + "]")
        elif line.startswith("@@gen "):
            res["gen"] = line[6:].split()
        elif line.startswith("@@lock "):
            res["lock"] = [int(v) for v in line[7:].split()]
            # a MemoryError's traceback, printed just before, says where it allocated
            res["lock_trace"] = text[:text.find("@@lock ")].rsplit("@@", 1)[-1].strip()
        elif line.startswith("@@heap "):
            heap, every_us, gcp, free = _heap_line(line[7:])
            res["heap"], res["heap_every_us"], res["gc_pause_us"], res["free"] = \
                heap, every_us, gcp, free
    return res


_STEP_SCRIPT = """
import time
from firmware.board import Board
from firmware.stepgen import StepQueue
from firmware.stepper import Stepper
tk = time.ticks_us
td = time.ticks_diff
class P:
    def on(self): pass
    def off(self): pass
    def value(self, v=None): pass
def noop(a, b):
    pass
def noop0():
    pass
def per(f, n):
    t = tk()
    for _ in range(n):
        f()
    return td(tk(), t) / n
p = P()
empty = per(noop0, 200)
st = Stepper(p, p, None, pulse=noop)
st.move_to(1 << 28)
plan = per(st.step, 200)
q = StepQueue(8)
def push():
    q.push(tk(), 1, 417)
    q.retire()
push_retire = per(push, 200) - empty
ticks = per(tk, 200)
b = Board()
g = b.stepgen
sm = g.sm
put = per(lambda: sm.put(2), 200) - empty
sync = per(g.sync, 200)
st2 = Stepper(p, p, None, pulse=g.pulse)
st2.move_to(1 << 28)
tot = 0
for _ in range(100):
    while g.step_room() < 2:
        pass
    t = tk()
    st2.step()
    st2.step()
    tot += td(tk(), t)
def batch(k):
    # the refill's batch (StepGen.queue: firmware.steprun, viper on this port), k at a time
    st3 = Stepper(p, p, None, pulse=g.pulse)
    st3.move_to(1 << 28)
    tt = 0
    for _ in range(40):
        while g.step_room() < k:
            pass
        t = tk()
        g.queue(st3.s, st3.table, k)
        tt += td(tk(), t)
    return tt / (40 * k)
b2 = batch(2)
b8 = batch(8)
from firmware import steprun
from firmware.peak import PeakDetector
def slot_cost(native):
    # a sample slot's detector work (PeakDetector.add_slot, the triplet of a primed sweep;
    # firmware.fastpeak's machine code or the plain add3), µs a call
    pk = PeakDetector(1656)
    if not native:
        pk._native = None
    for sw in range(2):
        pk.begin()
        tt = 0
        for i in range(60):
            on = 200 + (900 if 25 <= i < 31 else 0) + (i * 7) % 5
            t = tk()
            pk.add_slot(200 + i % 3, on, 201 + i % 2, t, 1 if i % 9 == 4 else 0)
            tt += td(tk(), t)
        pk.finish(0)
    return tt / 60, pk._native is not None
sp, _n = slot_cost(False)
sf, nat_pk = slot_cost(True)
print('@@step', plan, push_retire, ticks, put, sync, tot / 200, empty, b2, b8,
      1 if steprun.run_steps_native is not None else 0, sp, sf, 1 if nat_pk else 0)
"""


def step_costs() -> dict:
    """What one step costs the node's loop on the emulated Pico (native code, µs a call, as
    the loop calls them): the planner (Stepper.step with a no-op pulse), the queue's push +
    retire, ticks_us(), the PIO FIFO put, a sync, and a whole step through the PIO generator
    (Stepper.step -> StepGen.pulse -> StepQueue.push -> sm.put). Push + retire and the put are
    timed inside a Python function, whose empty call ("empty") is taken off."""
    from host.loopback.rp2040.repl import raw_finish, raw_start

    eng = _engine(1, 115200, record=False)
    try:
        _stop_main(eng)
        deadline = eng.t + 30_000_000
        text = raw_finish(eng, 1, raw_start(eng, 1, _STEP_SCRIPT, deadline), deadline)
    finally:
        eng.close()
    for line in text.splitlines():
        if line.startswith("@@step "):
            keys = ("plan", "push_retire", "ticks", "put", "sync", "step", "empty",
                    "batch2", "batch8", "native", "slot_plain", "slot_fast", "native_pk")
            return dict(zip(keys, (float(v) for v in line[7:].split()), strict=True))
    raise RuntimeError(f"no step costs from the emulated Pico: {text[-400:]!r}")


_REQ_SCRIPT = """
import time, gc
from main import preload
preload()
from firmware.board import Board
from firmware.node import Node
from protocol import cobs as K, crc16 as C
b = Board()
n = Node(b, 1)
n.b_angle = 4200000
n.b_t = 1041234567
n.b_amp = 812
n.b_width = 93206
n.b_q = 0
n.b_n = 517
n.state = 4  # TRACKING (mode idle: no step queue to feed)
c = n.commands
NEW = not hasattr(c, '_slot_writer')  # (the BEARING2 in machine code since session 10)
def nosend(f):
    pass
c._send = nosend
tk = time.ticks_us
td = time.ticks_diff
rd = c.reader
gc.collect()
def req(fr):
    bd = bh = 1 << 30
    for _ in range(5):
        gc.collect()
        t = tk()
        rd.feed(fr, 0, len(fr))
        t1 = tk()
        rd.ready = False
        c._frame()
        t2 = tk()
        c.slot_due = -1
        if td(t1, t) < bd:
            bd = td(t1, t)
        if td(t2, t1) < bh:
            bh = td(t2, t1)
    return bd, bh
def best(f, a, b2, cc, d):
    m = 1 << 30
    for _ in range(5):
        t = tk()
        f(a, b2, cc, d)
        e = td(tk(), t)
        if e < m:
            m = e
    return m
def b2(_a, _b, _c, _d):
    c._bearing2(14, 123456) if NEW else c._bearing2(c._slot_writer, 14, 123456)
w = c._writer
def fin(_a, _b, _c, _d):
    w.begin(0, 1, 2, 0x16)
    w.seek(28)
    w.finish()
body = bytearray(range(1, 40))
wire = bytearray(48)
out = []
for name, fr in FRAMES:
    out.append((name, req(fr)))
print('@@req', out)
print('@@parts', [best(b2, 0, 0, 0, 0), best(fin, 0, 0, 0, 0),
                  best(C.crc16, body, 0, 28, 0xFFFF),
                  best(K.encode_into, body, 0, 30, wire),
                  best(C.crc16_py, body, 0, 28, 0xFFFF),
                  best(K._nencode, body, 0, 30, wire) if K._nencode else -1])
"""


def request_costs() -> dict:
    """What taking each request costs on a bare emulated Pico (its own Board and Node, min of
    5, µs): the reader's decode of the frame's bytes, then its handling and reply (the send a
    no-op); a POLL's handling includes building its BEARING2. Also the parts of a reply: a
    BEARING2's build (Commands._bearing2, finish included), FrameWriter.finish of a 28-byte
    body, protocol.crc16.crc16 and protocol.cobs.encode_into (the wrappers) and the viper loops
    they call."""
    import ast

    from host.loopback.rp2040.repl import raw_finish, raw_start
    from protocol import messages as m
    from protocol.frames import encode_frame

    frames = [
        ("POLL", encode_frame(0xFF, 0, 1, m.POLL, [3300, 3500, 1000, 1, 1, 2, 3])),
        ("STATUS", encode_frame(1, 0, 2, m.STATUS, {})),
        ("GET_BEARING", encode_frame(1, 0, 3, m.GET_BEARING, {})),
        ("HINT", encode_frame(1, 0, 4, m.HINT, {"a": 4194304, "r": -46603})),
        ("PING", encode_frame(1, 0, 5, m.PING, {})),
        ("HINTS", encode_frame(0xFF, 0, 6, m.HINTS, [1, 4194304, -46603, 2, 1, 2, 3, 5, 6])),
    ]
    code = _REQ_SCRIPT.replace("FRAMES", repr(frames))
    eng = _engine(1, 115200, record=False)
    try:
        _stop_main(eng)
        deadline = eng.t + 60_000_000
        text = raw_finish(eng, 1, raw_start(eng, 1, code, deadline), deadline)
    finally:
        eng.close()
    res: dict = {}
    for line in text.splitlines():
        if line.startswith("@@req "):
            res["req"] = ast.literal_eval(line[6:])
        elif line.startswith("@@parts "):
            res["parts"] = ast.literal_eval(line[8:])
    if "req" not in res:
        raise RuntimeError(f"no request costs from the emulated Pico: {text[-400:]!r}")
    return res


def print_request_costs() -> None:
    r = request_costs()
    print("per request on a bare emulated Pico, µs (min of 5): decode + handle and reply")
    for name, (dec, han) in r["req"]:
        print(f"  {name:12s} {dec} + {han}")
    p = r["parts"]
    print(f"  a BEARING2 built {p[0]}; FrameWriter.finish (28-byte body) {p[1]}; crc16() "
          f"{p[2]} (plain {p[4]}), cobs.encode_into() {p[3]} (its viper loop {p[5]})")


_ATTR_SCRIPT = """
import time, gc
from main import preload
preload()
from firmware.board import Board
from firmware.node import Node
b = Board()
n = Node(b, 1)
objs = [('Node', n), ('Board', b), ('Sweeper', n.sweeper), ('PeakDetector', n.sweeper.peak),
        ('Commands', n.commands), ('Stepper', n.stepper), ('Homing', n.homing)]
print('@@attrs', [(k, len(o.__dict__)) for k, o in objs])
tk = time.ticks_us
td = time.ticks_diff
class C:
    def m(self):
        pass
def mk(k):
    o = C()
    for i in range(k):
        setattr(o, 'a%d' % i, i)
    return o
def tmiss(o):
    t = tk()
    for _ in range(200):
        o.m()
    return td(tk(), t)
def thit(o):
    t = tk()
    for _ in range(200):
        o.a0
    return td(tk(), t)
def tbase(o):
    t = tk()
    for _ in range(200):
        pass
    return td(tk(), t)
res = []
for k in NS:
    o = mk(k)
    gc.collect()
    res.append((k, min(tmiss(o) for _ in range(3)), min(thit(o) for _ in range(3)) if k else -1))
print('@@base', min(tbase(None) for _ in range(3)))
print('@@cost', res)
"""


def attr_costs(ns: tuple[int, ...] = (0, 10, 20, 30, 36, 37, 38, 40, 42, 44, 45, 46, 47, 48, 50,
                                      58, 59)) -> dict:
    """How many instance attributes the node's objects have on a bare emulated Pico, and what
    an attribute lookup costs on an instance with k attributes (µs a lookup, min of 3 x 200,
    the empty loop taken off): a method call ``o.m()`` (a miss in the instance map, then the
    class) and a hit ``o.a0``. MicroPython's instance map (py/map.c) grows only when every
    slot is taken (sizes 12, 17, 23, 29, 37, 47, 59, ...), so a miss probes further as the map
    fills; a hit is found through the map lookup cache (rp2: MICROPY_OPT_MAP_LOOKUP_CACHE)."""
    import ast

    from host.loopback.rp2040.repl import raw_finish, raw_start

    eng = _engine(1, 115200, record=False)
    try:
        _stop_main(eng)
        deadline = eng.t + 120_000_000
        code = _ATTR_SCRIPT.replace("NS", repr(tuple(ns)))
        text = raw_finish(eng, 1, raw_start(eng, 1, code, deadline), deadline)
    finally:
        eng.close()
    res: dict = {}
    for line in text.splitlines():
        for key in ("attrs", "base", "cost"):
            if line.startswith(f"@@{key} "):
                res[key] = ast.literal_eval(line[len(key) + 3:])
    if "cost" not in res:
        raise RuntimeError(f"no attribute costs from the emulated Pico: {text[-400:]!r}")
    base = res["base"]
    res["per_lookup"] = [(k, (miss - base) / 200, (hit - base) / 200 if hit >= 0 else None)
                         for k, miss, hit in res["cost"]]
    return res


def print_attr_costs() -> None:
    r = attr_costs()
    print("instance attributes:", ", ".join(f"{k} {v}" for k, v in r["attrs"]))
    print("k attributes: a method call (instance-map miss) / an attribute hit, µs a lookup")
    for k, miss, hit in r["per_lookup"]:
        print(f"  {k:3d}  {miss:5.1f} / " + ("-" if hit is None else f"{hit:4.1f}"))


def qstr_order(run_us: int = 3_500_000) -> list[str]:
    """The dynamic qstrs of main.py's node on the emulated Pico, in the order they were
    interned (index = qstr number - the first dynamic one): run the node ``run_us`` emulated
    µs (into its poll loop), Ctrl-C, ``micropython.qstr_info(1)``. That prints the newest pool
    first; the pools before the newest are full, 20, 40, 80, ... entries (py/qstr.c: each
    twice the last; checked on the v1.27 image: main.py's names come first, each module's
    together). Why the numbering matters: firmware/README.md,
    "Why one attribute more broke the node"."""
    from host.loopback.rp2040.repl import raw_finish, raw_start

    eng = _engine(1, 115200, record=False)
    try:
        eng.advance_to(eng.t + run_us)
        eng.cdc_take(1)
        deadline = eng.t + 60_000_000
        code = "import micropython\nmicropython.qstr_info(1)\n"
        text = raw_finish(eng, 1, raw_start(eng, 1, code, deadline), deadline)
    finally:
        eng.close()
    dump = [ln[2:-1] for ln in text.splitlines() if ln.startswith("Q(")]
    sizes = []
    size = 20
    while sum(sizes) + size < len(dump):
        sizes.append(size)
        size *= 2
    newest = len(dump) - sum(sizes)
    pools = [dump[:newest]]
    k = newest
    for size in reversed(sizes):
        pools.append(dump[k:k + size])
        k += size
    return [q for pool in reversed(pools) for q in pool]


def _heap_line(text: str) -> tuple:
    import ast

    k = text.index("]") + 1
    heap = ast.literal_eval(text[:k])
    rest = [int(x) for x in text[k:].split()]
    return heap, rest[0], rest[1], rest[2]


def _fmt3(t: tuple) -> str:
    return "/".join(f"{v:.0f}" for v in t[:-1]) + f" (n={t[-1]})"


def main() -> int:
    why = missing()
    if why:
        print(f"rp2040 bench skipped: emulated Pico: {why}")
        return 0
    from protocol import messages as m

    print(f"firmware on the emulated Pico (rp2040js 1.4.3 cycle model, MicroPython v1.27.0 "
          f"rp2); {_RUN_S:.1f} emulated s of tracking per run; load average "
          f"{os.getloadavg()[0]:.1f}")
    t0 = time.perf_counter()
    pc = poll_costs(max(2.0, 2 * _RUN_S))
    print(f"(instrumented loop: {time.perf_counter() - t0:.0f} s wall)")
    names = m.STATE_NAMES
    print("per poll() cost, µs (median / p99 / max, polls; 16 µs bins), "
          "without | with other nodes' traffic:")
    by = {k: (n, p50, p99, mx) for k, n, p50, p99, mx in pc.get("poll", [])}
    for st in (m.ST_IDLE, m.ST_SCANNING, m.ST_TRACKING):
        cells = []
        for ph in (0, 1):
            v = by.get(st * 2 + ph)
            p99 = ">4000" if v is not None and v[2] >= 3992 else (v[2] if v else 0)
            cells.append("-" if v is None else f"{v[1]} / {p99} / {v[3]} ({v[0]})")
        print(f"  {names[st]:9s} {cells[0]:>26s} | {cells[1]}")
    if "hot" in pc:
        ok_n, same, py, nat = pc["hot"]
        print(f"hot loops, µs per call (plain Python -> viper; native code loaded: {ok_n}, same "
              f"results: {same}): CRC-16 of 57 B {py[0]} -> {nat[0]}, COBS encode {py[1]} -> "
              f"{nat[1]}, decode {py[2]} -> {nat[2]}, a BEARING-sized FrameWriter frame "
              f"{py[3]} -> {nat[3]}")
    for k, idle, work in pc.get("idle", []):
        st, ph = k >> 1, k & 1
        tot = idle + work
        print(f"  {names[st]:9s} {'with' if ph else 'without'} traffic: CPU idle (polls with "
              f"nothing due) {100 * idle / tot if tot else 0:.0f}% of {tot / 1e3:.0f} ms "
              f"in poll()   (target in TRACKING >= 30%)")
    if "gen" in pc:
        g = pc["gen"]
        if g[0] == "True":
            refills = int(g[5]) or 1
            print(f"  step generator (PIO): slots missed {g[1]}, underruns {g[2]}, steps still "
                  f"queued at a refill: min {g[3]}, mean {int(g[4]) / refills:.1f} of 8 "
                  f"({refills} refills), FIFO overflows {g[6]}, STATUS late {g[7]}")
        else:
            print("  step generator: none (steps from Python)")
    if "diag" in pc:
        cnt, mx, urc, urs = pc["diag"]
        what = ("other", "sweep end", "reply", "sweep end + reply", "frame read",
                "sweep end + frame", "frame + reply", "all three")
        print("  long passes (> 2 ms) by what they did: " + ", ".join(
            f"{what[c]} {cnt[c]} (max {mx[c]} µs)" for c in range(8) if cnt[c]))
        print("  underruns seen within 4 ms of a long pass of that kind: " + ", ".join(
            f"{what[c]} {urc[c]}" for c in range(8) if urc[c]) + f"; of none {urc[8]}; by "
            "state: " + ", ".join(f"{m.STATE_NAMES[k]} {urs[k]}" for k in range(8) if urs[k]))
        for row in pc.get("ure", []):
            print(f"    underrun in {m.STATE_NAMES[row[0]]}: last polls {row[1:5]} µs, "
                  f"{row[5]} µs since the tick before; stood {row[6]} µs at ramp level "
                  f"{row[7]}, {row[8]} steps to go")
    heap = pc.get("heap", [])
    if len(heap) >= 4:
        every = pc["heap_every_us"] / 1e6
        print(f"free heap after the run: {heap[-1]} bytes (sampled until the heap_lock, then "
              f"once at the end: gc.mem_free() holds the loop for ms)")
        heap = heap[:-1]
        xs = [i * every for i in range(len(heap))]
        mean_x = sum(xs) / len(xs)
        mean_y = sum(heap) / len(heap)
        slope = sum((x - mean_x) * (y - mean_y) for x, y in zip(xs, heap, strict=True)) / \
            sum((x - mean_x) ** 2 for x in xs)
        print(f"free heap over {xs[-1]:.1f} emulated s (not an hour: emulation runs ~0.02-0.07x "
              f"real time here): {heap[0]} -> {heap[-1]} bytes, slope {slope:+.0f} bytes/s "
              f"(min {min(heap)}); worst gc.collect() pause {pc['gc_pause_us']} µs")
    if "lock" in pc:
        a, b, at = pc["lock"]
        if a < 0:
            print("heap_lock from SCANNING: never SCANNING in the instrumented run")
        elif at < 0:
            print(f"heap_lock from SCANNING through TRACKING on the rp2 port (Board: PIO "
                  f"steps, UART IRQ, ADC; the host's STATUS, HINT, GET_BEARING and the "
                  f"neighbours' frames): "
                  f"{(b - a) / 1e6:.2f} emulated s locked, no allocation")
        else:
            print(f"heap_lock from SCANNING: MemoryError {(at - a) / 1e6:.2f} emulated s after the "
                  f"lock: an allocation in the steady state\n{pc.get('lock_trace', '')}")
    sc = step_costs()
    print(f"one step, µs a call (native; an empty Python call costs {sc['empty']:.0f}): planner "
          f"(Stepper.step) {sc['plan']:.0f}, queue push + retire {sc['push_retire']:.0f}, "
          f"ticks_us {sc['ticks']:.0f}, PIO put {sc['put']:.0f}, sync {sc['sync']:.0f}; a whole "
          f"step through the PIO generator {sc['step']:.0f} = {sc['step'] * 0.24:.0f}% of the "
          f"CPU at 2400 steps/s")
    print(f"  the refill's batch (StepGen.queue, firmware.steprun; machine code loaded: "
          f"{bool(sc['native'])}), µs a step: 2 at a time {sc['batch2']:.0f}, 8 at a time "
          f"{sc['batch8']:.0f} = {sc['batch2'] * 0.24:.0f}% / {sc['batch8'] * 0.24:.0f}% of "
          f"the CPU at 2400 steps/s")
    print(f"  a sample slot's detector work (PeakDetector.add_slot, µs a call): plain "
          f"{sc['slot_plain']:.0f}, machine code (firmware.fastpeak, loaded: "
          f"{bool(sc['native_pk'])}) {sc['slot_fast']:.0f}")
    for nodes, baud in ((1, 115200), (3, 115200), (3, 230400)):
        t1 = time.perf_counter()
        eng = _engine(nodes, baud)
        try:
            r = track(eng, _RUN_S)
        finally:
            eng.close()
        bps = ", ".join(f"{a}: {v:.1f}" for a, v in r["bearings_per_s"].items())
        print(f"\n{nodes} node(s) at {baud}: {r['seconds']:.2f} emulated s "
              f"({time.perf_counter() - t1:.0f} s wall), states {r['states']}")
        print(f"  bearings/s per node: {bps}   (targets: >= 50 for one node, >= 45 per node "
              f"for 3 nodes at 230400)")
        print(f"  request -> reply p50/p99 µs: {_fmt3(r['req_reply'])}   (target p99 <= 2000)")
        byte_us = 1e7 / baud
        print(f"  DE release after last stop bit p50/p99/max µs: {_fmt3(r['de'])}   "
              f"(target <= 1 byte = {byte_us:.1f})")
        print(f"  STEP period error |p50/p99/max| µs (cruise of full sweeps): "
              f"{_fmt3(r['step_err'])}   (target: none delayed > 50 by traffic)")
        print(f"  STEP period vs its 8 neighbours' median |p50/p99/max| µs: "
              f"{_fmt3(r['step_local'])}")
        n_st, worst, total = r["stalls"]
        print(f"  steps held past the profile's slowest period (1 ms) inside a sweep: {n_st} "
              f"of {total}, worst held {worst:.0f} µs")
        print(f"  answered {r['answered']}/{r['sent']}; bus {r['counters']}")
    # issue 14: protocol v2 on 3 Picos at 230400, the POLL the daemon makes of their PONG
    import inspect

    from firmware.board import Board, slot_late_default

    sig = inspect.signature(Board.__init__).parameters  # what the Pico's PONG says
    first = sig["slot_first_us"].default
    late = slot_late_default(230400)
    for rounds in (1, 16):  # the daemon's default, and enough to share the POLL's cost
        t1 = time.perf_counter()
        eng = _engine(3, 230400)
        try:
            v = poll_v2(eng, _RUN_S, first, late, rounds)
        finally:
            eng.close()
        per = ", ".join(f"{a}: {x:.1f}" for a, x in v["per_s"].items())
        new = ", ".join(f"{a}: {x:.1f}" for a, x in v["new_per_s"].items())
        print(f"\n3 nodes at 230400, protocol v2 (POLL first_us {v['first_us']}, late_us "
              f"{v['late_us']}, slot {v['slot_us']} µs, {rounds} round(s), {v['polls']} "
              f"POLLs; {v['seconds']:.2f} emulated s, {time.perf_counter() - t1:.0f} s "
              f"wall), states {v['states']}")
        print(f"  BEARING2 replies/s per node {per} (new bearings/s {new}); empty slots "
              f"{v['empty']}; achieved/wire limit {v['ratio']:.3f} (limit {v['limit']:.0f}/s;"
              f" target >= 0.85; the schedule itself allows {v['schedule_max']:.3f})")
        print(f"  reply start after its slot's start p50/p99/max µs: {_fmt3(v['late'])}, min "
              f"{v['late_min']:.0f}; bus {v['counters']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

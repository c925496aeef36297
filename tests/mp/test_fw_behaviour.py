"""Behaviour of the beacon firmware on SimBoard, run unchanged on CPython and on MicroPython.

Driven by tests/firmware/test_behaviour.py (CPython: each test_* here is a pytest item) and
tests/firmware/test_behaviour_on_micropython.py (the same module on the WebAssembly port).
Time is virtual: Bench polls the node at every due time it announces. Plain asserts only.
"""

import math
import random

from firmware.node import Node
from firmware.simboard import SimBoard
from protocol import messages as M
from protocol.frames import FrameDecoder, encode_frame, wrap_body

# a hang guard for the whole module on the WebAssembly port (2-3 min alone, over 7 min beside
# two emulated-Pico runs on a 2-core machine)
MP_TIMEOUT = 900

SPT = 1600
STEP_RAD = 2 * math.pi / SPT
MASK = (1 << 30) - 1
BAU_RAD = 2 * math.pi / (1 << 24)


class Rand:
    """Seeded random draws on both interpreters."""

    def __init__(self, seed):
        if hasattr(random, "Random"):
            r = random.Random(seed)
            self.bits = r.getrandbits
            self.uniform = r.uniform
        else:
            random.seed(seed)
            self.bits = random.getrandbits
            self.uniform = random.uniform

    def byte(self):
        return self.bits(8)


class Bench:
    """A node on a SimBoard in virtual time. The node's clock is (offset + t) mod 2**30."""

    def __init__(self, addr=5, config=None, offset=0, **board_kw):
        self.board = SimBoard(**board_kw)
        self.addr = addr
        self.offset = offset
        self.t = 0
        self.tp = 0  # time of the last poll
        self.board.now_us = offset & MASK
        self.node = Node(self.board, addr, config)
        self.dec = FrameDecoder()
        self.seq = 0
        self.heard = []  # every frame the node sent, in order
        self.polls = 0

    def now(self):
        return (self.offset + self.t) & MASK

    def _poll(self):
        n = self.board.now_us = self.now()
        self.tp = self.t
        self.node.poll(n)
        self.polls += 1
        data = self.board.uart.drain()
        if data:
            for f in self.dec.feed(data):
                self.heard.append(f)

    def run(self, us, until=None):
        """Advance virtual time by us (or until until() is true); returns True if it was."""
        end = self.t + us
        node = self.node
        while True:
            due = self.tp + node.due_in_us()  # due_in_us counts from the last poll
            if due <= self.t:
                due = self.t + 1 if self.tp == self.t else self.t
            if due > end:
                break
            self.t = due
            self._poll()
            if until is not None and until():
                return True
        self.t = end
        self.board.now_us = self.now()
        return False

    def raw(self, data):
        """Bytes arriving from the bus now; returns the frames the node sent in reply."""
        n0 = len(self.heard)
        self.board.uart.feed(data)
        st = self.board.rx_idle
        if getattr(self.board, "rx_stamped", False):  # the line idle at once: a stamp now
            i = st[1]
            st[i] = self.now()
            st[i + 1] = (st[0] + self.board.uart.any()) & 0xFFFFF
            st[1] = i + 2 if i < 8 else 2
        self._poll()
        # let the node finish sending (DE drop) without advancing the sweep much
        return self.heard[n0:]

    def send(self, kind, payload=None, dst=None, src=M.ADDR_HOST):
        self.seq = (self.seq + 1) & 0xFF
        if payload is None:
            payload = {}
        wire = encode_frame(self.addr if dst is None else dst, src, self.seq, kind, payload,
                            check=False)
        return self.raw(wire)

    def ask(self, kind, payload=None, expect=None):
        """Send a request and return the one reply (asserting there is exactly one)."""
        out = self.send(kind, payload)
        assert len(out) == 1, "expected one reply to %s, got %r" % (M.kind_name(kind), out)
        f = out[0]
        assert f.seq == self.seq and f.src == self.addr and f.dst == M.ADDR_HOST, f
        if expect is not None:
            assert f.kind == expect, "expected %s, got %r" % (M.kind_name(expect), f)
        return f

    def state(self):
        return self.node.state

    def homed(self):
        return self.run(4000000, lambda: self.node.state != M.ST_BOOT
                        and self.node.state != M.ST_HOMING)

    def tracking(self, limit_us=3000000):
        self.homed()
        self.ask(M.SCAN, expect=M.SCAN_ACK)
        return self.run(limit_us, lambda: self.node.state == M.ST_TRACKING)


def _err_steps(bau, ang):
    e = (bau * BAU_RAD - ang + math.pi) % (2 * math.pi) - math.pi
    return e / STEP_RAD


def _static(angle, rng=3.0):
    def target(t_us):
        return (angle, rng)
    return target


def _stats(xs):
    n = len(xs)
    m = sum(xs) / n
    v = sum((x - m) * (x - m) for x in xs) / n
    return m, math.sqrt(v)


def _collect(b, ang, n):
    """The errors (steps) of the next n new bearings."""
    errs = []
    last = b.node.bearings
    node = b.node
    while len(errs) < n:
        ok = b.run(1000000, lambda last=last: node.bearings != last)
        assert ok, "no new bearing within 1 s (state %d)" % node.state
        last = node.bearings
        errs.append(_err_steps(node.b_angle, ang))
    return errs


# ---------------------------------------------------------------- start-up and homing

def test_boot_then_homing_then_idle_at_the_switch():
    b = Bench(seed=3, target=None, start_steps=911)
    assert b.state() == M.ST_BOOT
    b.run(100000)
    assert b.state() == M.ST_BOOT
    b.run(400000, lambda: b.state() == M.ST_HOMING)
    assert b.state() == M.ST_HOMING
    assert b.homed()
    assert b.state() == M.ST_IDLE
    assert b.node.stepper.pos == 0
    assert b.board.rotor % SPT == 0  # the switch's edge, approached from below


def test_ping_answers_identity():
    b = Bench(seed=1)
    f = b.ask(M.PING, expect=M.PONG)
    p = f.payload
    assert p[M.F_PROTO] == M.PROTOCOL_VERSION and p[M.F_SPT] == SPT and p[M.F_ADDR] == 5
    assert p[M.F_FW].startswith("optiloc-fw") and p[M.F_BOOT] == b.board.boot_id() & 0xFFFF
    st = b.ask(M.STATUS, expect=M.STATUS_REPLY).payload
    assert st[M.F_STATE] == M.ST_BOOT and st[M.F_LAST_ERROR] == 0
    assert st[M.F_ERRORS] == {}  # only nonzero counters are sent


def test_stuck_home_switch_times_out_into_fault():
    b = Bench(seed=2, home_stuck="pressed")
    b.homed()
    assert b.state() == M.ST_FAULT
    st = b.ask(M.STATUS, expect=M.STATUS_REPLY).payload
    assert st[M.F_STATE] == M.ST_FAULT and st[M.F_LAST_ERROR] == M.E_HOMING_FAILED
    assert st[M.F_ERRORS]["homing"] == 1
    # it backed off no more than a quarter turn, then stopped with the driver disabled
    assert b.board.steps_taken <= SPT // 4 + 1 and not b.node.stepper.enabled
    f = b.ask(M.SCAN, expect=M.ERROR)
    assert f.payload[M.F_CODE] == M.E_BAD_STATE
    f = b.ask(M.GET_BEARING, expect=M.BEARING)
    assert f.payload[M.F_QUAL] == M.Q_NONE and f.payload[M.F_STATE] == M.ST_FAULT


def test_missing_home_switch_times_out_into_fault_and_home_retries():
    b = Bench(seed=2, home_stuck="open")
    b.homed()
    assert b.state() == M.ST_FAULT
    assert SPT <= b.board.steps_taken <= SPT * 5 // 4 + 1
    b.board.home._stuck = None  # the switch is repaired; HOME tries again
    f = b.ask(M.HOME, expect=M.HOME_ACK)
    assert f.payload[M.F_STATE] == M.ST_HOMING
    assert b.homed() and b.state() == M.ST_IDLE and b.board.rotor % SPT == 0


def test_a_bouncing_home_switch_is_debounced_to_its_edge():
    # contact bounce for 3 ms after each change (coin tosses), from several start positions
    for k in range(3):
        b = Bench(seed=40 + k, target=None, start_steps=300 + 503 * k, home_bounce_us=3000)
        assert b.homed()
        assert b.state() == M.ST_IDLE, k
        assert b.board.rotor % SPT == 0, (k, b.board.rotor % SPT)


def test_a_glitching_home_switch_still_homes_at_its_edge():
    # 2 % of the readings inverted (EMI), bouncing too: never a FAULT, the edge within a step
    for k in range(2):
        b = Bench(seed=50 + k, target=None, start_steps=200 + 700 * k, home_bounce_us=2000,
                  home_glitch=0.02)
        assert b.homed()
        assert b.state() == M.ST_IDLE, k
        e = (b.board.rotor + SPT // 2) % SPT - SPT // 2
        assert -1 <= e <= 1, (k, e)


def test_no_home_switch_uses_the_configured_index():
    b = Bench(seed=2, home=False, config={"home_index": 400})
    b.homed()
    assert b.state() == M.ST_IDLE and b.node.stepper.pos == 400


# ---------------------------------------------------------------- acquisition and tracking

def test_scan_acquires_and_tracks_a_static_target_noise_free():
    ang = 1.2345
    b = Bench(seed=4, target=_static(ang), noise=0.0)
    assert b.tracking()
    errs = _collect(b, ang, 40)
    worst = max(abs(e) for e in errs)
    print("noise-free: worst error %.4f step over %d bearings" % (worst, len(errs)))
    assert worst <= 0.1
    f = b.ask(M.GET_BEARING, expect=M.BEARING).payload
    assert f[M.F_QUAL] == M.Q_OK and f[M.F_STATE] == M.ST_TRACKING and f[M.F_AMP] > 100
    # lobe width (FWHM) is about 2.355 beam sigmas
    w_rad = f[M.F_WIDTH] * BAU_RAD
    assert 1.5 * 0.0105 < w_rad < 3.5 * 0.0105


def test_accuracy_noise_free_over_sub_step_offsets():
    worst = 0.0
    for k in range(5):
        ang = -2.0 + 0.9 * k + (k / 5.0) * STEP_RAD
        b = Bench(seed=10 + k, target=_static(ang, 2.0 + k), noise=0.0)
        assert b.tracking()
        for e in _collect(b, ang, 10):
            worst = max(worst, abs(e))
    print("noise-free, 5 angles x 10 bearings: worst %.4f step" % worst)
    assert worst <= 0.1


def test_accuracy_at_20_db_snr_over_200_sweeps():
    rng = 3.0
    amp = 3000.0 / (rng * rng)
    sigma = SimBoard.noise_for_snr(20.0, amp)
    ang = 0.4321
    b = Bench(seed=21, target=_static(ang, rng), noise=sigma)
    assert b.tracking()
    errs = _collect(b, ang, 210)
    m, sd = _stats(errs)
    print("SNR 20 dB (on/off difference, sigma %.1f counts per reading): bias %.3f step, "
          "sd %.3f step over %d sweeps" % (sigma, m, sd, len(errs)))
    assert abs(m) <= 0.1 and sd <= 0.5
    assert b.node.err["lost"] == 0


def test_tracking_gives_at_least_50_bearings_per_second():
    b = Bench(seed=5, target=_static(-0.8))
    assert b.tracking()
    n0 = b.node.bearings
    b.run(1000000)
    rate = b.node.bearings - n0
    print("bearings per virtual second in TRACKING: %d" % rate)
    assert rate >= 50


def test_a_sample_every_second_step_keeps_the_accuracy_and_the_rate():
    # the Pico's board samples every 2nd step (firmware/board.py sample_stride): the lobe
    # centre and width are still in steps, full sweeps still close on themselves
    worst = 0.0
    for k in range(3):
        ang = -1.7 + 1.1 * k + (k / 3.0) * STEP_RAD
        b = Bench(seed=40 + k, target=_static(ang, 2.0 + k), noise=0.0, sample_stride=2)
        assert b.tracking()
        for e in _collect(b, ang, 10):
            worst = max(worst, abs(e))
    print("stride 2, noise-free, 3 angles x 10 bearings: worst %.4f step" % worst)
    assert worst <= 0.15
    rng = 3.0
    sigma = SimBoard.noise_for_snr(20.0, 3000.0 / (rng * rng))
    b = Bench(seed=21, target=_static(0.4321, rng), noise=sigma, sample_stride=2)
    assert b.tracking()
    m, sd = _stats(_collect(b, 0.4321, 100))
    n0 = b.node.bearings
    b.run(1000000)
    rate = b.node.bearings - n0
    print("stride 2, SNR 20 dB: bias %.3f step, sd %.3f step; %d bearings/s" % (m, sd, rate))
    assert abs(m) <= 0.15 and sd <= 0.7 and rate >= 50
    assert b.node.err["lost"] == 0


def test_split_passes_change_no_bearing():
    # the Pico's board samples in one pass and refills the step queue in the next
    # (split_passes, firmware/sweeps.py): the steps' times and the samples are the same, so
    # the bearings are too, to the bit, with 20 dB noise
    rng = 3.0
    sigma = SimBoard.noise_for_snr(20.0, 3000.0 / (rng * rng))
    got = []
    for split in (False, True):
        b = Bench(seed=23, target=_static(0.4321, rng), noise=sigma, sample_stride=2,
                  split_passes=split)
        assert b.tracking()
        n0 = b.node.bearings
        b.run(1000000)
        nd = b.node
        got.append((nd.bearings - n0, (nd.b_angle, nd.b_t, nd.b_amp, nd.b_width), b.polls,
                    nd.sweeper.underruns))
    print("split passes: %d bearings/s, %d polls (unsplit %d)" % (got[1][0], got[1][2], got[0][2]))
    assert got[1][2] > got[0][2]  # the passes were split: more of them
    assert got[1][:2] == got[0][:2] and got[1][0] >= 50
    assert got[1][3] == got[0][3] == 0


def test_a_sweep_end_in_parts_keeps_the_bearings():
    # with split_end the peak detector's finish runs in parts (firmware/sweeps.py), the loop
    # given a pass between two when something waits for it: with a static target at 20 dB,
    # and a moving one tracked with a HINT's rate (the next sweep under way while the parts
    # run), the node keeps its bearing rate and accuracy, and no step runs dry
    rng = 3.0
    sigma = SimBoard.noise_for_snr(20.0, 3000.0 / (rng * rng))
    got = []
    for split in (False, True):
        b = Bench(seed=23, target=_static(0.4321, rng), noise=sigma, sample_stride=2,
                  split_end=split)
        assert b.tracking()
        m, sd = _stats(_collect(b, 0.4321, 60))
        n0 = b.node.bearings
        b.run(1000000)
        got.append((b.node.bearings - n0, m, sd, b.node.sweeper.underruns, b.polls))
    print("sweep end in parts: (bearings/s, bias, sd, underruns, polls) %r, in one %r"
          % (got[1], got[0]))
    assert got[1][4] == got[0][4]  # nothing waited for the loop: no pass more
    for n, m, sd, under, _ in got:
        assert n >= 50 and abs(m) <= 0.15 and sd <= 0.7 and under == 0
    w = math.radians(20.0)

    def target(t_us):
        return (0.5 + w * t_us * 1e-6, 3.0)

    b = Bench(seed=9, target=target, noise=0.0, split_end=True)
    assert b.tracking()
    n0 = b.node.bearings
    for _ in range(10):
        ang = 0.5 + w * b.t * 1e-6
        b.ask(M.HINT, {M.F_ANGLE: int(ang / BAU_RAD) & M.BAU_MASK,
                       M.F_RATE: int(w / BAU_RAD)}, expect=M.HINT_ACK)
        b.run(100000)
    assert b.node.bearings - n0 >= 50 and b.node.err["missed"] == 0
    assert b.node.sweeper.underruns == 0


def test_a_request_during_a_sweep_end_in_parts_is_answered_between_them():
    # split_end: a request whose bytes come in while the detector's finish runs is read and
    # answered before the finish's next part (the loop gets a pass between the parts), not
    # after the whole finish as without the split
    wire = encode_frame(5, M.ADDR_HOST, 77, M.GET_BEARING, {}, check=False)
    for split in (False, True):
        b = Bench(seed=23, target=_static(0.4321, 3.0), noise=0.0, sample_stride=2,
                  split_end=split)
        assert b.tracking()
        pk = b.node.sweeper.peak
        more = pk.finish_more
        heard = []  # when each part began: bytes unread, a reply written

        def spy(b=b, more=more, heard=heard):
            if not heard:
                b.board.uart.feed(wire)  # the request arrives during the first part
            u = b.board.uart
            heard.append((u.any(), u.tx_pending()))
            return more()

        pk.finish_more = spy
        b.run(100000, lambda b=b, heard=heard: len(heard) >= 2)
        pk.finish_more = more
        b.run(5000)  # (without the split the request is read in the next pass)
        assert len(heard) >= 2
        replies = [f for f in b.heard if f.seq == 77]
        assert len(replies) == 1 and replies[0].kind == M.BEARING
        # read and answered between the first part and the second with the split only
        assert heard[0] == (len(wire), False)
        assert heard[1] == ((0, True) if split else (len(wire), False))


def test_tracks_a_moving_target_and_timestamps_the_lobe_centre():
    # 20 deg/s, the bearing rate of a robot at 0.5 unit/s seen from 1.4 units
    w = math.radians(20.0)
    a0 = 0.2

    def target(t_us):
        return (a0 + w * t_us * 1e-6, 3.0)

    b = Bench(seed=6, target=target, noise=0.0)
    assert b.tracking()
    node = b.node
    errs = []
    last = node.bearings
    for _ in range(100):
        assert b.run(200000, lambda last=last: node.bearings != last)
        last = node.bearings
        truth = a0 + w * node.b_t * 1e-6  # where the target was at the reported time
        errs.append(_err_steps(node.b_angle, truth))
    m, sd = _stats(errs)
    print("moving 20 deg/s: angle-at-timestamp error mean %.3f sd %.3f step" % (m, sd))
    assert abs(m) <= 0.15 and sd <= 0.15
    assert node.err["lost"] == 0


def test_hint_steers_the_sweep_and_its_rate_is_used():
    w = math.radians(90.0)  # 400 steps/s: more than a sweep's margin per sweep of lag

    def target(t_us):
        return (1.0 + w * t_us * 1e-6, 3.0)

    def run(rate):
        b = Bench(seed=7, target=target, noise=0.0)
        assert b.tracking()
        node = b.node
        m0 = node.err["missed"]
        n0 = node.bearings
        for _ in range(20):
            ang = 1.0 + w * b.t * 1e-6
            f = b.ask(M.HINT, {M.F_ANGLE: int(ang / BAU_RAD) & M.BAU_MASK,
                               M.F_RATE: int(rate / BAU_RAD)}, expect=M.HINT_ACK)
            assert f.payload[M.F_STATE] in (M.ST_TRACKING, M.ST_LOST, M.ST_SCANNING)
            b.run(100000)
        return node.err["missed"] - m0, node.bearings - n0, node.hints

    with_rate = run(w)
    without = run(0.0)
    print("90 deg/s for 2 s: (missed, bearings, hints) with the rate %r, without %r"
          % (with_rate, without))
    assert with_rate[2] == 20 and with_rate[0] <= 2 and with_rate[1] >= 100
    assert without[0] > 5 * max(with_rate[0], 1)


def test_with_a_hint_rate_the_motor_does_not_wait_for_the_peak_detector():
    # at a tracking reversal the next sweep's first steps are queued before the last
    # sweep's peak is run (the Pico's ~ms of fit then costs no pause); without a rate the
    # node waits for the result, as the next sweep depends on it
    w = math.radians(20.0)

    def target(t_us):
        return (0.5 + w * t_us * 1e-6, 3.0)

    def run(rate):
        b = Bench(seed=9, target=target, noise=0.0)
        assert b.tracking()
        sw = b.node.sweeper
        queued = []
        fin = sw._end_begin

        def spy(now, start, direction, full, overlap):
            queued.append(b.board.steps_pending())
            return fin(now, start, direction, full, overlap)

        sw._end_begin = spy
        n0 = b.node.bearings
        for _ in range(10):
            ang = 0.5 + w * b.t * 1e-6
            b.ask(M.HINT, {M.F_ANGLE: int(ang / BAU_RAD) & M.BAU_MASK,
                           M.F_RATE: int(rate / BAU_RAD)}, expect=M.HINT_ACK)
            b.run(100000)
        return queued, b.node.bearings - n0, b.node.err["missed"]

    q_rate, n_rate, miss_rate = run(w)
    q_none, n_none, _ = run(0.0)
    assert len(q_rate) > 40 and min(q_rate) > 0  # every reversal: steps already queued
    assert max(q_none) == 0  # without a rate: the peak first, the motor at rest
    assert miss_rate == 0 and n_rate >= n_none - 2


def test_hint_in_scanning_aids_acquisition():
    ang = 2.5

    def run(hint):
        b = Bench(seed=8, target=_static(ang), noise=0.0)
        b.homed()
        b.ask(M.SCAN, expect=M.SCAN_ACK)
        b.run(20000)
        if hint:
            f = b.ask(M.HINT, {M.F_ANGLE: int(ang / BAU_RAD), M.F_RATE: 0}, expect=M.HINT_ACK)
            assert f.payload[M.F_STATE] == M.ST_SCANNING
        t0 = b.t
        assert b.run(3000000, lambda: b.node.state == M.ST_TRACKING)
        return b.t - t0

    aided, unaided = run(True), run(False)
    print("acquisition: %d us with a hint, %d us without" % (aided, unaided))
    assert aided < unaided / 2


def test_an_aided_sweep_that_found_nothing_is_tried_again():
    # the robot unseen by the first aided sweep (on a board, a lobe the node was too busy to
    # sample around reads as one sample: a spike), then seen: the next HINTs still aim sector
    # sweeps at it instead of waiting for a full sweep
    ang = 2.5
    visible = [False]

    def target(t_us):
        return (ang, 3.0) if visible[0] else None

    b = Bench(seed=8, target=target, noise=0.0)
    b.homed()
    b.ask(M.SCAN, expect=M.SCAN_ACK)
    b.run(20000)
    hint = {M.F_ANGLE: int(ang / BAU_RAD), M.F_RATE: 0}
    b.ask(M.HINT, hint, expect=M.HINT_ACK)
    assert b.run(1000000, lambda: b.node.sweeper.aid_blocked == 1)  # the aided sweep: empty
    b.run(100000)  # the full sweep under way has left the robot's bearing behind
    visible[0] = True
    t0 = b.t
    for _ in range(20):
        b.ask(M.HINT, hint, expect=M.HINT_ACK)
        if b.run(30000, lambda: b.node.state == M.ST_TRACKING):
            break
    print("acquired %d us after the robot came into view" % (b.t - t0))
    # (a full sweep's way back to it: ~1.1 s)
    assert b.node.state == M.ST_TRACKING and b.t - t0 < 400000
    # three empty aided sweeps in a row: hints then wait for a full sweep
    assert b.node.sweeper.aid_blocked == 0


def test_a_hint_before_the_detector_is_primed_waits_for_it():
    # a HINT at once after SCAN, the robot near the rotor: the detector has not yet seen the
    # PRIME samples that set its noise (unprimed it cannot see a lobe), and at the Pico's
    # stride 2 a sector sweep has fewer than PRIME slots; cutting the full sweep then made
    # every aided sweep blind (~0.83 s here; on the emulated Pico the node stayed in SCANNING)
    for off in (15, -30, 120):
        b = Bench(seed=8, target=_static(off * STEP_RAD), noise=0.0, sample_stride=2)
        b.homed()
        b.ask(M.SCAN, expect=M.SCAN_ACK)
        b.run(3000)
        assert b.node.peak.mad16 < 0 and b.node.stepper.pos != off
        t0 = b.t
        hint = {M.F_ANGLE: int(off * STEP_RAD / BAU_RAD) & M.BAU_MASK, M.F_RATE: 0}
        for _ in range(40):
            b.ask(M.HINT, hint, expect=M.HINT_ACK)
            if b.run(20000, lambda bb=b: bb.node.state == M.ST_TRACKING):
                break
        print("robot %d steps away: acquired %d us after the first hint" % (off, b.t - t0))
        assert b.node.state == M.ST_TRACKING and b.t - t0 < 300000


def test_target_disappears_then_lost_then_reacquired():
    ang = -1.1
    visible = [True]

    def target(t_us):
        return (ang, 3.0) if visible[0] else None

    b = Bench(seed=9, target=target)
    assert b.tracking()
    visible[0] = False
    assert b.run(1000000, lambda: b.node.state == M.ST_LOST)
    f = b.ask(M.GET_BEARING, expect=M.BEARING).payload
    assert f[M.F_QUAL] == M.Q_NONE and f[M.F_STATE] == M.ST_LOST
    assert f[M.F_ANGLE] == f[M.F_TIME] == f[M.F_AMP] == f[M.F_WIDTH] == 0
    assert f[M.F_MSEQ] == b.node.bearings
    assert b.run(3000000, lambda: b.node.state == M.ST_SCANNING)
    st = b.ask(M.STATUS, expect=M.STATUS_REPLY).payload
    assert st[M.F_ERRORS]["lost"] == 1 and st[M.F_ERRORS]["missed"] >= b.node.lostk
    b.run(500000)
    assert b.node.state == M.ST_SCANNING
    visible[0] = True
    assert b.run(3000000, lambda: b.node.state == M.ST_TRACKING)
    errs = _collect(b, ang, 5)
    assert max(abs(e) for e in errs) < 0.5


def test_photodiode_saturating_is_flagged_and_still_tracked():
    ang = 0.9
    b = Bench(seed=11, target=_static(ang, 0.5), noise=1.0)  # 12000 counts: far over the top
    assert b.tracking()
    errs = _collect(b, ang, 20)
    f = b.ask(M.GET_BEARING, expect=M.BEARING).payload
    assert f[M.F_QUAL] & M.Q_SATURATED
    assert max(abs(e) for e in errs) < 0.5  # a flat top is still centred
    st = b.ask(M.STATUS, expect=M.STATUS_REPLY).payload
    assert st[M.F_ERRORS]["saturated"] > 0


def test_ambient_light_saturating_the_photodiode():
    ang = 0.9
    b = Bench(seed=32, target=_static(ang), noise=1.0)
    assert b.tracking()
    b.board.ambient = 5000.0  # sunlight on the photodiode: both readings at the top
    assert b.run(1000000, lambda: b.node.state == M.ST_LOST)
    st = b.ask(M.STATUS, expect=M.STATUS_REPLY).payload
    assert st[M.F_ERRORS]["amb_sat"] > 0 and st[M.F_STATE] in (M.ST_LOST, M.ST_SCANNING)
    b.board.ambient = 400.0
    assert b.run(3000000, lambda: b.node.state == M.ST_TRACKING)
    assert max(abs(e) for e in _collect(b, ang, 5)) < 0.5


def _blink_slots(b, us=2000000):
    """Slots (100 ms) the status LED was on during us."""
    on = 0
    for _ in range(us // 100000):
        b.run(100000)
        on += b.board.status_led.value()
    return on


def test_status_led_blinks_the_state():
    b = Bench(seed=33, target=_static(0.2))
    b.homed()
    assert _blink_slots(b) == 1  # IDLE: one blink per 2 s
    assert b.tracking()
    assert _blink_slots(b) == 19  # TRACKING: on, one short gap
    f = Bench(seed=34, home_stuck="pressed")
    f.homed()
    assert _blink_slots(f) == 10  # FAULT: 1 s on, 1 s off
    assert f.board.led.value() in (0, 1)


def test_weak_target_is_flagged_weak():
    ang = 0.3
    amp = 3000.0 / 36.0
    # 17 dB: above the 5-sigma detection threshold, below the 8-sigma "ok" level
    b = Bench(seed=12, target=_static(ang, 6.0), noise=SimBoard.noise_for_snr(17.0, amp))
    assert b.tracking()
    _collect(b, ang, 20)
    flags = 0
    for _ in range(20):
        flags |= b.ask(M.GET_BEARING, expect=M.BEARING).payload[M.F_QUAL]
        b.run(20000)
    assert flags & M.Q_WEAK


def test_two_reflectors_flag_multiple_peaks():
    for sep in (16, 30):  # lobes merged into one run, and two separate runs

        def target(t_us, sep=sep):
            return [(0.5, 3.0), (0.5 + sep * STEP_RAD, 3.2)]

        b = Bench(seed=13, target=target, noise=0.5)
        b.homed()
        b.ask(M.SCAN, expect=M.SCAN_ACK)
        assert b.run(3000000, lambda b=b: b.node.bearings > 0)
        f = b.ask(M.GET_BEARING, expect=M.BEARING).payload
        assert f[M.F_QUAL] & M.Q_MULTIPLE, (sep, f)


def test_one_reflector_is_not_multiple_across_the_full_sweeps_overlap():
    # a target right at the back (+-180 deg) is seen at both ends of a full sweep
    b = Bench(seed=30, target=_static(math.pi - 2 * STEP_RAD), noise=0.5)
    b.homed()
    b.ask(M.SCAN, expect=M.SCAN_ACK)
    assert b.run(3000000, lambda: b.node.bearings > 0)
    assert b.node.b_q == M.Q_OK


def test_ambient_drift_cancels():
    ang = -0.2
    b = Bench(seed=14, target=_static(ang), noise=0.0, ambient=1500.0, ambient_drift=1200.0,
              ambient_period_s=0.05)
    assert b.tracking()
    errs = _collect(b, ang, 30)
    assert max(abs(e) for e in errs) <= 0.1


def test_mains_flicker_cancels_with_a_boards_sample_timing():
    # 1000-count 100 Hz flicker, readings 50 us apart (ADC 20 us, settle 30 us): an on-off
    # pair would keep up to 31 counts of it (a 10 % error on this lobe); off-on-off keeps 0.2
    ang = 0.7
    for hz in (100.0, 120.0):
        b = Bench(seed=15, target=_static(ang), noise=0.0, ambient=1500.0, flicker=1000.0,
                  flicker_hz=hz, settle_us=30, adc_us=20)
        assert b.tracking()
        errs = _collect(b, ang, 30)
        worst = max(abs(e) for e in errs)
        print("flicker %d Hz, noise-free: worst %.4f step" % (hz, worst))
        assert worst <= 0.1, (hz, worst)
        assert b.node.b_q == M.Q_OK, b.node.b_q


def test_pwm_light_gives_no_bearing_with_the_robot_hidden():
    # 20 % duty 1 kHz PWM lighting: square edges between the readings of a step
    for amp in (20.0, 1000.0):
        b = Bench(seed=16, target=None, pwm=amp, pwm_duty=0.2, pwm_hz=1000.0, settle_us=30,
                  adc_us=20)
        b.homed()
        b.ask(M.SCAN, expect=M.SCAN_ACK)
        s0 = b.node.sweeps
        b.run(3500000)  # about 5 full sweeps
        assert b.node.sweeps - s0 >= 4
        assert b.node.bearings == 0, (amp, b.node.bearings)
        assert b.node.state == M.ST_SCANNING
        # and not blind: big edges are all dropped, so the detection threshold stays at 5
        # sigma of the 2-count noise (~12 counts; the old detector's rose to ~600); edges
        # about the size of the rejection threshold (20 counts) are partly missed and count
        # as noise, which may double it (measured: 24), still far below a lobe (333)
        pk = b.node.sweeper.peak
        height = pk.threshold() - (pk.base16 >> 4)
        assert height <= (20 if amp >= 100 else 40), (amp, height)


def test_pwm_light_with_the_robot_in_view_tracks_it():
    ang = -0.6
    b = Bench(seed=17, target=_static(ang), noise=2.0, pwm=1000.0, pwm_duty=0.2,
              pwm_hz=1000.0, settle_us=30, adc_us=20)
    assert b.tracking()
    errs = _collect(b, ang, 30)
    m, sd = _stats(errs)
    print("PWM 1000 counts, 1 kHz: bias %.3f sd %.3f worst %.3f step"
          % (m, sd, max(abs(e) for e in errs)))
    assert max(abs(e) for e in errs) < 0.3
    assert b.node.err["lost"] == 0


def test_an_amplifier_rail_below_the_adc_top_is_saturation():
    # the op-amp saturates at 3000 counts: sat_level says where its rail is
    ang = 0.9
    b = Bench(seed=18, target=_static(ang, 0.5), noise=1.0, saturation=3000.0,
              config={"sat_level": 2990})
    assert b.tracking()
    errs = _collect(b, ang, 10)
    assert max(abs(e) for e in errs) < 0.5
    f = b.ask(M.GET_BEARING, expect=M.BEARING).payload
    assert f[M.F_QUAL] & M.Q_SATURATED and not f[M.F_QUAL] & M.Q_AMBIENT
    # with the default (the ADC's top) the same flat top goes unflagged
    c = Bench(seed=18, target=_static(ang, 0.5), noise=1.0, saturation=3000.0)
    assert c.tracking()
    _collect(c, ang, 3)
    assert not c.node.b_q & M.Q_SATURATED


def test_ambient_light_near_the_rail_is_flagged_ambient():
    # flicker peaks drive the LED-off readings into the rail now and then
    ang = 0.9
    b = Bench(seed=19, target=_static(ang), noise=1.0, ambient=3700.0, flicker=400.0,
              flicker_hz=100.0, settle_us=30, adc_us=20)
    assert b.tracking()
    flags = 0
    for _ in range(40):
        _collect(b, ang, 1)
        flags |= b.node.b_q
    assert flags & M.Q_AMBIENT
    st = b.ask(M.STATUS, expect=M.STATUS_REPLY).payload
    assert st[M.F_ERRORS]["amb_sat"] > 0


def test_timestamps_wrap_safely():
    ang = 0.77
    b = Bench(seed=15, target=_static(ang), offset=MASK - 1500000)  # wraps 1.5 s in
    assert b.tracking()
    t0 = b.t
    errs = _collect(b, ang, 120)  # about 2 s: across the wrap
    assert t0 < 1500000 < b.t  # the clock did wrap while tracking
    assert max(abs(e) for e in errs) < 1.0
    f = b.ask(M.GET_BEARING, expect=M.BEARING).payload
    age = (f[M.F_NOW] - f[M.F_TIME]) & MASK
    assert 0 <= age < 60000 and f[M.F_NOW] == b.now()


# ---------------------------------------------------------------- the bus

def test_frame_for_another_node_is_ignored():
    b = Bench(seed=16, target=_static(0.1))
    b.homed()
    assert b.send(M.SCAN, dst=6) == []
    assert b.send(M.PING, dst=6) == []
    assert b.send(M.PING, src=7) == []  # not from the master
    assert b.state() == M.ST_IDLE and b.board.de.rises == 0


def test_requests_from_before_the_loop_started_are_read_and_not_answered():
    # main.py: the UART is set up, then GRACE_MS pass before the poll loop; the host's
    # requests of that time are stale (it gave up on each), and answering them all at once
    # made every node drive the bus together (3 emulated Picos: 11 node-node collisions)
    b = Bench(seed=4)
    stale = b""
    for seq in (1, 2, 3):
        stale += encode_frame(5, M.ADDR_HOST, seq, M.PING, {})
    other = encode_frame(6, M.ADDR_HOST, 9, M.PING, {})  # another node's: not counted
    last = encode_frame(5, M.ADDR_HOST, 4, M.PING, {})
    b.board.uart.feed(stale + other + last[:4])  # the 4th is still arriving
    assert b.node.commands.discard() == 3
    assert b.board.uart.drain() == b"" and b.node.commands.stale == 3
    b.seq = 4
    out = b.raw(last[4:])  # its end arrives once the node runs: answered, exactly once
    assert [(f.kind, f.seq) for f in out] == [(M.PONG, 4)]
    assert b.node.commands.discard() == 0
    assert b.ask(M.PING, expect=M.PONG).seq == 5


def test_broadcast_is_acted_on_and_never_answered():
    b = Bench(seed=17, target=_static(0.1))
    b.homed()
    assert b.send(M.SCAN, dst=M.ADDR_BROADCAST) == []
    assert b.state() == M.ST_SCANNING
    assert b.send(M.CONFIG, {M.F_LOST_K: 9}, dst=M.ADDR_BROADCAST) == []
    assert b.node.lostk == 9
    for kind in (M.PING, M.STATUS, M.GET_BEARING, M.HINT, 0x42):
        assert b.send(kind, {}, dst=M.ADDR_BROADCAST) == []
    assert b.send(M.SYNC, {M.F_HOST_TIME: 1700000000123456}, dst=M.ADDR_BROADCAST) == []
    assert b.node.syncs == 1 and b.node.sync_host_low30 == 1700000000123456 & MASK
    b.run(500000)
    assert b.board.de.rises == 0 and b.heard == []


def test_unknown_kind_and_reply_kinds_get_error():
    b = Bench(seed=18)
    for kind in (0x42, M.PONG, M.BEARING, 0x00):
        f = b.ask(kind, {}, expect=M.ERROR).payload
        assert f[M.F_CODE] == M.E_UNKNOWN_KIND and f[M.F_REQ_KIND] == kind


def test_bad_fields_get_error():
    b = Bench(seed=19)
    bad = (
        (M.HINT, {M.F_ANGLE: "north", M.F_RATE: 0}),
        (M.HINT, {M.F_ANGLE: 5}),
        (M.HINT, [1, 2]),
        (M.CONFIG, {"speeed": 100}),
        (M.CONFIG, {M.F_SPEED: 1.5}),
        (M.PING, 7),
        (M.GET_BEARING, {"x": [1, 2]}),
    )
    for kind, payload in bad:
        f = b.ask(kind, payload, expect=M.ERROR).payload
        assert f[M.F_CODE] == M.E_BAD_FIELD, (kind, payload, f)
    # SYNC is never answered (SPEC 4.8), even a bad or an addressed one
    assert b.send(M.SYNC, {}) == [] and b.send(M.SYNC, {M.F_HOST_TIME: "x"}) == []
    assert b.send(M.SYNC, {M.F_HOST_TIME: 5}) == [] and b.node.syncs == 1
    # a frame with another protocol version: E_VERSION
    body = bytes((M.PROTOCOL_MAX + 1, 5, M.ADDR_HOST, 77, M.PING, 0x80))
    out = b.raw(wrap_body(body))
    assert len(out) == 1 and out[0].kind == M.ERROR and out[0].payload[M.F_CODE] == M.E_VERSION


def test_config_out_of_range_is_rejected_and_old_config_kept():
    b = Bench(seed=20)
    before = b.ask(M.CONFIG, {}, expect=M.CONFIG_ACK).payload
    bad = (
        {M.F_SPEED: 10 ** 6}, {M.F_SPEED: 10}, {M.F_ACCEL: 0}, {M.F_ACCEL: 1 << 40},
        {M.F_SECTOR: 1}, {M.F_SECTOR: 1 << 24}, {M.F_THRESH: -1}, {M.F_THRESH: 5000},
        {M.F_LOST_K: 0}, {M.F_LOST_K: 1000}, {M.F_LOST_K: 3, M.F_SPEED: -5},
        {M.F_SPEED: 20000, M.F_ACCEL: 1000},  # a ramp longer than the table
    )
    for payload in bad:
        f = b.ask(M.CONFIG, payload, expect=M.ERROR).payload
        assert f[M.F_CODE] == M.E_OUT_OF_RANGE, (payload, f)
        assert b.ask(M.CONFIG, {}, expect=M.CONFIG_ACK).payload == before
    f = b.ask(M.CONFIG, {M.F_LOST_K: 7, M.F_THRESH: 40}, expect=M.CONFIG_ACK).payload
    assert f[M.F_LOST_K] == 7 and f[M.F_THRESH] == 40 and f[M.F_SPEED] == before[M.F_SPEED]
    # a top speed below the start speed is fine: the motor then runs without a ramp
    f = b.ask(M.CONFIG, {M.F_SPEED: 600}, expect=M.CONFIG_ACK).payload
    assert f[M.F_SPEED] == 600 and b.node.stepper.start_speed == 600


def test_config_changes_the_sweep():
    b = Bench(seed=21, target=_static(-2.0))
    assert b.tracking()
    sector = 24 * (1 << 24) // SPT
    f = b.ask(M.CONFIG, {M.F_SECTOR: sector, M.F_SPEED: 2000, M.F_ACCEL: 200000},
              expect=M.CONFIG_ACK).payload
    assert f[M.F_SECTOR] == sector and f[M.F_SPEED] == 2000
    b.run(100000)
    assert b.node.stepper.speed == 2000 and b.node.stepper.accel == 200000
    lo = hi = b.node.stepper.pos
    for _ in range(3000):
        b.run(300)
        p = b.node.stepper.pos
        lo = min(lo, p)
        hi = max(hi, p)
    assert 22 <= hi - lo <= 27, (lo, hi)
    assert b.node.state == M.ST_TRACKING


def test_hint_while_not_scanning_is_refused():
    b = Bench(seed=22, target=_static(0.5))
    b.homed()
    pos = b.node.stepper.pos
    f = b.ask(M.HINT, {M.F_ANGLE: 12345, M.F_RATE: 0}, expect=M.ERROR).payload
    assert f[M.F_CODE] == M.E_BAD_STATE
    b.run(300000)
    assert b.state() == M.ST_IDLE and b.node.stepper.pos == pos and b.node.hints == 0
    f = b.ask(M.HINT, {M.F_ANGLE: 1 << 24, M.F_RATE: 0}, expect=M.ERROR).payload
    assert f[M.F_CODE] == M.E_OUT_OF_RANGE
    f = b.ask(M.HINT, {M.F_ANGLE: 0, M.F_RATE: 1 << 40}, expect=M.ERROR).payload
    assert f[M.F_CODE] == M.E_OUT_OF_RANGE


def test_garbage_truncated_oversized_and_corrupted_frames():
    ang = 1.9
    b = Bench(seed=23, target=_static(ang))
    assert b.tracking()
    node = b.node
    rnd = Rand(5)
    good = encode_frame(5, 0, 200, M.PING, {})
    streams = []
    streams.append(bytes([rnd.byte() for _ in range(600)]))        # random bytes
    streams.append(good[:len(good) // 2] + b"\x00")                 # truncated
    streams.append(bytes([rnd.byte() | 1 for _ in range(700)]) + b"\x00")  # no delimiter
    long_body = bytes((1, 5, 0, 9, M.PING)) + bytes([0xC0] * 300)
    streams.append(wrap_body(long_body))                            # oversized body
    flipped = bytearray(good)
    flipped[3] ^= 0x10
    streams.append(bytes(flipped))                                  # corrupted
    streams.append(b"\x00\x00\x00")                                 # idle delimiters
    heard0 = len(b.heard)
    bearings0 = node.bearings
    for s in streams:
        for i in range(0, len(s), 37):  # in pieces, between steps
            b.raw(s[i:i + 37])
            b.run(700)
    b.run(200000)
    assert len(b.heard) == heard0, b.heard[heard0:]   # garbage is never answered
    assert node.state == M.ST_TRACKING and node.bearings > bearings0 + 5
    assert node.err["late"] == 0  # reading garbage never held up a step
    e = node.errors()
    assert e["crc"] + e["cobs"] + e["short"] + e["long"] >= 4 and e["discarded"] > 1000
    # garbage glued to the front of a good frame costs only the garbage
    out = b.raw(bytes([0x11, 0x22, 0x33]) + good)
    assert len(out) == 1 and out[0].kind == M.PONG and out[0].seq == 200
    errs = _collect(b, ang, 5)
    assert max(abs(x) for x in errs) < 0.5


def test_one_reply_per_request_and_de_high_only_while_sending():
    b = Bench(seed=24, target=_static(0.3))
    assert b.tracking()
    de = b.board.de
    uart = b.board.uart
    for _ in range(20):
        assert de.value() == 0  # (looking at the pin applies a timed release)
        rises = de.rises
        high0 = de.high_us
        out = b.send(M.GET_BEARING)
        assert len(out) == 1 and out[0].kind == M.BEARING
        assert de.value() == 1 and de.rises == rises + 1
        n = len(encode_frame(0, 5, 0, M.BEARING, out[0].payload))
        b.run(5000)
        assert de.value() == 0
        # exactly the frame's time on the line: 10 bits a byte at the board's baud rate
        assert de.high_us - high0 == n * 10000000 // uart.baud
    assert len(b.heard) == 20 + 1  # the SCAN_ACK and one BEARING per GET_BEARING


def test_get_bearing_sequence_numbers_and_repeats():
    b = Bench(seed=25, target=_static(-0.4))
    assert b.tracking()
    f1 = b.ask(M.GET_BEARING, expect=M.BEARING).payload
    f2 = b.ask(M.GET_BEARING, expect=M.BEARING).payload
    assert f1[M.F_MSEQ] == f2[M.F_MSEQ] and f1[M.F_ANGLE] == f2[M.F_ANGLE]
    b.run(100000)
    f3 = b.ask(M.GET_BEARING, expect=M.BEARING).payload
    assert f3[M.F_MSEQ] >= f1[M.F_MSEQ] + 3


def _cruising(b):
    """8 steps queued, the rotor's current step at top speed, the sweep's end far."""
    stp = b.node.stepper
    brd = b.board
    top = len(stp.table) - 1
    return (stp.level == top and brd.steps_pending() == 8 and abs(stp.target - stp.pos) > top
            and (brd.next_edge_us() - brd.last_edge_us()) & MASK == stp.interval_us(top))


def test_a_loop_held_up_less_than_the_step_queue_loses_no_step():
    # the step generator has 8 steps queued (3.3 ms at 2400 steps/s): a 3 ms hold-up of
    # the main loop leaves the motor at speed; only the sample slots of those steps pass
    b = Bench(seed=31, target=_static(1.3))
    assert b.tracking()
    node = b.node
    stp = node.stepper
    top = len(stp.table) - 1
    assert b.run(200000, lambda: _cruising(b))
    taken = b.board.steps_taken
    missed = node.sweeper.missed_slots
    b.t += 3000  # the main loop was held up for 3 ms: no polls
    b.board.now_us = b.now()
    n = b.board.steps_taken - taken
    assert 7 <= n <= 8  # the queued steps kept their time meanwhile (3000 / 417 = 7.2)
    b._poll()
    assert node.err["late"] == 0 and node.sweeper.underruns == 0 and stp.level >= top - 1
    assert node.sweeper.missed_slots - missed == n - 1  # the slot it polls in is sampled
    b.run(200000)
    assert node.state == M.ST_TRACKING and node.err["lost"] == 0


def test_a_held_up_loop_resumes_from_the_speed_it_had():
    # held up longer than the queue: the motor stopped when it ran dry; it resumes from the
    # speed that pause corresponds to, never at full speed
    b = Bench(seed=31, target=_static(1.3))
    assert b.tracking()
    node = b.node
    stp = node.stepper
    assert b.run(200000, lambda: _cruising(b))
    b.t += 20000  # 20 ms without a poll
    b._poll()
    assert node.err["late"] == 1 and node.sweeper.underruns == 1
    # the first step after the pause came at once, the next one a start-speed period later
    brd = b.board
    assert brd.last_edge_us() == b.now()
    assert (brd.next_edge_us() - brd.last_edge_us()) & MASK == stp.interval_us(0)
    b.run(200000)
    assert node.state == M.ST_TRACKING and node.err["lost"] == 0


def test_scan_while_tracking_restarts_a_full_sweep():
    b = Bench(seed=26, target=_static(0.0))
    assert b.tracking()
    f = b.ask(M.SCAN, expect=M.SCAN_ACK)
    assert f.payload[M.F_STATE] == M.ST_SCANNING
    assert b.run(3000000, lambda: b.node.state == M.ST_TRACKING)


def test_home_while_tracking_rehomes():
    b = Bench(seed=27, target=_static(2.2))
    assert b.tracking()
    f = b.ask(M.HOME, expect=M.HOME_ACK)
    assert f.payload[M.F_STATE] == M.ST_HOMING
    assert b.homed() and b.state() == M.ST_IDLE and b.board.rotor % SPT == 0
    f = b.ask(M.GET_BEARING, expect=M.BEARING).payload
    assert f[M.F_QUAL] == M.Q_NONE


def test_status_reports_uptime_and_counters():
    b = Bench(seed=28)
    b.run(1234000)
    st = b.ask(M.STATUS, expect=M.STATUS_REPLY).payload
    assert 1100 <= st[M.F_UPTIME] <= 1300
    b.send(0x55, {})
    st = b.ask(M.STATUS, expect=M.STATUS_REPLY).payload
    assert st[M.F_ERRORS]["kind"] == 1 and st[M.F_LAST_ERROR] == M.E_UNKNOWN_KIND


# ---------------------------------------------------------------- protocol version 2: POLL
def _slot_replies(b, us):
    """Run us of virtual time; (time, frame) of every frame the node sent meanwhile."""
    out = []
    end = b.t + us
    while True:
        n0 = len(b.heard)
        if not b.run(end - b.t, lambda n0=n0: len(b.heard) > n0):
            return out
        for f in b.heard[n0:]:
            out.append((b.t, f))


def test_pong_says_which_versions_the_node_speaks():
    assert Bench(seed=40).ask(M.PING, expect=M.PONG).payload[M.F_PMAX] == M.PROTOCOL_V2
    p = Bench(seed=40, config={"proto_max": 1}).ask(M.PING, expect=M.PONG).payload
    assert M.F_PMAX not in p and p[M.F_PROTO] == M.PROTOCOL_VERSION


def test_pong_says_what_poll_timing_a_slow_board_needs_and_its_slots_are_kept():
    p = Bench(seed=40).ask(M.PING, expect=M.PONG).payload
    assert M.F_TFIRST not in p and M.F_TLATE not in p  # an instant loop: T_guard will do
    b = Bench(addr=5, seed=41, target=_static(1.0), slot_first_us=3000, slot_late_us=600,
              slot_lead_us=1200)
    p = b.ask(M.PING, expect=M.PONG).payload
    assert p[M.F_TFIRST] == 3000 and p[M.F_TLATE] == 600
    assert b.tracking()
    b.run(200000)
    slot, first = 3000, 3000
    t0 = b.t
    b.send(M.POLL, [slot, first, 600, 2, 5, 9], dst=M.ADDR_BROADCAST)
    got = _slot_replies(b, 20000)
    # slots 0 and 2 at their starts, with their start as "now": the loop kept them free
    assert [t for t, _ in got] == [t0 + first, t0 + first + 2 * slot], got
    assert [f.payload[M.B2_NOW] for _, f in got] == [(b.offset + t) & MASK for t, _ in got]
    assert b.node.err["slot_late"] == 0


def test_poll_is_answered_in_the_nodes_slots_only():
    b = Bench(addr=5, seed=41, target=_static(1.0))
    assert b.tracking()
    b.run(200000)
    slot, first = 3000, 200
    t0 = b.t
    assert b.send(M.POLL, [slot, first, 0, 2, 3, 5, 9], dst=M.ADDR_BROADCAST) == []
    seq = b.seq
    got = _slot_replies(b, 20000)
    # node 5 is second of three: slots 1 and 4 (round 2), each exactly at its start
    assert [t for t, _ in got] == [t0 + first + slot, t0 + first + 4 * slot], got
    for t, f in got:
        assert f.kind == M.BEARING2 and f.version == M.PROTOCOL_V2 and f.seq == seq
        p = f.payload
        assert len(p) == M.B2_LEN and p[M.B2_STATE] == M.ST_TRACKING
        assert p[M.B2_NOW] == (b.offset + t) & MASK
        assert p[M.B2_MSEQ] == b.node.b_n & 0xFF or p[M.B2_MSEQ] == (b.node.b_n - 1) & 0xFF
        assert 0 < p[M.B2_AGE] < 100000 and p[M.B2_QUAL] == M.Q_OK
        assert abs(_err_steps(p[M.B2_ANGLE], 1.0)) < 1.0
    # a POLL that does not name the node: silence
    b.send(M.POLL, [slot, first, 0, 1, 3, 9], dst=M.ADDR_BROADCAST)
    assert _slot_replies(b, 20000) == []


def test_a_late_node_skips_its_slot_and_counts_it():
    b = Bench(addr=5, seed=42, target=_static(1.0))
    assert b.tracking()
    t0 = b.t
    b.send(M.POLL, [2000, 100, 50, 1, 5], dst=M.ADDR_BROADCAST)
    b.t = t0 + 100 + 51  # the node's loop was held up past late_us
    b._poll()
    assert [f for f in b.heard if f.kind == M.BEARING2] == []
    assert b.node.err["slot_late"] == 1
    t0 = b.t
    b.send(M.POLL, [2000, 100, 50, 1, 5], dst=M.ADDR_BROADCAST)
    b.t = t0 + 100 + 50  # within late_us: still in its slot
    b._poll()
    assert [f.kind for f in b.heard[-1:]] == [M.BEARING2]


def test_a_poll_read_a_pass_late_skips_its_slots_never_shifts_them():
    """SPEC 4.10 on a board whose loop may be busy when a POLL comes in (Board, rx_bound):
    the slot is counted from when the POLL was read, but the reply goes only if that is
    within late_us of the slot counted from the earliest the POLL can have ended: the last
    poll that saw the UART empty, plus the POLL's bytes. A POLL read 1.5 ms late (a step pass
    under way) would otherwise put this node's reply 1.5 ms into its neighbour's slot."""
    def poll_after(delay_us, stamp=False, stamp_bytes=0, first=500):
        b = Bench(addr=5, seed=45, target=_static(1.0), rx_bound=True, rx_idle=stamp)
        assert b.tracking()
        b.run(100000)
        b.t += 1
        b._poll()  # the UART seen empty now
        assert b.board.uart.any() == 0
        seq = (b.seq + 1) & 0xFF
        b.seq = seq
        wire = encode_frame(M.ADDR_BROADCAST, M.ADDR_HOST, seq, M.POLL, [3000, first, 600, 2, 5])
        wire_us = len(wire) * b.board.byte_us
        b.board.uart.feed(wire)
        t_end = b.t + wire_us
        st = b.board.rx_idle
        if stamp:  # what Board's interrupt writes, 32 bit times after the last byte
            st[2] = (b.offset + t_end + b.board.rx_idle_us + 3) & MASK
            st[3] = (st[0] + len(wire) + stamp_bytes) & 0xFFFFF
            # then a neighbour's reply's end: the POLL's entry is still there
            st[4] = (b.offset + t_end + 1000) & MASK
            st[5] = (st[0] + len(wire) + 32) & 0xFFFFF
            st[1] = 6
        t_read = t_end + delay_us  # the loop reads it delay_us after its last byte
        b.t = t_read
        b._poll()
        got = _slot_replies(b, 10000)
        return t_read, got, b.node.err["slot_late"], t_end + 3

    t_read, got, late, _ = poll_after(100)  # read soon: both slots kept, from the read
    assert [t for t, _ in got] == [t_read + 500, t_read + 500 + 3000] and late == 0
    t_read, got, late, _ = poll_after(1500)  # read a pass late: both skipped, counted
    assert got == [] and late == 2
    # the board's RX-idle interrupt said when the POLL's last byte came: both slots on time,
    # counted from it (first_us leaves room for the late read)
    t_read, got, late, t_end = poll_after(1500, stamp=True, first=2500)
    assert [t for t, _ in got] == [t_end + 2500, t_end + 2500 + 3000] and late == 0, got
    # a stamp that is not the POLL's (bytes came after it): not used, the slots skipped
    t_read, got, late, _ = poll_after(1500, stamp=True, stamp_bytes=-3, first=2500)
    assert got == [] and late == 2
    # a board that reads every byte as it comes (rx_bound False): the POLL ended at its read
    b = Bench(addr=5, seed=45, target=_static(1.0))
    assert b.tracking()
    b.run(100000)
    b.t += 1
    b._poll()
    poll = encode_frame(M.ADDR_BROADCAST, M.ADDR_HOST, 1, M.POLL, [3000, 500, 600, 1, 5])
    b.board.uart.feed(poll)
    b.t += 3000
    b._poll()
    assert len(_slot_replies(b, 10000)) == 1 and b.node.err["slot_late"] == 0


def test_stamped_reading_times_every_poll_from_its_rx_idle_stamp():
    """Board.rx_stamped: the node reads only what an RX-idle stamp counted (UART.any() on the
    rp2 port empties the FIFO, and a frame whose last byte it took is never stamped), so a
    POLL read late is timed from its stamp. A stamp that counted bytes past the POLL bounds
    its end from above; one before it, from below; with no stamp at the POLL's end or past
    it, every slot is skipped (SPEC 4.10: never shifted onto a neighbour's)."""
    def run(stamps, delay_us=1500, first=2500, extra=0):
        b = Bench(addr=5, seed=45, target=_static(1.0), rx_bound=True, rx_idle=True,
                  rx_stamped=True)
        assert b.tracking()
        assert b.node.commands._st_rd is None  # not polled with POLL yet: reads as bytes come
        b.send(M.POLL, [3000, 500, 600, 1, 5], dst=M.ADDR_BROADCAST)  # now it is
        assert b.node.commands._st_rd is not None
        b.run(100000)
        b.t += 1
        b._poll()
        seq = (b.seq + 1) & 0xFF
        b.seq = seq
        wire = encode_frame(M.ADDR_BROADCAST, M.ADDR_HOST, seq, M.POLL, [3000, first, 600, 2, 5])
        bu = b.board.byte_us
        t0 = b.t
        t_end = t0 + len(wire) * bu
        b.board.uart.feed(wire + bytes(extra))  # extra: zero bytes (frame delimiters) after it
        b.t = t_end + 200
        b._poll()
        assert b.node.commands.slot_due < 0 and b.node.commands._irq_due < 0  # not stamped
        assert b.board.uart.any() == len(wire) + extra  # so not read
        st = b.board.rx_idle
        r0 = st[0]
        i = 2
        for dt, nbytes in stamps:  # what Board's interrupt writes
            st[i] = (b.offset + t_end + dt) & MASK
            st[i + 1] = (r0 + nbytes) & 0xFFFFF
            i += 2
        st[1] = i if i < 10 else 2
        b.t = t_end + delay_us
        b._poll()
        return [t for t, _ in _slot_replies(b, 10000)], b.node.err["slot_late"], t_end, bu

    n = len(encode_frame(M.ADDR_BROADCAST, M.ADDR_HOST, 0, M.POLL, [3000, 2500, 600, 2, 5]))
    rt = SimBoard(baud=115200).rx_idle_us
    # the stamp 32 bit times after the last byte (3 µs of latency), then a neighbour's reply's:
    # both slots on time, from the stamp
    got, late, t_end, bu = run([(rt + 3, n), (1000, n + 32)], extra=32)
    assert got == [t_end + 3 + 2500, t_end + 3 + 2500 + 3000] and late == 0, got
    # the stamp counted 4 bytes past the POLL (no idle line between): the POLL ended 4 byte
    # times before them at the latest; nothing bounds it from below, so both slots skipped
    got, late, t_end, bu = run([(rt + 4 * bu + 3, n + 4)], extra=4)
    assert got == [] and late == 2
    # ... unless a stamp before the POLL's first byte bounds it: then within late_us, kept
    got, late, t_end, bu = run([(-n * bu - 20, 0), (rt + 4 * bu + 3, n + 4)], extra=4)
    assert got == [t_end + 3 + 2500, t_end + 3 + 2500 + 3000] and late == 0, got
    # the POLL's stamp overwritten by four later ones (all past it): end unknown, skipped
    got, late, *_ = run([(2000, n + 10), (2500, n + 20), (3000, n + 30), (3500, n + 40)],
                        delay_us=4000, extra=40)
    assert got == [] and late == 2


def test_stamped_reading_is_on_only_while_the_host_polls_with_poll():
    """It costs a request 32 bit times and its decode, so a node the host asks with v1
    requests reads bytes as they come; a POLL turns stamped reading on, and a second without
    one turns it off again."""
    b = Bench(addr=5, seed=46, target=_static(1.0), rx_bound=True, rx_idle=True,
              rx_stamped=True)
    assert b.tracking()
    cmd = b.node.commands
    b.board.rx_stamped = False  # the Bench's stand-in interrupt off: no stamps from here on
    assert cmd._st_rd is None
    assert b.ask(M.GET_BEARING, expect=M.BEARING)  # read without a stamp: v1 as before
    b.send(M.POLL, [3000, 500, 600, 1, 5], dst=M.ADDR_BROADCAST)
    assert cmd._st_rd is not None
    assert b.send(M.STATUS) == []  # no stamp: not read, not answered ...
    b.run(200000)
    assert b.heard[-1].kind == M.BEARING2  # (the POLL's slot)
    b.run(1100000)  # ... until a second with no POLL has turned stamped reading off
    assert cmd._st_rd is None and b.heard[-1].kind == M.STATUS_REPLY


def test_a_new_request_cancels_the_slots_left():
    b = Bench(addr=5, seed=43, target=_static(1.0))
    assert b.tracking()
    b.send(M.POLL, [2000, 100, 0, 3, 5], dst=M.ADDR_BROADCAST)
    assert b.node.commands.slot_due >= 0
    b.ask(M.STATUS, expect=M.STATUS_REPLY)
    assert b.node.commands.slot_due == -1
    assert _slot_replies(b, 10000) == []


def test_bad_polls_are_counted_never_answered():
    b = Bench(addr=5, seed=44)
    b.homed()
    bad = ([2000, 100, 0, 1], [2000, 100, 0, 0, 5], [0, 100, 0, 1, 5], [2000, -1, 0, 1, 5],
           [2000, "x", 0, 1, 5], {"a": 1}, [1 << 23, 100, 0, 1, 5])
    for payload in bad:
        assert b.send(M.POLL, payload, dst=M.ADDR_BROADCAST) == []
    assert b.node.err["shape"] == len(bad) - 1 and b.node.err["range"] == 1
    # POLL is a broadcast: addressed to the node, even a good one is a bad field, at once
    f = b.ask(M.POLL, [2000, 100, 0, 1, 5], expect=M.ERROR)
    assert f.payload[M.F_CODE] == M.E_BAD_FIELD
    assert _slot_replies(b, 50000) == []


def test_a_version_1_node_ignores_poll():
    b = Bench(addr=5, seed=45, config={"proto_max": 1}, target=_static(1.0))
    assert b.tracking()
    assert b.send(M.POLL, [2000, 100, 0, 1, 5], dst=M.ADDR_BROADCAST) == []
    assert _slot_replies(b, 10000) == [] and b.node.err["version"] == 1
    # addressed to it: E_VERSION, as any version it does not speak
    f = b.ask(M.POLL, [2000, 100, 0, 1, 5], expect=M.ERROR)
    assert f.payload[M.F_CODE] == M.E_VERSION
    assert b.ask(M.GET_BEARING, expect=M.BEARING).payload[M.F_STATE] == M.ST_TRACKING


def test_a_damaged_frame_cancels_the_slots_too():
    b = Bench(addr=5, seed=46, target=_static(1.0))
    assert b.tracking()
    b.send(M.POLL, [2000, 100, 0, 3, 5], dst=M.ADDR_BROADCAST)
    bad = bytearray(encode_frame(M.ADDR_BROADCAST, 0, 9, M.POLL, [2000, 100, 0, 1, 5]))
    bad[6] ^= 0x10  # a POLL hit by a collision: CRC error
    assert b.raw(bytes(bad)) == [] and b.node.commands.slot_due == -1
    assert _slot_replies(b, 10000) == []


def test_hints_broadcast_takes_the_nodes_own_three_unanswered():
    b = Bench(addr=5, seed=47, target=_static(1.0))
    assert b.tracking()
    h0 = b.node.hints
    a = int(1.0 / BAU_RAD)
    assert b.send(M.HINTS, [3, 7, 0, 5, a, 1000, 9, 8, 0], dst=M.ADDR_BROADCAST) == []
    assert b.node.hints == h0 + 1
    assert b.send(M.HINTS, [3, 7, 0, 9, a, 0], dst=M.ADDR_BROADCAST) == []  # not named
    assert b.node.hints == h0 + 1
    assert b.send(M.HINTS, [5, 1 << 24, 0], dst=M.ADDR_BROADCAST) == []  # out of range
    assert b.send(M.HINTS, [5, a], dst=M.ADDR_BROADCAST) == []  # not threes
    assert b.node.err["range"] == 1 and b.node.err["shape"] == 1 and b.node.hints == h0 + 1
    assert b.run(300000, lambda: b.node.state != M.ST_TRACKING) is False

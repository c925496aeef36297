"""Sweeps and tracking for firmware.node.Node: one off-on-off photodiode triplet per step
(firmware/peak.py says why three readings), the sweep's end (peak detection, publish or
miss), and the choice of the next sweep.

    Sweeper(node)
    tick(now)             one step of a sweep: sample LED off, on, off, step; µs to the next
    done(now)             the sweep is over: finish the peak detector, publish or count a miss
    plan(now)             at rest: start the next sweep (full in SCANNING, a sector around the
                          prediction in TRACKING or an aided acquisition), or stop
    start(now, state)     enter SCANNING/TRACKING from any motion
    hint(angle, rate, now)  a HINT's effect (SPEC 4.6); False if the state refuses it

Planning reference: where the target was last seen (the last bearing, or the steer of a lobe
cut by the sweep's end) or hinted, whichever is newer, moved on by the HINT's rate for up to
``hint_max_age_ms``. A full sweep that has seen a whole lobe stops early and tracks it.
"""

from array import array

from firmware.peak import PeakDetector
from firmware.stepgen import Q_DEPTH, Q_HEAD, Q_LAST, Q_N, Q_TAKEN
from firmware.stepper import S_LVL, S_MOV, S_POS, S_TGT
from protocol import messages as M
from protocol.ticks import TICKS_MASK, const, ticks_diff

_EARLY = const(30)  # samples past a lobe after which a full sweep may stop
_LATE_US = const(150)  # an empty step queue this long past its last interval: an underrun
# aided sweeps in SCANNING/LOST that may find nothing before HINTs wait for a full sweep: a
# lobe whose neighbouring sample slots the node was too busy for reads as one sample (a
# spike), so one empty sector does not prove the hint wrong; a sector sweep costs ~15 ms,
# the full sweep that settles it ~0.7 s
_AID_TRIES = const(3)
LEAD = const(8)  # steps queued ahead of the rotor while sweeping (<= the FIFO's depth)

# motion modes of the node (Node.mode)
M_IDLE = const(0)
M_SWEEP = const(1)
M_HOME = const(2)


class Sweeper:
    """The sweep/track half of a node. Reads and writes the node's shared state (state,
    mode, stepper, the last bearing, counters); keeps its own planning state."""

    def __init__(self, node, board):
        s = node.settings
        spt = node.spt
        self.node = node
        self.scan_lo = -(spt // 2) - s["scan_margin"]
        self.scan_hi = spt // 2 + s["scan_margin"]
        self.peak = PeakDetector(self.scan_hi - self.scan_lo + 8)
        self.peak.fixed_thr = s["thr"]
        self.peak.sat_level = s["sat_level"]
        self.peak.feed = node.feed
        self._stepper = node.stepper
        self._ss = node.stepper.s  # the profile's state array (S_*): read on every pass
        self._step = node.stepper.step  # bound once: the refill calls it (no allocation)
        self._board = board
        # the board's step generator (firmware/README.md "Stepping in hardware"), if any
        self._stepgen = getattr(board, "stepgen", None)
        self._gen = self._stepgen is not None
        # its batch of steps (firmware.steprun: the refill in one call), if it has one
        self._queue = getattr(self._stepgen, "queue", None)
        self._qs = self._stepgen.q.s if self._gen else None  # its queue's state (Q_*)
        self._ring = self._stepgen.q.ring if self._gen else None
        # one sample slot every ``stride`` steps (a board whose loop cannot sample every step
        # at the sweep speed: firmware/README.md "The sample slot"); with a generator only
        self._stride = getattr(board, "sample_stride", 1) if self._gen else 1
        self._split = getattr(board, "split_passes", False)
        # the detector's finish in parts, one a pass (done(); with a generator only)
        self._split_end = getattr(board, "split_end", False) and self._gen
        self._e_part = 0  # 1 while the finish of the sweep that ended is in parts
        self._e_start = 0
        self._e_dir = 1
        self._e_full = False
        self._e_overlap = False
        self._base = 0     # the generator's step count when this sweep began
        self._slots = 0    # sample slots of this sweep handled so far
        self.underruns = 0     # the step queue ran dry while moving (also STATUS "late")
        # the last underrun: the gap since the last edge (µs), the ramp level, the steps to
        # the target, the motion flag (benchmarks read it)
        self.last_underrun = array("i", (0, 0, 0, 0))
        self.missed_slots = 0  # sample slots that passed without readings
        # the refill margin (benchmarks): fewest / sum of steps still queued at a refill
        self.min_queued = LEAD
        self.queued_sum = 0
        self.refills = 0
        self._hint_max_us = s["hint_max_age_ms"] * 1000
        # board access, bound once (each is used on every step)
        self._adc = board.adc.read_u16
        self._settle = board.settle
        self._ticks = board.ticks_us
        self._led_on = board.led.on
        self._led_off = board.led.off
        self._half_sweep_us = 0
        self.start_pos = 0
        self.direction = 1
        self.full = True
        self.abort = False
        self.braking = False
        self.aided = False
        self.aid_blocked = 0  # aided sweeps that found nothing since the last full sweep
        # planning reference: where the target was last seen/hinted (BAU, ticks)
        self._ref_valid = False
        self._ref_bau = 0
        self._ref_t = 0
        self._hint_bau = 0
        self._hint_rate = 0
        self._hint_t = 0
        self._hint_valid = False

    # ------------------------------------------------------------------ one step
    def sample(self, missed):
        """The step's sample slot (see "The sample slot" in firmware/README.md): the rotor
        stands at this step's position until the next STEP edge; take the readings (LED off,
        on, off: equal waits between, so a linearly changing ambient light cancels) and give
        the peak detector exactly 1 + ``missed`` samples (``missed``: earlier slots of this
        sweep that got no readings because the node was busy; the detector interpolates
        them between their neighbours, like samples an ambient jump spoiled)."""
        adc = self._adc
        settle = self._settle
        off1 = adc() >> 4
        self._led_on()
        settle()
        t = self._ticks() & TICKS_MASK  # the LED-on reading's time: after the settle wait
        on = adc() >> 4
        self._led_off()
        settle()
        off2 = adc() >> 4
        self.peak.add_slot(off1, on, off2, t, missed)

    def tick(self, now):
        """One pass of a sweep; returns µs until the next pass is due.

        With a step generator (the board's ``pulse``): sample the slot the rotor has
        reached (once per step; slots that passed unseen are ``missed``), then top the
        generator's queue up to ``LEAD`` steps. Without one: sample, then step now."""
        if self._gen:
            return self._gen_tick(now)
        self.sample(0)
        pk = self.peak
        st = self._stepper
        if self.full and not self.braking:
            self._full_slot(pk, st)
        dt = st.step()
        if st.moving == 0 and st.pos == st.target:
            self.done(now)
            return st.interval_us(0)
        return dt

    def _full_slot(self, pk, st):
        """After a full sweep's sample: stop it early if it has done its work."""
        if self.aided:
            if pk.mad16 >= 0:
                # a HINT came while the detector was priming (its first PRIME samples set
                # the noise; unprimed it cannot see a lobe): now it can, look around the hint
                self.braking = True
                st.stop_here()
                self.abort = True
        elif pk.last_end >= 0 and pk.count() - pk.last_end > _EARLY:
            # a full sweep has seen a whole lobe: stop here and track it (a second
            # lobe, if any, is found by the tracking sweeps' multiple-peak check)
            self.braking = True
            st.stop_here()

    def _gen_tick(self, now):
        if self._e_part:
            return self._end_tick(now)
        g = self._stepgen
        st = self._stepper
        pk = self.peak
        sd = self._stride
        pending = g.sync()
        qs = self._qs
        k = (qs[Q_TAKEN] - self._base) & TICKS_MASK  # steps of this sweep taken
        # the slot the rotor has reached: slot j is at step j * stride
        j = k if sd == 1 else k // sd
        ss = self._ss
        at_rest = ss[S_MOV] == 0 and ss[S_POS] == ss[S_TGT]
        if at_rest and pending == 0:
            # every step taken: the last position gets no slot (as without a generator);
            # the slots before it that passed unseen are filled
            last = k - 1 if sd == 1 else (k - 1) // sd
            if last >= self._slots:
                self.sample(last - self._slots)
                self.missed_slots += last - self._slots
            return self.done(now)
        sampled = False
        if j >= self._slots:
            missed = j - self._slots
            self.missed_slots += missed  # slots that passed unseen: the node was busy
            priming = pk.mad16 < 0
            self.sample(missed)
            if priming:  # the detector may have primed in it, feeding the queue: count again
                pending = g.sync()
            sampled = True
            self._slots = j + 1
            if self.full and not self.braking:
                self._full_slot(pk, st)
        if not at_rest:
            if sampled and pending > 2 and self._split:
                # a pass is a sample or a refill, not both (board.split_passes): each then
                # fits the loop's slot_lead_us, so a POLL slot is never sent late because
                # a pass ran into it; the 3+ steps queued carry the motor to the next pass
                return 1
            # (pending is from before the sample: at most too high, so the refill tops up
            # a step less; one sync a pass is the Pico's budget)
            if pending == 0 and self._slots > 1:
                # underrun: the queue ran dry while moving; the motor has stood since its
                # last edge, so resume from the speed that gap corresponds to
                self._underrun(now)
            elif self._slots > 1:
                # the refill margin: steps still queued when the node came back to refill
                if pending < self.min_queued:
                    self.min_queued = pending
                self.queued_sum += pending
                self.refills += 1
            self._refill(pending)
        n = qs[Q_N]
        if n == 0:
            return 1  # nothing queued: the last step's time runs out, then the sweep ends
        # wake at the edge of the next slot's step (the queue's i-th step), else the last
        # queued one's (the ring indexed here: StepQueue.edge_at is a call)
        i = self._slots * sd - k - 1 if sd > 1 else 0
        if i >= n:
            i = n - 1
        i += qs[Q_HEAD]
        if i >= qs[Q_DEPTH]:
            i -= qs[Q_DEPTH]
        d = ticks_diff(self._ring[i], now)
        return d if d > 0 else 1

    def topup(self, low=LEAD // 2):
        """Keep the step queue fed outside a sweep pass (no sample: its slot is filled in
        later as missed), so the motor does not starve: while the loop keeps itself free for
        a POLL slot, and inside the passes that hold the loop for milliseconds (a request's
        decode and reply, a sweep's end: Node.feed). Refills once fewer than ``low`` steps
        are queued; an empty queue past its last step's interval is an underrun, as in a
        sweep pass."""
        ss = self._ss
        if ss[S_MOV] == 0 and ss[S_POS] == ss[S_TGT]:
            return
        pending = self._stepgen.sync()
        if pending < low:
            if pending == 0 and self._slots > 1:
                self._underrun(self._ticks() & TICKS_MASK)
            self._refill(pending)

    def _underrun(self, now):
        """The queue is empty while moving: if the motor has stood longer than its interval
        (plus _LATE_US) since its last edge, count an underrun and resume from the speed that
        gap corresponds to."""
        st = self._stepper
        ss = self._ss
        gap = ticks_diff(now, self._qs[Q_LAST])
        if gap > st.interval_us(ss[S_LVL]) + _LATE_US:
            self.node.err["late"] += 1
            self.underruns += 1
            u = self.last_underrun  # for benchmarks: how long the motor stood, where
            u[0] = gap
            u[1] = ss[S_LVL]
            u[2] = ss[S_TGT] - ss[S_POS]
            u[3] = ss[S_MOV]
            st.match_interval(gap)

    def _refill(self, pending):
        """Queue the planner's next steps, up to LEAD in the generator."""
        room = LEAD - pending
        if self._queue is not None:
            # one call for the batch (firmware.steprun; machine code on the Pico): a step
            # through Stepper.step and the generator's pulse cost 118 µs there
            self._queue(self._ss, self._stepper.table, room)
            return
        step = self._step
        while room > 0:
            # 0: at rest, no step taken (one call more at a sweep's end, instead of reading
            # the stepper's state after every step: attribute reads cost µs on the Pico)
            if step() == 0:
                break
            room -= 1

    # ------------------------------------------------------------------ sweep's end
    def done(self, now):
        """The sweep is over: its bearing or miss, then the next sweep. On a board with
        ``split_end`` (Board: its loop serves the bus and the POLL slots between passes)
        the detector's finish runs in parts (``_end_tick``), and the loop gets a pass between
        two parts when a request's bytes or a POLL slot wait for it, so they wait for one part
        (~0.5 ms on the emulated Pico), not for the whole finish (~1.2 ms for a sector sweep,
        ~3 ms for a full one); elsewhere all at once. µs to the next pass."""
        node = self.node
        pk = self.peak
        if self._gen and not self.full and not self.abort and not pk.overflow \
                and node.state == M.ST_TRACKING and self._hint_valid and self._hint_rate:
            # keep the motor going: plan and queue the next sector sweep first (from the
            # reference as it was, moved on by the HINT's rate), then run the peak detector
            # on this one while the next one's first steps are taken (their slots, at the
            # sector's edge, far from the lobe, are filled when sampling resumes): no pause
            # at the reversal. Without a rate the prediction is this sweep's result, so
            # the node waits for it (a target at 90 deg/s was lost otherwise: test)
            start = self.start_pos
            direction = self.direction
            self.plan(now, False)
            if node.mode == M_SWEEP:
                self._refill(self._stepgen.sync())
            node.feed()  # a POLL slot that has come meanwhile
            return self._end_begin(now, start, direction, False, True)
        return self._end_begin(now, self.start_pos, self.direction, self.full, False)

    def _end_begin(self, now, start, direction, full, overlap):
        """The sweep that began at ``start`` in ``direction`` is over: count it and start
        the detector's finish (``overlap``: the next sweep is already under way). µs to the
        next pass."""
        node = self.node
        node.sweeps += 1
        pk = self.peak
        self._e_start = start
        self._e_dir = direction
        self._e_full = full
        self._e_overlap = overlap
        if self.abort:
            self.abort = False
        elif pk.overflow:
            node.err["overflow"] += 1
        else:
            pk.finish_begin(node.spt // self._stride if full else 0)
            self._e_part = 1
            if self._split_end:
                w = node.wait_us(now)
                return w if w else self._end_tick(now)  # the rest a part at a time
            while pk.finish_more():
                pass
            self._end_result(now)
        self._end_rest(now)
        return 0

    def _end_tick(self, now):
        """A pass while the detector's finish is in parts: the step queue topped up, then the
        next parts, back to back while nothing waits for the loop (Node.wait_us: a request's
        bytes, a POLL slot); at the last, the result and the next sweep. µs to the next pass."""
        self.topup(LEAD - 1)
        pk = self.peak
        while pk.finish_more():
            w = self.node.wait_us(now)
            if w:
                return w
        if self.abort:
            # a request between the parts (SCAN, a HINT in SCANNING) has already restarted
            # the search, which the result must not undo: the sweep is dropped
            self._e_part = 0
        else:
            self._end_result(now)
        self._end_rest(now)
        return 0

    def _end_result(self, now):
        """The detector's finish is done: publish the bearing or count the miss."""
        node = self.node
        pk = self.peak
        full = self._e_full
        self._e_part = 0
        if pk.saturated_samples:
            node.err["saturated"] += 1
        if pk.amb_samples:
            node.err["amb_sat"] += 1
        if pk.found:
            self._publish(pk, self._e_start, self._e_dir)
        else:
            if not full and node.state != M.ST_TRACKING:
                self.aid_blocked += 1  # an aided sweep found nothing
            self._missed(pk, now, self._e_start, self._e_dir)
        if full:
            self.aid_blocked = 0
        self.aided = False

    def _end_rest(self, now):
        """After the sweep's result: the next sweep (planned now, or, with ``overlap``, the
        one under way, whose end the new bearing may move)."""
        node = self.node
        node.feed()  # the detector's finish took milliseconds: the queue, a slot
        if not self._e_overlap:
            self.plan(now)
            return
        pk = self.peak
        pk.begin()
        self._slots = 0
        if node.state == M.ST_TRACKING and node.mode == M_SWEEP and not self.abort:
            # the new bearing (or a cut lobe's steer) moves the end of the sweep under
            # way, if it is still ahead of where the queued steps lead (not if a request
            # between the finish's parts has already stopped it: abort)
            stp = self._stepper
            end = self._sector_end(now, self.start_pos)
            if (end - stp.pos) * self.direction > stp.level + 1:
                stp.move_to(end)
            else:
                # the target is now behind this sweep (it outran the old prediction):
                # brake, drop its samples, plan again at rest as without the overlap
                stp.stop_here()
                self.abort = True

    def _publish(self, pk, start, direction):
        node = self.node
        sd = self._stride  # samples -> steps
        a = node.angle_bau((start << 8) + direction * pk.centre_q8 * sd)
        node.set_bearing(a, pk.t, pk.amp, ((pk.width * sd << 8) * node.num) // node.den,
                         pk.flags)
        self._ref_valid = True
        self._ref_bau = a
        self._ref_t = pk.t
        node.misses = 0
        self.aid_blocked = 0
        if node.state != M.ST_TRACKING:
            node.state = M.ST_TRACKING

    def _missed(self, pk, now, start, direction):
        node = self.node
        st = node.state
        if st == M.ST_TRACKING:
            node.misses += 1
            node.err["missed"] += 1
            if pk.steer_q8 >= 0:  # a lobe cut by the sweep's end: follow it, do not publish
                self._ref_bau = node.angle_bau((start << 8)
                                               + direction * pk.steer_q8 * self._stride)
                self._ref_t = now
                self._ref_valid = True
            if node.misses >= node.lostk:
                node.err["lost"] += 1
                node.no_bearing()
                node.state = M.ST_LOST
        elif st == M.ST_LOST:
            node.state = M.ST_SCANNING

    # ------------------------------------------------------------------ planning
    def _predict(self, now, ahead_us):
        """Predicted target position (steps) ahead_us from now."""
        ref = self._ref_bau
        t_ref = self._ref_t
        if self._hint_valid and (not self._ref_valid or ticks_diff(self._hint_t, t_ref) >= 0):
            ref = self._hint_bau
            t_ref = self._hint_t
        rate = 0
        if self._hint_valid:
            age = ticks_diff(now, self._hint_t)
            if age < 0 or age > self._hint_max_us:
                self._hint_valid = False
            else:
                rate = self._hint_rate
        if rate:
            dt_ms = (ticks_diff(now, t_ref) + ahead_us) // 1000
            if 0 < dt_ms <= 1000:
                ref = ref + (rate // 1000) * dt_ms + ((rate % 1000) * dt_ms) // 1000
        return (self.node.steps_q8(ref & M.BAU_MASK) + 128) >> 8

    def plan(self, now, begin=True):
        """At rest: choose and start the next sweep (or stay put). ``begin=False``: the
        motion only (done() starts the peak detector itself once the last sweep's is run)."""
        node = self.node
        st = node.state
        stp = self._stepper
        node.apply_pending_profile()
        self._half_sweep_us = (node.sector_steps * (1000000 // stp.speed)) >> 1
        self.abort = False  # whatever was being aborted is over: this is a new sweep
        self._e_part = 0  # (a finish left in parts by homing: its sweep is dropped)
        if st != M.ST_SCANNING and st != M.ST_TRACKING and st != M.ST_LOST:
            node.mode = M_IDLE
            return
        pos = stp.pos
        lo = self.scan_lo
        hi = self.scan_hi
        if st == M.ST_TRACKING or self.aided:
            end = self._sector_end(now, pos)
            self.full = False
        else:
            end = hi if pos - lo < hi - pos else lo
            self.full = True
        if end == pos:
            end = pos + 1
        self.start_pos = pos
        self.braking = False
        self.direction = 1 if end > pos else -1
        if begin:
            self.peak.begin()
        if self._gen:
            self._stepgen.sync()
            self._base = self._stepgen.taken
            self._slots = 0
        stp.move_to(end)
        node.mode = M_SWEEP
        node.schedule_now(now)

    def _sector_end(self, now, pos):
        """Where a sector sweep from pos ends: the far side of the predicted target."""
        node = self.node
        stp = self._stepper
        lo = self.scan_lo
        hi = self.scan_hi
        half = node.sector_steps >> 1
        spt = node.spt
        c = self._predict(now, self._half_sweep_us)
        for _ in range(2):
            # the equivalent of c (mod a turn) nearest to pos
            while c - pos > spt // 2:
                c -= spt
            while pos - c > spt // 2:
                c += spt
            far = c - pos if c > pos else pos - c
            if far <= half or not self._hint_valid:
                break
            # far from the sector: predict for when the motor gets there
            c = self._predict(now, far * (1000000 // stp.speed))
        if c - half < lo:
            c += spt
        elif c + half > hi:
            c -= spt
        return c + half if pos <= c else c - half

    def start(self, now, state):
        """Enter SCANNING/TRACKING: brake any motion, discard its sweep, plan at rest."""
        node = self.node
        node.state = state
        self._stepper.enable(True)
        if node.mode == M_SWEEP:
            self._stepper.stop_here()
            self.abort = True
        elif node.mode == M_IDLE:
            self.plan(now)
        node.schedule_now(now)

    def forget(self):
        """Homing: the target's last position and any hint mean nothing any more."""
        self._ref_valid = False
        self._hint_valid = False
        self.aided = False

    def hint(self, angle, rate, now):
        """A HINT (angle BAU, rate BAU/s) taken at now; False if the state refuses it."""
        st = self.node.state
        if st == M.ST_SCANNING or st == M.ST_LOST:
            if self.aid_blocked < _AID_TRIES and not self.aided:
                # look around the hint now: cut the full sweep short (its samples are
                # dropped); if _AID_TRIES aided sweeps find nothing, hints wait for a
                # full sweep
                self.aided = True
                if self.node.mode == M_SWEEP and self.full and self.peak.mad16 >= 0:
                    self._stepper.stop_here()
                    self.abort = True
                # (a full sweep still priming the detector stops once it is primed)
        elif st != M.ST_TRACKING:
            return False
        self._hint_bau = angle
        self._hint_rate = rate
        self._hint_t = now
        self._hint_valid = True
        return True

"""Sweeps and tracking for firmware.node.Node: one photodiode sample pair per step, the
sweep's end (peak detection, publish or miss), and the choice of the next sweep.

    Sweeper(node)
    tick(now)             one step of a sweep: sample LED off, LED on, step; µs to the next
    done(now)             the sweep is over: finish the peak detector, publish or count a miss
    plan(now)             at rest: start the next sweep (full in SCANNING, a sector around the
                          prediction in TRACKING or an aided acquisition), or stop
    start(now, state)     enter SCANNING/TRACKING from any motion
    hint(angle, rate, now)  a HINT's effect (SPEC 4.6); False if the state refuses it

Planning reference: where the target was last seen (the last bearing, or the steer of a lobe
cut by the sweep's end) or hinted, whichever is newer, moved on by the HINT's rate for up to
``hint_max_age_ms``. A full sweep that has seen a whole lobe stops early and tracks it.
"""

from firmware.peak import PeakDetector
from protocol import messages as M
from protocol.ticks import TICKS_MASK, const, ticks_diff

_EARLY = const(30)  # samples past a lobe after which a full sweep may stop
_LATE_US = const(150)  # an empty step queue this long past its last interval: an underrun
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
        self._stepper = node.stepper
        self._board = board
        # the board's step generator (firmware/README.md "Stepping in hardware"), if any
        self._stepgen = getattr(board, "stepgen", None)
        self._gen = self._stepgen is not None
        self._base = 0     # the generator's step count when this sweep began
        self._slots = 0    # sample slots of this sweep handled so far
        self.underruns = 0     # the step queue ran dry while moving (also STATUS "late")
        self.missed_slots = 0  # sample slots that passed without readings
        self._last_d = 0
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
        self._sat = 4095 - s["sat_margin"]
        self._half_sweep_us = 0
        self.start_pos = 0
        self.direction = 1
        self.full = True
        self.abort = False
        self.braking = False
        self.aided = False
        self.aid_blocked = False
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
        stands at this step's position until the next STEP edge; take the readings and give
        the peak detector exactly 1 + ``missed`` samples (``missed``: earlier slots of this
        sweep that got no readings because the node was busy; they are filled here)."""
        adc = self._adc
        off = adc() >> 4
        self._led_on()
        self._settle()
        t = self._ticks() & TICKS_MASK  # the LED-on reading's time: after the settle wait
        on = adc() >> 4
        self._led_off()
        sat = 0
        if on >= self._sat:
            sat = 1
            if off >= self._sat:
                self.node.err["amb_sat"] += 1
        pk = self.peak
        d = on - off
        if missed > 0:
            # no readings there: interpolated between this slot and the one before (held
            # at a sweep's start); a bias only where the lobe curves within the gap
            prev = self._last_d if pk.n else d
            m = missed + 1
            i = 1
            while i < m:  # (no range object: allocation-free on MicroPython)
                pk.add(prev + ((d - prev) * i) // m, t, sat)
                i += 1
        self._last_d = d
        pk.add(d, t, sat)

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
        if self.full and pk.last_end >= 0 and pk.n - pk.last_end > _EARLY \
                and not self.braking:
            # a full sweep has seen a whole lobe: stop here and track it (a second
            # lobe, if any, is found by the tracking sweeps' multiple-peak check)
            self.braking = True
            st.stop_here()
        dt = st.step()
        if st.moving == 0 and st.pos == st.target:
            self.done(now)
            return st.interval_us(0)
        return dt

    def _gen_tick(self, now):
        g = self._stepgen
        st = self._stepper
        pk = self.peak
        pending = g.sync()
        k = (g.taken - self._base) & TICKS_MASK  # steps of this sweep taken
        at_rest = st.moving == 0 and st.pos == st.target
        if at_rest and pending == 0 and k >= self._slots:
            # every step taken: the last position gets no slot (as without a generator)
            if k > self._slots:
                self.sample(k - self._slots - 1)
                self.missed_slots += k - self._slots - 1
            self.done(now)
            return 0
        if k >= self._slots:
            missed = k - self._slots
            self.missed_slots += missed  # slots that passed unseen: the node was busy
            self.sample(missed)
            self._slots = k + 1
            if self.full and pk.last_end >= 0 and pk.n - pk.last_end > _EARLY \
                    and not self.braking:
                # a full sweep has seen a whole lobe: stop here and track it (a second
                # lobe, if any, is found by the tracking sweeps' multiple-peak check)
                self.braking = True
                st.stop_here()
        if not at_rest:
            pending = g.sync()  # the sample took time: steps may have been taken since
            if pending == 0 and self._slots > 1:
                # underrun: the queue ran dry while moving; the motor has stood since its
                # last edge, so resume from the speed that gap corresponds to
                gap = ticks_diff(now, g.q.last_edge)
                if gap > st.interval_us(st.level) + _LATE_US:
                    self.node.err["late"] += 1
                    self.underruns += 1
                    st.match_interval(gap)
            elif self._slots > 1:
                # the refill margin: steps still queued when the node came back to refill
                if pending < self.min_queued:
                    self.min_queued = pending
                self.queued_sum += pending
                self.refills += 1
            room = LEAD - pending
            while room > 0:
                st.step()
                room -= 1
                if st.moving == 0 and st.pos == st.target:
                    break
        q = g.q
        if q.n == 0:
            return 1  # nothing queued: the last step's time runs out, then the sweep ends
        d = ticks_diff(q.head_edge(), now)
        return d if d > 0 else 1

    # ------------------------------------------------------------------ sweep's end
    def done(self, now):
        node = self.node
        node.sweeps += 1
        pk = self.peak
        if self.abort:
            self.abort = False
        elif pk.overflow:
            node.err["overflow"] += 1
        else:
            full = self.full
            found = pk.finish(node.spt if full else 0)
            if pk.saturated_samples:
                node.err["saturated"] += 1
            if found:
                self._publish(pk)
            else:
                if not full and node.state != M.ST_TRACKING:
                    self.aid_blocked = True  # an aided sweep found nothing
                self._missed(pk, now)
            if full:
                self.aid_blocked = False
            self.aided = False
        self.plan(now)

    def _publish(self, pk):
        node = self.node
        a = node.angle_bau((self.start_pos << 8) + self.direction * pk.centre_q8)
        node.set_bearing(a, pk.t, pk.amp, ((pk.width << 8) * node.num) // node.den, pk.flags)
        self._ref_valid = True
        self._ref_bau = a
        self._ref_t = pk.t
        node.misses = 0
        if node.state != M.ST_TRACKING:
            node.state = M.ST_TRACKING

    def _missed(self, pk, now):
        node = self.node
        st = node.state
        if st == M.ST_TRACKING:
            node.misses += 1
            node.err["missed"] += 1
            if pk.steer_q8 >= 0:  # a lobe cut by the sweep's end: follow it, do not publish
                self._ref_bau = node.angle_bau((self.start_pos << 8)
                                               + self.direction * pk.steer_q8)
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

    def plan(self, now):
        """At rest: choose and start the next sweep (or stay put)."""
        node = self.node
        st = node.state
        stp = self._stepper
        node.apply_pending_profile()
        self._half_sweep_us = (node.sector_steps * (1000000 // stp.speed)) >> 1
        self.abort = False  # whatever was being aborted is over: this is a new sweep
        if st != M.ST_SCANNING and st != M.ST_TRACKING and st != M.ST_LOST:
            node.mode = M_IDLE
            return
        pos = stp.pos
        lo = self.scan_lo
        hi = self.scan_hi
        if st == M.ST_TRACKING or self.aided:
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
            end = c + half if pos <= c else c - half
            self.full = False
        else:
            end = hi if pos - lo < hi - pos else lo
            self.full = True
        if end == pos:
            end = pos + 1
        self.start_pos = pos
        self.braking = False
        self.direction = 1 if end > pos else -1
        self.peak.begin()
        if self._gen:
            self._stepgen.sync()
            self._base = self._stepgen.taken
            self._slots = 0
        stp.move_to(end)
        node.mode = M_SWEEP
        node.schedule_now(now)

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
            if not self.aid_blocked and not self.aided:
                # look around the hint now: cut the full sweep short (its samples are
                # dropped); if the aided sweep finds nothing, hints wait for a full sweep
                self.aided = True
                if self.node.mode == M_SWEEP and self.full:
                    self._stepper.stop_here()
                    self.abort = True
        elif st != M.ST_TRACKING:
            return False
        self._hint_bau = angle
        self._hint_rate = rate
        self._hint_t = now
        self._hint_valid = True
        return True

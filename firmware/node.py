"""The beacon node: the state machine and the clock that drive its parts, through a
non-blocking ``poll(now_us)``.

    node = Node(board, address, config=None)
    while True:
        node.poll(time.ticks_us())      # main.py; the loopback passes its virtual clock

Each poll reads what the UART holds and answers what is addressed to this node
(firmware.commands: at most one reply per request, none to broadcasts; the board drops DE
the moment a reply's last stop bit is out, from a timer, whatever the loop is doing), takes
the step that is due (firmware.sweeps: sample the photodiode LED off, then on, step;
firmware.homing while homing), and runs the slow timer (firmware.status blink code, the BOOT
timer, uptime). ``next_due_us()`` says when poll next has work so a virtual-time loopback can
skip idle time. ``now_us`` and ``board.ticks_us()`` are one clock: the node schedules on
the poll's time and stamps measurements with the board's clock read when they happen.

States (protocol.messages ST_*): BOOT -> HOMING -> IDLE; SCAN -> SCANNING (full sweeps to
acquire) -> TRACKING (sweeps of ``sector`` around the HINT or the last bearing) -> LOST after
``lostk`` missed sweeps (one full sweep; found: TRACKING, else SCANNING). A failed homing
(stuck or missing switch) -> FAULT, shown by STATUS, left by HOME. A HINT in SCANNING or LOST
is taken as an aided acquisition (a sector sweep around it, up to three if they find nothing,
then a full sweep before the next); in BOOT/HOMING/IDLE/FAULT it
is refused with E_BAD_STATE.

Steady state (TRACKING with GET_BEARING) allocates nothing on MicroPython: receive and
transmit go through preallocated buffers (firmware.wire, protocol.frames.FrameWriter), time
is ticks modulo 2**30 (protocol.ticks), all arithmetic in small ints.
"""

from firmware.commands import ERROR_NAMES, FW_VERSION, Commands
from firmware.homing import Homing
from firmware.settings import check_config, merged, sector_bau
from firmware.status import SLOT_US, StatusLed
from firmware.stepper import Stepper
from firmware.sweeps import M_HOME, M_IDLE, M_SWEEP, Sweeper
from protocol import messages as M
from protocol.ticks import TICKS_HALF, TICKS_MASK, const, ticks_add, ticks_diff

__all__ = ("ERROR_NAMES", "FW_VERSION", "Node")

LATE_US = const(150)  # a step this late means the loop was held up
RX_BATCH = const(32)   # bytes that make a read worth a step's delay (rx_guard_us > 0)
RX_WAIT_US = const(1000)  # the longest a byte waits for a read then (part of T_reply)
STAMPED_HOLD_US = const(1000000)  # stamped reading stays on this long after a POLL
FEED_LOW = const(7)  # Node.feed refills once fewer steps than this are queued (of LEAD 8)


def _ratio(spt):
    """(num, den): BAU = steps_q8 * num // den, reduced; 2**24 / (spt * 256)."""
    a = M.BAU_PER_TURN
    b = spt * 256
    x, y = a, b
    while y:
        x, y = y, x % y
    return a // x, b // x


class Node:
    """One beacon node on ``board`` (firmware.board.Board or firmware.simboard.SimBoard).

    address: bus address 1..254. config: dict overriding firmware.settings.DEFAULTS.
    """

    def __init__(self, board, address, config=None):
        if not M.ADDR_MIN_NODE <= address <= M.ADDR_MAX_NODE:
            raise ValueError("node address must be 1..254")
        s = merged(config)
        self.settings = s
        self.board = board
        self.address = address
        self.spt = board.spt
        self.num, self.den = _ratio(self.spt)
        # the board's step generator (PIO on the Pico, firmware/README.md) if it has one
        self._gen = getattr(board, "pulse", None) is not None
        self.stepper = Stepper(board.step, board.dir, getattr(board, "en", None),
                               s["speed"], s["accel"], s["start_speed"], s["dir_invert"],
                               pulse=getattr(board, "pulse", None))
        # what CONFIG changes (a new speed/accel waits for the motor's next rest)
        self.sector = sector_bau(s["sector_steps"], self.spt)
        self.sector_steps = s["sector_steps"]
        self.lostk = s["lostk"]
        self._pending_profile = None
        self.err = {}
        for k in ERROR_NAMES:
            self.err[k] = 0
        self.last_error = 0
        self.fault_reason = ""
        self.boot_id = board.boot_id() & 0xFFFF
        self.state = M.ST_BOOT
        self.mode = M_IDLE
        # the last bearing (SPEC 4.7)
        self.b_angle = 0
        self.b_t = 0
        self.b_amp = 0
        self.b_width = 0
        self.b_q = M.Q_NONE
        self.b_n = 0
        # counters
        self.bearings = 0
        self.sweeps = 0
        self.misses = 0
        self.hints = 0
        self.syncs = 0
        self.replies = 0
        self.sync_host_low30 = -1
        self.sync_node_t = 0
        self.uptime_ms = 0
        # the parts
        self.sweeper = Sweeper(self, board)
        self.peak = self.sweeper.peak
        self.homing = Homing(self, board)
        self.commands = Commands(self, board)
        self.status = StatusLed(board)
        # the clock
        self._any = board.uart.any
        # stamped reading (firmware.board.Board.rx_stamped): what waits to be read is what
        # the RX-idle stamps counted, never UART.any() (which would empty the FIFO and so
        # lose the next stamp)
        self._st_rd = None  # (Commands turns it on with the first POLL, _slow off)
        self._receive = self.commands.receive
        self._ticks = board.ticks_us
        self._rx_guard = getattr(board, "rx_guard_us", 0)
        self._rx_since = -1     # when bytes began to wait for a read (ticks) or -1
        # a POLL slot this close (µs) gets the loop to itself: no step pass or read starts
        # that could hold its reply past the slot's late_us (0: a board whose loop is instant)
        self._slot_lead = getattr(board, "slot_lead_us", 0)
        # this close to a slot the loop waits for it in a tight loop and sends its reply
        # slot_send_us early (the write's own delay to the first start bit): 0 on SimBoard
        self._slot_spin = getattr(board, "slot_spin_us", 0)
        self._slot_send = getattr(board, "slot_send_us", 0)
        self._cmd = self.commands
        self._de = board.de
        self._now = 0
        self._now_raw = getattr(board, "now_us", 0)
        self._started = False
        self._due = -1          # next motion tick (ticks) or -1
        self._last_tick = 0
        self._slow_due = 0
        self._boot_end = 0
        self._up_rem = 0
        self._up_last = 0

    # ------------------------------------------------------------------ public
    def next_due_us(self):
        """Earliest time (in the caller's clock) at which poll() has work."""
        return self._now_raw + self.due_in_us()

    def due_in_us(self):
        """µs after the last poll at which poll() has work next (0: now). Allocation-free."""
        now = self._now
        if not self._started or self._waiting():
            return 0
        # ticks_diff written out: the loopback calls this after every poll of every node,
        # and the two calls cost ~10% of a poll there (tests/bench/firmware_bench.py)
        d = ((self._slow_due - now + TICKS_HALF) & TICKS_MASK) - TICKS_HALF
        if self._due >= 0:
            e = ((self._due - now + TICKS_HALF) & TICKS_MASK) - TICKS_HALF
            if e < d:
                d = e
        sd = self._cmd.slot_due  # a POLL's reply slot (protocol v2)
        if sd >= 0:
            e = ((sd - now + TICKS_HALF) & TICKS_MASK) - TICKS_HALF
            if e < d:
                d = e
        return d if d > 0 else 0

    def poll(self, now_us):
        """Do whatever is due at now_us (µs, any clock that wraps at 2**30 or never)."""
        now = now_us & TICKS_MASK
        self._now = now
        self._now_raw = now_us
        if not self._started:
            self._start(now)
        if self._slot_lead:
            sd = self._cmd.slot_due
            if sd >= 0:
                e = ((sd - now + TICKS_HALF) & TICKS_MASK) - TICKS_HALF
                if e <= self._slot_spin:
                    self._slot_now(sd, e)
                    return
                elif e < self._slot_lead:
                    if self.mode == M_SWEEP and self._gen:
                        self.sweeper.topup()  # the queue carries the motor meanwhile
                    return  # the slot comes first
        d = self._due
        later = False
        sr = self._st_rd
        if sr is None:
            n = self._any()
        else:  # Node._waiting written out (this runs every pass)
            n = sr[1] - 1
            n = (sr[n if n > 2 else 9] - sr[0]) & 0xFFFFF
            if n >= 0x80000:
                n = 0
        if not n:
            cmd = self._cmd
            cmd.rx_clear = now  # SPEC 4.10: a POLL read later ended after this
            cmd.rx_n = 0
        else:
            # reading takes time on a board (rx_guard_us): with a step due sooner than
            # that, the bytes wait in the UART's 512-byte buffer and are read right after a
            # step, once a batch has gathered or the first waited RX_WAIT_US (a pass costs
            # ~0.7 ms on the emulated Pico whether it reads 1 byte or 30)
            g = self._rx_guard
            if g == 0 or d < 0 or ticks_diff(d, now) >= g:
                self._rx_since = -1
                self._receive()
                now = self._ticks() & TICKS_MASK  # what the step sees: the time after reading
                d = self._due
            else:
                if self._rx_since < 0:
                    if sr is None:
                        self._rx_since = now
                    else:
                        # stamped reading sees bytes only once the line has gone idle: they
                        # have waited since the first of them came (the stamp less 32 bit
                        # times and their bytes' time), not since now
                        j = sr[1] - 2
                        cmd = self._cmd
                        self._rx_since = (sr[j if j > 1 else 8] - cmd._rt_us
                                          - n * cmd._byte_us) & TICKS_MASK
                later = n >= RX_BATCH or ticks_diff(now, self._rx_since) >= RX_WAIT_US
        # the due checks are ticks_diff(now, due) >= 0 written out: this runs on every
        # poll, and on the hot path a call per check is the one cost the loop can save.
        # A reply slot goes before the step: the slot's start is the bus's, not ours.
        sd = self._cmd.slot_due
        if sd >= 0:
            e = ((sd - now + TICKS_HALF) & TICKS_MASK) - TICKS_HALF
            if e <= self._slot_spin:
                self._slot_now(sd, e)
                return
            elif e < self._slot_lead:
                if self.mode == M_SWEEP and self._gen:
                    self.sweeper.topup()
                return  # a POLL just taken: its slot comes before any step pass
        if d >= 0 and ((now - d + TICKS_HALF) & TICKS_MASK) >= TICKS_HALF:
            self._tick(now, d)
            if later:
                self._rx_since = -1
                self._receive()
                now = self._ticks() & TICKS_MASK
        if ((now - self._slow_due + TICKS_HALF) & TICKS_MASK) >= TICKS_HALF:
            self._slow(now)

    def _slot_now(self, sd, e):
        """A POLL slot starts in ``e`` µs (or started -e ago): wait for it here if it is
        ahead (a tight loop on the clock, at most slot_spin_us), then send its reply,
        slot_send_us early: what the reply's write takes to put its first start bit on the
        wire (measured on the emulated Pico, firmware/board.py), so the reply starts on time."""
        if e > self._slot_send:
            ticks = self._ticks
            t = sd - self._slot_send
            while ((ticks() - t + TICKS_HALF) & TICKS_MASK) < TICKS_HALF:
                pass  # ticks_diff(ticks(), t) < 0: not yet
        self._cmd.slot((self._ticks() + self._slot_send) & TICKS_MASK)

    def angle_bau(self, pos_q8):
        """BAU (wrapped to a turn) of a position in steps * 256."""
        return ((pos_q8 * self.num) // self.den) & M.BAU_MASK

    def steps_q8(self, bau):
        """Position in steps * 256 of an angle in BAU (0 .. 2**24-1)."""
        return (bau * self.den) // self.num

    def errors(self):
        """Error counters, including the receive side's."""
        e = self.err
        rd = self.commands.reader
        r = rd.errors
        e["crc"] = r["crc"]
        e["cobs"] = r["cobs"]
        e["short"] = r["short"]
        e["long"] = r["long"]
        e["discarded"] = rd.discarded
        e["spikes"] = self.peak.spikes
        return e

    # ------------------------------------------------------------------ for the parts
    def feed(self):
        """Inside a pass that holds the loop for milliseconds (a request's decode and its
        reply: firmware.commands; a sweep's end: firmware.sweeps): send a POLL slot's reply
        (built when the POLL was taken) if its slot has come, and top the step queue up, so
        the motor does not run dry before the loop's next sweep pass (8 queued steps last
        3.3 ms at 2400 steps/s)."""
        cmd = self._cmd
        sd = cmd.slot_due
        if sd >= 0:
            now = self._ticks() & TICKS_MASK
            if ((now - sd + TICKS_HALF) & TICKS_MASK) >= TICKS_HALF:
                cmd.slot(now)
        if self.mode == M_SWEEP and self._gen:
            self.sweeper.topup(FEED_LOW)

    def wait_us(self, now):
        """For a pass that could go on (a sweep's end in parts, firmware.sweeps): 0 if
        nothing waits for the loop, else µs to the next pass: 1 for a POLL slot (poll()
        serves it before the pass), or, for bytes in the UART, enough that the next poll()
        reads them before the pass (it leaves them for a step due within rx_guard_us)."""
        if self._cmd.slot_due >= 0:
            return 1
        if self._waiting():
            st = self._cmd._rx_idle
            if st is not None:
                # only once the line has gone idle after bytes not read yet (the RX-idle
                # interrupt's last entry): a frame still arriving is left for later
                j = st[1] - 1
                if j < 3:
                    j = 9
                if not 0 < ((st[j] - st[0]) & 0xFFFFF) < 0x80000:
                    return 0
            return ticks_diff(self._ticks() & TICKS_MASK, now) + 2 * self._rx_guard + 1
        return 0

    def _waiting(self):
        """Bytes wait to be read (as poll() counts them): with stamped reading, those the
        last RX-idle stamp counted less those read (a stamp counts the bytes read plus the
        UART's own; one older than the last read counts fewer: 0)."""
        sr = self._st_rd
        if sr is None:
            return self._any()
        n = sr[1] - 1
        n = (sr[n if n > 2 else 9] - sr[0]) & 0xFFFFF
        return n if n < 0x80000 else 0

    def schedule_now(self, now):
        """Motion has work now (if nothing was scheduled)."""
        if self._due < 0:
            self._due = now

    def set_bearing(self, angle, t, amp, width, flags):
        self.b_angle = angle
        self.b_t = t
        self.b_amp = amp
        self.b_width = width
        self.b_q = flags
        self.b_n = (self.b_n + 1) & TICKS_MASK
        self.bearings += 1

    def no_bearing(self):
        """No valid bearing (SPEC 4.7: q has Q_NONE, a/t/amp/w are 0, n is kept)."""
        self.b_q = M.Q_NONE
        self.b_angle = 0
        self.b_t = 0
        self.b_amp = 0
        self.b_width = 0

    def profile(self):
        """(speed, accel) in effect or waiting for the next rest."""
        if self._pending_profile is not None:
            return self._pending_profile
        return self.stepper.speed, self.stepper.accel

    def _start_for(self, speed):
        """Start speed for a top speed: the configured one, or the top speed if lower."""
        s = self.settings["start_speed"]
        return speed if speed < s else s

    def apply_pending_profile(self):
        """At rest: a CONFIG's new speed/accel takes effect."""
        if self._pending_profile is not None:
            sp, ac = self._pending_profile
            self._pending_profile = None
            self.stepper.configure(sp, ac, self._start_for(sp))

    def configure(self, changes):
        """A CONFIG's changes (names of firmware.settings), checked; None or why not."""
        speed, accel = self.profile()
        cur = {"speed": speed, "accel": accel, "start_speed": self.settings["start_speed"],
               "sector": self.sector, "thr": self.peak.fixed_thr, "lostk": self.lostk}
        why = check_config(cur, changes, self.spt)
        if why is not None:
            return why
        if "sector" in changes:
            self.sector = changes["sector"]
            self.sector_steps = (self.steps_q8(self.sector) + 128) >> 8
        if "thr" in changes:
            self.peak.fixed_thr = changes["thr"]
        if "lostk" in changes:
            self.lostk = changes["lostk"]
        if "speed" in changes or "accel" in changes:
            sp = changes.get("speed", speed)
            ac = changes.get("accel", accel)
            if self.mode == M_IDLE:
                self.stepper.configure(sp, ac, self._start_for(sp))
                self._pending_profile = None
            else:
                self._pending_profile = (sp, ac)  # applied at the next rest
        return None

    # ------------------------------------------------------------------ timing
    def _start(self, now):
        self._started = True
        self._slow_due = now
        self._up_last = now
        self._boot_end = ticks_add(now, self.settings["boot_ms"] * 1000)
        self._de.value(0)
        self.board.led.off()

    def _slow(self, now):
        d = ticks_diff(now, self._up_last)
        self._up_last = now
        if d > 0:
            r = self._up_rem + d
            self.uptime_ms += r // 1000
            self._up_rem = r % 1000
        nd = ticks_add(self._slow_due, SLOT_US)
        if ticks_diff(now, nd) >= 0:
            nd = ticks_add(now, SLOT_US)
        self._slow_due = nd
        cmd = self._cmd
        if cmd._st_rd is not None and ticks_diff(now, cmd._st_t) > STAMPED_HOLD_US:
            cmd.stamped(False)  # no POLL for a while: read as bytes come again
        self.status.slot(self.state, self.mode == M_SWEEP)
        if self.state == M.ST_BOOT and ticks_diff(now, self._boot_end) >= 0:
            if self.settings["auto_home"]:
                self.homing.begin(now)
            else:
                self.state = M.ST_IDLE

    def _tick(self, now, due):
        mode = self.mode
        late = ticks_diff(now, due)
        if mode == M_SWEEP and self._gen:
            # the generator keeps the step times; the sweeper says when its next slot opens
            self._last_tick = now
            dt = self.sweeper.tick(now)
            if self.mode == M_SWEEP:
                self._due = ticks_add(now, dt)
            elif self.mode == M_IDLE:
                self._due = -1
            else:
                self._due = now
            return
        if late > LATE_US and mode == M_SWEEP:
            # the loop was held up (a long request, a GC): the motor has effectively
            # slowed down, so resume from the speed it really had, never at full speed
            self.err["late"] += 1
            self.stepper.match_interval(ticks_diff(now, self._last_tick))
        self._last_tick = now
        if mode == M_SWEEP:
            dt = self.sweeper.tick(now)
        elif mode == M_HOME:
            dt = self.homing.tick(now)
        else:
            dt = 0
        if dt <= 0:
            if self.mode == M_IDLE:
                self._due = -1
            else:
                self._due = ticks_add(now, self.stepper.interval_us(0))
            return
        if late >= dt:
            self._due = ticks_add(now, dt)  # more than a step late: resynchronise, no burst
        else:
            self._due = ticks_add(due, dt)

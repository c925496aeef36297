"""The real beacon board: machine.UART, Pin, ADC (and the driver's microstep pins) on a
Raspberry Pi Pico (RP2040), the reference board. Other MicroPython boards work with another
pin map (``Board(pins={...})``). Nothing happens at import time; ``machine`` is imported by
the constructor, so CPython can import this module (tests check the pin map).

Reference pin map (GPn = the RP2040's GPIO n; see firmware/README.md for the wiring):

    GP0  UART0 TX  -> RS-485 transceiver DI        GP10 STEP   -> driver STEP
    GP1  UART0 RX  <- RS-485 transceiver RO        GP11 DIR    -> driver DIR
    GP2  DE        -> transceiver DE and /RE       GP12 /EN    -> driver EN (low = on)
    GP16 LED       -> beacon LED driver (MOSFET)   GP13-15     -> driver MS1..MS3
    GP17 HOME      <- home switch to GND           GP26 ADC0   <- photodiode TIA output
    "LED" status   onboard LED (GP25 on a Pico, the WLAN chip's pin on a Pico W)
"""

from firmware.stepgen import Q_BUSY, Q_HEAD, Q_N, Q_TAKEN, StepQueue
from firmware.steprun import (
    STEP_OVERHEAD,
    retire_pulled,
    retire_pulled_native,
    run_steps,
    run_steps_native,
)
from protocol.ticks import TICKS_MASK, const, ticks_add, ticks_diff

PINS = {
    "uart": 0, "tx": 0, "rx": 1, "de": 2,
    "step": 10, "dir": 11, "en": 12, "ms": (13, 14, 15),
    "led": 16, "home": 17, "adc": 26, "status_led": "LED",
}

# Microstep select levels (MS1, MS2, MS3) per driver and microstep count.
MICROSTEP_PINS = {
    "a4988": {1: (0, 0, 0), 2: (1, 0, 0), 4: (0, 1, 0), 8: (1, 1, 0), 16: (1, 1, 1)},
    "drv8825": {1: (0, 0, 0), 2: (1, 0, 0), 4: (0, 1, 0), 8: (1, 1, 0), 16: (0, 0, 1),
                32: (1, 0, 1)},
    # TMC2209 standalone mode: MS1, MS2 (MS3 unused)
    "tmc2209": {8: (0, 0, 0), 16: (1, 1, 0), 32: (1, 0, 0), 64: (0, 1, 0)},
}

_DEFAULT_BAUD = const(115200)
_IN_FLIGHT_US = const(1 << 21)  # a transmission ends at most this far ahead (512 B, 9600 Bd)
# the DE timer fires this long before the computed end of a reply, and its handler waits
# for txdone(): a hard timer interrupt reaches Python ~130 µs after its alarm on the
# emulated Pico; armed 60 µs early DE fell 74 µs after the last stop bit, 160 µs early
# 17 µs (115200) and 20 µs (230400), tests/rp2040/test_rp2040_defects.py
_EARLY_US = const(160)


# The step generator: PIO state machine 0 at 1 MHz (125 MHz / 125: an integer divider, no
# jitter), one TX FIFO word per step = (after_us - STEP_OVERHEAD) << 1 | DIR level. Per word:
#   pull block     1 cycle (+ the stall while the FIFO is empty: an underrun)
#   out pins, 1    DIR                          1
#   out x, 31      the wait                     1
#   set pins, 1 [1]  STEP high for 2 µs          2   (A4988 >= 1 µs, DRV8825 >= 1.9 µs)
#   set pins, 0                                 1
#   jmp x-- self   x + 1 cycles
# so a step's rising edge is 3 cycles after its pull and the next edge x + 7 cycles later.
# DIR changes 2 µs before STEP rises (setup: A4988 200 ns, DRV8825 650 ns). The opcodes, as
# the datasheet encodes them (tests/firmware/test_step_pio.py runs them in a PIO model):
STEP_PROGRAM = (0x80A0, 0x6001, 0x603F, 0xE101, 0xE000, 0x0045)
# STEP_OVERHEAD (firmware.steprun, which makes the words): 7 cycles (µs) besides the wait
STEP_SM_HZ = const(1000000)
STEP_FIFO = const(8)  # TX joined


def _step_program(rp2):
    """The PIO program above, assembled by MicroPython (at run time: no work at import)."""

    @rp2.asm_pio(set_init=rp2.PIO.OUT_LOW, out_init=rp2.PIO.OUT_LOW,
                 out_shiftdir=rp2.PIO.SHIFT_RIGHT, fifo_join=rp2.PIO.JOIN_TX)
    def step_gen():
        pull(block)  # noqa: F821 - names of rp2.asm_pio's assembler
        out(pins, 1)  # noqa: F821
        out(x, 31)  # noqa: F821
        set(pins, 1)[1]  # noqa: F821
        set(pins, 0)  # noqa: F821
        label("wait")  # noqa: F821
        jmp(x_dec, "wait")  # noqa: F821

    return step_gen


class StepGen:
    """The PIO step generator (see STEP_PROGRAM): ``pulse`` puts one word in the FIFO (it
    never blocks: the node checks the room first; a full FIFO drops the step and counts it),
    ``queue`` a batch of a Stepper's steps (firmware.steprun: the sweep's refill); the edge
    times are predicted by firmware.stepgen.StepQueue and retired by ``sync()`` as the state
    machine pulls its words (queued - tx_fifo() words have been pulled)."""

    def __init__(self, rp2, step_pin, dir_pin, ticks_us, sm_id=0):
        self.sm = rp2.StateMachine(sm_id, _step_program(rp2), freq=STEP_SM_HZ,
                                   set_base=step_pin, out_base=dir_pin)
        self._put = self.sm.put
        self._level = self.sm.tx_fifo
        self._ticks = ticks_us
        self.q = StepQueue(STEP_FIFO)
        self._qs = self.q.s  # the queue's state array (hot paths index it)
        self._ring = self.q.ring
        # machine code (firmware.faststep) reads and writes the state machine's registers
        # itself: TXF (PIOn base + 0x10 + 4 * sm) and FLEVEL's TX field (base + 0x0C, bit
        # 8 * sm): the RP2040's and RP2350's map. 0: steprun's plain loops, through put()
        # and tx_fifo()
        self._run = run_steps_native
        self._retire = retire_pulled_native
        self._txf = 0
        self._flevel = 0
        self._fshift = 8 * (sm_id & 3)
        if run_steps_native is not None:
            base = 0x50200000 + 0x100000 * (sm_id >> 2)
            self._txf = base + 0x10 + 4 * (sm_id & 3)
            self._flevel = base + 0x0C
        self.depth = STEP_FIFO
        self.overflows = 0
        self.sm.active(1)

    @property
    def taken(self):
        """Rising edges so far (modulo 2**30): the queue's Q_TAKEN (the sweeper reads that)."""
        return self._qs[Q_TAKEN]

    def sync(self):
        """Retire the queued steps the state machine has pulled (their edges are out);
        returns how many are still queued. One call a pass (the sweeper's hot path)."""
        qs = self._qs
        if self._flevel:
            n = self._retire(qs, self._ring, self._flevel, self._fshift)
        else:
            n = retire_pulled(qs, self._ring, self._level())
        if n == 0 and qs[Q_BUSY]:
            self.q.expire(self._ticks())
        return n

    def queue(self, s, table, room):
        """Queue up to ``room`` steps of a Stepper's profile (its ``s`` and ramp ``table``)
        in one call; returns how many (0: it is at rest). The caller has synced: room <=
        the free entries."""
        if self._txf:
            return self._run(s, table, self._qs, self._ring, room, self._ticks(), self._txf)
        return run_steps(s, table, self._qs, self._ring, room, self._ticks(), self._put)

    def pulse(self, dir_level, after_us):
        """Queue one step. The sweeper syncs once a pass; a caller that does not (homing)
        finds the queue full of pulled steps after 8 pulses: retire them here first."""
        if self._qs[Q_N] >= STEP_FIFO and self.sync() >= STEP_FIFO:
            self.overflows += 1
            return
        x = after_us - STEP_OVERHEAD
        self.q.push(self._ticks(), dir_level, after_us)
        self._put(((x if x > 0 else 0) << 1) | dir_level)

    def steps_pending(self):
        return self.sync()

    def step_room(self):
        return STEP_FIFO - self.sync()

    def steps_done(self):
        self.sync()
        return self._qs[Q_TAKEN]

    def next_edge_us(self):
        return self._ring[self._qs[Q_HEAD]] if self.sync() else -1

    def last_edge_us(self):
        return self.q.last_edge

    def stop(self):
        self.sm.active(0)


def microstep_levels(driver, microsteps):
    """(MS1, MS2, MS3) levels for a driver, or ValueError if it cannot do that."""
    table = MICROSTEP_PINS.get(driver)
    if table is None:
        raise ValueError("unknown driver %r (known: %s)" % (driver, ", ".join(MICROSTEP_PINS)))
    levels = table.get(microsteps)
    if levels is None:
        raise ValueError("%s cannot do %d microsteps" % (driver, microsteps))
    return levels


def _txdone_waits_for_the_shift_register():
    """uart.txdone() is True only once the last stop bit is out on MicroPython v1.24 and
    later (ports/rp2/machine_uart.c checks TXFE and BUSY); on 1.22/1.23 it was True as soon
    as the FIFO was empty, with the last byte still in the shift register."""
    import sys

    v = getattr(sys.implementation, "version", (0, 0, 0))
    return sys.implementation.name != "micropython" or tuple(v[:2]) >= (1, 24)


def slot_late_default(baud):
    """The PONG's tlate (µs) of a Board with stamped reading and the slot timer: a byte time
    (the stamp's own latency allowance) + 120 µs (the interrupt's send jitter: p99 37-94 µs,
    at most 118 on 3 emulated Picos at 230400)."""
    return (10000000 + baud - 1) // baud + 120


class Board:
    """The hardware behind firmware.node.Node, with the same attributes as SimBoard.

    pins: overrides of PINS (None for "not fitted": en, ms, home, status_led).
    driver: "a4988", "drv8825", "tmc2209" to set the microstep pins, or None (jumpers).
    settle_us: photodiode amplifier settling time after the LED switches.
    rx_guard_us: a UART read is put after a step due within this long (0: never).
    step_pio: STEP/DIR from the PIO step generator (StepGen; rp2 only), else from Python.
    rx_stamped: read only what the UART's RX-idle interrupt has stamped (the default where
        the port has UART.IRQ_RXIDLE): every POLL's end is then known to a byte time.

    The bus: ``send(frame)`` raises DE, writes the frame into the UART's buffer (it returns
    at once) and arms a one-shot hard timer interrupt for the moment the last stop bit is
    out (the frame's bytes at the board's own baud rate, after any reply still sending),
    whose handler drops DE: the release does not wait for the main loop, a GC or a sweep's
    end. ``bus_release()`` drops DE now (main.py calls it on any exit).
    """

    def __init__(self, pins=None, baud=_DEFAULT_BAUD, full_steps=200, microsteps=8,
                 driver="a4988", settle_us=30, home_active=0, rx_guard_us=250,
                 step_pio=True, slot_first_us=3500, slot_late_us=None, slot_lead_us=1200,
                 slot_spin_us=250, slot_send_us=0, sample_stride=2, split_passes=False,
                 split_end=False, slot_irq=True, slot_irq_lead_us=250,
                 slot_irq_send_us=200, rx_stamped=True):
        import time

        import machine

        p = {}
        for k in PINS:
            p[k] = PINS[k]
        if pins:
            for k in pins:
                if k not in PINS:
                    raise ValueError("unknown pin name %r" % k)
                p[k] = pins[k]
        Pin = machine.Pin
        self.pins = p
        self.spt = full_steps * microsteps
        # timeout=0 bounds only the wait for a first character; the node never reads more
        # than any() reports, so no read waits for timeout_char (>= 1 ms on rp2)
        self.uart = machine.UART(p["uart"], baudrate=baud, tx=Pin(p["tx"]), rx=Pin(p["rx"]),
                                 txbuf=512, rxbuf=512, timeout=0)
        self.baud = baud
        self.byte_us = (10000000 + baud - 1) // baud  # 10 bits a byte, rounded up
        # µs of n bytes = n * _bq + n * _br // baud: n * 10**7 is no small int on a board
        self._bq = 10000000 // baud
        self._br = 10000000 % baud
        # on 1.22/1.23 txdone() may be True while the last byte is still being shifted out
        self.de_tail_us = 0 if _txdone_waits_for_the_shift_register() else self.byte_us
        # a receive pass over a few bytes costs ~70-190 µs on an RP2040 (emulated Pico): a
        # step due sooner than this is taken first (firmware.node.Node.poll)
        self.rx_guard_us = rx_guard_us
        # POLL slot timing this loop keeps (PONG tfirst/tlate, SPEC 4.1 and 4.10): the least
        # first_us (taking the POLL and building the slot's reply), the late_us its start may
        # need, and how long before a slot the loop stops starting step passes (one pass fits
        # in it). Measured on 3 emulated Picos at 230400 (rp2040_bench.poll_v2, firmware/
        # README.md): taking a POLL costs ~2.6 ms, so at first_us 2000 the node of slot 0
        # answered 33% of its slots, at 3500 58%; a reply started p50 144 µs, p99 986 µs late
        # (a pass that began before the lead ran over the slot), so late_us was 1000. Since
        # session 13 the replies go from the slot timer's interrupt and every POLL's end is
        # stamped (rx_stamped): a reply starts p99 37-94 µs, at most 118 µs after its slot
        # (3 Picos, 230400, 8 and 16 rounds), and the node counts its lateness from a byte
        # time before the stamp, so late_us (None) is a byte time + 120 µs: 164 at 230400
        self.slot_first_us = slot_first_us
        self.slot_late_us = slot_late_us  # (None: set below, once the UART's IRQs are known)
        self.slot_lead_us = slot_lead_us
        # within slot_spin_us of a slot the loop waits for it in a tight loop (a pass in the
        # lead window costs ~100 µs: a reply would start that late), and it calls the send
        # slot_send_us before the slot: the write's own delay to the first start bit. 0 by
        # default (a reply never starts before its slot, SPEC 1.1); 80 on the emulated Pico
        # still started every reply >= 120 µs late, but a real RP2040 writes sooner: measure
        # the delay on the board before setting it
        self.slot_spin_us = slot_spin_us
        self.slot_send_us = slot_send_us
        # this loop may be a pass late reading a POLL: its slots count their lateness from
        # the earliest the POLL can have ended (firmware.commands, SPEC 4.10)
        self.rx_bound = True
        # split_passes: a sweep pass samples or refills the step queue, not both
        # (firmware.sweeps), so a pass fits slot_lead_us. Off: measured on 3 emulated Picos it
        # kept no more POLL slots, and with foreign frames read between the two halves the
        # queue ran dry (a step held 988 µs, tests/rp2040/test_rp2040_defects.py)
        self.split_passes = split_passes
        # split_end: a sweep's end (the peak detector's finish, ~1.2 ms for a sector sweep on
        # the emulated Pico, ~3 ms for a full one; a whole done() 3-5 ms) in parts, one a
        # pass, so the loop reads requests and serves POLL slots between them
        # (firmware.sweeps). Off: session 14, with requests ~1 ms cheaper, measured it on
        # the emulated Pico: request -> reply p99 5652 -> 3706 µs for 3 nodes at 230400 and
        # no bearing lost, but at 3 nodes and 115200 a step held 3.6-3.7 ms in 2 of 3 world
        # seeds (none with it off): a late step is what issue 13 rules out, a p99 is an aim
        # (firmware/README.md "What a request cost, and why")
        self.split_end = split_end
        # a sample slot every this many steps: one sample pass (three ADC readings, the
        # detector, the refill) costs more than a step at 2400 steps/s on the emulated Pico
        # (firmware/README.md "The sample slot"); 2 keeps ~5 samples across the lobe
        self.sample_stride = sample_stride if step_pio else 1
        self.de = Pin(p["de"], Pin.OUT, value=0)
        self.step = Pin(p["step"], Pin.OUT, value=0)
        self.dir = Pin(p["dir"], Pin.OUT, value=0)
        self.en = Pin(p["en"], Pin.OUT, value=1) if p["en"] is not None else None
        if driver is not None and p["ms"] is not None:
            levels = microstep_levels(driver, microsteps)
            self.ms = []
            for i in range(3):
                self.ms.append(Pin(p["ms"][i], Pin.OUT, value=levels[i]))
        self.stepgen = None
        if step_pio:
            try:
                import rp2
            except ImportError:
                rp2 = None
            if rp2 is not None:
                g = StepGen(rp2, self.step, self.dir, self.ticks_us_fn())
                self.stepgen = g
                self.pulse = g.pulse
                self.steps_pending = g.steps_pending
                self.step_room = g.step_room
                self.steps_done = g.steps_done
                self.next_edge_us = g.next_edge_us
                self.last_edge_us = g.last_edge_us
                # the PIO owns STEP/DIR now; a receive pass no longer delays a step
                self.rx_guard_us = 0
        self.led = Pin(p["led"], Pin.OUT, value=0)
        self.status_led = None
        if p["status_led"] is not None:
            try:
                self.status_led = Pin(p["status_led"], Pin.OUT, value=0)
            except (ValueError, TypeError):
                self.status_led = None  # a board without that named LED
        self.home = Pin(p["home"], Pin.IN, Pin.PULL_UP) if p["home"] is not None else None
        self.home_active = home_active
        self.adc = machine.ADC(p["adc"])
        self._settle_us = settle_us
        if hasattr(time, "sleep_us"):
            self._sleep_us = time.sleep_us
            self.ticks_us = time.ticks_us
            self._tdiff = time.ticks_diff  # C: the timer's handler calls it in a loop
        else:  # CPython with a stand-in machine module (tests)
            self._sleep_us = lambda us: time.sleep(us * 1e-6)
            self.ticks_us = lambda: int(time.monotonic() * 1e6) & TICKS_MASK
            self._tdiff = ticks_diff
        self._write = self.uart.write
        self._txdone = getattr(self.uart, "txdone", None)
        self._de_low = self.de.off
        self._tx_end = 0         # ticks: when the last byte written is off the line
        self._tx_n = 0           # its length (bytes)
        self.de_late = 0         # releases whose txdone() never came within 2 byte times
        Timer = getattr(machine, "Timer", None)
        # a one-shot timer for protocol v2's slots: firmware.commands sends a POLL
        # slot's reply (built when the POLL was taken) from its hard interrupt, armed
        # slot_irq_lead_us ahead (a hard timer interrupt reaches Python ~130 µs after its
        # alarm on the emulated Pico, see _EARLY_US) and waiting the rest in a tight loop
        self.slot_irq_lead_us = slot_irq_lead_us
        # and the handler's own path from its wait to the reply's first start bit (the slot's
        # bookkeeping, Board.send): 213-222 µs (p50) on the emulated Pico at 230400, so the
        # wait ends that much before the slot
        self.slot_irq_send_us = slot_irq_send_us
        if slot_irq and Timer is not None:
            self._slot_timer = Timer(-1)
            self.arm_slot = self._arm_slot
        self._timer = Timer(-1) if Timer is not None else None
        self._one_shot = Timer.ONE_SHOT if Timer is not None else 0
        self._release_cb = self._release  # bound once: the interrupt allocates nothing
        # The ends of what the UART received, from its RX-idle interrupt (the PL011's receive
        # timeout: 32 bit times after the last byte with bytes left in its FIFO, i.e. none
        # read yet): rx_idle = [bytes read so far (mod 2**20, counted by firmware.commands),
        # the next entry's index, then 4 entries of (ticks_us at the interrupt, bytes received
        # by then mod 2**20)]: the last 4 ends, so a neighbour's reply after a POLL does not
        # overwrite the POLL's. firmware.commands times a POLL's slots from its entry when the
        # loop read the POLL late (SPEC 4.10); None on a port without UART.IRQ_RXIDLE.
        self.rx_idle = None
        self.rx_idle_us = (32 * 1000000 + baud - 1) // baud
        irq = getattr(self.uart, "irq", None)
        trig = getattr(machine.UART, "IRQ_RXIDLE", None)
        if irq is not None and trig is not None:
            from array import array

            self.rx_idle = array("i", (0, 2, 0, -1, 0, -1, 0, -1, 0, -1))
            try:
                irq(handler=self._on_rx_idle, trigger=trig, hard=True)
            except (TypeError, ValueError):  # a port without hard UART interrupts
                self.rx_idle = None
        # Stamped reading (firmware.commands): the node reads only bytes an RX-idle stamp has
        # counted, and never calls UART.any() (on the rp2 port any() moves the PL011's FIFO
        # into the ring buffer; the receive timeout fires only while bytes sit in the FIFO,
        # so a loop that looked at the UART just after a frame's last byte left that frame
        # without a stamp: 9 of 23 POLLs in a run, each then ~1 ms unsure). The port's RX
        # level interrupt moves at most 23 of 24 bytes, so bytes stay in the FIFO until the
        # line goes idle, and every frame's end is stamped. rx_lock/rx_unlock hold the
        # interrupts off while a read and its count are made (the stamp's count is the bytes
        # read plus any()).
        self.rx_stamped = bool(rx_stamped) and self.rx_idle is not None
        if self.rx_stamped:
            self.rx_lock = machine.disable_irq
            self.rx_unlock = machine.enable_irq
        if self.slot_late_us is None:
            timed = self.rx_stamped and getattr(self, "arm_slot", None) is not None
            self.slot_late_us = slot_late_default(baud) if timed else 1000

    def _arm_slot(self, d, cb):
        """The slot timer: ``cb(timer)`` from a hard interrupt in ``d`` µs (d >= 1)."""
        self._slot_timer.init(mode=self._one_shot, period=d, tick_hz=1000000, callback=cb,
                              hard=True)

    def _on_rx_idle(self, uart):
        # hard interrupt: no allocation (small ints into a preallocated array)
        st = self.rx_idle
        i = st[1]
        st[i] = self.ticks_us()
        st[i + 1] = (st[0] + uart.any()) & 0xFFFFF
        st[1] = i + 2 if i < 8 else 2

    @staticmethod
    def ticks_us_fn():
        import time

        if hasattr(time, "ticks_us"):
            return time.ticks_us
        return lambda: int(time.monotonic() * 1e6) & TICKS_MASK

    def settle(self):
        """Wait for the photodiode amplifier after an LED change (a short, bounded wait)."""
        self._sleep_us(self._settle_us)

    def send(self, buf):
        """Put a frame on the bus; DE drops from a timer interrupt once it is all out."""
        n = len(buf)
        now = self.ticks_us()
        ahead = ticks_diff(self._tx_end, now)
        # still sending a reply (an end far "ahead" on the wrapped clock is long past)
        start = self._tx_end if 0 < ahead < _IN_FLIGHT_US else now
        end = ticks_add(start, n * self._bq + (n * self._br) // self.baud + 1)
        self._tx_end = end  # before the write: a timer firing now sees the new end
        self._tx_n = n
        self.de.on()
        self._write(buf)
        if self._timer is None:  # a port without machine.Timer: wait here (blocking)
            while ticks_diff(self.ticks_us(), end) < 0:
                pass
            self._de_low()
            return
        # fire early (the interrupt's entry into Python takes ~130 µs on the emulated
        # Pico); the handler then waits for txdone() itself
        d = ticks_diff(end, now) - _EARLY_US
        self._timer.init(mode=self._one_shot, period=d if d > 1 else 1, tick_hz=1000000,
                         callback=self._release_cb, hard=True)

    def _release(self, _timer):
        """The timer's handler (a hard interrupt: it allocates nothing): DE low as soon as
        the UART has shifted out the last stop bit (txdone(); on 1.22/1.23, whose txdone()
        is True with the last byte still in the shift register, at the computed end)."""
        ticks = self.ticks_us
        tdiff = self._tdiff
        end = self._tx_end
        if _EARLY_US + self.byte_us < tdiff(end, ticks()) < _IN_FLIGHT_US:
            return  # a later send moved the end and re-armed the timer
        # the estimate counts the bytes back to back; a reply longer than the FIFO goes out
        # in refills from MicroPython's ring buffer, each a little late (the emulated Pico:
        # an 83-byte PONG ended 66 us after its estimate and DE fell on its last byte), so
        # allow a byte time per 16 bytes beyond the FIFO's 32 on top of the usual two
        n = self._tx_n
        limit = ticks_add(end, (2 + (n >> 4)) * self.byte_us)
        txdone = self._txdone
        if txdone is not None:
            while not txdone():
                if tdiff(ticks(), limit) >= 0:
                    self.de_late += 1
                    break
        if self.de_tail_us or txdone is None:
            while tdiff(ticks(), end) < 0:
                pass
        self._de_low()

    def bus_release(self):
        """DE low now, and no timer left to touch it (a crash, a stop, maintenance); the
        step generator stops."""
        if self._timer is not None:
            self._timer.deinit()
        st = getattr(self, "_slot_timer", None)
        if st is not None:
            st.deinit()
        self.de.off()
        if self.stepgen is not None:
            self.stepgen.stop()

    def boot_id(self):
        """A random 16-bit id per reset, so the host notices reboots."""
        try:
            import os

            b = os.urandom(2)
            return (b[0] << 8) | b[1]
        except (ImportError, AttributeError, OSError):
            return self.ticks_us() & 0xFFFF

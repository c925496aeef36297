"""Software boards with the machine API's shape, for tests and the loopback (never flashed).

SimBoard: a virtual stepper (STEP/DIR/EN pins move a rotor), an LED, a home switch and a
photodiode whose ADC reading is ambient light + (LED on) a beam-profile return from the
target + Gaussian noise, clipped at the analogue chain's saturation and quantised to the ADC's
bits. Its clock is virtual: the loopback (or a test) sets ``board.now_us`` before each
``node.poll``. Every random draw comes from the seed.

    photodiode counts = ambient(t) + LED * amplitude / range**2 * exp(-d**2 / (2 beam**2))
                        + N(0, noise**2),     d = motor angle - target angle (wrapped)
    ambient(t) = ambient + ambient_drift sin(2 pi t / ambient_period_s)
                 + flicker sin(2 pi flicker_hz t)              (mains lamps: 100 or 120 Hz)
                 + pwm * [frac(pwm_hz t) < pwm_duty]           (PWM-dimmed LED lighting)

Each ADC reading takes ``adc_us`` of the board's clock and each LED change ``settle_us``
(both 0 by default), so readings of one step are apart in time as on a real board and a
changing ambient light differs between them.

``target(t_us) -> (angle_rad_in_stepper_frame, range_grid_units) | None`` says where the
target is (None: not visible; a list of such pairs: several reflectors); it is evaluated at
most every ``target_dt_us`` and held in between, or, with ``target_lerp``, evaluated on a
grid ``target_dt_us`` apart and interpolated linearly (angle and range) in between: one
evaluation per grid step instead of one per reading, for a smooth target such as the
loopback's robot (the interpolation error is second order: ~accel * dt**2 / 8). The stepper
frame's zero is the home switch's edge (approached from below), so after homing with index 0
``motor_angle_rad()`` and the firmware's position agree.

ReplayBoard: the same pins, but the ADC replays a preallocated array of integer readings
and the UART (FixedUart) reads preloaded bytes and writes into a ring; nothing it does
allocates (the heap_lock test runs the firmware on it).

Both run on CPython and MicroPython.
"""

import math

try:
    from array import array
except ImportError:  # pragma: no cover
    array = None

import random as _random

from firmware.stepgen import StepQueue
from firmware.steprun import run_steps
from protocol.ticks import TICKS_MASK, const, ticks_diff

TWO_PI = 2.0 * math.pi
_PI = math.pi
# a transmission ends at most this far ahead (512 buffered bytes at 9600 baud take 0.53 s):
# an end further "ahead" on the wrapped clock is one that passed long ago
IN_FLIGHT_US = const(1 << 21)


def _ahead(t, now):
    """True if tick t is still ahead of now (and not a time long past)."""
    d = ticks_diff(t, now)
    return 0 < d < IN_FLIGHT_US


class SimPin:
    """A digital pin: value() / value(v) / on() / off() / pin(v), like machine.Pin."""

    def __init__(self, v=0):
        self.v = v

    def value(self, v=None):
        if v is None:
            return self.v
        self.v = 1 if v else 0
        return None

    def __call__(self, v=None):
        return self.value(v)

    def on(self):
        self.v = 1

    def off(self):
        self.v = 0

    def init(self, *args, **kw):
        pass


class _StepPin(SimPin):
    """STEP input of the virtual driver: a rising edge moves the rotor one step."""

    def __init__(self, board):
        SimPin.__init__(self)
        self._b = board

    def on(self):
        if not self.v:
            b = self._b
            if b.driving:
                b.rotor += b.dir_sign
                b.steps_taken += 1
                h = b.home
                if h is not None and h.bounce_us:
                    h.moved()
        self.v = 1

    def value(self, v=None):
        if v is None:
            return self.v
        if v:
            self.on()
        else:
            self.v = 0
        return None


class _EnPin(SimPin):
    """/EN input of the virtual driver: the board's ``driving`` follows it (low: enabled)."""

    def __init__(self, board):
        SimPin.__init__(self, 1)
        self._b = board
        board.driving = self.v == board.en_active

    def value(self, v=None):
        if v is None:
            return self.v
        self.v = 1 if v else 0
        self._b.driving = self.v == self._b.en_active
        return None

    def on(self):
        self.value(1)

    def off(self):
        self.value(0)


class _DirPin(SimPin):
    def __init__(self, board):
        SimPin.__init__(self)
        self._b = board
        board.dir_sign = -1

    def value(self, v=None):
        if v is None:
            return self.v
        self.v = 1 if v else 0
        self._b.dir_sign = 1 if self.v else -1
        return None

    def on(self):
        self.value(1)

    def off(self):
        self.value(0)


class _HomePin(SimPin):
    """Home switch to ground with a pull-up: value() 0 while the switch is pressed.

    ``bounce_us``: for this long after a step that opens or closes the contact the reading
    is a coin toss (contact bounce); ``glitch``: the probability that any reading is
    inverted (EMI on a long switch cable). Both 0 by default; draws from the board's seed."""

    def __init__(self, board, width, stuck, bounce_us=0, glitch=0.0):
        SimPin.__init__(self, 1)
        self._b = board
        self._w = width
        self._stuck = stuck  # None, "pressed" or "open"
        self.bounce_us = bounce_us
        self.glitch = glitch
        self._last = self._true(board.rotor)
        self._changed = -1  # board µs of the last change of the contact (-1: none yet)

    def _true(self, rotor):
        return 0 if (rotor % self._b.spt) < self._w else 1

    def moved(self, t=None):
        """The rotor stepped (at board µs t, default now): note the time if that opened or
        closed the contact."""
        r = self._true(self._b._rotor)  # not .rotor: this runs inside the generator's run()
        if r != self._last:
            self._last = r
            self._changed = self._b.now_us if t is None else t

    def value(self, v=None):
        if self._stuck == "pressed":
            return 0
        if self._stuck == "open":
            return 1
        r = self._true(self._b.rotor)
        if not self.bounce_us and not self.glitch:
            return r
        b = self._b
        if self._changed >= 0 and 0 <= ticks_diff(b.now_us, self._changed) < self.bounce_us:
            return 1 if b._coin() < 0.5 else 0
        if self.glitch and b._coin() < self.glitch:
            return 1 - r
        return r


class DEPin(SimPin):
    """The transceiver's DE pin; remembers when it went high and for how long it was.

    ``release_at(t)`` stands for the real board's one-shot timer interrupt: DE goes low at
    node time t whatever the main loop is doing (applied when the clock is next looked at,
    with t as the time of the edge). ``last_high_us`` is the length of the last high period.
    """

    def __init__(self, board):
        SimPin.__init__(self)
        self._b = board
        self.rises = 0
        self.high_since = 0
        self.high_us = 0  # total time high
        self.last_high_us = 0
        self.fall_at = -1  # a pending timed release (node µs), or -1

    def release_at(self, t):
        self.fall_at = t

    def _due(self):
        t = self.fall_at
        if t >= 0 and not _ahead(t, self._b.now_us):
            self.fall_at = -1
            self._set(0, t)

    def _set(self, v, now):
        if v and not self.v:
            self.rises += 1
            self.high_since = now
        elif self.v and not v:
            d = ticks_diff(now, self.high_since)
            self.high_us += d
            self.last_high_us = d
        self.v = v

    def value(self, v=None):
        self._due()
        if v is None:
            return self.v
        self.fall_at = -1
        self._set(1 if v else 0, self._b.now_us)
        return None

    def on(self):
        self.value(1)

    def off(self):
        self.value(0)


def _irq_off():
    """machine.disable_irq's stand-in: no interrupts here."""
    return 0


def _irq_on(_state):
    pass


class SimUart:
    """machine.UART as the rp2 port implements it (ports/rp2/machine_uart.c, py/stream.c),
    on the board's virtual clock. Node side: any(), read(n), readinto(buf[, nbytes]),
    write(buf), txdone(); world side: feed(data), drain(), tx_pending().

    Reads follow the rp2 port: ``timeout`` (ms) bounds only the wait for the first
    character and ``timeout_char`` (ms, at least 13 bit times + 1 ms, as the port forces it)
    the wait between characters; a read of more bytes than have arrived takes what is
    there, then waits out ``timeout_char`` of silence (the world feeds bytes between polls,
    so nothing more arrives during the wait) and advances the board's clock by that wait,
    counted in ``blocked_us`` / ``blocks``. A read of at most ``any()`` bytes never waits.
    Like machine.UART there is no byte-time attribute: the board knows its baud rate.
    Transmit time is modelled at ``baud`` (10 bits per byte): ``tx_busy_until_us`` is when
    the last byte written is off the line, and txdone() is True from then (v1.24 and later:
    the shift register, not only the FIFO)."""

    def __init__(self, board, baud=115200, timeout=0, timeout_char=0):
        self._b = board
        self._rx = bytearray()
        self._rpos = 0
        self._tx = bytearray()
        self.baud = baud
        self.timeout = timeout
        self.timeout_char = max(timeout_char, 13000 // baud + 1)
        self.tx_busy_until_us = 0
        self.tx_bytes = 0
        self.writes = 0
        self.blocked_us = 0
        self.blocks = 0
        self.last_write_us = -1

    # node side
    def any(self):
        return len(self._rx) - self._rpos

    def _wait(self, timeout_ms):
        """Block until the ms tick has moved more than timeout_ms past now (rp2's
        ``mp_hal_ticks_ms() - start > timeout``): the clock advances."""
        b = self._b
        d = 1000 * (timeout_ms + 1) - b.now_us % 1000
        b.now_us = (b.now_us + d) & TICKS_MASK
        self.blocked_us += d
        self.blocks += 1

    def _take(self, buf, n):
        """Copy up to n bytes into buf (or a new bytes if buf is None), rp2-style waits."""
        if n <= 0:
            return b"" if buf is None else 0
        avail = len(self._rx) - self._rpos
        if avail <= 0:
            self._wait(self.timeout)  # nothing arrives while the node waits
            return None
        k = n if n <= avail else avail
        p = self._rpos
        if buf is None:
            out = bytes(self._rx[p:p + k])
        else:
            buf[0:k] = self._rx[p:p + k]
            out = k
        self._rpos = p + k
        if self._rpos >= len(self._rx):
            self._rx = bytearray()
            self._rpos = 0
        if k < n:
            self._wait(self.timeout_char)  # waits for the rest, then gives up
        return out

    def read(self, n=-1):
        if n < 0:
            n = 1 << 20  # read() reads until the inter-character timeout
        return self._take(None, n)

    def readinto(self, buf, nbytes=-1):
        n = len(buf)
        if 0 <= nbytes < n:
            n = nbytes
        return self._take(buf, n)

    def write(self, buf):
        n = len(buf)
        now = self._b.now_us
        start = self.tx_busy_until_us if _ahead(self.tx_busy_until_us, now) else now
        self.tx_busy_until_us = (start + n * 10000000 // self.baud) & TICKS_MASK
        self._tx.extend(buf)
        self.tx_bytes += n
        self.writes += 1
        self.last_write_us = now
        return n

    def txdone(self):
        return not _ahead(self.tx_busy_until_us, self._b.now_us)

    def flush(self):
        pass

    # world side
    def feed(self, data):
        self._rx.extend(data)

    def drain(self):
        out = bytes(self._tx)
        self._tx = bytearray()
        return out

    def tx_pending(self):
        return len(self._tx) > 0


class _NoiseSource:
    """Seeded draws. CPython: ``blocks`` yields numpy arrays of BLOCK N(0, 1) draws (the
    board turns each into readings at once); MicroPython (no numpy): ``normals`` is an
    endless iterator of Box-Muller draws over the random module."""

    BLOCK = 4096

    def __init__(self, seed):
        try:
            import numpy
        except ImportError:
            numpy = None
        if hasattr(_random, "Random"):
            self.random = _random.Random(seed).random
        else:
            _random.seed(seed)
            self.random = _random.random
        self.numpy = numpy
        if numpy is not None:
            self.blocks = self._blocks(numpy.random.default_rng(seed))
            self.normals = None
        else:
            self.blocks = None
            self.normals = self._box_muller()

    def _blocks(self, rng):
        while True:
            yield rng.standard_normal(self.BLOCK)

    def _box_muller(self):
        rnd = self.random
        while True:
            u1 = rnd()
            while u1 <= 1e-12:
                u1 = rnd()
            u2 = rnd()
            r = math.sqrt(-2.0 * math.log(u1))
            yield r * math.cos(TWO_PI * u2)
            yield r * math.sin(TWO_PI * u2)


class SimStepGen:
    """The Pico's PIO step generator on the virtual clock (firmware/README.md, "Stepping in
    hardware"): queued steps move the rotor at their edges' exact times. The board applies
    the edges that are due whenever the rotor, the step counters or the clock's effects are
    looked at, so the rotor is where the real one would be at ``now_us``."""

    def __init__(self, board, depth=8):
        self._b = board
        self.q = StepQueue(depth)
        self.depth = depth
        self.overflows = 0   # pushes into a full queue (dropped: the real put() would block)

    def pulse(self, dir_level, after_us):
        b = self._b
        q = self.q
        now = b.now_us
        self.run(now)
        if q.n >= self.depth:
            self.overflows += 1
            return
        if q.push(now, dir_level, after_us) == now:
            self.run(now)

    @property
    def taken(self):
        """Rising edges so far (modulo 2**30): the queue's Q_TAKEN (the sweeper reads that)."""
        return self.q.taken

    def queue(self, s, table, room):
        """A batch of a Stepper's steps (firmware.steprun, as the Pico's StepGen.queue): the
        same as ``room`` pulses at now (only the first can be due at once)."""
        now = self._b.now_us
        self.run(now)
        k = run_steps(s, table, self.q.s, self.q.ring, room, now, None)
        if k:
            self.run(now)
        return k

    def run(self, now):
        """Take every queued step whose edge is due by ``now``."""
        q = self.q
        if q.n == 0:
            q.expire(now)
            return
        b = self._b
        while q.due(now):
            lvl = q.head_dir()
            q.retire()
            b.dir.v = lvl
            b.dir_sign = 1 if lvl else -1
            if b.driving:
                b._rotor += b.dir_sign
                b._steps_taken += 1
                h = b.home
                if h is not None and h.bounce_us:
                    h.moved(q.last_edge)  # the contact changes at the edge, not at a look
            q.taken = (q.taken + 1) & TICKS_MASK

    # the board's interface (bound onto the board)
    def sync(self):
        """Take the steps due by now; how many are still queued (the sweeper's one call a
        pass, as on the Pico)."""
        self.run(self._b.now_us)
        return self.q.n

    def steps_pending(self):
        self.run(self._b.now_us)
        return self.q.n

    def step_room(self):
        return self.depth - self.steps_pending()

    def steps_done(self):
        if self.q.n:
            self.run(self._b.now_us)
        return self.taken

    def next_edge_us(self):
        """Time of the next queued edge, or -1 if nothing is queued."""
        q = self.q
        if q.n:
            self.run(self._b.now_us)
        return q.head_edge() if q.n else -1

    def last_edge_us(self):
        """Time of the last edge taken (0 before any)."""
        return self.q.last_edge


class _ADC:
    """machine.ADC's shape: read_u16() is the board's own reading (bound once: it is called
    twice per step)."""

    def __init__(self, board):
        self.read_u16 = board._read_u16


class _BoardBase:
    """Pins, UART and the virtual rotor shared by SimBoard and ReplayBoard."""

    def __init__(self, full_steps, microsteps, baud, home, home_width, home_stuck, start_steps,
                 boot_id, settle_us=0, home_bounce_us=0, home_glitch=0.0):
        self.spt = full_steps * microsteps
        self.full_steps = full_steps
        self.microsteps = microsteps
        self.now_us = 0
        self._rotor = start_steps
        self._steps_taken = 0
        self.dir_sign = 1
        self.en_active = 0  # /EN: the driver runs while EN is low
        self.step = _StepPin(self)
        self.dir = _DirPin(self)
        self.en = _EnPin(self)
        self.led = SimPin(0)
        self.status_led = SimPin(0)
        # the step generator (the Pico's PIO): what firmware.stepper pulses through
        g = SimStepGen(self)
        self.stepgen = g
        self.pulse = g.pulse
        self.steps_pending = g.steps_pending
        self.step_room = g.step_room
        self.steps_done = g.steps_done
        self.next_edge_us = g.next_edge_us
        self.last_edge_us = g.last_edge_us
        self.de = DEPin(self)
        self.uart = SimUart(self, baud)
        self.baud = baud
        self.byte_us = (10000000 + baud - 1) // baud  # the board knows its baud rate
        self.settle_us = settle_us
        self.rx_guard_us = 0  # reads take no virtual time: never put after a step
        self.home = _HomePin(self, home_width, home_stuck, home_bounce_us, home_glitch) \
            if home else None
        self.home_active = 0
        self.adc = _ADC(self)
        self.wdt = None
        self._boot_id = boot_id

    def _coin(self):
        return 0.5  # ReplayBoard: no random source (SimBoard draws from its seed)

    @property
    def rotor(self):
        """Rotor position in steps (not wrapped), with the queued steps due by now taken."""
        if self.stepgen.q.n:
            self.stepgen.run(self.now_us)
        return self._rotor

    @rotor.setter
    def rotor(self, v):
        self._rotor = v

    @property
    def steps_taken(self):
        """Steps the driver has made (while enabled) since the board was made."""
        if self.stepgen.q.n:
            self.stepgen.run(self.now_us)
        return self._steps_taken

    @steps_taken.setter
    def steps_taken(self, v):
        self._steps_taken = v

    def settle(self):
        """Wait for the photodiode amplifier to settle after an LED change: ``settle_us`` of
        the virtual clock (0 by default: the loopback's boards take no time)."""
        if self.settle_us:
            self.now_us = (self.now_us + self.settle_us) & TICKS_MASK

    def ticks_us(self):
        """The board's clock (time.ticks_us on a real board): the virtual now."""
        return self.now_us

    def send(self, buf):
        """Put a reply on the bus: DE high, write, and DE low the moment the last stop bit
        is out (firmware.board.Board does it with a one-shot timer interrupt)."""
        self.de.value(1)
        self.uart.write(buf)
        self.de.release_at(self.uart.tx_busy_until_us)

    def bus_release(self):
        """DE low now (a crash, a stop, maintenance)."""
        self.de.value(0)

    def boot_id(self):
        return self._boot_id

    def motor_angle_rad(self):
        """Ground truth: the rotor's angle in the stepper frame (radians, not wrapped)."""
        return self.rotor * TWO_PI / self.spt

    def motor_steps(self):
        return self.rotor


class SimBoard(_BoardBase):
    """The simulated beacon board (see the module docstring). Optics keyword arguments:

    beam_rad      sigma of the Gaussian beam profile (LED cone x photodiode field of view)
    amplitude     peak LED-on minus LED-off signal at range 1, ADC counts
    ambient       ambient light, ADC counts; ambient_drift / ambient_period_s: a sinusoidal
                  drift on top of it (lamps, sun), cancelled by the LED on/off difference
    flicker       mains flicker of the room's lamps: peak amplitude (counts) of a sinusoid
                  at flicker_hz (100 Hz for 50 Hz mains, 120 Hz for 60 Hz)
    pwm           PWM-dimmed lighting: counts added while the PWM is on, pwm_duty (0..1) of
                  each period of pwm_hz (square edges: the hard case for on/off sampling)
    adc_us        the time one ADC reading takes (conversion and the code around it), µs
    home_bounce_us, home_glitch   contact bounce after each change of the home switch, and
                  a probability of an inverted reading (see _HomePin)
    noise         sigma of the noise of one ADC reading, counts (the difference of an
                  on/off pair has sqrt(2) times that)
    adc_bits      ADC resolution (read_u16 scales to 16 bits like machine.ADC)
    saturation    counts where the amplifier saturates (default: the ADC's full scale)
    min_range     ranges below this are taken as this (the 1/r**2 law's near limit)
    target_dt_us  how often the target is looked up (µs of the board's clock)
    target_lerp   interpolate the target between lookups on a target_dt_us grid instead
                  of holding the last one (a smooth, moving target: the loopback's robot)
    slot_first_us, slot_late_us, slot_lead_us
                  the POLL timing the node's PONG advertises (tfirst, tlate) and the
                  loop keeps before a slot (firmware.board.Board's; 0 here: instant)
    sample_stride one sample slot every this many steps (firmware.board.Board's: 2 on the
                  Pico, whose loop cannot sample every step at 2400 steps/s)
    rx_bound      a POLL's end bounded by the last poll that saw the UART empty, as on
                  firmware.board.Board (SPEC 4.10): a POLL read late skips its slots
                  rather than shift them (False: the POLL ended when it is read)
    split_passes  a sweep pass samples or refills the step queue, not both (Board's)
    split_end     a sweep's end (the detector's finish) in parts, one a poll (Board's)
    rx_idle       an RX-idle stamp array like firmware.board.Board's (its interrupt is the
                  caller's to emulate: tests set it), so a POLL read late keeps its slots
    rx_stamped    with rx_idle: stamped reading, as Board's (only what the stamps counted
                  is read)
    """

    def __init__(self, *, seed=0, target=None, full_steps=200, microsteps=8,
                 beam_rad=0.0105, amplitude=3000.0, ambient=400.0, ambient_drift=0.0,
                 ambient_period_s=1.0, noise=2.0, adc_bits=12, saturation=None,
                 min_range=0.2, baud=115200, home=True, home_width=None, home_stuck=None,
                 start_steps=None, target_dt_us=250, target_lerp=False, boot_id=None,
                 settle_us=0, flicker=0.0, flicker_hz=100.0, pwm=0.0, pwm_duty=0.2,
                 pwm_hz=1000.0, adc_us=0, home_bounce_us=0, home_glitch=0.0,
                 sample_stride=1, slot_first_us=0, slot_late_us=0, slot_lead_us=0,
                 rx_bound=False, rx_idle=False, split_passes=False, split_end=False,
                 rx_stamped=False):
        rng = _NoiseSource(seed)
        self.sample_stride = int(sample_stride)  # as firmware.board.Board's
        self.slot_first_us = int(slot_first_us)  # POLL timing the loop keeps (Board's)
        self.slot_late_us = int(slot_late_us)
        self.slot_lead_us = int(slot_lead_us)
        self.rx_bound = bool(rx_bound)
        self.split_passes = bool(split_passes)  # as firmware.board.Board's
        self.split_end = bool(split_end)
        self.rx_idle = None
        self.rx_idle_us = (32 * 1000000 + baud - 1) // baud
        if rx_idle:
            from array import array

            self.rx_idle = array("i", (0, 2, 0, -1, 0, -1, 0, -1, 0, -1))
        self.rx_stamped = bool(rx_stamped) and self.rx_idle is not None
        if self.rx_stamped:
            self.rx_lock = _irq_off
            self.rx_unlock = _irq_on
        spt = full_steps * microsteps
        if start_steps is None:
            start_steps = int(rng.random() * spt) if home else 0
        if boot_id is None:
            boot_id = int(rng.random() * 65536)
        if home_width is None:
            home_width = max(2, spt // 72)  # a 5 degree cam
        self._rng = rng
        _BoardBase.__init__(self, full_steps, microsteps, baud, home, home_width, home_stuck,
                            start_steps, boot_id, settle_us, home_bounce_us, home_glitch)
        self._normals = rng.normals
        # CPython: the draws of a noise block as readings without the LED return, floats
        # (ambient + noise) and, when the ambient is steady, the LED-off readings themselves
        self._np = rng.numpy
        self._draws = None
        self._onx = [] if rng.blocks is not None else None
        self._offq = None
        self._ni = 0  # CPython: index of the next draw in the block
        self._nblk = 0
        self._nread = 0  # readings before the current block (MicroPython: all readings)
        self.beam_rad = float(beam_rad)
        self.amplitude = float(amplitude)
        self.adc_bits = int(adc_bits)
        self.full_scale = (1 << self.adc_bits) - 1
        self._shift = 16 - self.adc_bits
        self._low_shift = self.adc_bits - self._shift  # read_u16 repeats the top bits
        self._u16 = None if self._onx is None else \
            [(c << self._shift) | (c >> self._low_shift) for c in range(self.full_scale + 1)]
        self._ambient = float(ambient)
        self._drift = float(ambient_drift)
        self._flicker = float(flicker)
        self._pwm = float(pwm)
        self.flicker_hz = float(flicker_hz)
        self.pwm_duty = float(pwm_duty)
        self.pwm_hz = float(pwm_hz)
        self.adc_us = int(adc_us)
        self._varying = bool(self._drift or self._flicker or self._pwm)
        self._noise = float(noise)
        self._sat = float(self.full_scale if saturation is None else saturation)
        self.ambient_period_s = float(ambient_period_s)
        self.min_range = float(min_range)
        self.target_dt_us = int(target_dt_us)
        self._t_val = None
        self.target_lerp = bool(target_lerp)
        # target_lerp: the grid cell [_k0, _k0 + target_dt_us) and its lines (angle, lobe peak)
        self._k1_val = None
        self._k1_amp = None
        self._ka = 0.0
        self._kda = 0.0
        self._kamp = 0.0
        self._kdamp = 0.0
        self._kvis = 0  # 0: not visible, 1: one target (interpolated), 2: a list (held)
        self._klist = None
        self._inv2s2 = 1.0 / (2.0 * self.beam_rad * self.beam_rad)
        self._cut = 7.0 * self.beam_rad
        self._rad_per_step = TWO_PI / spt
        self.set_target(target)
        if self._onx is not None:
            self.adc.read_u16 = self._read_np

    @property
    def readings(self):
        """ADC readings taken so far."""
        return self._nread + self._ni

    # the light and noise settings may change at run time (tests: sunlight); the precomputed
    # readings of the current noise block follow
    @property
    def ambient(self):
        return self._ambient

    @ambient.setter
    def ambient(self, v):
        self._ambient = float(v)
        self._fill()

    @property
    def ambient_drift(self):
        return self._drift

    @ambient_drift.setter
    def ambient_drift(self, v):
        self._drift = float(v)
        self._fill()

    @property
    def flicker(self):
        return self._flicker

    @property
    def pwm(self):
        return self._pwm

    def set_light(self, flicker=None, flicker_hz=None, pwm=None, pwm_duty=None, pwm_hz=None):
        """Change the room's lighting at run time (the loopback's ``--faults``): mains
        flicker (peak counts, Hz) and PWM lighting (counts while on, duty 0..1, Hz)."""
        if flicker is not None:
            self._flicker = float(flicker)
        if flicker_hz is not None:
            self.flicker_hz = float(flicker_hz)
        if pwm is not None:
            self._pwm = float(pwm)
        if pwm_duty is not None:
            self.pwm_duty = float(pwm_duty)
        if pwm_hz is not None:
            self.pwm_hz = float(pwm_hz)
        self._fill()

    def _light(self):
        """The changing part of the ambient light now (counts): drift, flicker, PWM."""
        t = self.now_us * 1e-6
        x = 0.0
        if self._drift:
            x += self._drift * math.sin(TWO_PI * t / self.ambient_period_s)
        if self._flicker:
            x += self._flicker * math.sin(TWO_PI * self.flicker_hz * t)
        if self._pwm:
            ph = t * self.pwm_hz
            if ph - math.floor(ph) < self.pwm_duty:
                x += self._pwm
        return x

    def _coin(self):
        return self._rng.random()

    @property
    def noise(self):
        return self._noise

    @noise.setter
    def noise(self, v):
        self._noise = float(v)
        self._fill()

    @property
    def saturation(self):
        return self._sat

    @saturation.setter
    def saturation(self, v):
        self._sat = float(v)
        self._fill()

    def _next_block(self):
        self._nread += self._nblk
        self._draws = next(self._rng.blocks)
        self._fill()
        return 0

    def _fill(self):
        self._varying = bool(self._drift or self._flicker or self._pwm)
        z = self._draws
        if z is None:
            return
        np = self._np
        x = self._ambient + self._noise * z
        self._onx = x.tolist()
        self._nblk = len(self._onx)
        if self._varying:
            self._offq = None  # the LED-off reading depends on the time
            return
        c = np.clip(np.floor(np.minimum(x, self._sat) + 0.5), 0, self.full_scale)
        c = c.astype(np.int64)
        self._offq = ((c << self._shift) | (c >> self._low_shift)).tolist()

    @staticmethod
    def noise_for_snr(snr_db, amplitude):
        """Per-reading noise sigma that gives an on/off-difference SNR of snr_db for a lobe of
        the given peak amplitude: SNR = 20 log10(amplitude / sigma_diff), sigma_diff = sqrt(2)
        sigma."""
        return amplitude / (10.0 ** (snr_db / 20.0)) / math.sqrt(2.0)

    def set_target(self, fn):
        """fn(t_us) -> (angle_rad_in_stepper_frame, range_grid_units) or None."""
        self._target = fn
        self._t_at = None
        self._k0 = -(3 << 28)  # no grid cell yet (any node time is past it by more than one)
        if fn is None:
            self._signal = self._no_signal
        else:
            self._signal = self._lerp_signal if self.target_lerp else self._held_signal

    def signal(self):
        """The noise-free LED return at the current rotor angle and time (counts)."""
        return self._signal()

    def _no_signal(self):
        return 0.0

    def _held_signal(self):
        now = self.now_us
        t_at = self._t_at
        if t_at is None or not 0 <= ticks_diff(now, t_at) < self.target_dt_us:
            self._t_at = now
            self._t_val = self._target(now)
        v = self._t_val
        if v is None:
            return 0.0
        if isinstance(v, list):  # several reflectors (tests of the multiple-peak flag)
            return self._lobes(v)
        return self._lobe(v[0], v[1])

    def _lerp_signal(self):
        dt = self.now_us - self._k0  # plain ints: a wrap of the clock restarts the grid
        if not 0 <= dt < self.target_dt_us:
            self._grid_cell(self._target, self.now_us, dt)
            dt = self.now_us - self._k0
        if self._kvis != 1:
            return self._lobes(self._klist) if self._kvis else 0.0
        # no wrap: _ka was put within half a turn of the rotor when the cell began, and the
        # lobe is far narrower than the turn the angles could wrap by within a cell
        d = self.rotor * self._rad_per_step - self._ka - self._kda * dt
        if -self._cut < d < self._cut:
            return (self._kamp + self._kdamp * dt) * math.exp(-d * d * self._inv2s2)
        return 0.0

    def _lobes(self, v):
        s = 0.0
        for ang, rng in v:
            s += self._lobe(ang, rng)
        return s

    def _grid_cell(self, fn, now, dt):
        """Move the interpolation to the grid cell holding now: the next cell starts with the
        value the last one ended with; after a jump (or the clock's wrap) the grid restarts
        at the multiple of target_dt_us at or before now. A visibility change takes effect
        at a cell's end (within two cells)."""
        step = self.target_dt_us
        if step <= dt < 2 * step:
            k0 = self._k0 + step
            v0 = self._k1_val
            amp0 = self._k1_amp
        else:
            k0 = now - now % step  # on the grid of multiples of step (a target may cache it)
            v0 = fn(k0)
            amp0 = None
        v1 = fn((k0 + step) & TICKS_MASK)
        self._k0 = k0
        self._k1_val = v1
        self._k1_amp = None  # the lobe peak at v1, once computed below
        if v0 is None:
            self._kvis = 0
            return
        if isinstance(v0, list):  # several reflectors: held, not interpolated
            self._kvis = 2
            self._klist = v0
            return
        self._kvis = 1
        a0 = v0[0]
        rot = self.rotor * self._rad_per_step
        self._ka = rot + ((a0 - rot + _PI) % TWO_PI - _PI)  # a0, the turn nearest the rotor
        if amp0 is None:
            amp0 = self._peak(v0[1])
        self._kamp = amp0
        if v1 is None or isinstance(v1, list):  # held until the cell ends
            self._kda = self._kdamp = 0.0
            return
        self._kda = ((v1[0] - a0 + _PI) % TWO_PI - _PI) / step
        self._k1_amp = amp1 = self._peak(v1[1])
        self._kdamp = (amp1 - amp0) / step

    def _peak(self, rng):
        """The lobe's peak at a range (counts): the 1/r**2 law, limited near the LED."""
        r = rng if rng > self.min_range else self.min_range
        return self.amplitude / (r * r)

    def _lobe(self, ang, rng):
        d = (self.rotor * self._rad_per_step - ang) % TWO_PI
        if d > _PI:
            d -= TWO_PI
        if d > self._cut or d < -self._cut:
            return 0.0
        return self._peak(rng) * math.exp(-d * d * self._inv2s2)

    def _read_u16(self):
        """read_u16 on MicroPython: one noise draw at a time."""
        self._nread += 1
        x = self._ambient + self._noise * next(self._normals)
        if self._varying:
            x += self._light()
        if self.led.v:
            x += self._signal()
        if self.adc_us:
            self.now_us = (self.now_us + self.adc_us) & TICKS_MASK
        return self._counts(x)

    def _read_np(self):
        """read_u16 on CPython: the next draw of the current noise block (the LED-off reading
        comes precomputed while the ambient light is steady)."""
        i = self._ni
        if i >= self._nblk:
            i = self._next_block()
        self._ni = i + 1
        if self.led.v:
            x = self._onx[i] + self._signal()
        elif self._offq is not None and not self.adc_us:
            return self._offq[i]
        else:
            x = self._onx[i]
        if self._varying:
            x += self._light()
        if self.adc_us:
            self.now_us = (self.now_us + self.adc_us) & TICKS_MASK
        if x > self._sat:  # _counts(x), inlined: this runs on every LED-on reading
            x = self._sat
        c = int(x + 0.5)
        if c < 0:
            c = 0
        elif c > self.full_scale:
            c = self.full_scale
        return self._u16[c]

    def _counts(self, x):
        """The ADC's read_u16 of an analogue level x (counts): clipped, quantised, scaled."""
        if x > self._sat:
            x = self._sat
        c = int(x + 0.5)
        if c < 0:
            c = 0
        elif c > self.full_scale:
            c = self.full_scale
        return (c << self._shift) | (c >> self._low_shift)


class ReplayBoard(_BoardBase):
    """A board for allocation tests: the LED-on excess reading at each rotor position comes
    from ``profile`` (a preallocated array of spt integer counts, precomputed), the ambient
    level is the integer ``ambient``, and ``noise`` (a preallocated array of integer counts)
    is added reading after reading, cycling. ``rx`` is the preloaded receive stream (see
    FixedUart). Pins as SimBoard; nothing allocates after construction."""

    def __init__(self, profile, rx, *, ambient=400, noise=None, full_steps=200, microsteps=8,
                 baud=115200, boot_id=7):
        _BoardBase.__init__(self, full_steps, microsteps, baud, False, 1, None, 0, boot_id)
        self.uart = FixedUart(self, rx, baud=baud)
        self.profile = profile
        self.ambient_counts = ambient
        self.noise_counts = noise
        self._i = 0
        self._n = len(noise) if noise is not None else 0
        self.readings = 0

    def _read_u16(self):
        self.readings += 1
        c = self.ambient_counts
        if self.led.v:
            c += self.profile[self.rotor % self.spt]
        if self._n:
            i = self._i
            c += self.noise_counts[i]
            i += 1
            self._i = 0 if i >= self._n else i
        if c < 0:
            c = 0
        elif c > 4095:
            c = 4095
        return c << 4


class FixedUart:
    """An allocation-free UART for ReplayBoard: a preallocated receive buffer that the test
    releases frame by frame (``rx_end``), and a transmit ring buffer. It does not model the
    rp2 port's read waits (SimUart does): the heap_lock test measures allocation only."""

    def __init__(self, board, rx, tx_size=4096, baud=115200):
        self._b = board
        self.rx = rx              # bytes the node will read, preloaded
        self.rx_pos = 0
        self.rx_end = 0           # bytes up to here are "on the line"
        self.tx = bytearray(tx_size)
        self.tx_n = 0             # bytes written in total
        self.last_n = 0
        # µs per byte as quotient and remainder: n * 10**7 would not be a small int
        self._bq = 10000000 // baud
        self._br = 10000000 % baud
        self.baud = baud
        self.tx_busy_until_us = 0

    def release(self, n):
        """Make n more receive bytes available (the world side)."""
        self.rx_end += n

    def any(self):
        return self.rx_end - self.rx_pos

    def readinto(self, buf, nbytes=-1):
        avail = self.rx_end - self.rx_pos
        if avail <= 0:
            return None
        n = len(buf)
        if 0 <= nbytes < n:
            n = nbytes
        if n > avail:
            n = avail
        rx = self.rx
        p = self.rx_pos
        for i in range(n):
            buf[i] = rx[p + i]
        self.rx_pos = p + n
        return n

    def write(self, buf):
        n = len(buf)
        tx = self.tx
        size = len(tx)
        o = self.tx_n
        for i in range(n):
            tx[(o + i) % size] = buf[i]
        self.tx_n = o + n
        self.last_n = n
        now = self._b.now_us
        start = self.tx_busy_until_us if _ahead(self.tx_busy_until_us, now) else now
        self.tx_busy_until_us = (start + n * self._bq + (n * self._br) // self.baud) & TICKS_MASK
        return n

    def txdone(self):
        return not _ahead(self.tx_busy_until_us, self._b.now_us)

    def tx_pending(self):
        return False

"""Non-blocking step generation with a trapezoidal speed profile for a STEP/DIR/EN driver.

The caller owns time: ``step()`` takes one step (or none) toward the target and returns the
interval in µs until the next step should be taken (0 = at rest). Speeds come from a ramp
table built once per configuration: level L is the speed after L steps of constant
acceleration from the start speed, v_L = sqrt(v0**2 + 2 a L), capped at the maximum speed.
Each step moves one level up (accelerating), keeps it (cruising) or moves one level down
(braking) so that the last step toward the target is taken at level 0. A target behind the
motor (or one closer than the braking distance) is reached by braking through it, stopping
at the start speed and reversing: the profile never jumps by more than one level.

Position is kept in (micro)steps as a plain integer. Integers only in step(); building the
table allocates and uses floats (configuration time, never the hot path). Works on CPython
and MicroPython; the pins are anything with the machine.Pin shape (on/off/value).

With a step generator (``pulse``: firmware/README.md, "Stepping in hardware") step() does
not touch the STEP and DIR pins: it queues the step with its DIR level and the interval
after it, and the board's generator (PIO on the Pico) makes the pulse at its exact time.
``pos`` is then the position the *queued* steps lead to: the rotor follows within the
queue's few steps. Without one (``pulse=None``) step() pulses the pins itself, at once.
"""

try:
    from array import array
except ImportError:  # pragma: no cover
    array = None

from protocol.ticks import const

MAX_LEVELS = 512  # longest ramp kept (a slower acceleration is refused by check_profile)

# Stepper.s, the profile's state: position, target (steps), speed level of the next step,
# motion (+1/-1/0), the DIR pin's direction (+1/-1) and level, the ramp's top level, DIR
# inverted (0/1). firmware.steprun (and its viper twin, firmware.faststep) index it too.
S_POS = const(0)
S_TGT = const(1)
S_LVL = const(2)
S_MOV = const(3)
S_DIR = const(4)
S_DLV = const(5)
S_TOP = const(6)
S_INV = const(7)
S_LEN = const(8)


def check_profile(speed, accel, start_speed):
    """None if the profile is usable, else a short reason (for CONFIG's E_OUT_OF_RANGE)."""
    if not 10 <= start_speed <= speed:
        return "start speed must be 10..speed"
    if accel <= 0:
        return "accel must be > 0"
    levels = (speed * speed - start_speed * start_speed) // (2 * accel) + 1
    if levels > MAX_LEVELS:
        return "ramp too long (accel too low for that speed)"
    return None


def ramp_table(speed, accel, start_speed):
    """Step intervals in µs for each speed level, level 0 at start_speed, last at speed."""
    out = []
    v0sq = start_speed * start_speed
    vmax_sq = speed * speed
    lvl = 0
    while True:
        vsq = v0sq + 2 * accel * lvl
        if vsq >= vmax_sq or lvl >= MAX_LEVELS - 1:
            out.append(int(1000000 / speed + 0.5))
            break
        out.append(int(1000000 / (vsq ** 0.5) + 0.5))
        lvl += 1
    if array is not None:
        return array("i", out)
    return out


class Stepper:
    """One STEP/DIR/EN driver (A4988, DRV8825, TMC2209 in step/dir mode).

    step_pin, dir_pin: outputs; en_pin: output or None (driver always enabled).
    dir_invert: swap the DIR sense so that increasing position turns counter-clockwise.
    en_active_low: the usual /EN input (A4988, DRV8825, TMC2209).
    """

    def __init__(self, step_pin, dir_pin, en_pin=None, speed=2400, accel=400000,
                 start_speed=800, dir_invert=False, en_active_low=True, pulse=None):
        self._step_hi = step_pin.on
        self._step_lo = step_pin.off
        # pulse(dir_level, after_us): the board's step generator, or the pins right now
        self._pulse = pulse if pulse is not None else self._pins_pulse
        self._gen = pulse is not None
        # the profile's state, in one int array (S_POS..S_INV): firmware.steprun's batch of
        # steps reads and writes it from machine code on the Pico (no attribute traffic)
        self.s = array("i", [0] * S_LEN) if array is not None else [0] * S_LEN
        self.s[S_INV] = 1 if dir_invert else 0
        self._dir_pin = dir_pin
        self._en_pin = en_pin
        self._en_active_low = en_active_low
        self.enabled = False
        self.speed = 0
        self.accel = 0
        self.start_speed = 0
        self.table = None  # the ramp: µs per speed level (ramp_table)
        self._set_dir(1)
        self.configure(speed, accel, start_speed)
        self.enable(False)

    # the state's fields by name (the hot paths index self.s)
    @property
    def pos(self):
        """Steps, the position the motor is at (with a generator: the queued steps' end)."""
        return self.s[S_POS]

    @pos.setter
    def pos(self, v):
        self.s[S_POS] = v

    @property
    def target(self):
        """Steps, where it is going."""
        return self.s[S_TGT]

    @target.setter
    def target(self, v):
        self.s[S_TGT] = v

    @property
    def level(self):
        """Speed level of the next step."""
        return self.s[S_LVL]

    @level.setter
    def level(self, v):
        self.s[S_LVL] = v

    @property
    def moving(self):
        """Direction of the current motion: +1, -1 or 0 (at rest)."""
        return self.s[S_MOV]

    @moving.setter
    def moving(self, v):
        self.s[S_MOV] = v

    def configure(self, speed, accel, start_speed):
        """New profile (steps/s, steps/s^2, steps/s). Allocates: call it at rest."""
        why = check_profile(speed, accel, start_speed)
        if why is not None:
            raise ValueError(why)
        self.speed = speed
        self.accel = accel
        self.start_speed = start_speed
        self.table = ramp_table(speed, accel, start_speed)
        top = len(self.table) - 1
        self.s[S_TOP] = top
        if self.s[S_LVL] > top:
            self.s[S_LVL] = top

    def interval_us(self, level=0):
        """Step interval at a speed level (0 = start speed)."""
        t = self.table
        top = self.s[S_TOP]
        return t[level if level <= top else top]

    def match_interval(self, gap_us):
        """The last step came gap_us after the one before (the caller was late): drop to the
        speed level that interval corresponds to, so the profile resumes from there."""
        t = self.table
        s = self.s
        lvl = s[S_LVL]
        while lvl > 0 and t[lvl] < gap_us:
            lvl -= 1
        s[S_LVL] = lvl

    def braking_steps(self):
        """Steps the motor needs to come to rest from its current speed."""
        return self.s[S_LVL]

    def enable(self, on=True):
        self.enabled = bool(on)
        if self._en_pin is not None:
            self._en_pin.value(0 if (on == self._en_active_low) else 1)

    def _set_dir(self, d):
        s = self.s
        s[S_DIR] = d
        lvl = (1 if d > 0 else 0) ^ s[S_INV]
        s[S_DLV] = lvl
        if not self._gen:  # a generator sets DIR with the step it belongs to
            self._dir_pin.value(lvl)

    def _pins_pulse(self, _dir_level, _after_us):
        self._step_hi()
        self._step_lo()

    def move_to(self, target):
        """Go to target (steps). Takes effect at the next step(); never blocks."""
        self.s[S_TGT] = target

    def set_position(self, pos):
        """Declare the current position (homing). Only meaningful at rest."""
        s = self.s
        s[S_TGT] = s[S_TGT] - s[S_POS] + pos
        s[S_POS] = pos

    def stop_here(self):
        """Brake to rest as soon as possible (the motor may run on for braking_steps())."""
        s = self.s
        s[S_TGT] = s[S_POS] + s[S_MOV] * s[S_LVL]

    def at_rest(self):
        s = self.s
        return s[S_MOV] == 0 and s[S_POS] == s[S_TGT]

    def step(self):
        """Take at most one step toward the target; return µs until the next (0: at rest).
        (firmware.steprun.run_steps is the same profile for a batch of queued steps.)"""
        s = self.s
        pos = s[S_POS]
        d = s[S_TGT] - pos
        lvl = s[S_LVL]
        mv = s[S_MOV]
        if mv == 0:
            if d == 0:
                return 0
            mv = 1 if d > 0 else -1
            s[S_MOV] = mv
            if mv != s[S_DIR]:
                self._set_dir(mv)
            lvl = 0
        ahead = d if mv > 0 else -d  # steps to go in the direction of motion
        if ahead <= 0:
            # target reached or behind: brake through it, reverse at the start speed
            if lvl == 0:
                if ahead == 0:
                    s[S_MOV] = 0
                    s[S_LVL] = 0
                    return 0
                mv = -mv
                s[S_MOV] = mv
                self._set_dir(mv)
                ahead = -ahead
            else:
                t = self.table[lvl]
                self._pulse(s[S_DLV], t)
                s[S_POS] = pos + mv
                s[S_LVL] = lvl - 1
                return t
        t = self.table[lvl]
        self._pulse(s[S_DLV], t)
        s[S_POS] = pos + mv
        if ahead == 1 and lvl == 0:
            s[S_MOV] = 0  # arrived, at the start speed: at rest
            s[S_LVL] = 0
            return t
        if ahead - 1 <= lvl:
            lvl = lvl - 1 if lvl > 0 else 0
        elif lvl < s[S_TOP]:
            lvl += 1
        s[S_LVL] = lvl
        return t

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

MAX_LEVELS = 512  # longest ramp kept (a slower acceleration is refused by check_profile)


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
        self._dir_level = 0
        self._dir_pin = dir_pin
        self._en_pin = en_pin
        self._dir_invert = 1 if dir_invert else 0
        self._en_active_low = en_active_low
        self.pos = 0          # steps, the position the motor is at
        self.target = 0       # steps, where it is going
        self.level = 0        # speed level of the next step
        self.moving = 0       # direction of the current motion: +1, -1 or 0 (at rest)
        self.enabled = False
        self.speed = 0
        self.accel = 0
        self.start_speed = 0
        self._table = None
        self._top = 0
        self._set_dir(1)
        self.configure(speed, accel, start_speed)
        self.enable(False)

    def configure(self, speed, accel, start_speed):
        """New profile (steps/s, steps/s^2, steps/s). Allocates: call it at rest."""
        why = check_profile(speed, accel, start_speed)
        if why is not None:
            raise ValueError(why)
        self.speed = speed
        self.accel = accel
        self.start_speed = start_speed
        self._table = ramp_table(speed, accel, start_speed)
        self._top = len(self._table) - 1
        if self.level > self._top:
            self.level = self._top

    def interval_us(self, level=0):
        """Step interval at a speed level (0 = start speed)."""
        t = self._table
        return t[level if level <= self._top else self._top]

    def match_interval(self, gap_us):
        """The last step came gap_us after the one before (the caller was late): drop to the
        speed level that interval corresponds to, so the profile resumes from there."""
        t = self._table
        lvl = self.level
        while lvl > 0 and t[lvl] < gap_us:
            lvl -= 1
        self.level = lvl

    def braking_steps(self):
        """Steps the motor needs to come to rest from its current speed."""
        return self.level

    def enable(self, on=True):
        self.enabled = bool(on)
        if self._en_pin is not None:
            self._en_pin.value(0 if (on == self._en_active_low) else 1)

    def _set_dir(self, d):
        self._dir = d
        lvl = (1 if d > 0 else 0) ^ self._dir_invert
        self._dir_level = lvl
        if not self._gen:  # a generator sets DIR with the step it belongs to
            self._dir_pin.value(lvl)

    def _pins_pulse(self, _dir_level, _after_us):
        self._step_hi()
        self._step_lo()

    def move_to(self, target):
        """Go to target (steps). Takes effect at the next step(); never blocks."""
        self.target = target

    def set_position(self, pos):
        """Declare the current position (homing). Only meaningful at rest."""
        self.target = self.target - self.pos + pos
        self.pos = pos

    def stop_here(self):
        """Brake to rest as soon as possible (the motor may run on for braking_steps())."""
        d = self.moving
        self.target = self.pos + d * self.level

    def at_rest(self):
        return self.moving == 0 and self.pos == self.target

    def step(self):
        """Take at most one step toward the target; return µs until the next (0: at rest)."""
        pos = self.pos
        d = self.target - pos
        lvl = self.level
        mv = self.moving
        if mv == 0:
            if d == 0:
                return 0
            mv = 1 if d > 0 else -1
            self.moving = mv
            if mv != self._dir:
                self._set_dir(mv)
            lvl = 0
        ahead = d if mv > 0 else -d  # steps to go in the direction of motion
        if ahead <= 0:
            # target reached or behind: brake through it, reverse at the start speed
            if lvl == 0:
                if ahead == 0:
                    self.moving = 0
                    self.level = 0
                    return 0
                mv = -mv
                self.moving = mv
                self._set_dir(mv)
                ahead = -ahead
            else:
                t = self._table[lvl]
                self._pulse(self._dir_level, t)
                self.pos = pos + mv
                self.level = lvl - 1
                return t
        t = self._table[lvl]
        self._pulse(self._dir_level, t)
        self.pos = pos + mv
        if ahead == 1 and lvl == 0:
            self.moving = 0  # arrived, at the start speed: at rest
            self.level = 0
            return t
        if ahead - 1 <= lvl:
            lvl = lvl - 1 if lvl > 0 else 0
        elif lvl < self._top:
            lvl += 1
        self.level = lvl
        return t

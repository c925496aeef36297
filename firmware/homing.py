"""Homing for firmware.node.Node: brake, back off a pressed switch, approach the switch's edge
from below at ``home_speed``, then find the edge again slowly, debounced; the edge is position
``home_index``. Without a switch the power-up position is the index. A switch that never opens
(stuck) or never closes (missing) within its travel is a FAULT (E_HOMING_FAILED), left by HOME.

Debouncing: a mechanical switch bounces for a few ms after its contact opens or closes, and a
long cable picks up glitches, so no single reading is believed. Backing off ends after
DEBOUNCE open readings in a row (it steps only while the switch reads pressed). The fast
approach stops at the first pressed reading and reads on, standing, until DEBOUNCE readings
agree (a glitch: it goes on), retreats until the switch reads open DEBOUNCE times in a row,
then steps
towards the edge one step at a time: after each step it waits ``home_settle_ms`` (longer than
the bounce) and reads until DEBOUNCE readings 1 ms apart agree; the first step where they
agree on "pressed" is the edge.

    Homing(node, board)
    begin(now)      HOMING from any state (braking any motion first)
    tick(now)       one homing step; µs to the next, 0 when done
"""

from firmware.sweeps import M_HOME, M_IDLE
from protocol import messages as M
from protocol.ticks import const

_BRAKE = const(0)
_BACKOFF = const(1)
_SEEK = const(2)
_RETREAT = const(3)
_FINE = const(4)
_CONFIRM = const(5)

DEBOUNCE = const(3)       # readings that must agree
_READ_US = const(1000)    # between the readings of one fine step
_FINE_STEPS = const(32)   # a fine approach this long began at a glitch: approach fast again


class Homing:
    def __init__(self, node, board):
        s = node.settings
        self.node = node
        self._stepper = node.stepper
        self._index = s["home_index"]
        self._auto_scan = s["auto_scan"]
        self._switch = getattr(board, "home", None)
        self._active = getattr(board, "home_active", 0)
        self._phase = _BRAKE
        self._count = 0   # steps towards the switch (the travel)
        self._back = 0    # steps away from it
        self._fine = 0    # steps of the fine approach
        self._agree = 0   # readings in a row with the same value
        self._level = 0   # that value (1 = pressed)
        self._interval = 1000000 // s["home_speed"]
        self._settle_us = s["home_settle_ms"] * 1000
        self._backoff = s["home_backoff"] or node.spt // 4
        self._travel = s["home_travel"] or (node.spt * 5) // 4

    def begin(self, now):
        node = self.node
        node.state = M.ST_HOMING
        node.no_bearing()
        node.sweeper.forget()
        stp = self._stepper
        stp.enable(True)
        if self._switch is None and stp.moving == 0:
            # no switch: the configured index is where the motor stands at power-up
            self._at_index(now)
            return
        node.mode = M_HOME
        self._phase = _BRAKE
        self._count = 0
        self._back = 0
        self._agree = 0
        stp.stop_here()
        node.schedule_now(now)

    def _pressed(self):
        return 1 if self._switch.value() == self._active else 0

    def _read(self):
        """Read the switch; returns how many readings in a row gave this value."""
        v = self._pressed()
        if v == self._level and self._agree:
            self._agree += 1
        else:
            self._level = v
            self._agree = 1
        return self._agree

    def _move(self, d):
        stp = self._stepper
        stp.move_to(stp.pos + d)
        stp.step()

    def tick(self, now):
        stp = self._stepper
        ph = self._phase
        if ph == _BRAKE:
            if stp.moving != 0 or stp.pos != stp.target:
                return stp.step() or stp.interval_us(0)
            if self._switch is None:
                self._at_index(now)
                return 0
            self._phase = _BACKOFF
            self._back = 0
            self._agree = 0
            ph = _BACKOFF
        if ph == _BACKOFF or ph == _RETREAT:
            # move away from the switch until it reads open DEBOUNCE times in a row
            if self._read() >= DEBOUNCE and self._level == 0:
                self._agree = 0
                self._back = 0
                if ph == _BACKOFF:
                    self._phase = _SEEK
                    self._count = 0
                    return self._interval
                self._phase = _FINE
                self._fine = 0
                return self._settle_us
            if self._level == 0:
                return _READ_US  # open, not yet DEBOUNCE times: read again, standing
            if self._back >= self._backoff:
                self._failed("home switch stuck")
                return 0
            self._back += 1
            self._move(-1)
            return self._interval
        if ph == _CONFIRM:
            # standing: DEBOUNCE readings in a row say whether that was the switch
            if self._read() < DEBOUNCE:
                return _READ_US
            self._agree = 0
            self._back = 0
            self._phase = _RETREAT if self._level else _SEEK
            return self._interval
        if ph == _SEEK:
            # fast approach from below: stop at the first pressed reading, then confirm it
            self._agree = 0
            if self._read() and self._level:
                self._phase = _CONFIRM
                return _READ_US
            if self._count >= self._travel:
                self._failed("home switch not found")
                return 0
            self._count += 1
            self._move(1)
            return self._interval
        # fine: one step, home_settle_ms, then readings until DEBOUNCE agree
        if self._read() < DEBOUNCE:
            return _READ_US
        if self._level:
            self._at_index(now)
            return 0
        self._agree = 0
        if self._fine >= _FINE_STEPS:
            # that pressed reading was a glitch far from the edge: approach fast again
            self._phase = _SEEK
            return self._interval
        self._fine += 1
        self._count += 1
        self._move(1)
        return self._settle_us

    def _at_index(self, now):
        stp = self._stepper
        stp.set_position(self._index)
        stp.move_to(stp.pos)
        node = self.node
        node.mode = M_IDLE
        if self._auto_scan:
            node.sweeper.start(now, M.ST_SCANNING)
        else:
            node.state = M.ST_IDLE

    def _failed(self, why):
        node = self.node
        node.err["homing"] += 1
        node.last_error = M.E_HOMING_FAILED
        node.fault_reason = why
        node.mode = M_IDLE
        self._stepper.enable(False)
        node.state = M.ST_FAULT

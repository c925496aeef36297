"""Homing for firmware.node.Node: brake, back off a pressed switch, then approach the switch's
edge from below at ``home_speed``; the edge is position ``home_index``. Without a switch the
power-up position is the index. A switch that never opens (stuck) or never closes (missing)
within its travel is a FAULT (E_HOMING_FAILED), left by HOME.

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
        self._count = 0
        self._interval = 1000000 // s["home_speed"]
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
        stp.stop_here()
        node.schedule_now(now)

    def _pressed(self):
        return self._switch.value() == self._active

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
            self._count = 0
            ph = _BACKOFF
        if ph == _BACKOFF:
            if not self._pressed():
                self._phase = _SEEK
                self._count = 0
                return self._interval
            if self._count >= self._backoff:
                self._failed("home switch stuck")
                return 0
            self._count += 1
            stp.move_to(stp.pos - 1)
            stp.step()
            return self._interval
        # seek: approach the switch's edge from below
        if self._pressed():
            self._at_index(now)
            return 0
        if self._count >= self._travel:
            self._failed("home switch not found")
            return 0
        self._count += 1
        stp.move_to(stp.pos + 1)
        stp.step()
        return self._interval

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

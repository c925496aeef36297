"""The status blink code (firmware/README.md "Checking a node"): a 2 s pattern of twenty
100 ms slots per state, shown on the onboard LED always and on the beacon LED while it is
not sweeping.

    StatusLed(board)
    slot(state, sweeping)   advance one 100 ms slot and set the LEDs
"""

from protocol.ticks import const

SLOT_US = const(100000)   # one slot of the pattern
SLOTS = const(20)         # a pattern lasts 2 s

# bit i = LED on in slot i, indexed by state (protocol.messages ST_*)
PATTERNS = (
    0b01010101010101010101,  # BOOT: fast flicker
    0b00110011001100110011,  # HOMING: 2.5 Hz
    0b00000000000000000001,  # IDLE: one blink every 2 s
    0b00000000000000000101,  # SCANNING: two blinks
    0b01111111111111111111,  # TRACKING: on, one short gap
    0b00000000000000010101,  # LOST: three blinks
    0b00000000001111111111,  # FAULT: 1 s on, 1 s off
)


class StatusLed:
    def __init__(self, board):
        self._status = getattr(board, "status_led", None)
        self._led = board.led
        self._slot = 0

    def slot(self, state, sweeping):
        s = self._slot + 1
        if s >= SLOTS:
            s = 0
        self._slot = s
        on = (PATTERNS[state] >> s) & 1
        if self._status is not None:
            self._status.value(on)
        if not sweeping:
            self._led.value(on)

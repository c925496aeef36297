"""firmware.board and firmware.main against a stand-in ``machine`` module (the WebAssembly port
and CPython have none): the pin map, microstep pins, UART settings, and main() building a node
from node_config, answering a PING over the UART and feeding the watchdog.

Runs on MicroPython (tests/firmware/test_board_on_micropython.py) and CPython
(tests/firmware/test_board.py).
"""

import sys

from protocol import messages as M
from protocol.frames import FrameDecoder, encode_frame


class _Stop(Exception):
    pass


class FakePin:
    OUT = 1
    IN = 0
    PULL_UP = 2
    made = {}

    def __init__(self, ident, mode=None, pull=None, value=None):
        if ident == "NOLED":
            raise ValueError("no such pin")
        self.ident = ident
        self.mode = mode
        self.pull = pull
        self.v = 0 if value is None else value
        self.writes = 0
        FakePin.made[ident] = self

    def value(self, v=None):
        if v is None:
            return self.v
        self.v = 1 if v else 0
        self.writes += 1

    def on(self):
        self.value(1)

    def off(self):
        self.value(0)

    def toggle(self):
        self.value(1 - self.v)


class FakeUART:
    last = None

    def __init__(self, ident, baudrate=9600, tx=None, rx=None, txbuf=0, rxbuf=0, timeout=0):
        self.ident = ident
        self.baudrate = baudrate
        self.tx = tx
        self.rx = rx
        self.rxq = bytearray()
        self.out = bytearray()
        FakeUART.last = self

    def any(self):
        return len(self.rxq)

    def readinto(self, buf, nbytes=-1):
        n = len(buf) if nbytes < 0 else min(nbytes, len(buf))
        # rp2: a read of more than has arrived waits timeout_char (>= 1 ms) for the rest
        assert n <= len(self.rxq), "readinto of %d bytes with %d there" % (n, len(self.rxq))
        if n == 0:
            return None
        for i in range(n):
            buf[i] = self.rxq[i]
        self.rxq = self.rxq[n:]
        return n

    def write(self, b):
        self.out.extend(b)
        return len(b)

    def txdone(self):
        return True


class FakeADC:
    def __init__(self, ident):
        self.ident = ident

    def read_u16(self):
        return 400 << 4


class FakeWDT:
    feeds = 0
    limit = 1 << 30

    def __init__(self, timeout=0):
        self.timeout = timeout

    def feed(self):
        FakeWDT.feeds += 1
        if FakeWDT.feeds >= FakeWDT.limit:
            raise _Stop()


class FakeTimer:
    """machine.Timer: init() arms it (recorded), fire() runs the callback as its
    interrupt would."""

    ONE_SHOT = 0
    PERIODIC = 1
    last = None

    def __init__(self, ident=-1):
        self.ident = ident
        self.armed = None
        self.inits = 0
        FakeTimer.last = self

    def init(self, mode=1, period=-1, tick_hz=1000, callback=None, hard=False):
        self.armed = (mode, period, tick_hz, callback, hard)
        self.inits += 1

    def deinit(self):
        self.armed = None

    def fire(self):
        cb = self.armed[3]
        self.armed = None
        cb(self)


class FakeMem32:
    def __init__(self):
        self.writes = []

    def __setitem__(self, addr, v):
        self.writes.append((addr, v))


class FakeMachine:
    Pin = FakePin
    UART = FakeUART
    ADC = FakeADC
    WDT = FakeWDT
    Timer = FakeTimer
    mem32 = FakeMem32()


def _install():
    sys.modules["machine"] = FakeMachine
    FakePin.made = {}


def test_board_uses_the_reference_pin_map():
    _install()
    from firmware.board import PINS, Board

    b = Board()
    made = FakePin.made
    assert b.uart.ident == 0 and b.uart.baudrate == 115200
    assert b.uart.tx.ident == PINS["tx"] == 0 and b.uart.rx.ident == PINS["rx"] == 1
    assert b.de.ident == 2 and b.de.v == 0 and b.de.mode == FakePin.OUT
    assert b.step.ident == 10 and b.dir.ident == 11 and b.en.ident == 12 and b.en.v == 1
    assert (made[13].v, made[14].v, made[15].v) == (1, 1, 0)  # A4988 at 1/8 step
    assert b.led.ident == 16 and b.home.ident == 17 and b.home.pull == FakePin.PULL_UP
    assert b.adc.ident == 26 and b.status_led.ident == "LED"
    # 86.8 µs a byte at 115200, rounded up; txdone() waits for the stop bit (v1.24+)
    assert b.spt == 1600 and b.byte_us == 87 and b.de_tail_us == 0
    assert 0 <= b.boot_id() <= 0xFFFF


def test_board_options():
    _install()
    from firmware.board import Board, microstep_levels

    b = Board(pins={"home": None, "status_led": "NOLED", "en": None}, microsteps=16,
              driver="drv8825", baud=57600)
    assert b.home is None and b.status_led is None and b.en is None and b.spt == 3200
    assert (FakePin.made[13].v, FakePin.made[14].v, FakePin.made[15].v) == (0, 0, 1)
    assert microstep_levels("tmc2209", 16) == (1, 1, 0)
    for bad in (("a4988", 32), ("l298", 8)):
        try:
            microstep_levels(*bad)
            raise AssertionError("accepted %r" % (bad,))
        except ValueError:
            pass
    try:
        Board(pins={"stepp": 3})
        raise AssertionError("accepted a misspelt pin name")
    except ValueError:
        pass


def test_main_builds_the_node_answers_and_feeds_the_watchdog():
    _install()

    class Cfg:
        ADDRESS = 9
        SETTINGS = {"lostk": 6}
        BOARD = {"pins": {"home": None}}
        WDT_MS = 1500

    sys.modules["node_config"] = Cfg
    import firmware.main as fm

    fm.GRACE_MS = 0
    FakeWDT.feeds = 0
    FakeWDT.limit = 40  # 40 feeds = 2560 polls, then the stand-in WDT stops the loop
    stale = encode_frame(9, M.ADDR_HOST, 32, M.PING, {})  # came before the loop: not answered
    ping = encode_frame(9, M.ADDR_HOST, 33, M.PING, {})
    status = encode_frame(9, M.ADDR_HOST, 34, M.CONFIG, {})
    try:
        orig = FakeUART.__init__
        orig_feed = FakeWDT.feed

        def init(self, *a, **kw):
            orig(self, *a, **kw)
            self.rxq.extend(stale)

        def feed(self):
            if FakeWDT.feeds == 0:  # the loop runs: the requests arrive
                FakeUART.last.rxq.extend(ping)
                FakeUART.last.rxq.extend(status)
            orig_feed(self)

        FakeUART.__init__ = init
        FakeWDT.feed = feed
        try:
            fm.main()
            raise AssertionError("main() returned")
        except _Stop:
            pass
    finally:
        FakeUART.__init__ = orig
        FakeWDT.feed = orig_feed
        del sys.modules["node_config"]
    frames = FrameDecoder().feed(bytes(FakeUART.last.out))
    assert len(frames) == 2, frames
    assert frames[0].kind == M.PONG and frames[0].payload[M.F_ADDR] == 9 and frames[0].seq == 33
    assert frames[1].kind == M.CONFIG_ACK and frames[1].payload[M.F_LOST_K] == 6
    assert FakeWDT.feeds == 40


def test_board_send_drops_de_from_the_timer_once_the_frame_is_out():
    _install()
    from firmware.board import Board

    b = Board(baud=230400)
    clock = [5000]
    b.ticks_us = lambda: clock[0]  # the board's clock, held still
    de = FakePin.made[2]
    frame = bytes(57)
    b.send(frame)
    assert de.v == 1 and bytes(b.uart.out) == frame
    mode, period, tick_hz, cb, hard = FakeTimer.last.armed
    # 57 bytes of 10 bits at 230400 baud: 2473.96 µs, armed 160 µs early (the handler then
    # waits for txdone())
    assert mode == FakeTimer.ONE_SHOT and tick_hz == 1000000 and hard
    assert 2314 <= period <= 2316, period
    clock[0] += 1000
    b.send(frame)  # a second reply while the first is sending: the timer moves on
    assert FakeTimer.last.inits == 2 and 3788 <= FakeTimer.last.armed[1] <= 3791
    clock[0] += 3960
    FakeTimer.last.fire()
    assert de.v == 0
    b.send(frame)
    b.bus_release()
    assert de.v == 0 and FakeTimer.last.armed is None


def test_main_forces_de_low_when_the_loop_dies():
    _install()

    class Cfg:
        ADDRESS = 9
        BOARD = {"pins": {"home": None}}
        WDT_MS = 1500

    sys.modules["node_config"] = Cfg
    import firmware.main as fm

    fm.GRACE_MS = 0
    FakeWDT.feeds = 0
    FakeWDT.limit = 2  # the loop dies (here: an exception from the stand-in) after a reply
    ping = encode_frame(9, M.ADDR_HOST, 35, M.PING, {})
    orig_feed = FakeWDT.feed
    try:

        def feed(self):
            if FakeWDT.feeds == 0:  # the loop runs: the request arrives (one from before
                FakeUART.last.rxq.extend(ping)  # the loop would not be answered)
            orig_feed(self)

        FakeWDT.feed = feed
        try:
            fm.main()
            raise AssertionError("main() returned")
        except _Stop:
            pass
    finally:
        FakeWDT.feed = orig_feed
        del sys.modules["node_config"]
    assert len(FrameDecoder().feed(bytes(FakeUART.last.out))) == 1
    assert FakePin.made[2].v == 0  # the reply's DE timer never fired: DE dropped on exit
    assert FakeTimer.last.armed is None


def test_ctrl_c_stops_the_watchdog_and_the_marker_keeps_the_node_off():
    _install()

    class Cfg:
        ADDRESS = 9
        BOARD = {"pins": {"home": None}}
        WDT_MS = 1500

    sys.modules["node_config"] = Cfg
    import firmware.main as fm

    fm.GRACE_MS = 0
    FakeMachine.mem32.writes = []
    chip = fm._chip
    fm._chip = lambda: "Raspberry Pi Pico with RP2040"

    class CtrlC(FakeWDT):
        def feed(self):
            raise KeyboardInterrupt

    FakeMachine.WDT = CtrlC
    try:
        fm.main()  # returns to the REPL
        # the RP2040's watchdog CTRL register, atomic clear alias: ENABLE (bit 30) cleared
        assert FakeMachine.mem32.writes == [(0x4005B000, 1 << 30)]
        assert FakePin.made[2].v == 0
        # maintenance: with the marker, main() starts no node and no watchdog
        fm.MAINTENANCE = "optiloc_test_maintenance"
        with open(fm.MAINTENANCE, "w"):
            pass
        FakeMachine.WDT = None  # a WDT() would fail the test
        made = FakeUART.last
        try:
            fm.main()
        finally:
            import os

            os.remove(fm.MAINTENANCE)
        assert FakeUART.last is not made and FakeUART.last.out == bytearray()
    finally:
        FakeMachine.WDT = FakeWDT
        fm._chip = chip
        fm.MAINTENANCE = "MAINTENANCE"
        del sys.modules["node_config"]

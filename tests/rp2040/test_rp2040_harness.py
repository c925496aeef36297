"""The emulated Pico harness itself (no firmware): boot and REPL, the paced UART both ways, DE
and the half-duplex bus (deaf while driving, collisions), flash that persists across a reset,
the rotor following STEP/DIR/EN with the home switch, and the photodiode ADC (its lobe checked
against SimBoard's)."""

from __future__ import annotations

import math

import pytest

from host.loopback.config import LoopbackConfig
from host.loopback.rp2040.engine import GRID_US, Rp2040Engine

_UART = (
    "from machine import UART, Pin, ADC\n"
    "import time\n"
    "u = UART(0, 115200, tx=Pin(0), rx=Pin(1), txbuf=512, rxbuf=512, timeout=0)\n"
    "de = Pin(2, Pin.OUT, value=0)\n"
)


@pytest.fixture(scope="module")
def eng():
    cfg = LoopbackConfig(nodes=2, virtual_time=True, noise=0.0, speed=0.0)
    e = Rp2040Engine(cfg, images={1: None, 2: None}, record=True, rotor0=[100, 900])
    try:
        e.advance_to(300_000)
        for a in (1, 2):
            e.exec(a, _UART)
        yield e
    finally:
        e.close()


def _since(e, n0, kind, board=None):
    return [x for x in e.events[n0:] if x[2] == kind and (board is None or x[1] == board)]


def test_boots_to_the_real_micropython_rp2_port(eng):
    out = eng.exec(1, "import sys\nprint(sys.implementation._machine, sys.version_info[:3])")
    assert "Raspberry Pi Pico with RP2040" in out
    assert "(3, 4, 0)" in out or "1, 27" in eng.exec(1, "print(sys.implementation.version)")


def test_uart_bytes_take_their_frame_time_both_ways(eng):
    st = eng.state(1)
    # the rate the SDK's divisor gives from clk_peri (within 0.1% of 115200), 10 bits a byte
    assert st["baud"] == pytest.approx(115200, rel=1e-3)
    byte_us = st["byte_us"]
    assert byte_us == pytest.approx(1e7 / st["baud"], rel=1e-4)
    n0 = len(eng.events)
    eng.take_host_bytes()
    eng.exec(1, "de.value(1)\nu.write(b'0123456789abcdefghij')\nwhile not u.txdone():\n"
                "    pass\nde.value(0)\n")
    starts = [x[0] for x in _since(eng, n0, "T", 0)]
    ends = [x[0] for x in _since(eng, n0, "E", 0)]
    assert len(starts) == 20 and len(ends) == 20
    gaps = [b - a for a, b in zip(starts, starts[1:], strict=False)]
    assert max(abs(g - byte_us) for g in gaps) < 0.01  # back to back, one frame each
    assert all(abs(e - s - byte_us) < 0.01 for s, e in zip(starts, ends, strict=True))
    de = _since(eng, n0, "D", 0)
    assert de[0][3] == 1 and de[-1][3] == 0 and de[-1][0] >= ends[-1]  # txdone waited
    assert eng.take_host_bytes() == b"0123456789abcdefghij"
    # host -> node: each byte reaches the board's RX at its stop bit's end
    n0 = len(eng.events)
    eng.host_write(b"ABCDEFGH")
    eng.advance_to(eng.t + 2000)
    rx = [x[0] for x in _since(eng, n0, "R", 0)]
    assert len(rx) == 8
    assert max(abs(b - a - eng.byte_us) for a, b in zip(rx, rx[1:], strict=False)) < 0.01
    assert rx[0] - _since(eng, n0, "H")[0][0] == pytest.approx(eng.byte_us, abs=0.01)
    assert eng.exec(1, "print(u.read())").strip() == "b'ABCDEFGH'"


def test_a_driving_node_is_deaf_and_two_drivers_collide(eng):
    eng.exec(2, "u.read()")
    c0 = dict(eng.counters)
    eng.exec(1, "u.read()\nde.value(1)")  # board 1 drives the (idle) line
    eng.host_write(b"xyz")
    eng.advance_to(eng.t + 1000)
    assert eng.counters["deaf_bytes"] - c0.get("deaf_bytes", 0) == 3  # board 1 heard nothing
    assert eng.exec(1, "print(u.read())").strip() == "None"
    # the host's driver fought board 1's: board 2 got three garbled bytes
    assert eng.counters["host_collisions"] - c0.get("host_collisions", 0) == 1
    got = eng.exec(2, "print(u.read())").strip()
    assert got.startswith("b'") and got != "b'xyz'"
    eng.take_host_bytes()
    eng.exec(2, "de.value(1)\nu.write(b'hello')\nwhile not u.txdone():\n    pass\n"
                "de.value(0)")
    eng.exec(1, "de.value(0)")
    assert eng.counters["collisions"] - c0.get("collisions", 0) == 1
    assert eng.counters["collided_bytes"] - c0.get("collided_bytes", 0) == 3 + 5
    assert eng.take_host_bytes() != b"hello"  # garbled
    # without DE the transceiver puts nothing on the line
    eng.exec(2, "u.write(b'q')\nwhile not u.txdone():\n    pass")
    assert eng.counters["tx_without_de"] - c0.get("tx_without_de", 0) == 1
    assert eng.take_host_bytes() == b""


def test_files_persist_in_flash_across_machine_reset(eng):
    eng.exec(2, "f = open('keep.txt', 'w')\nf.write('kept %d' % 42)\nf.close()")
    boots = eng.state(2)["boots"]
    eng.cdc_write(2, b"import machine; machine.reset()\r\n")
    eng.advance_to(eng.t + 400_000)
    assert eng.state(2)["boots"] == boots + 1
    assert eng.exec(2, "print(open('keep.txt').read())").strip() == "kept 42"
    eng.exec(2, "import os\nos.remove('keep.txt')\n" + _UART)


def test_rotor_follows_step_and_dir_while_enabled(eng):
    r0 = eng.state(1)["rotor"]
    pulse = ("st = Pin(10, Pin.OUT, value=0)\nd = Pin(11, Pin.OUT)\nen = Pin(12, Pin.OUT)\n"
             "def pulses(n):\n    for _ in range(n):\n        st.value(1)\n"
             "        time.sleep_us(5)\n        st.value(0)\n        time.sleep_us(5)\n")
    eng.exec(1, pulse + "en.value(0)\nd.value(1)\npulses(10)\nd.value(0)\npulses(3)\n")
    assert eng.state(1)["rotor"] == r0 + 7
    eng.exec(1, "en.value(1)\npulses(5)")  # disabled driver: no motion
    assert eng.state(1)["rotor"] == r0 + 7
    # the home switch (to GND, pull-up) is pressed while the rotor is within its cam
    eng.exec(1, "en.value(0)\nd.value(0)\nh = Pin(17, Pin.IN, Pin.PULL_UP)\n"
                f"pulses({(r0 + 7) % 1600 - 5})\nprint(h.value())")
    assert eng.exec(1, "print(h.value())").strip() == "0"
    eng.exec(1, "d.value(1)\npulses(30)")
    assert eng.exec(1, "print(h.value())").strip() == "1"


def test_lobe_is_simboards_at_every_rotor_angle_and_time(eng):
    from firmware.simboard import SimBoard

    world = eng.world
    board = SimBoard(seed=0, noise=0.0, target_lerp=True, target_dt_us=GRID_US,
                     target=lambda t_us: world.stepper_view(0, t_us / 1e6))
    eng.advance_to(eng.t + 1000)
    checked = 0
    base = eng.t - 900  # points the engine has sent
    ang0 = world.stepper_view(0, base / 1e6)[0]
    r_center = round(ang0 / (2 * math.pi) * 1600)
    for dt in (0, 137, 480, 777):
        for r in range(r_center - 8, r_center + 9):
            board.rotor = r
            board.now_us = int(base + dt)
            want = board.signal()
            got = eng.pico.call("signal", board=0, t=int(base + dt), rotor=r)["v"]
            assert got == pytest.approx(want, rel=1e-9, abs=1e-9)
            checked += want > 1.0
    assert checked > 20  # the lobe itself was compared, not only its zero tails


def test_adc_reads_the_lobe_with_the_led_on(eng):
    # noise 0: a reading is ambient (+ the lobe at the rotor, LED on), 12 bits scaled to 16
    off = int(eng.exec(1, "a = ADC(26)\nled = Pin(16, Pin.OUT, value=0)\nprint(a.read_u16())"))
    assert off >> 4 == 400
    world = eng.world
    ang = world.stepper_view(0, eng.t / 1e6)[0]
    want_rotor = round(ang / (2 * math.pi) * 1600) % 1600
    cur = eng.state(1)["rotor"] % 1600
    n = (want_rotor - cur) % 1600
    eng.exec(1, f"d.value(1)\npulses({n})")
    assert eng.state(1)["rotor"] % 1600 == want_rotor
    on = int(eng.exec(1, "led.value(1)\nprint(a.read_u16())\nled.value(0)"))
    expect = 400 + eng.pico.call("signal", board=0, t=eng.t, rotor=want_rotor)["v"]
    assert abs((on >> 4) - expect) <= 2
    assert (on >> 4) - 400 > 0.5 * 3000 / world.stepper_view(0, eng.t / 1e6)[1] ** 2


def test_ambient_light_is_simboards_flicker_and_pwm(eng):
    # the emulated Pico's photodiode sees the same room light as SimBoard's (one model)
    from firmware.simboard import SimBoard

    light = {"flicker": 700.0, "flicker_hz": 120.0, "pwm": 250.0, "pwm_duty": 0.3,
             "pwm_hz": 1000.0}
    board = SimBoard(seed=0, noise=0.0, ambient=400.0, **light)
    eng.pico.call("light", optics=light)
    try:
        on = 0
        for t in range(0, 20000, 37):
            board.now_us = t
            want = 400.0 + board._light()
            got = eng.pico.call("ambient", t=t)["v"]
            assert got == pytest.approx(want, abs=1e-6), t
            on += (t * 1e-3) % 1.0 < 0.3
        assert on > 100  # the PWM's on phases were among the times compared
    finally:
        eng.pico.call("light", optics={"flicker": 0.0, "pwm": 0.0})
    assert eng.pico.call("ambient", t=12345)["v"] == 400.0

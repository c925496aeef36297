"""SimBoard's fast paths give what its plain model says: precomputed LED-off readings, the
noise block, readings across blocks, the interpolated target grid, and the UART on both of
its buffer strategies (CPython trims in place; MicroPython's path keeps a read index)."""

from __future__ import annotations

import math
import statistics

import pytest

from firmware import simboard
from firmware.simboard import SimBoard


def _exact_lobe(b: SimBoard, ang: float, rng: float) -> float:
    d = math.remainder(b.rotor * 2 * math.pi / b.spt - ang, 2 * math.pi)
    if abs(d) > 7.0 * b.beam_rad:
        return 0.0
    r = max(rng, b.min_range)
    return b.amplitude / (r * r) * math.exp(-d * d / (2 * b.beam_rad ** 2))


def test_led_off_readings_are_the_quantised_model_of_the_same_draw() -> None:
    # noise large enough to hit both clamps and the saturation level
    b = SimBoard(seed=3, ambient=2000.0, noise=900.0, saturation=3500.0, home=False)
    b.led.v = 0
    got = [b.adc.read_u16() for _ in range(4000)]  # within the first noise block
    onx = b._onx  # ambient + noise * draw, the block the readings came from
    want = [b._counts(onx[i]) for i in range(4000)]
    assert got == want
    assert max(got) == (3500 << 4) | (3500 >> 8) and min(got) == 0  # clipped both ways


def test_led_on_reading_adds_the_lobe_to_the_same_draw() -> None:
    b = SimBoard(seed=4, target=lambda t: (0.0, 2.0), home=False)  # rotor 0: on the lobe
    b.led.v = 1
    got = [b.adc.read_u16() for _ in range(100)]
    want = [b._counts(b._onx[i] + _exact_lobe(b, 0.0, 2.0)) for i in range(100)]
    assert got == want and min(got) > (400 + 600) << 4


def test_settings_changed_at_run_time_apply_to_the_next_reading() -> None:
    b = SimBoard(seed=5, noise=0.0, home=False)
    assert b.adc.read_u16() >> 4 == 400
    b.ambient = 5000.0  # sunlight: beyond the ADC's top
    assert b.adc.read_u16() >> 4 == 4095
    b.saturation = 1000.0
    assert b.adc.read_u16() >> 4 == 1000
    b.ambient, b.saturation, b.noise = 400.0, 4095.0, 3.0
    z = [(b.adc.read_u16() >> 4) - 400 for _ in range(4000)]
    assert abs(statistics.fmean(z)) < 0.3 and 2.8 < statistics.pstdev(z) < 3.2


def test_ambient_drift_is_followed_without_precomputed_readings() -> None:
    b = SimBoard(seed=6, noise=0.0, ambient_drift=100.0, ambient_period_s=0.004, home=False)
    b.now_us = 1000  # a quarter period: the drift's top
    assert b.adc.read_u16() >> 4 == 500
    b.now_us = 3000
    assert b.adc.read_u16() >> 4 == 300


def test_readings_are_counted_across_noise_blocks() -> None:
    b = SimBoard(seed=7, home=False)
    n = simboard._NoiseSource.BLOCK * 2 + 17
    for _ in range(n):
        b.adc.read_u16()
    assert b.readings == n


def test_micropython_reading_path_has_the_same_statistics() -> None:
    """The one-draw-at-a-time path (Box-Muller, what MicroPython runs) against the block
    path: both are ambient + N(0, noise), quantised."""
    fast = SimBoard(seed=8, noise=4.0, home=False)
    slow = SimBoard(seed=8, noise=4.0, home=False)
    slow._normals = slow._rng._box_muller()
    a = [(fast.adc.read_u16() >> 4) - 400 for _ in range(20000)]
    c = [(slow._read_u16() >> 4) - 400 for _ in range(20000)]
    assert slow.readings == 20000
    for z in (a, c):
        assert abs(statistics.fmean(z)) < 0.1
        assert abs(statistics.pstdev(z) - math.sqrt(16 + 1 / 12)) < 0.1


def test_interpolated_target_follows_a_target_moving_at_constant_rate() -> None:
    w = 2e-5  # rad per µs
    b = SimBoard(seed=9, home=False, target=lambda t: (0.3 + w * t, 2.0 + 1e-6 * t),
                 target_lerp=True, target_dt_us=2000)
    for k in range(400):
        b.now_us = 37 * k
        b.rotor = int((0.3 + w * b.now_us) / (2 * math.pi) * b.spt) + (k % 5) - 2
        want = _exact_lobe(b, 0.3 + w * b.now_us, 2.0 + 1e-6 * b.now_us)
        # the angle is linear, exact; the peak 1/r**2 is interpolated: ~(dr/r)**2 off
        assert b.signal() == pytest.approx(want, rel=1e-6, abs=1e-9)
    assert b.signal() > 0


def test_interpolated_target_stays_on_a_curved_path() -> None:
    acc = 1e-10  # rad per µs^2 (100 rad/s^2): the chord error is acc * dt**2 / 8
    calls = []

    def target(t):
        calls.append(t)
        return 1.0 + 0.5 * acc * t * t, 3.0

    b = SimBoard(seed=10, home=False, target=target, target_lerp=True, target_dt_us=2000)
    worst = 0.0
    for k in range(2000):
        b.now_us = 50 * k
        b.signal()
        a = b._ka + b._kda * (b.now_us - b._k0)
        worst = max(worst, abs(a - (1.0 + 0.5 * acc * b.now_us ** 2)))
    assert worst <= acc * 2000 ** 2 / 8 * 1.01
    assert len(calls) <= 100_000 // 2000 + 2  # one evaluation per 2 ms cell, not per reading


def test_interpolated_target_hides_within_two_cells_and_holds_lists() -> None:
    state = {"view": (0.0, 2.0)}
    b = SimBoard(seed=11, home=False, target=lambda t: state["view"], target_lerp=True,
                 target_dt_us=1000)
    b.now_us = 0
    assert b.signal() > 0
    state["view"] = None  # occluded
    b.now_us = 1500
    b.signal()
    b.now_us = 2100  # two cells on: hidden
    assert b.signal() == 0.0
    state["view"] = [(0.0, 2.0), (0.0, 2.0)]  # two reflectors at the same spot
    b.now_us = 9000  # a jump: the grid restarts
    assert b.signal() == pytest.approx(2 * _exact_lobe(b, 0.0, 2.0))


def test_uart_reads_what_was_fed_in_order() -> None:
    b = SimBoard(seed=12, home=False)
    u = b.uart
    assert not u.any() and u.readinto(bytearray(4), 0) == 0
    u.feed(b"abcdef")
    u.feed(b"gh")
    buf = bytearray(3)
    assert u.readinto(buf) == 3 and buf == b"abc" and u.any() == 5
    assert u.read(2) == b"de" and u.any() == 3
    assert u.readinto(buf, 1) == 1 and buf[:1] == b"f"
    assert u.read(2) == b"gh" and not u.any()
    assert u.blocked_us == 0  # never more than had arrived: no wait
    u.feed(b"x")
    assert u.read(1) == b"x"
    assert not u.tx_pending()
    u.write(b"12")
    u.write(memoryview(b"345"))
    assert u.tx_pending() and u.drain() == b"12345" and not u.tx_pending()
    assert u.drain() == b"" and u.tx_bytes == 5 and u.writes == 2


def test_uart_reads_of_more_than_has_arrived_wait_like_the_rp2_port() -> None:
    """ports/rp2/machine_uart.c: timeout=0 bounds only the first character's wait (until
    the ms tick moves); then timeout_char (>= 1 ms at 115200) of silence ends the read."""
    b = SimBoard(seed=13, home=False)
    u = b.uart
    assert u.timeout_char == 1 and not hasattr(u, "byte_us")
    b.now_us = 10_250
    assert u.readinto(bytearray(4)) is None  # nothing there: waits for the next ms tick
    assert b.now_us == 11_000 and u.blocks == 1
    u.feed(bytes(57))
    assert u.readinto(bytearray(64)) == 57  # 57 of 64: waits out timeout_char
    assert b.now_us == 13_000 and u.blocked_us == 2750 and u.blocks == 2
    u.feed(b"abc")
    assert u.read() == b"abc" and u.blocks == 3  # read() reads until the silence
    assert SimBoard(seed=1, baud=9600).uart.timeout_char == 2  # 13 bits: 1.35 ms -> 2


def test_de_release_at_is_applied_with_its_own_time() -> None:
    b = SimBoard(seed=14, home=False)
    b.now_us = 1000
    b.send(bytes(10))  # 10 bytes at 115200: 868 µs
    de = b.de
    assert de.fall_at == 1868
    b.now_us = 50_000  # the main loop looks again much later
    assert de.value() == 0 and de.last_high_us == 868 and de.high_us == 868

"""Issue 10's firmware defects, each shown on the emulated Pico (the real MicroPython rp2 port):
the unmodified firmware from build/firmware, flashed by firmware.flash, answering requests on
the emulated RS-485 bus. Each test failed on the firmware before issue 10's fixes (figures in
the docstrings); a test still marked xfail(strict) fails on the fixed firmware too, with its
figure in the reason (strict: a pass is noticed)."""

from __future__ import annotations

import pytest

from host.loopback.config import LoopbackConfig
from host.loopback.probe import BusProbe
from host.loopback.rp2040 import measure as M
from host.loopback.rp2040.engine import Rp2040Engine
from host.loopback.rp2040.flashing import flash_image
from host.loopback.rp2040.link import EmuLink, boot_nodes, bring_up
from protocol import messages as m
from protocol.frames import encode_frame

NOMINAL_US = 1e6 / 2400  # settings.DEFAULTS["speed"]: a full sweep cruises at 2400 steps/s


@pytest.fixture(scope="module")
def node():
    """One node (address 1) at 115200, booted from its flashed image, homed and SCANNING."""
    img = flash_image(1)
    cfg = LoopbackConfig(nodes=1, virtual_time=True, path="circle:0,-2,1.5", speed=0.5)
    eng = Rp2040Engine(cfg, images={1: str(img)}, record=True, rotor0=[1560])
    try:
        link = EmuLink(eng)
        probe = BusProbe(link.transact)
        boot_nodes(eng)
        bring_up(eng, probe, link)
        link.wait(0.05)  # past the sweep's start ramp
        yield eng, link, probe
    finally:
        eng.close()


def _foreign_reply() -> bytes:
    """A 57-byte BEARING from another node (address 9) to the host, as on a shared bus."""
    return encode_frame(0, 9, 0x16, m.BEARING, {
        "a": 4200000, "t": 1041234567, "now": 1041236890, "amp": 812, "w": 93206, "q": 0,
        "n": 517, "st": 4})


# (A strict xfail until issue 13: on 97e19f1 a foreign 57-byte frame stretched a step period
# to 1652 us. Now the PIO generator keeps the step times and the native command path reads
# the frame between them: longest period 417 us with three foreign frames, 2026-12-16.)
def test_uart_traffic_never_delays_a_step(node):
    eng, link, _ = node
    n0 = len(eng.events)
    t_quiet = eng.t
    link.wait(0.03)
    quiet = M.cruise_period_errors(eng.events[n0:], 0, NOMINAL_US, t0=t_quiet)
    t_busy = eng.t
    frame = _foreign_reply()
    assert len(frame) >= 55
    for _ in range(3):
        eng.host_write(frame)
        link.wait(0.012)
    st = [t for t, _ in M.step_times(eng.events[n0:], 0) if t >= t_busy]
    gaps = [b - a for a, b in zip(st, st[1:], strict=False)]
    busy = M.cruise_period_errors(eng.events[n0:], 0, NOMINAL_US, t0=t_busy)
    assert len(quiet) > 30, "the node was not sweeping at cruise speed"
    slowest = 1e6 / 1000 + 50  # settings.DEFAULTS["start_speed"]: the profile's longest period
    print(f"step periods: quiet cruise error max {max(quiet):.1f} us; with foreign frames "
          f"longest period {max(gaps):.0f} us, {len(st)} steps in "
          f"{(eng.t - t_busy) / 1000:.0f} ms")
    assert max(gaps) <= slowest, f"a step was delayed {max(gaps) - NOMINAL_US:.0f} us"
    assert len(st) >= 0.9 * (eng.t - t_busy) / NOMINAL_US, "steps were missed"
    if busy:
        assert max(busy) <= max(quiet) + 50.0


def _requests(node, n: int = 8) -> list[list]:
    eng, link, probe = node
    n0 = len(eng.events)
    for _ in range(n):
        probe.get_bearing(1)
        link.wait(0.005)
    return eng.events[n0:]


def test_de_released_within_a_byte_time_of_the_last_stop_bit(node):
    """Defect 3 (before the fixes: DE fell 175-820 us after the last stop bit at 115200)."""
    eng = node[0]
    ev = _requests(node)
    rel = M.de_release(ev, 0)
    assert len(rel) >= 6
    print(f"DE release after the last stop bit: max {max(rel):.1f} us (byte {eng.byte_us:.1f})")
    assert max(rel) <= eng.byte_us, f"DE released {max(rel):.0f} us after the last stop bit"


def test_every_reply_starts_within_the_t_reply_bound(node):
    """SPEC 1.1's T_reply bound (never more than 10 ms from the request's last stop bit to
    the reply's first start bit) for every kind a host sends back to back while the node
    sweeps: GET_BEARING, HINT, STATUS, PING, and requests answered with ERROR (an unknown
    kind, a CONFIG out of range). It failed on the firmware before session 14 (3d10758: p50
    1745 µs, max 11 096 µs, an ERROR: its text alone took 9.4 ms to pack on the Pico); after,
    p50 1328, max 2547 µs. The p99 aim (2 ms) is a benchmark figure (rp2040_bench), not
    asserted."""
    eng, link, probe = node
    n0 = len(eng.events)
    kinds = []
    for k in range(40):
        j = k % 8
        if j == 0:
            f = probe.hint(1, 0.3, 0.05)
        elif j == 1:
            f = probe.status(1)
        elif j == 2:
            f = probe.ping(1)
        elif j == 3:
            f = probe.request(1, 0x3E)  # no such kind: ERROR E_UNKNOWN_KIND
        elif j == 4:
            f = probe.request(1, m.CONFIG, {m.F_SPEED: 10 ** 6})  # ERROR E_OUT_OF_RANGE
        else:
            f = probe.get_bearing(1)
        assert f is not None, f"request {k} unanswered"
        kinds.append(f.kind)
        link.wait(0.0005)
    assert kinds.count(m.ERROR) == 10 and kinds.count(m.BEARING) == 15
    gaps = M.request_reply_gaps(eng.events[n0:])
    assert len(gaps) == 40
    gaps.sort()
    print(f"T_reply over 40 requests: p50 {gaps[20]:.0f} us, max {gaps[-1]:.0f} us")
    assert gaps[-1] <= 10_000, f"a reply started {gaps[-1]:.0f} us after its request"


def test_reply_timestamp_is_not_before_the_request(node):
    """Defect 4 (before the fixes: `now` up to 781 us before the request's last stop bit)."""
    eng, link, probe = node
    boot_t = eng.state(1)["t0"]
    worst = None
    for _ in range(8):
        n0 = len(eng.events)
        f = probe.get_bearing(1)
        link.wait(0.004)
        assert f is not None and f.kind == m.BEARING
        req_end = max(e[0] for e in eng.events[n0:] if e[2] == "h")
        now_world = boot_t + f.payload[m.F_NOW]  # ticks_us counts from the board's boot
        d = now_world - req_end
        worst = d if worst is None else min(worst, d)
    print(f"reply `now` minus the request's last stop bit: min {worst:.0f} us")
    assert worst >= 0, f"`now` was {-worst:.0f} us before the request's last stop bit"


def test_de_forced_low_when_the_firmware_exits(node):
    """Defect 6 (before the fixes: DE stayed high after a KeyboardInterrupt mid-reply)."""
    eng, link, probe = node
    frame = encode_frame(1, 0, 0x42, m.STATUS, {})
    eng.host_write(frame)
    for _ in range(2000):  # until the node drives the line for its reply
        eng.advance_to(eng.t + 20)
        if eng.state(1)["de"]:
            break
    assert eng.state(1)["de"] == 1, "the node never raised DE"
    eng.cdc_write(1, b"\x03")  # Ctrl-C: KeyboardInterrupt in poll()
    link.wait(0.05)
    out = eng.cdc_take(1)
    assert b"KeyboardInterrupt" in out or b">>>" in out, out[-200:]
    assert eng.state(1)["de"] == 0, "DE is still high after the firmware exited"


@pytest.fixture(scope="module")
def node230():
    """One node flashed for 230400 baud (node_config BOARD={"baud": 230400}), homed, IDLE."""
    img = flash_image(1, baud=230400)
    cfg = LoopbackConfig(nodes=1, virtual_time=True, baud=230400)
    eng = Rp2040Engine(cfg, images={1: str(img)}, record=True, rotor0=[1560])
    try:
        link = EmuLink(eng)
        probe = BusProbe(link.transact)
        boot_nodes(eng)
        bring_up(eng, probe, link, scan=False)
        yield eng, link, probe
    finally:
        eng.close()


def test_de_follows_the_real_byte_time_at_230400(node230):
    """Defect 2 (before the fixes: DE fell 2.5-3.6 ms after the last stop bit at 230400, the
    firmware assuming 87 us a byte; after the first fixes still 74 us, > 1 byte)."""
    eng = node230[0]
    assert eng.state(1)["baud"] == pytest.approx(230400, rel=2e-3)
    ev = _requests(node230)
    rel = M.de_release(ev, 0)
    assert len(rel) >= 6
    print(f"DE release after the last stop bit at 230400: max {max(rel):.0f} us "
          f"(byte {eng.byte_us:.1f})")
    assert max(rel) <= eng.byte_us, f"DE released {max(rel):.0f} us after the last stop bit"

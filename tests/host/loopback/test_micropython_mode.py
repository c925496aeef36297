"""MicroPython mode: the nodes run inside the MicroPython WebAssembly port (Node.js) and the bus
sees the same bytes, with the stand-in node (the firmware's end-to-end runs are in
test_firmware_nodes.py)."""

from __future__ import annotations

import shutil

import pytest
import serial

from host.loopback import Loopback, LoopbackConfig
from host.loopback.mp_driver import handle
from host.loopback.nodes import node_seed

FAKE = "tests.host.loopback.fakes:echo_node"

pytestmark = pytest.mark.skipif(shutil.which("node") is None, reason="Node.js not installed")


def mp_lb(**kw) -> Loopback:
    kw.setdefault("virtual_time", True)
    return Loopback(LoopbackConfig(micropython=True, node_factory=FAKE, **kw))


def transcript(micropython: bool) -> list[bytes]:
    cfg = LoopbackConfig(virtual_time=True, micropython=micropython, node_factory=FAKE, seed=3,
                         headings_deg=[10, 20, 30])
    out = []
    with Loopback(cfg) as lb:
        for k in range(12):
            lb.advance(0.05)
            out.append(lb.transact(b"%d:%s\0" % (1 + k % 3, b"view" if k % 2 else b"ticks")))
    return out


def test_micropython_nodes_answer_like_cpython_nodes():
    mp, cp = transcript(True), transcript(False)
    assert all(r.endswith(b"\0") and r.startswith(b"R") for r in mp)
    for a, b in zip(mp, cp, strict=True):
        if b"." in a:  # a view: the target is interpolated over the slice, not exact
            va = [float(v) for v in a[3:-1].split(b",")]
            vb = [float(v) for v in b[3:-1].split(b",")]
            assert va == pytest.approx(vb, abs=5e-3)
        else:
            assert abs(int(a[3:-1]) - int(b[3:-1])) <= 2  # ticks, within the step quantum


def test_micropython_collisions_reboot_and_silence():
    with mp_lb(faults="silent=1@0.1+0.1") as lb:
        lb.transact(b"*:all\0", timeout=0.02)
        assert lb.stats["collisions"] >= 1
        lb.reboot_node(2)
        lb.advance(0.3)
        assert lb.transact(b"2:seed\0") == b"R2:%d\0" % node_seed(0, 2, 1)
        lb.run_until(0.45)  # the plan was applied at 0: node 1 is silent 0.1..0.2
        assert lb.transact(b"1:x\0") == b"R1:x\0"


def test_micropython_mode_on_the_pty():
    with Loopback(LoopbackConfig(micropython=True, node_factory=FAKE, nodes=2)) as lb:
        with serial.Serial(lb.port, 115200, timeout=2) as s:
            s.write(b"2:wasm\0")
            assert s.read_until(b"\0") == b"R2:wasm\0"


def test_driver_reports_errors_instead_of_raising():
    assert "error" in handle('{"op": "nope"}')
    assert "error" in handle("not json")
    assert "KeyError" in handle('{"op": "motor", "addr": 99}')


def test_driver_changes_every_boards_light():
    # the light faults reach the MicroPython nodes through the driver's "light" op (this runs
    # the driver on CPython: the same module the port loads)
    import json

    from host.loopback import mp_driver

    for a in (201, 202):
        assert json.loads(handle(json.dumps({"op": "boot", "addr": a, "seed": a, "now": 0,
                                             "kw": {"ambient": 1500.0}}))) == {"ok": True}
    try:
        kw = {"flicker": 800.0, "flicker_hz": 120.0, "pwm": 50.0, "pwm_duty": 0.3}
        assert json.loads(handle(json.dumps({"op": "light", "kw": kw}))) == {"ok": True}
        for a in (201, 202):
            b = mp_driver._slots[a].board
            assert (b.flicker, b.flicker_hz, b.pwm, b.pwm_duty) == (800.0, 120.0, 50.0, 0.3)
        assert "error" in handle(json.dumps({"op": "light", "kw": {"colour": 1}}))
    finally:
        for a in (201, 202):
            handle(json.dumps({"op": "off", "addr": a}))

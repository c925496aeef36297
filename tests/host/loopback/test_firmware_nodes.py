"""The loopback with the real firmware (firmware/node.py on firmware/simboard.py): bring-up,
faults, reboots and occlusion in virtual time, then end to end through the pty on CPython and
on the MicroPython WebAssembly port."""

from __future__ import annotations

import math
import shutil
import time

import pytest
import serial

from host.loopback import Loopback, LoopbackConfig
from host.loopback.probe import BusProbe, bau_to_rad, bring_up, serial_transact, track_virtual
from protocol import messages as m


def virtual(**kw) -> Loopback:
    return Loopback(LoopbackConfig(virtual_time=True, **kw))


def test_bring_up_and_pong_fields():
    with virtual(addresses=[4, 9], nodes=2) as lb:
        probe = BusProbe(lb.transact)
        pong = probe.ping(9)
        assert pong.kind == m.PONG and pong.payload[m.F_ADDR] == 9
        assert pong.payload[m.F_PROTO] == m.PROTOCOL_VERSION
        bring_up(probe, [4, 9], lb.advance)
        lb.advance(1.0)
        f = probe.get_bearing(4)
        assert f.kind == m.BEARING and f.payload[m.F_STATE] == m.ST_TRACKING
        s = lb.stats
        assert s["collisions"] == 0 and s["out_of_turn"] == 0 and s["host_collisions"] == 0
        assert s["tx_without_de"] == 0 and s["frames_from_nodes"] == s["valid_frames_from_nodes"]


def test_reboot_changes_boot_id_and_loses_state():
    with virtual(seed=4) as lb:
        probe = BusProbe(lb.transact)
        bring_up(probe, [1, 2, 3], lb.advance)
        lb.advance(1.0)
        boot = probe.ping(2).payload[m.F_BOOT]
        lb.reboot_node(2)
        assert probe.ping(2) is None  # off the bus while it boots
        lb.advance(0.3)
        pong = probe.ping(2)
        assert pong.payload[m.F_BOOT] != boot
        assert probe.status(2).payload[m.F_STATE] in (m.ST_BOOT, m.ST_HOMING)
        assert probe.get_bearing(1).payload[m.F_STATE] == m.ST_TRACKING  # the others carry on
        assert lb.stats["faults"]["reboot"] == 1


def test_byte_corruption_costs_frames_not_tracking():
    with virtual(seed=5, faults="corrupt=0.01") as lb:
        probe = BusProbe(lb.transact)
        bring_up(probe, [1, 2, 3], lb.advance, timeout=30)
        lb.advance(1.0)
        recs = track_virtual(lb, 5.0, probe=probe)
        assert probe.timeouts > 10  # frames were lost ...
        for a in (1, 2, 3):  # ... but every node kept tracking
            assert len([r for r in recs if r["addr"] == a]) >= 20
        assert max(abs(math.degrees(r["err"])) for r in recs if r["q"] == m.Q_OK) < 0.2
        assert lb.stats["faults"]["corrupt"] > 100
        for _ in range(20):  # the node counted the damaged frames it saw
            st = probe.status(1)
            if st is not None and st.kind == m.STATUS_REPLY:
                err = st.payload[m.F_ERRORS]
                assert any(v > 0 for k, v in err.items()
                           if any(w in k for w in ("crc", "cobs", "short", "discard"))), err
                break
        else:
            pytest.fail("no STATUS reply got through")


def test_hidden_robot_is_lost_then_reacquired():
    with virtual(seed=6, faults="hide=2@4s+1s") as lb:
        probe = BusProbe(lb.transact)
        bring_up(probe, [1, 2, 3], lb.advance)
        lb.run_until(4.6)
        states = []
        while lb.now < 4.9:
            f = probe.get_bearing(2)
            states.append(f.payload[m.F_STATE])
            lb.advance(0.02)
        assert m.ST_LOST in states or m.ST_SCANNING in states
        lb.run_until(7.0)
        recs = track_virtual(lb, 1.0, probe=probe)
        assert any(r["addr"] == 2 and r["q"] == m.Q_OK for r in recs)


def test_flicker_and_pwm_light_faults_reach_every_board_and_go_out():
    # ambient 1500: a lamp's flicker is never deeper than its mean light
    with virtual(seed=7, faults="flicker=1000/120,pwm=300/0.25/2000@1s+1s",
                 optics={"ambient": 1500.0}) as lb:
        group = lb.engine.group
        boards = [group.board(a) for a in (1, 2, 3)]
        probe = BusProbe(lb.transact)
        bring_up(probe, [1, 2, 3], lb.advance)
        assert all(b.flicker == 1000.0 and b.flicker_hz == 120.0 for b in boards)
        lb.run_until(1.5)
        assert all(b.pwm == 300.0 and b.pwm_duty == 0.25 and b.pwm_hz == 2000.0 for b in boards)
        recs = track_virtual(lb, 1.0, probe=probe)
        assert all(b.pwm == 0.0 for b in boards)  # its second is over; the flicker stays
        assert all(b.flicker == 1000.0 for b in boards)
        for a in (1, 2, 3):
            assert len([r for r in recs if r["addr"] == a]) >= 20
        assert max(abs(math.degrees(r["err"])) for r in recs if r["q"] == m.Q_OK) < 0.2
        f = lb.stats["faults"]
        assert f["flicker"] == 1 and f["pwm"] == 1
        lb.set_faults("")  # a new plan: the old plan's lights go out
        assert all(b.flicker == 0.0 for b in boards)


#: How long the pty probe waits for a reply. A fault-free node always answers, so a long wait
#: costs nothing; a short one (the probe's 50 ms) let a slow MicroPython node on a loaded
#: machine answer after the probe had given up and sent the next request: two talkers, a
#: collision (issue 12 #13). With this the probe never sends while a reply can still come.
REPLY_WAIT_S = 5.0


def _pty_end_to_end(lb: Loopback) -> None:
    cfg = lb.cfg
    with serial.Serial(lb.port, 115200, timeout=0.1) as port:
        serial_tx = serial_transact(port)
        sent_at = [0.0]

        def transact(data: bytes, timeout: float) -> bytes:
            sent_at[0] = time.time()
            return serial_tx(data, max(timeout, REPLY_WAIT_S))

        probe = BusProbe(transact)
        bring_up(probe, cfg.addresses, time.sleep, timeout=60)
        seen: dict[int, set[int]] = {a: set() for a in cfg.addresses}
        worst = 0.0
        polls = 0
        while min(len(v) for v in seen.values()) < 20:
            assert polls < 3000, f"fewer than 20 bearings per node in {polls} polls: {seen}"
            for i, a in enumerate(cfg.addresses):
                f = probe.get_bearing(a)
                polls += 1
                if f is None or f.kind != m.BEARING or f.payload[m.F_QUAL] != m.Q_OK:
                    continue
                seen[a].add(f.payload[m.F_MSEQ])
                # the truth when the request left vs the newest bearing then (at most ~one
                # sweep old): within a degree, however long the reply took
                x, y, _, _ = lb.truth(sent_at[0])
                bx, by = cfg.beacons[i]
                want = math.atan2(y - by, x - bx) - math.radians(cfg.headings_deg[i])
                got = bau_to_rad(f.payload[m.F_ANGLE])
                worst = max(worst, abs(math.degrees(math.remainder(got - want, 2 * math.pi))))
            time.sleep(0.02)
    assert min(len(v) for v in seen.values()) >= 20, seen
    assert worst < 2.0
    s = lb.stats
    assert s["collisions"] == 0 and s["out_of_turn"] == 0


def test_end_to_end_on_the_pty():
    with Loopback(LoopbackConfig(seed=7, headings_deg=[0, 90, -45])) as lb:
        _pty_end_to_end(lb)


@pytest.mark.skipif(shutil.which("node") is None, reason="Node.js not installed")
def test_end_to_end_with_micropython_nodes():
    """The same checks with the firmware on a real MicroPython, in virtual time. On the pty
    (wall clock) this was flaky: a loaded machine runs the WebAssembly nodes slower than real
    time, replies come late and the emulation falls ever further behind. The pty itself is
    proven by test_end_to_end_on_the_pty; what MicroPython adds is the firmware, proven here
    deterministically, with every bearing against the truth at its own lobe time."""
    with virtual(seed=8, micropython=True, headings_deg=[10, 0, 200]) as lb:
        probe = BusProbe(lb.transact)
        bring_up(probe, lb.cfg.addresses, lb.advance)
        lb.advance(1.0)
        recs = track_virtual(lb, 2.0, probe=probe)
        s = lb.stats
    ok = [r for r in recs if r["q"] == m.Q_OK]
    for a in lb.cfg.addresses:
        assert len([r for r in ok if r["addr"] == a]) >= 20, a
    assert max(abs(math.degrees(r["err"])) for r in ok) < 1.0
    assert probe.timeouts == 0
    assert s["collisions"] == 0 and s["out_of_turn"] == 0 and s["host_collisions"] == 0

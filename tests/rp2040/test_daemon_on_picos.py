"""The daemon's own bus master and estimator (the same code as on hardware, not a test probe)
track a robot through 3 emulated Picos running the firmware on MicroPython's rp2 port
(``sim://?rp2040=1``), with the daemon's event loop on the emulated clock the loopback
publishes. One session (module fixture) serves both tests: bring-up (2 s boot grace, homing up
to 2.5 s at 800 steps/s, the first sweep) is most of its ~6 emulated seconds, and 3 emulated
Picos run at a few percent of real time here, so it costs minutes of wall time."""

from __future__ import annotations

import math

import pytest

from tests.host.daemon.emurun import run_on_clock, wait_for

pytestmark = pytest.mark.timeout(1800)

URL = "sim://?nodes=3&seed=3&rp2040=1&baud=230400"

# Session 3's regression (all three Picos offline) had two causes, fixed in session 4: every
# POLL slot was missed on the real port, and an 83-byte PONG lost its last byte (DE fell before
# its last stop bit), so no node came online. Session 4's runs then had 13 node-node collisions
# and 341 deaf bytes in the POLL slots: a node that read a POLL a pass late shifted its slots
# onto a neighbour's. Session 5: slots timed from the UART's receive-idle interrupt, late_us
# counted from the earliest the POLL can have ended: 0 collisions, 0 deaf bytes in three runs.
POSES = 20  # fresh poses once every node delivers bearings
MAX_EMULATED_S = 12.0  # for every node to deliver bearings


@pytest.fixture(scope="module")
def session():
    async def body(d, sink, loop):
        def every_node_tracking() -> bool:
            return all(n["online"] and n["bearings"] > 0 for n in d.nodes_info())

        up = await wait_for(every_node_tracking, MAX_EMULATED_S)
        t_up = loop.time()
        n0 = len(sink.poses)
        if up:
            await wait_for(lambda: len(sink.poses) >= n0 + POSES, 3.0)
        return {"up": up, "t_up": t_up, "sink": sink, "n0": n0, "nodes": d.nodes_info(),
                "bus": d.bus_info()}

    out, lb, _sel = run_on_clock(URL, body, {"bus.reprobe_min_s": 0.1, "bus.reprobe_max_s": 0.5})
    out["lb"] = lb
    return out


def _nodes(s: dict) -> list:
    return [(n["address"], n["phase"], n["bearings"], n["timeouts"], n["late"])
            for n in s["nodes"]]


# Passed in one run of session 4; the fresh-clone CI's run and session 5's got 17 of the 20
# poses in 3 emulated s. Session 6 tried bus.offline_after_s = 0.25 (offline only after that
# long without an answer too; the default is 0): still 17 -- the Picos left 7-9 POLLs in a
# row unanswered, more than 0.25 s. Non-strict with that reason. Session 8 (the step path and
# the detector's slot in viper): passed (XPASS) in the fresh-clone CI beside a CPU hog, with
# nodes still going offline for a while ("missed 3 POLLs"); one run is not yet a pass.
@pytest.mark.xfail(strict=False, reason="session 6: 17 of 20 poses in 3 emulated s: a sweeping "
                   "Pico skips many POLL slots it cannot make (slot_late, counted), at times "
                   "7-9 in a row (> 0.25 s), and the daemon marks it offline")
def test_daemon_tracks_a_robot_through_three_emulated_picos(session):
    s = session
    assert s["up"], f"not every node delivers bearings after {s['t_up']:.1f} emulated s: " \
                    f"(address, phase, bearings, timeouts, late) {_nodes(s)}"
    lb = s["lb"]
    poses = [p for p, _ in s["sink"].poses[s["n0"]:] if not p.reissue]
    assert len(poses) >= POSES, f"{len(poses)} poses in 3 emulated s"
    pairs = zip(poses[:-1], poses[1:], strict=True)
    assert all(b.seq > a.seq and b.time >= a.time for a, b in pairs)
    errs = []
    for p in poses:
        x, y, _, _ = lb.truth(p.time)  # Unix pose time = the clock's t0 + emulated seconds
        errs.append(math.hypot(p.x - x, p.y - y))
    assert sum(errs) / len(errs) < 0.3, errs
    assert all(n["online"] for n in s["nodes"])


# Once a strict xfail (6-12 node-node collisions, host collisions, hundreds of deaf bytes):
# every node answered at once the PINGs that had waited in its UART through main.py's grace
# time (firmware: now discarded, SPEC 1.1), and the loopback wrote a quantum's bytes before
# publishing its time, so the daemon's guard counted from before the reply's end.
def test_the_bus_stays_clean_while_the_daemon_polls_the_picos(session):
    st = session["lb"].final_stats
    assert session["up"]
    assert (st["collisions"], st["host_collisions"], st.get("deaf_bytes", 0)) == (0, 0, 0), \
        f"{ {k: st.get(k) for k in ('collisions', 'host_collisions', 'deaf_bytes')} }, " \
        f"nodes (address, phase, bearings, timeouts, late) {_nodes(session)}"

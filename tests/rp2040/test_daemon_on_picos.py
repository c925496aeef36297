"""The daemon's own bus master and estimator (the same code as on hardware, not a test probe)
track a robot through 3 emulated Picos running the firmware on MicroPython's rp2 port
(``sim://?rp2040=1``), with the daemon's event loop on the emulated clock the loopback
publishes. Bring-up (boot grace, homing, first sweep) is most of the emulated time."""

from __future__ import annotations

import math

import pytest

from tests.host.daemon.emurun import run_on_clock, wait_for

pytestmark = pytest.mark.timeout(900)

URL = "sim://?nodes=3&seed=3&rp2040=1&baud=230400"
POSES = 20  # fresh poses once every node delivers bearings
MAX_EMULATED_S = 12.0  # bring-up (2 s boot grace, homing up to 2.5 s) and tracking


def test_daemon_tracks_a_robot_through_three_emulated_picos():
    async def body(d, sink, loop):
        def every_node_tracking() -> bool:
            return all(n["online"] and n["bearings"] > 0 for n in d.nodes_info())

        ok = await wait_for(every_node_tracking, MAX_EMULATED_S)
        assert ok, f"not every node delivers bearings after {loop.time():.1f} emulated s: " \
                   f"{[(n['address'], n['phase'], n['bearings']) for n in d.nodes_info()]}"
        n0 = len(sink.poses)
        assert await wait_for(lambda: len(sink.poses) >= n0 + POSES, 3.0), \
            f"{len(sink.poses) - n0} poses in 3 emulated s"
        return sink, n0, d.nodes_info()

    (sink, n0, nodes), lb, _sel = run_on_clock(URL, body)
    poses = [p for p, _ in sink.poses[n0:] if not p.reissue]
    assert len(poses) >= POSES // 2
    pairs = zip(poses[:-1], poses[1:], strict=True)
    assert all(b.seq > a.seq and b.time >= a.time for a, b in pairs)
    errs = []
    for p in poses:
        x, y, _, _ = lb.truth(p.time)  # Unix pose time = the clock's t0 + emulated seconds
        errs.append(math.hypot(p.x - x, p.y - y))
    assert sum(errs) / len(errs) < 0.3, errs
    assert all(n["online"] for n in nodes)
    st = lb.final_stats
    assert st["collisions"] == 0, st

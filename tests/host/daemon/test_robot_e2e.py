"""End to end with the robot's own sensors: the loopback drives a differential-drive robot and
sends its wheel odometry and gyro to the daemon's pose socket (late and jittered, as over
Wi-Fi); the daemon fuses them with the bearings: poses gain a heading that matches the truth,
and when every beacon goes blind for 3 s the pose keeps coming from odometry, close to truth.

The loopback (and the robot sending its odometry) runs on its emulated clock and the daemon on
that clock (tests.host.daemon.emurun): every time here is emulated, so a loaded machine makes
the run slower, never different."""

from __future__ import annotations

import math

import pytest

from host.client import PoseClient
from tests.host.daemon.emurun import run_on_clock, wait_for

pytestmark = pytest.mark.timeout(300)

#: the loopback's clock: never ahead of this x wall time (the daemon gets the headroom)
SCALE = 0.5


def test_odometry_over_the_socket_gives_heading_and_survives_blind_beacons(tmp_path):
    sock = str(tmp_path / "d.sock")
    blind = ",".join(f"hide={a}@9s+3s" for a in (1, 2, 3))  # after bring-up and a track
    url = (f"sim://?nodes=3&seed=5&time_scale={SCALE}&robot={sock}&robot_lag_ms=100"
           f"&robot_jitter_ms=40&faults={blind}")
    ov = {"server.listen": "", "server.unix": sock,
          "estimator.method": "bearing-filter", "estimator.stale_after_s": 0.6,
          "estimator.max_age_s": 0.4, "inputs.enabled": True, "inputs.lag_s": 0.5,
          "inputs.odom_timeout_s": 2.0}

    async def body(d, sink, loop):
        def headed() -> list:
            return [p for p, _ in sink.poses if p.heading is not None]

        assert await wait_for(lambda: len(headed()) > 60, 40)
        with_heading = headed()
        async with PoseClient(unix=sock) as c:
            info = await c.inputs()
            pose = await c.poll()
        # the occlusion (hide faults from 9 s after the loopback started, for 3 s)
        assert await wait_for(lambda: sink.poses and sink.poses[-1][0].beacons == (), 30)
        start = len(sink.poses) - 1
        assert await wait_for(lambda: sink.poses[-1][0].beacons != (), 10)
        dark = [p for p, _ in sink.poses[start:] if p.beacons == ()]
        return with_heading, info, pose, dark, [p for p, _ in sink.poses]

    (with_heading, info, pose, dark, poses), lb, _sel = run_on_clock(url, body, ov)
    for p in with_heading[-30:]:
        _, _, vx, vy = lb.truth(p.time)
        err = (p.heading - math.atan2(vy, vx) + math.pi) % (2 * math.pi) - math.pi
        assert abs(err) < math.radians(5.0), math.degrees(err)
        assert 0 < p.heading_sigma < math.radians(5.0)
    assert info["enabled"] and info["odom"] > 100 and info["imu"] > 100
    assert info["late"] > 0  # lag and jitter put some out of order: re-run, not dropped
    assert pose.heading is not None and pose.heading_sigma is not None
    assert len(dark) >= 15  # a pose every ~0.1 s of odometry while nothing is seen
    assert all(p.status == "degraded" and p.heading is not None for p in dark)
    errs = []
    for p in dark:
        x, y, _, _ = lb.truth(p.time)
        errs.append(math.hypot(p.x - x, p.y - y))
    assert max(errs) < 0.2, errs
    assert all(math.isfinite(v) for p in poses for v in (p.x, p.y, p.vx, p.vy))

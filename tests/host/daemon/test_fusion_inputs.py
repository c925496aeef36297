"""The glue with the robot's inputs: poses gain a heading, keep coming from odometry while the
beacons are blind (degraded, not stale), fall back without odometry; replay-equal decisions."""

from __future__ import annotations

import math

from host.daemon.buscore import Bearing
from host.daemon.config import load_config
from host.daemon.fusion import Fusion
from host.daemon.inputs import Inputs
from tests.host.daemon.test_fusion import BEACONS, Clock, Collect

W = 0.3  # the robot's turn rate on the test circle (rad/s), radius 1.5: v = 0.45


def pos(t: float) -> tuple[float, float]:
    return 1.5 * math.cos(W * t), -2 + 1.5 * math.sin(W * t)


def heading(t: float) -> float:
    return math.atan2(math.cos(W * t), -math.sin(W * t))


def run(f: Fusion, inputs: Inputs, clock: Clock, t0: float, t1: float, *, bearings=True,
        odometry=True, rate=50.0) -> None:
    """Bearings from the three beacons in turn and odometry + gyro, each 50 Hz, in time."""
    k = 0
    t = t0
    while t < t1:
        clock.t = t + 0.002
        if bearings:
            i = k % 3
            x, y = pos(t)
            bx, by = BEACONS[i]
            f.bearing(Bearing(address=i + 1, index=i, t=t, theta=math.atan2(y - by, x - bx)))
        if odometry:
            inputs.submit_odom(t + 0.001, 0.45, W)
            inputs.submit_imu(t + 0.001, W + math.radians(0.5))
        k += 1
        t = t0 + k / rate


def make(enabled: bool = True):
    cfg = load_config(None, {"inputs.enabled": enabled, "estimator.stale_after_s": 0.5,
                             "estimator.method": "mins-variable"})
    clock = Clock()
    sink = Collect()
    sink.robot_input = lambda inp: sink.bearings.append(inp)  # type: ignore[attr-defined]
    f = Fusion(cfg, sink, clock)
    return f, Inputs(cfg.inputs, clock, f), clock, sink


def test_poses_gain_a_heading_that_follows_the_robot():
    f, inputs, clock, sink = make()
    run(f, inputs, clock, 100.0, 106.0)
    late = [p for p in sink.poses if p.time > 104.0]
    assert late and all(p.heading is not None for p in late)
    for p in late[-20:]:
        err = (p.heading - heading(p.time) + math.pi) % (2 * math.pi) - math.pi
        assert abs(err) < 3 * p.heading_sigma + 1e-3
        assert 0 < p.heading_sigma < math.radians(3)
        d = p.to_dict()
        assert d["heading"] == p.heading and len(d["heading_cov"]) == 2 and "w" in d
    info = inputs.info()
    assert info["odom"] == info["imu"] == 300 and info["history_refused"] == 0


def test_blind_beacons_odometry_keeps_the_pose_degraded_not_stale():
    f, inputs, clock, sink = make()
    run(f, inputs, clock, 100.0, 106.0)
    n0 = len(sink.poses)
    run(f, inputs, clock, 106.0, 109.0, bearings=False)  # every beacon blind for 3 s
    assert 24 <= len(sink.poses) - n0 <= 31  # one every 0.1-0.12 s of odometry
    dark = [p for p in sink.poses[n0:] if p.time > 106.0 + f.cfg.estimator.max_age_s]
    assert all(p.beacons == () and p.status == "degraded" for p in dark)
    assert f.status(clock.t) == "degraded" and f.current().status == "degraded"
    assert f.tick() is None  # no stale heartbeat while the fused track lasts
    worst = max(math.hypot(p.x - pos(p.time)[0], p.y - pos(p.time)[1]) for p in dark)
    assert worst < 0.05
    # odometry stops too: after stale_after_s the pose is stale again
    clock.t += 0.6
    assert f.status(clock.t) == "stale"


def test_without_odometry_the_configured_method_serves_alone():
    f, inputs, clock, sink = make()
    run(f, inputs, clock, 100.0, 104.0, odometry=False)
    assert sink.poses and all(p.heading is None for p in sink.poses)
    assert "heading" not in sink.poses[-1].to_dict()
    off, inputs_off, clock_off, sink_off = make(enabled=False)
    run(off, inputs_off, clock_off, 100.0, 104.0)
    assert inputs_off.info()["disabled"] == 400 and inputs_off.info()["odom"] == 0
    assert all(p.heading is None for p in sink_off.poses)
    # the same bearings give the same poses: the wrapper is the method itself without odometry
    assert [(p.x, p.y) for p in sink.poses] == [(p.x, p.y) for p in sink_off.poses]

"""Test support: a seeded synthetic session through the daemon's real fusion glue, recorded."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from host.daemon.buscore import Bearing
from host.daemon.config import Config, EstimatorConfig
from host.daemon.fusion import Fusion
from host.daemon.sinks import SinkSet
from host.record.session import session_from_config
from host.record.writer import Recorder

T0 = 1_765_000_000.0


def record_synthetic(path: Path, *, seed: int = 0, seconds: float = 4.0, rate_hz: float = 30.0,
                     method: str = "mins-fixed", sigma_deg: float = 1.0,
                     heartbeat_every: int = 0) -> Recorder:
    """Three beacons, a robot on the default circle, bearings with seeded noise."""
    cfg = Config(estimator=EstimatorConfig(method=method))
    rec = Recorder(path, session_from_config(cfg, bus_url="synthetic://"))
    sinks = SinkSet([rec])
    clock = {"t": T0}
    fusion = Fusion(cfg, sinks, now=lambda: clock["t"])
    rec.open()
    rng = np.random.default_rng(seed)
    beacons = np.array([b.position for b in cfg.beacons])
    n = int(seconds * rate_hz)
    for k in range(n):
        for i, b in enumerate(cfg.beacons):
            t = T0 + (k + i / 3.0) / rate_hz
            ang = 0.5 * (t - T0) / 1.5
            x, y = 1.5 * math.cos(ang), -2.0 + 1.5 * math.sin(ang)
            theta = math.atan2(y - beacons[i, 1], x - beacons[i, 0])
            theta += math.radians(sigma_deg) * float(rng.standard_normal())
            clock["t"] = t + 0.004
            bear = Bearing(address=b.address, index=i, t=t, theta=theta, rx_mono=t - T0,
                           quality=0, amplitude=1000)
            fusion.bearing(bear)  # the glue hands it to the sinks (the recorder) first
        if heartbeat_every and k % heartbeat_every == heartbeat_every - 1:
            clock["t"] += 2.0  # pretend bearings stopped: a stale heartbeat goes out
            fusion.tick()
            clock["t"] -= 2.0
    rec.close_sync()
    return rec

"""host-calibrate over a real pty through the daemon's bus master, then the daemon itself.

Fake nodes (tests/host/daemon/fakenode.py) with injected heading offsets up to +-20 deg and
bearing noise serve a pty in a thread; the user is played by the prompt callback, which moves
the robot to the point it is asked for. The config written by host-calibrate must hold offsets
within 3 sd of truth; then the daemon runs on it while the robot drives, and the same measured
bearings through the glue with the calibrated config must track within 10% of the glue with the
true headings (same sigma and R_c: only what calibration estimates differs).
"""

from __future__ import annotations

import asyncio
import dataclasses
import io
import math
import re
import threading
import tomllib
from pathlib import Path

import numpy as np
import pytest

from host.calib.solver import wrap
from host.calibrate import parse_args, run
from host.daemon.app import Daemon, DaemonSettings
from host.daemon.buscore import Bearing
from host.daemon.config import Config, load_config
from host.daemon.fusion import Fusion
from host.daemon.sinks import Sink
from tests.host.daemon.fakenode import FakeBus, FakeNode, circle

BEACONS = [(1, (-3.0, -3.0)), (2, (0.0, 0.0)), (3, (3.0, -3.0))]
HEADINGS_DEG = [14.0, -20.0, 7.5]
SIGMA = 0.01  # rad


class BusThread:
    """A FakeBus on its own event loop in a thread (host-calibrate runs asyncio.run itself)."""

    def __init__(self, link: str, target) -> None:  # noqa: ANN001
        self.nodes = [FakeNode(a, p, heading=math.radians(h), seed=5, sigma=SIGMA,
                               sweep_hz=100.0)
                      for (a, p), h in zip(BEACONS, HEADINGS_DEG, strict=True)]
        self.bus = FakeBus(self.nodes, link, target=target)
        self.loop = asyncio.new_event_loop()
        self.ready = threading.Event()
        self.thread = threading.Thread(target=self._main, name="fakebus", daemon=True)

    def _main(self) -> None:
        asyncio.set_event_loop(self.loop)
        self.loop.call_soon(self._start)
        self.loop.run_forever()
        self.loop.run_until_complete(asyncio.sleep(0))
        self.loop.close()

    def _start(self) -> None:
        self.bus.start()
        self.ready.set()

    def __enter__(self) -> BusThread:
        self.thread.start()
        assert self.ready.wait(5)
        return self

    def __exit__(self, *exc: object) -> None:
        self.loop.call_soon_threadsafe(self._stop)
        self.thread.join(5)

    def _stop(self) -> None:
        self.bus.close()
        self.loop.stop()


CONFIG = """\
# warehouse 3, north aisle
[[beacons]]
address = 1
position = [-3.0, -3.0]

[[beacons]]
address = 2
position = [0.0, 0.0]

[[beacons]]
address = 3
position = [3.0, -3.0]

[bus]
timeout_ms = 20.0
"""

POINTS = [(0.0, -2.0), (-1.5, -1.2), (1.5, -1.2), (0.0, -4.5), (2.0, -2.5), (-2.0, -2.5)]


async def _drive(cfg_path: Path, bus: BusThread, tmp: Path, seconds: float = 3.0
                 ) -> tuple[list, object]:
    """Run the daemon on the calibrated config while the robot drives; (bearings, clock)."""
    ov = {"bus.url": bus.bus.port, "server.listen": "", "server.unix": str(tmp / "d.sock")}
    seen: list = []
    d = Daemon(DaemonSettings(config=load_config(cfg_path, ov), serve=False))
    d.bearing_hooks.append(lambda b, pose: seen.append(b))
    await d.start()
    task = asyncio.create_task(d.serve_forever())
    await asyncio.sleep(seconds)
    d.shutdown()
    await asyncio.wait_for(task, 5)
    return seen, d.clock


def _rmse(cfg: Config, bearings: list, clock, bus: BusThread) -> float:  # noqa: ANN001
    """The same measured bearings through a fresh glue with ``cfg``'s headings."""
    poses: list = []

    class Keep(Sink):
        def pose(self, p) -> None:  # noqa: ANN001
            poses.append(p)

    now = {"t": 0.0}
    fusion = Fusion(cfg, Keep(), now=lambda: now["t"])
    for b in bearings:
        now["t"] = b.t
        fusion.bearing(b)
    errs = []
    for p in poses:
        t_bus = clock.to_mono(p.time) - bus.bus.t0
        if t_bus > 1.0:
            x, y, _, _ = circle(t_bus)
            errs.append(math.hypot(p.x - x, p.y - y))
    assert len(errs) > 50
    return float(np.sqrt(np.mean(np.square(errs))))


def test_calibrate_on_a_real_pty_then_track(tmp_path: Path) -> None:
    cfg = tmp_path / "optiloc.toml"
    cfg.write_text(CONFIG)
    where = {"at": POINTS[0]}

    def target(t: float) -> tuple[float, float, float, float]:
        x, y = where["at"]
        return (x, y, 0.0, 0.0)

    prompts: list[str] = []

    def ask(prompt: str) -> str:  # the user: read the point, put the robot there, press Enter
        prompts.append(prompt)
        m = re.search(r"\((-?[\d.]+), (-?[\d.]+)\)", prompt)
        assert m is not None
        where["at"] = (float(m.group(1)), float(m.group(2)))
        return ""

    with BusThread(str(tmp_path / "bus"), target) as bus:
        argv = ["--bus", bus.bus.port, "--config", str(cfg), "--samples", "30",
                "--write", str(cfg), "--timeout", "20"]
        for x, y in POINTS:
            argv += ["--at", f"{x},{y}"]
        out = io.StringIO()
        code = run(parse_args(argv), out=out, ask=ask)
        text = out.getvalue()
        assert code == 0, text
        assert len(prompts) == len(POINTS)
        data = tomllib.loads(cfg.read_text())
        assert "# warehouse 3, north aisle" in cfg.read_text()
        got = [b["heading_deg"] for b in data["beacons"]]
        sds = [float(s) for s in re.findall(r"node \d\s+[+-][\d.]+ \+- ([\d.]+)", text)[:3]]
        for g, h, sd in zip(got, HEADINGS_DEG, sds, strict=True):
            assert abs(g - h) < 3 * sd + 0.01, (got, HEADINGS_DEG, sds)  # 0.01: BAU and rounding

        # the robot now drives the circle under the daemon running the calibrated config; the
        # very same measurements then go through the glue with the true headings instead
        bus.bus.target = circle
        bearings, clock = asyncio.run(_drive(cfg, bus, tmp_path))
        calibrated = load_config(cfg)
        true_h = [math.radians(h) for h in HEADINGS_DEG]
        perfect = dataclasses.replace(calibrated, beacons=tuple(
            dataclasses.replace(b, heading_rad=h) for b, h in zip(calibrated.beacons, true_h,
                                                                   strict=True)))
        to_true = [Bearing(b.address, b.index, b.t, wrap(b.theta - calibrated.beacons[b.index]
                                                         .heading_rad + true_h[b.index]))
                   for b in bearings]
        calibrated_rmse = _rmse(calibrated, bearings, clock, bus)
        perfect_rmse = _rmse(perfect, to_true, clock, bus)
        print(f"daemon RMSE: calibrated {calibrated_rmse:.4f}, perfect {perfect_rmse:.4f} "
              f"grid units (ratio {calibrated_rmse / perfect_rmse:.3f})")
        if calibrated_rmse > 1.10 * perfect_rmse:
            pytest.fail(f"calibrated {calibrated_rmse:.4f} vs perfect {perfect_rmse:.4f}")

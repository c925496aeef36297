"""Live estimation glue: bearings in (host time, global rad), poses out to the sinks.

The bus master hands every new bearing to ``Fusion.bearing``; it goes into the estimator at its
measurement time and the resulting estimate becomes a ``Pose`` for every sink. ``Fusion.hint``
gives the bus master the predicted bearing (and rate) for a beacon so it keeps tracking.
``Fusion.tick`` (called periodically) re-issues the last pose marked ``stale`` when bearings stop.
The estimator never learns who listens; a replay source can call ``bearing`` the same way.

Visibility (a site, host/site.py): given ``visible(index, x, y)``, ``hint`` gives no hint to a
beacon that cannot see the predicted position (the bus master then sends none: the node keeps
scanning) and voids that beacon's last bearing in the estimator, so a stale bearing from a beacon
that lost sight is never fused again. ``Fusion.lost(index)`` does the same when the node itself
reports it lost the robot (the bus master calls it on a TRACKING -> LOST/SCANNING change).
With a site a pose is ``ok`` when every beacon that sees the robot is live (not all N).

With ``inputs.enabled`` the estimator is wrapped in host.estimator.posekf's ``FusedEstimator``:
``Fusion.odom`` / ``Fusion.imu`` (called by host.daemon.inputs) fuse the robot's odometry and
gyro at their own times, poses gain ``heading``, and while the beacons see nothing a pose is
still published from the dead-reckoned track every ``DEAD_RECKONING_S`` of input time
(``degraded``); without odometry the poses are the configured method's, as without inputs.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from host.daemon.buscore import Bearing
from host.daemon.config import Config
from host.daemon.inputs import GyroRate, Odometry
from host.daemon.sinks import STATUS_DEGRADED, STATUS_OK, STATUS_STALE, Pose, Sink
from host.errors import ConfigError

log = logging.getLogger(__name__)

MIN_BEACONS = 2  # live beacons needed for a position fix
#: A bearing measured later than this after "now" is no measurement (the bus core already drops
#: a lobe time after its reply; this keeps any other source from freezing the track).
FUTURE_S = 0.1
#: While no bearing comes (all beacons blind), odometry still publishes a pose this often (s of
#: input time), as long as the fused track lasts.
DEAD_RECKONING_S = 0.1


def estimator_options(cfg: Config) -> dict[str, Any]:
    """The keyword options make_estimator gets from the config."""
    opts = dict(cfg.estimator.options)
    if "R" in opts:  # host-calibrate writes R_c as estimator.options.R
        opts["r_fixed"] = opts.pop("R")
    if cfg.estimator.q is not None:  # else the method keeps its own default
        opts.setdefault("q", cfg.estimator.q)
    if cfg.estimator.R is not None:
        opts["r_fixed"] = [list(row) for row in cfg.estimator.R]
    elif "r_fixed" in opts:
        opts["r_fixed"] = [list(row) for row in opts["r_fixed"]]
    opts.setdefault("max_age", cfg.estimator.max_age_s)
    return opts


def build_estimator(cfg: Config) -> Any:
    """make_estimator from the config; a bad option is a ConfigError naming the key."""
    try:
        from host.estimator import make_estimator
    except ImportError:  # the package's __init__ re-exports it; older trees lack that
        from host.estimator.estimators import make_estimator

    beacons = np.array([b.position for b in cfg.beacons], dtype=float)
    sigma = np.array([b.sigma_rad for b in cfg.beacons], dtype=float)
    try:
        est = make_estimator(cfg.estimator.method, beacons, sigma, batch=1,
                             **estimator_options(cfg))
    except TypeError as err:
        raise ConfigError("estimator.options", str(err)) from err
    except ValueError as err:
        raise ConfigError("estimator.options", str(err)) from err
    if not cfg.inputs.enabled:
        return est
    from host.estimator.posekf import FusedEstimator, PoseFilterOptions

    inp = cfg.inputs
    opts = PoseFilterOptions(bias_std0=inp.gyro_bias_sigma, q_b=inp.gyro_bias_walk,
                             horizon=inp.lag_s + inp.future_s + 0.05,
                             odom_timeout=inp.odom_timeout_s)
    return FusedEstimator(est, opts)


class Fusion:
    """Feeds bearings to one estimator (batch 1) and publishes poses."""

    def __init__(self, cfg: Config, sink: Sink, now: Callable[[], float],
                 estimator: Any | None = None,
                 visible: Callable[[int, float, float], bool] | None = None) -> None:
        self.cfg = cfg
        self.visible = visible
        self.sink = sink
        # a POLL's marks for the recorder (Sink.cycle; a sink written before it may lack it)
        self._mark = getattr(sink, "cycle", None)
        self.now = now
        self.est = estimator if estimator is not None else build_estimator(cfg)
        self.method = cfg.estimator.method
        # how poses name beacons (pair, beacons): the address on one bus; BUS:ADDRESS on several
        several = len(cfg.buses) > 1
        self.addresses = [b.name if several else b.address for b in cfg.beacons]
        self._all = tuple(self.addresses)
        n = len(cfg.beacons)
        self.last_t = [-math.inf] * n  # newest bearing time per beacon (host s)
        self.t_est = -math.inf  # newest time the estimator has seen
        self.seq = 0
        self.latest: Pose | None = None
        self.last_emit = -math.inf  # host time the last pose went out
        self.last_fused = -math.inf  # host time a bearing last went into the estimator
        self.last_estimate = -math.inf  # host time the last fresh (not re-issued) pose went out
        self.bearings = 0
        self.rejected_old = 0
        self.rejected_future = 0
        self.resets = 0
        self.out_of_sight = 0  # hints withheld: the site says the beacon cannot see the robot
        self.lost_sight = 0  # bearings voided because their beacon lost sight
        # estimator.publish = "cycle": a POLL's bearings make one pose, published when the
        # POLL is over (cycle(False)); a newer bearing's estimate replaces the one waiting
        self.per_cycle = cfg.estimator.publish == "cycle"
        # estimator.epochs = "cycle": a POLL's bearings are one epoch, fused when it is over
        # (the estimator holds its epoch open across later bearings: Estimator.hold)
        self.hold = self.per_cycle and cfg.estimator.epochs == "cycle"
        base = getattr(self.est, "base", self.est)  # (FusedEstimator: the beacons' estimator)
        base.hold = self.hold
        self._cycles = 0  # POLLs under way (one per bus at most)
        self._pending: tuple[Any, float] | None = None  # (estimate, rx_mono) waiting
        self.superseded = 0  # estimates a newer one in the same POLL replaced, never published
        self._void = [False] * n  # the beacon's last bearing is voided (until its next one)
        self.last_input = -math.inf  # host time odometry was last fused
        self._theta = np.zeros(1)

    # ---------------------------------------------------------------- input
    def bearing(self, b: Bearing) -> Pose | None:
        """Take one bearing; returns the pose published for it (None if no valid estimate)."""
        self.sink.bearing(b)
        i = b.index
        if b.t > self.now() + FUTURE_S:
            self.rejected_future += 1
            if self.rejected_future == 1:
                log.warning("a bearing from node %d lies %.3f s in the future: dropped (counted "
                            "as rejected_future)", b.address, b.t - self.now())
            return None
        newest = max(self.last_t)
        if newest > -math.inf and b.t - newest > self.cfg.estimator.reset_after_s:
            log.info("no bearing for %.1f s: the track restarts", b.t - newest)
            self.reset()
            self.resets += 1
        if b.t <= self.last_t[i]:
            self.rejected_old += 1  # a repeat or a reordered older one: the estimator has it
            return None
        self.last_t[i] = b.t
        self._void[i] = False
        self.bearings += 1
        self._theta[0] = b.theta
        self.est.observe(b.t, i, self._theta)
        self.last_fused = self.now()
        if b.t > self.t_est:
            self.t_est = b.t
        if self.hold and self._cycles:
            # one epoch per POLL: the estimator keeps it open; the POLL's end fuses it
            if self._pending is not None:
                self.superseded += 1
            self._pending = (None, b.rx_mono)
            return None
        # Settle every bearing's epoch now, published or not: a pair estimator flushing an old
        # epoch later would take newer bearings into it (and update twice on the same ones).
        e = self.est.estimate(self.t_est)
        if self.per_cycle and self._cycles:
            if self._pending is not None:
                self.superseded += 1
            self._pending = (e, b.rx_mono)
            return None
        return self._publish(e, b.rx_mono)

    def cycle(self, begins: bool) -> Pose | None:
        """A bus master's POLL begins (True) or is over (False). With ``estimator.publish =
        "cycle"`` the bearings that arrive while a POLL is under way are fused as they come,
        and the newest estimate is published once, when a POLL is over (gpsd's end of cycle):
        the same pose the last of them would have published, without the ones it supersedes.
        Returns the pose published, if any."""
        if self._mark is not None:
            self._mark(self.now(), begins)
        if begins:
            self._cycles += 1
            return None
        if self._cycles:
            self._cycles -= 1
        pending = self._pending
        if pending is None:
            return None
        e, rx_mono = pending
        if e is None:  # the POLL's epoch, held open (estimator.epochs = "cycle"): fuse it now
            e = self.est.estimate(self.t_est)
        return self._publish(e, rx_mono)

    def _publish(self, e: Any, rx_mono: float) -> Pose | None:
        """Make the estimate e (at self.t_est) a Pose for the sinks, if there is one to give."""
        self._pending = None
        now = self.now()
        live = self._live(now)
        fused = getattr(e, "fused", None)
        fused_ok = fused is not None and bool(fused[0])
        if len(live) < MIN_BEACONS and not fused_ok:
            return None  # one bearing cannot fix a position; tick() reports the pose stale
        f = e.floats()  # element 0 in Python numbers (no numpy call on the float path)
        if not f.valid:
            return None
        status = STATUS_OK if self._all_seeing_live(live) else STATUS_DEGRADED
        pair = None
        i1, i2 = f.pair
        if i1 >= 0 and i2 >= 0:
            pair = (self.addresses[i1], self.addresses[i2])
        s = f.S
        x, y, vx, vy = f.x
        heading = heading_sigma = w = None
        heading_cov = None
        if fused_ok:
            full, fp = e.full[0], e.full_P[0]
            heading = float(full[2])
            heading_sigma = math.sqrt(max(float(fp[2, 2]), 0.0))
            heading_cov = (float(fp[0, 2]), float(fp[1, 2]))
            w = float(full[4])
        self.seq += 1
        pose = Pose(seq=self.seq, time=self.t_est, x=x, y=y, vx=vx, vy=vy,
                    cov=f.P, method=self.method,
                    status=status, age=max(0.0, now - self.t_est), pair=pair,
                    S=s if s >= 0 else None, beacons=live, rx_mono=rx_mono,
                    heading=heading, heading_sigma=heading_sigma, heading_cov=heading_cov, w=w)
        self.latest = pose
        self.last_emit = self.last_estimate = now
        self.sink.pose(pose)
        return pose

    # ---------------------------------------------------------------- robot inputs
    def odom(self, o: Odometry) -> bool:
        """One odometry sample (host.daemon.inputs calls this); False if older than the
        filter's history. While the beacons are blind it publishes the dead-reckoned pose."""
        fuse = getattr(self.est, "odom", None)
        if fuse is None:
            return False
        self.sink.robot_input(o)
        ok = bool(fuse(o.t, o.v, o.w, ((o.var_v, o.cov_vw), (o.cov_vw, o.var_w))))
        if ok:
            self.last_input = self.now()
            self._dead_reckon(o.t)
        return ok

    def imu(self, g: GyroRate) -> bool:
        """One gyro yaw rate (host.daemon.inputs calls this)."""
        fuse = getattr(self.est, "gyro", None)
        if fuse is None:
            return False
        self.sink.robot_input(g)
        return bool(fuse(g.t, g.wz, g.var))

    def _dead_reckon(self, t: float) -> None:
        """A pose from the fused track when no bearing has published one for a while."""
        if self.latest is None or t - self.t_est < DEAD_RECKONING_S:
            return
        e = self.est.estimate(t)
        if not bool(e.fused[0]):
            return
        self.t_est = t
        self.last_fused = self.now()
        self._publish(e, 0.0)

    def inputs_info(self) -> dict[str, Any]:
        """The pose filter's counters for ?INPUTS."""
        info = getattr(self.est, "inputs_info", None)
        return info() if info is not None else {}

    def _live(self, now: float) -> tuple[int, ...]:
        """Addresses of the beacons whose newest bearing is at most max_age_s old."""
        max_age = self.cfg.estimator.max_age_s
        if now - min(self.last_t) <= max_age:
            return self._all  # the usual case: every beacon live
        # a list made then frozen: ~20% cheaper than tuple(generator) (per bearing at N = 32)
        return tuple([a for a, t in zip(self.addresses, self.last_t, strict=True)
                      if now - t <= max_age])

    def _all_seeing_live(self, live: tuple[int, ...]) -> bool:
        """ok: every beacon is live; with a site, every beacon that sees the robot (as the
        last hint to it found) is live."""
        if len(live) == len(self.addresses):
            return True
        if self.visible is None:
            return False
        seeing = [a for a, v in zip(self.addresses, self._void, strict=True) if not v]
        return set(seeing) <= set(live)

    # ---------------------------------------------------------------- output helpers
    def status(self, now: float) -> str:
        """ok: every beacon live; degraded: fewer, but at least two; stale: no fix possible
        (no bearing fused for stale_after_s, no fresh pose for stale_after_s, or only one
        beacon live). The ages are taken from when bearings were fused and poses made, not
        only from the bearings' own times, so a pose that stops updating is never ``ok``
        (even if a bearing's time lay in the future)."""
        newest = max(self.last_t)
        limit = self.cfg.estimator.stale_after_s
        if (now - newest > limit or now - self.last_fused > limit
                or now - self.last_estimate > limit):
            if self._dead_reckoning(now):
                return STATUS_DEGRADED
            return STATUS_STALE
        live = self._live(now)
        if len(live) < MIN_BEACONS:
            return STATUS_DEGRADED if self._dead_reckoning(now) else STATUS_STALE
        return STATUS_OK if self._all_seeing_live(live) else STATUS_DEGRADED

    def _dead_reckoning(self, now: float) -> bool:
        """The latest pose has a heading (the fused track) and odometry and poses are fresh:
        the pose is good without bearings for now."""
        limit = self.cfg.estimator.stale_after_s
        p = self.latest
        return (p is not None and p.heading is not None and now - self.last_input <= limit
                and now - self.last_estimate <= limit)

    def current(self) -> Pose | None:
        """The latest pose with its status and age brought up to now (for ?POLL)."""
        p = self.latest
        if p is None:
            return None
        now = self.now()
        st = self.status(now)
        if st == p.status and now - p.time - p.age < 1e-3:
            return p
        return p.restamped(seq=p.seq, status=st, age=max(0.0, now - p.time))

    def tick(self) -> Pose | None:
        """Called periodically: while stale, re-issue the last pose as a ``stale`` heartbeat.
        (An estimate held for a POLL's end waits for it: BusMaster says "over" in a
        ``finally``, so every POLL ends, and a replay ends them where the live run did.)"""
        p = self.latest
        if p is None:
            return None
        now = self.now()
        if self.status(now) != STATUS_STALE:
            return None
        if now - self.last_emit < self.cfg.server.heartbeat_s and p.status == STATUS_STALE:
            return None
        self.seq += 1
        hb = p.restamped(seq=self.seq, status=STATUS_STALE, age=max(0.0, now - p.time))
        self.latest = hb
        self.last_emit = now
        self.sink.pose(hb)
        return hb

    def hint(self, index: int, t: float) -> tuple[float, float] | None:
        """Predicted global bearing (rad) and its rate (rad/s) of beacon ``index`` at ``t``."""
        if self.latest is None or self.status(t) == STATUS_STALE:
            return None
        e = self.est.estimate(t)  # one prediction for both (predict_bearings + _rates: two)
        f = e.floats()
        if not f.valid:
            return None
        x, y, vx, vy = f.x
        if self.visible is not None and not self.visible(index, x, y):
            self.out_of_sight += 1
            self.lost(index)
            return None
        bx, by = self.cfg.beacons[index].position
        dx, dy = x - bx, y - by
        r2 = dx * dx + dy * dy
        if r2 < 1e-12:
            return None
        a = math.atan2(dy, dx)
        r = (dx * vy - dy * vx) / r2
        if not (math.isfinite(a) and math.isfinite(r)):
            return None
        return a, r

    def lost(self, index: int) -> None:
        """Beacon ``index`` cannot see the robot (any more): its last bearing is not used again."""
        if self._void[index]:
            return
        self._void[index] = True
        self.lost_sight += 1
        self.est.lost(index)

    def reset(self) -> None:
        """Forget the track (e.g. after a long outage)."""
        self.est.reset()
        self._pending = None
        n = len(self.addresses)
        self.last_t = [-math.inf] * n
        self.t_est = -math.inf
        self.last_fused = -math.inf

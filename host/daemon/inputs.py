"""The robot's own sensors into the daemon: wheel odometry and a gyro's yaw rate, timestamped.

Every source goes through one object and two functions, on the event loop:

    inputs.submit_odom(t, v, w)                  # forward speed (grid units/s), yaw rate (rad/s)
    inputs.submit_odom(t, left=vl, right=vr)     # wheel speeds (grid units/s); inputs.track set
    inputs.submit_imu(t, wz)                     # gyro yaw rate (rad/s, CCW positive)

The pose socket's ``?ODOM={...}`` / ``?IMU={...}`` (host.daemon.server) call them; a ROS 2
subscriber thread hands each message over with ``loop.call_soon_threadsafe(inputs.submit_odom,
t, v, w)``; tests and replays call them directly. ``t`` is the sender's measurement time in the
host's clock (Unix seconds, the daemon's ``clock.now()``): the robot keeps its clock on the
host's (chrony) and stamps when it measured, not when it sent.

What happens to an input (each outcome counted, see ``info()``, ``?INPUTS``):

- ``inputs.enabled`` false: refused (``disabled``); the socket answers ERROR;
- a value that is not a finite number, or a missing field: ``InputError`` (the socket answers
  ERROR; the connection stays up), counted ``malformed``;
- ``t`` more than ``future_s`` ahead of the host clock: ``future``, not fused;
- ``t`` older than ``lag_s``: ``too_old``, not fused;
- else ``fused``: handed to the consumer (the fusion glue's pose filter), which fuses it at its
  own time, re-running the short history after it if it arrived late.

Each odometry sample carries its noise covariance, computed here from the config's model
(``slip`` x each wheel's speed + ``v_sigma``), so the filter, the recorder and a replay all see
the same numbers.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from host.daemon.config import InputsConfig

log = logging.getLogger(__name__)

FUSED = "fused"
FUTURE = "future"
TOO_OLD = "too_old"
DISABLED = "disabled"
#: Largest magnitude accepted for a speed (grid units/s) or a rate (rad/s): beyond it a value
#: is a unit mistake, not a measurement.
MAX_SPEED = 1e3


class InputError(ValueError):
    """A malformed input (missing field, not a finite number); the message is one line."""


@dataclass(frozen=True)
class Odometry:
    """One wheel-odometry sample: time (host s), speed v (grid units/s), yaw rate w (rad/s)
    and the noise covariance of (v, w)."""

    t: float
    v: float
    w: float
    var_v: float
    var_w: float
    cov_vw: float = 0.0
    source: str = "python"


@dataclass(frozen=True)
class GyroRate:
    """One gyro sample: time (host s), yaw rate (rad/s) and its noise variance."""

    t: float
    wz: float
    var: float
    source: str = "python"


class InputConsumer(Protocol):
    """What the inputs go to (the fusion glue)."""

    def odom(self, o: Odometry) -> bool: ...

    def imu(self, g: GyroRate) -> bool: ...


def _number(v: Any, name: str, limit: float = MAX_SPEED) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise InputError(f'"{name}" must be a number, got {_show(v)}')
    f = float(v)
    if not math.isfinite(f):
        raise InputError(f'"{name}" must be finite')
    if abs(f) > limit:
        raise InputError(f'"{name}" = {f:g} is beyond {limit:g}')
    return f


def _show(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 30 else text[:27] + "..."


class Inputs:
    """Validates, time-checks and counts robot inputs, then hands them to the consumer."""

    def __init__(self, cfg: InputsConfig, now: Callable[[], float],
                 consumer: InputConsumer | None = None) -> None:
        self.cfg = cfg
        self.now = now
        self.consumer = consumer
        self.counts: dict[str, int] = {
            "odom": 0, "imu": 0, FUTURE: 0, TOO_OLD: 0, DISABLED: 0, "malformed": 0,
        }
        self.last_odom: float = -math.inf  # host time of the newest fused odometry
        self.last_imu: float = -math.inf
        self._warned: set[str] = set()

    # ------------------------------------------------------------------ entry points
    def submit_odom(self, t: float, v: float | None = None, w: float | None = None, *,
                    left: float | None = None, right: float | None = None,
                    source: str = "python") -> str:
        """One odometry sample (v, w) or (left, right); returns fused/future/too_old/disabled.

        InputError if a value is missing or not a finite number.
        """
        if not self.cfg.enabled:
            self.counts[DISABLED] += 1
            return DISABLED
        try:
            o = self._odometry(t, v, w, left, right, source)
        except InputError:
            self.counts["malformed"] += 1
            raise
        verdict = self._when(o.t, "odometry", source)
        if verdict != FUSED:
            return verdict
        fused = self.consumer.odom(o) if self.consumer is not None else True
        if not fused:
            self.counts[TOO_OLD] += 1
            return TOO_OLD
        self.counts["odom"] += 1
        self.last_odom = max(self.last_odom, o.t)
        return FUSED

    def submit_imu(self, t: float, wz: float, *, source: str = "python") -> str:
        """One gyro yaw rate; returns fused/future/too_old/disabled (InputError if malformed)."""
        if not self.cfg.enabled:
            self.counts[DISABLED] += 1
            return DISABLED
        try:
            g = GyroRate(_number(t, "time", 1e12), _number(wz, "wz"),
                         self.cfg.gyro_sigma**2, source)
        except InputError:
            self.counts["malformed"] += 1
            raise
        verdict = self._when(g.t, "gyro", source)
        if verdict != FUSED:
            return verdict
        fused = self.consumer.imu(g) if self.consumer is not None else True
        if not fused:
            self.counts[TOO_OLD] += 1
            return TOO_OLD
        self.counts["imu"] += 1
        self.last_imu = max(self.last_imu, g.t)
        return FUSED

    def submit_json(self, kind: str, arg: Any, source: str = "socket") -> str:
        """The socket's ``?ODOM=`` / ``?IMU=`` argument (a JSON object); InputError if bad."""
        if not isinstance(arg, dict):
            self.counts["malformed"] += 1
            raise InputError(f"?{kind} wants a JSON object, e.g. " + (
                '?ODOM={"time":1700000000.02,"v":0.5,"w":0.1}' if kind == "ODOM"
                else '?IMU={"time":1700000000.02,"wz":0.1}'))
        allowed = {"class", "time", "v", "w", "left", "right"} if kind == "ODOM" else \
            {"class", "time", "wz"}
        extra = sorted(set(arg) - allowed)
        if extra:
            self.counts["malformed"] += 1
            raise InputError(f'?{kind}: unknown field "{_clip(extra[0])}"')
        if "time" not in arg:
            self.counts["malformed"] += 1
            raise InputError(f'?{kind}: "time" is missing (the measurement time, host Unix s)')
        if kind == "IMU":
            if "wz" not in arg:
                self.counts["malformed"] += 1
                raise InputError('?IMU: "wz" is missing (yaw rate, rad/s)')
            return self.submit_imu(arg["time"], arg["wz"], source=source)
        return self.submit_odom(arg["time"], arg.get("v"), arg.get("w"), left=arg.get("left"),
                                right=arg.get("right"), source=source)

    # ------------------------------------------------------------------ helpers
    def _odometry(self, t: Any, v: Any, w: Any, left: Any, right: Any,
                  source: str) -> Odometry:
        cfg = self.cfg
        tt = _number(t, "time", 1e12)
        wheels = left is not None or right is not None
        if wheels and (v is not None or w is not None):
            raise InputError('odometry takes either "v" and "w" or "left" and "right", not both')
        if wheels:
            if left is None or right is None:
                raise InputError('odometry needs both "left" and "right" wheel speeds')
            if cfg.track is None:
                raise InputError('"left"/"right" need inputs.track (the wheel track, grid '
                                 'units) in the config; or send "v" and "w"')
            vl, vr = _number(left, "left"), _number(right, "right")
            vv, ww = 0.5 * (vl + vr), (vr - vl) / cfg.track
        else:
            if v is None or w is None:
                raise InputError('odometry needs "v" (grid units/s) and "w" (rad/s)')
            vv, ww = _number(v, "v"), _number(w, "w")
        var_v, var_w, cov = self.odom_noise(vv, ww)
        return Odometry(tt, vv, ww, var_v, var_w, cov, source)

    def odom_noise(self, v: float, w: float) -> tuple[float, float, float]:
        """(var v, var w, cov v w) of one sample: each wheel's speed has sigma slip x |speed|
        + v_sigma; without a track width the yaw rate has slip x |w| + w_sigma."""
        cfg = self.cfg
        if cfg.track is not None:
            half = 0.5 * cfg.track * w
            sl = cfg.slip * abs(v - half) + cfg.v_sigma
            sr = cfg.slip * abs(v + half) + cfg.v_sigma
            var_v = 0.25 * (sl * sl + sr * sr)
            var_w = (sl * sl + sr * sr) / (cfg.track * cfg.track)
            cov = 0.5 * (sr * sr - sl * sl) / cfg.track
            return var_v, var_w, cov
        sv = cfg.slip * abs(v) + cfg.v_sigma
        sw = cfg.slip * abs(w) + cfg.w_sigma
        return sv * sv, sw * sw, 0.0

    def _when(self, t: float, what: str, source: str) -> str:
        now = self.now()
        if t > now + self.cfg.future_s:
            self.counts[FUTURE] += 1
            self._warn_once(FUTURE, "%s from %s is %.3f s in the future of the host clock: not "
                            "fused (counted as future in ?INPUTS; is the robot's clock synced "
                            "to this host, e.g. by chrony?)", what, source, t - now)
            return FUTURE
        if t < now - self.cfg.lag_s:
            self.counts[TOO_OLD] += 1
            self._warn_once(TOO_OLD, "%s from %s is %.3f s old, more than inputs.lag_s = %g: "
                            "not fused (counted as too_old in ?INPUTS)", what, source, now - t,
                            self.cfg.lag_s)
            return TOO_OLD
        return FUSED

    def _warn_once(self, kind: str, msg: str, *args: Any) -> None:
        if kind not in self._warned:
            self._warned.add(kind)
            log.warning(msg, *args)

    def info(self) -> dict[str, Any]:
        """The ``?INPUTS`` report: whether inputs are on, the counters, the newest times."""
        d: dict[str, Any] = {"enabled": self.cfg.enabled, "lag_s": self.cfg.lag_s,
                             **self.counts}
        d["last_odom"] = round(self.last_odom, 6) if math.isfinite(self.last_odom) else None
        d["last_imu"] = round(self.last_imu, 6) if math.isfinite(self.last_imu) else None
        extra = getattr(self.consumer, "inputs_info", None)
        if extra is not None:
            d.update(extra())
        return d


def _clip(text: str, n: int = 30) -> str:
    return text if len(text) <= n else text[:n] + "..."

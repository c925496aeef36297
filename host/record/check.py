"""Re-run the estimator over a recording and compare with the poses it recorded.

The recorded bearings (``/bearings``: exactly what the fusion glue was given) go through a fresh
``host.daemon.fusion.Fusion`` built from the recorded configuration, in file order. Every pose it
publishes is compared with the next recorded estimate (``/pose/state``; stale heartbeats that
re-issue an old estimate are skipped): time, state, covariance, chosen pair and S. The first
field that differs by more than the tolerance is named.
"""

from __future__ import annotations

import base64
import binascii
import math
from dataclasses import dataclass, field
from typing import Any

from host.daemon.buscore import Bearing
from host.daemon.fusion import Fusion
from host.daemon.inputs import GyroRate, Odometry
from host.daemon.sinks import Pose, Sink
from host.record import schemas as S
from host.record.reader import Recording, RecordingError
from host.record.session import config_from_session
from protocol.frames import FrameDecoder
from protocol.messages import POLL

TOLERANCE = 1e-9
STATE_FIELDS = ("time", "x", "y", "vx", "vy")


class _Collect(Sink):
    def __init__(self) -> None:
        self.poses: list[Pose] = []

    def pose(self, pose: Pose) -> None:
        self.poses.append(pose)


@dataclass
class CheckResult:
    """What the check compared and the first difference (None when everything matched)."""

    bearings: int = 0
    recorded: int = 0
    replayed: int = 0
    compared: int = 0
    max_abs_diff: float = 0.0
    first_difference: str | None = None
    poses: list[Pose] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.first_difference is None


def is_heartbeat(state: dict[str, Any], prev: dict[str, Any] | None) -> bool:
    """A recorded pose that re-issues the previous estimate (stale heartbeat, restamp)."""
    if state.get("reissue") is not None:
        return bool(state["reissue"])
    if prev is None:
        return False
    return all(state.get(k) == prev.get(k) for k in STATE_FIELDS) and state.get("cov") == \
        prev.get("cov")


def recorded_estimates(rec: Recording) -> list[dict[str, Any]]:
    """The recorded /pose/state messages that carry a fresh estimate, in order."""
    out: list[dict[str, Any]] = []
    prev: dict[str, Any] | None = None
    for m in rec.topic(S.T_POSE_STATE):
        if not is_heartbeat(m.data, prev):
            out.append(m.data)
        prev = m.data
    return out


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def _diff(a: float, b: float) -> float:
    if math.isnan(a) and math.isnan(b):
        return 0.0
    if a == b:  # also equal infinities
        return 0.0
    return abs(a - b)


def compare(recorded: dict[str, Any], pose: Pose, k: int, tol: float) -> tuple[float, str | None]:
    """(largest difference, description of the first one beyond tol or None)."""
    got: dict[str, float] = {"time": pose.time, "x": pose.x, "y": pose.y, "vx": pose.vx,
                             "vy": pose.vy}
    worst = 0.0
    first: str | None = None
    where = f"pose {k + 1} (seq {recorded.get('seq')}, t={recorded.get('time')!r})"
    for name in STATE_FIELDS:
        d = _diff(_num(recorded.get(name)), float(got[name]))
        worst = max(worst, d)
        if d > tol and first is None:
            first = (f"{where}: {name} recorded {recorded.get(name)!r}, replayed "
                     f"{got[name]!r} (diff {d:.3g})")
    cov = [float(c) for row in pose.cov for c in row]
    rcov = recorded.get("cov") or []
    for j, (a, b) in enumerate(zip(rcov, cov, strict=False)):
        d = _diff(_num(a), b)
        worst = max(worst, d)
        if d > tol and first is None:
            first = (f"{where}: cov[{j // 4}][{j % 4}] recorded {a!r}, replayed {b!r} "
                     f"(diff {d:.3g})")
    rh, gh = recorded.get("heading"), getattr(pose, "heading", None)
    if (rh is None) != (gh is None):
        if first is None:
            first = f"{where}: heading recorded {rh!r}, replayed {gh!r}"
    elif rh is not None and gh is not None:
        for name, a, b in (("heading", rh, gh),
                           ("heading_sigma", recorded.get("heading_sigma"), pose.heading_sigma)):
            d = _diff(_num(a), float(b) if b is not None else math.nan)
            worst = max(worst, d)
            if d > tol and first is None:
                first = f"{where}: {name} recorded {a!r}, replayed {b!r} (diff {d:.3g})"
    rpair = recorded.get("pair")
    gpair = list(pose.pair) if pose.pair is not None else None
    if rpair != gpair and first is None:
        first = f"{where}: pair recorded {rpair}, replayed {gpair}"
    rs, gs = recorded.get("S"), pose.S
    if (rs is None) != (gs is None):
        if first is None:
            first = f"{where}: S recorded {rs!r}, replayed {gs!r}"
    elif rs is not None and gs is not None:
        d = _diff(float(rs), float(gs))
        worst = max(worst, d)
        if d > tol * max(1.0, abs(float(rs))) and first is None:
            first = f"{where}: S recorded {rs!r}, replayed {gs!r} (diff {d:.3g})"
    return worst, first


def robot_input(topic: str, d: dict[str, Any]) -> Odometry | GyroRate | None:
    """The recorded odometry / gyro sample of a message (None for other topics)."""
    if topic == S.T_ODOM:
        return Odometry(t=float(d["t"]), v=float(d["v"]), w=float(d["w"]),
                        var_v=float(d["var_v"]), var_w=float(d["var_w"]),
                        cov_vw=float(d["cov_vw"]), source=str(d.get("source", "recording")))
    if topic == S.T_IMU:
        return GyroRate(t=float(d["t"]), wz=float(d["wz"]), var=float(d["var"]),
                        source=str(d.get("source", "recording")))
    return None


def feed_input(fusion: Fusion, inp: Odometry | GyroRate) -> None:
    """A recorded input into the glue, as host.daemon.inputs handed it over live."""
    if isinstance(inp, Odometry):
        fusion.odom(inp)
    else:
        fusion.imu(inp)


def _polls(rec: Recording) -> bool:
    """Did the host send a POLL (protocol v2) in the recording?"""
    dec = FrameDecoder()
    for m in rec.topic(S.T_FRAMES):
        if m.data.get("dir") == "tx":
            try:
                data = base64.b64decode(m.data.get("data", ""), validate=True)
            except (binascii.Error, ValueError, TypeError):
                continue  # the replay of the frames says so; here it only is no POLL
            if any(f.kind == POLL for f in dec.feed(data)):
                return True
    return False


def replay_bearings(rec: Recording) -> tuple[list[Pose], int]:
    """Run the recorded bearings through a fresh Fusion; (poses published, bearings fed)."""
    try:
        cfg = config_from_session(rec.session)
    except (KeyError, TypeError, ValueError) as err:
        raise RecordingError(f"{rec.path}: the session record has no usable configuration "
                             f"({type(err).__name__}: {err})") from err
    sink = _Collect()
    clock = {"t": 0.0}
    fusion = Fusion(cfg, sink, now=lambda: clock["t"])
    if cfg.estimator.publish == "cycle" and S.T_CYCLES not in rec.topics and _polls(rec):
        raise RecordingError(
            f"{rec.path}: recorded before {S.T_CYCLES} (optiloc "
            f"{rec.metadata.get('optiloc_version', '?')}): its poses, one per POLL, cannot be "
            f"checked from its bearings alone; replay its bus frames instead "
            f"(host-replay {rec.path})")
    n = 0
    for m in rec.messages:
        if m.topic == S.T_CYCLES:  # a POLL's mark, as live (one pose per POLL)
            clock["t"] = float(m.data["t"])
            fusion.cycle(bool(m.data["begins"]))
            continue
        if m.topic in (S.T_ODOM, S.T_IMU):
            inp = robot_input(m.topic, m.data)
            assert inp is not None
            feed_input(fusion, inp)
            continue
        if m.topic != S.T_BEARINGS:
            continue
        d = m.data
        clock["t"] = m.log_time * 1e-9
        info = d.get("info") or {}
        b = Bearing(address=int(d["node"]), index=int(d["beacon"]), t=float(d["t"]),
                    theta=float(d["theta"]), rx_mono=float(info.get("rx_mono", 0.0)),
                    quality=int(info.get("quality", 0)), amplitude=int(info.get("amplitude", 0)))
        if not 0 <= b.index < len(cfg.beacons):
            raise RecordingError(f"{rec.path}: bearing from beacon index {b.index}, but the "
                                 f"recorded configuration has {len(cfg.beacons)} beacons")
        fusion.bearing(b)
        n += 1
    return sink.poses, n


def check_recording(rec: Recording, tol: float = TOLERANCE) -> CheckResult:
    """Compare the replayed estimates with the recorded ones."""
    recorded = recorded_estimates(rec)
    poses, n = replay_bearings(rec)
    res = CheckResult(bearings=n, recorded=len(recorded), replayed=len(poses), poses=poses)
    for k, (r, p) in enumerate(zip(recorded, poses, strict=False)):
        worst, first = compare(r, p, k, tol)
        res.compared += 1
        res.max_abs_diff = max(res.max_abs_diff, worst)
        if first is not None and res.first_difference is None:
            res.first_difference = first
    if rec.truncated and len(poses) > len(recorded):
        # the cut lost the last chunk: its bearings' poses may have been in the next one
        del poses[len(recorded):]
        res.replayed = len(poses)
    if res.first_difference is None and len(recorded) != len(poses):
        k = min(len(recorded), len(poses))
        if len(recorded) > len(poses):
            r = recorded[k]
            res.first_difference = (f"pose {k + 1} (seq {r.get('seq')}, t={r.get('time')!r}) "
                                    f"was recorded but the replay produced no pose for it "
                                    f"({len(recorded)} recorded, {len(poses)} replayed)")
        else:
            p = poses[k]
            res.first_difference = (f"pose {k + 1} (t={p.time!r}) was produced by the replay "
                                    f"but not recorded ({len(recorded)} recorded, "
                                    f"{len(poses)} replayed)")
    return res

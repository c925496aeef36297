"""The ROS 2 messages optiloc publishes and reads, as Cyclone DDS types stock ROS 2 matches.

Each class is a final IDL struct named as rosidl_dds names it (``geometry_msgs::msg::dds_::
Pose_``), so it serialises as plain XCDR1 (encapsulation ``00 01 00 00``), byte for byte what
rmw_cyclonedds and rmw_fastrtps send (tests hold it against mcap_ros2's serializer). Layouts
are common_interfaces', the same on Humble and Jazzy.

The builders turn a daemon ``Pose`` into ROS conventions (REP 103/105): metres (grid units x
``grid_unit_m``), frame ``map``, the covariance 6x6 row-major over (x, y, z, roll, pitch, yaw).
z, roll and pitch are fixed at 0 for a robot on the floor (variance 0, as amcl reports them);
yaw carries the heading's variance when the estimator has a heading and ``UNKNOWN_VAR`` (1e6 rad^2)
otherwise, with the identity quaternion.
"""

import math  # no `from __future__ import annotations`: the IDL types are read at run time
import struct
from dataclasses import dataclass, field
from typing import Any

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int32, sequence, uint8, uint32

#: Variance given to a dimension the estimator knows nothing about (yaw without a heading).
UNKNOWN_VAR = 1e6
#: diagnostic_msgs/DiagnosticStatus levels.
OK, WARN, ERROR, STALE = 0, 1, 2, 3


def _zeros36() -> list[float]:
    return [0.0] * 36


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=_zeros36)


@dataclass
class PoseWithCovarianceStamped(
        IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovarianceStamped_"):
    header: Header = field(default_factory=Header)
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)


@dataclass
class PoseArray(IdlStruct, typename="geometry_msgs::msg::dds_::PoseArray_"):
    header: Header = field(default_factory=Header)
    poses: sequence[Pose] = field(default_factory=list)


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = field(default_factory=_zeros36)


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str = ""
    value: str = ""


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: uint8 = 0  # IDL octet (ROS `byte`)
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue] = field(default_factory=list)


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header = field(default_factory=Header)
    status: sequence[DiagnosticStatus] = field(default_factory=list)


#: ROS type name of each class (for the type hash and the tests).
ROS_TYPES: dict[type, str] = {
    PoseWithCovarianceStamped: "geometry_msgs/msg/PoseWithCovarianceStamped",
    PoseArray: "geometry_msgs/msg/PoseArray",
    Odometry: "nav_msgs/msg/Odometry",
    DiagnosticArray: "diagnostic_msgs/msg/DiagnosticArray",
}


# ---------------------------------------------------------------------------- builders

def stamp_ints(t: float) -> tuple[int, int]:
    """(sec, nanosec) of Unix seconds (nanoseconds rounded, sec clamped to int32)."""
    sec, nsec = divmod(int(round(t * 1e9)), 1_000_000_000)
    return max(-(1 << 31), min((1 << 31) - 1, sec)), nsec


def stamp(t: float) -> Time:
    """builtin_interfaces/Time of Unix seconds (nanoseconds rounded)."""
    sec, nsec = stamp_ints(t)
    return Time(sec=sec, nanosec=nsec)


def stamp_seconds(t: Time) -> float:
    return t.sec + t.nanosec * 1e-9


def yaw_quaternion(yaw: float) -> Quaternion:
    """The rotation about +z by ``yaw`` (rad, CCW from +x)."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def quaternion_yaw(q: Quaternion) -> float:
    """Yaw (rad) of a quaternion (REP 103 ZYX)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _num(v: Any, default: float = 0.0) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return default
    return f if math.isfinite(f) else default


def _pose_fields(pose: Any, g: float) -> tuple[tuple[int, int], tuple[float, ...], list[float]]:
    """((sec, nanosec), position + orientation (7 doubles), covariance (36)) of a daemon pose.
    Plain numbers: building the binding's IdlStruct objects costs ~10 us each."""
    if not (math.isfinite(pose.x) and math.isfinite(pose.y) and math.isfinite(pose.time)):
        raise ValueError("a pose without a finite position or time")
    c = pose.cov
    cov = [0.0] * 36
    cov[0] = _num(c[0][0] * g * g, UNKNOWN_VAR)  # (c * g) * g: the socket's metres, exactly
    cov[1] = _num(c[0][1] * g * g)
    cov[6] = _num(c[1][0] * g * g)
    cov[7] = _num(c[1][1] * g * g, UNKNOWN_VAR)
    heading = getattr(pose, "heading", None)
    qz, qw = 0.0, 1.0
    cov[35] = UNKNOWN_VAR
    if heading is not None and math.isfinite(heading):
        qz, qw = math.sin(heading / 2.0), math.cos(heading / 2.0)
        sigma = getattr(pose, "heading_sigma", None)
        if sigma is not None and math.isfinite(sigma):
            cov[35] = float(sigma) ** 2
    return stamp_ints(pose.time), (pose.x * g, pose.y * g, 0.0, 0.0, 0.0, qz, qw), cov


def pose_message(pose: Any, grid_unit_m: float, frame_id: str = "map"
                 ) -> PoseWithCovarianceStamped:
    """geometry_msgs/PoseWithCovarianceStamped of a daemon ``Pose`` (metres, REP 103).

    ValueError if the position is not finite (no such pose is published); a covariance entry
    that is not finite becomes "unknown" (UNKNOWN_VAR on the diagonal, 0 off it)."""
    (sec, nsec), (x, y, z, qx, qy, qz, qw), cov = _pose_fields(pose, grid_unit_m)
    return PoseWithCovarianceStamped(
        header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame_id),
        pose=PoseWithCovariance(
            pose=Pose(position=Point(x=x, y=y, z=z),
                      orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
            covariance=cov))


_POSE_STRUCTS: dict[str, tuple[struct.Struct, bytes]] = {}


def _pose_struct(frame_id: str) -> tuple[struct.Struct, bytes]:
    """The whole sample's layout for one frame_id, made once: (Struct, the NUL-ended name)."""
    got = _POSE_STRUCTS.get(frame_id)
    if got is None:
        name = frame_id.encode() + b"\0"
        pad = -(12 + len(name)) % 8  # the doubles align to 8 from the payload's start
        got = (struct.Struct(f"<4siII{len(name)}s{pad}x43d"), name)
        _POSE_STRUCTS[frame_id] = got
    return got


def pose_bytes(pose: Any, grid_unit_m: float, frame_id: str = "map") -> bytes:
    """The XCDR1 bytes of ``pose_message(...)``, packed directly by one Struct made once per
    frame_id: the binding's generic serializer costs ~0.3 ms a pose on this machine, this a few
    us (the daemon's pose rate times that is the sink's CPU). Tests hold it byte for byte
    against the binding's and mcap_ros2's serializers. Layout: encapsulation 00 01 00 00;
    int32 sec, uint32 nanosec; uint32 len(frame_id)+1, the bytes and a NUL; padding to 8
    (from the payload's start); 43 doubles (position, orientation, covariance)."""
    (sec, nsec), pose7, cov = _pose_fields(pose, grid_unit_m)
    st, name = _pose_struct(frame_id)
    return st.pack(b"\x00\x01\x00\x00", sec, nsec, len(name), name, *pose7, *cov)


class Preencoded(PoseWithCovarianceStamped):
    """A PoseWithCovarianceStamped that the writer takes as it is (``serialize`` returns the
    bytes ``pose_bytes`` made): ``DataWriter.write`` checks the type, then serialises."""

    def __init__(self, data: bytes) -> None:  # noqa: D107 - no fields: the bytes are the sample
        self._data = data

    def serialize(self, buffer: Any = None, endianness: Any = None,
                  use_version_2: bool | None = None) -> bytes:
        return self._data


def beacons_message(beacons: Any, grid_unit_m: float, t: float, frame_id: str = "map"
                    ) -> PoseArray:
    """geometry_msgs/PoseArray of the configured beacons, in config order: position (m) and
    the stepper frame's zero direction (the heading offset) as the orientation."""
    g = grid_unit_m
    return PoseArray(header=Header(stamp=stamp(t), frame_id=frame_id), poses=[
        Pose(position=Point(x=b.position[0] * g, y=b.position[1] * g, z=0.0),
             orientation=yaw_quaternion(b.heading_rad)) for b in beacons])


def _text(v: Any) -> str:
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else "nan"
    if isinstance(v, bool):
        return "true" if v else "false"
    return "" if v is None else str(v)


def node_status(node: dict[str, Any], prefix: str) -> DiagnosticStatus:
    """DiagnosticStatus of one ``?NODES`` entry: OK tracking, WARN online but not tracking,
    ERROR offline."""
    online = bool(node.get("online"))
    state = node.get("state") or ""
    if not online:
        level, msg = ERROR, f"offline ({node.get('phase') or 'never seen'})"
    elif state == "TRACKING":
        level, msg = OK, "tracking"
    else:
        level, msg = WARN, (state or "online").lower()
    addr = node.get("address")
    values = [KeyValue(key=str(k), value=_text(v)) for k, v in node.items()
              if not isinstance(v, dict | list)]
    return DiagnosticStatus(level=level, name=f"{prefix}node {addr}", message=msg,
                            hardware_id=f"optiloc-node-{addr}", values=values)


def estimator_status(pose: Any, prefix: str) -> DiagnosticStatus:
    """DiagnosticStatus of the estimator: OK / WARN degraded / STALE (or no pose yet)."""
    if pose is None:
        return DiagnosticStatus(level=STALE, name=f"{prefix}estimator", message="no pose yet",
                                hardware_id="optiloc")
    level = {"ok": OK, "degraded": WARN}.get(pose.status, STALE)
    values = [KeyValue(key=k, value=_text(getattr(pose, k, None)))
              for k in ("seq", "method", "status", "age", "S")]
    values.append(KeyValue(key="beacons", value=",".join(str(b) for b in pose.beacons)))
    return DiagnosticStatus(level=level, name=f"{prefix}estimator", message=pose.status,
                            hardware_id="optiloc", values=values)


def odometry_input(msg: Odometry) -> tuple[float, float, float]:
    """(t, v, w) of a nav_msgs/Odometry: its stamp (s), forward speed (m/s, the body-frame
    twist's linear x) and yaw rate (rad/s)."""
    tw = msg.twist.twist
    return stamp_seconds(msg.header.stamp), float(tw.linear.x), float(tw.angular.z)

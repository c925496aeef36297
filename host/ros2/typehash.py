"""RIHS01 type hashes of the ROS 2 messages optiloc speaks, computed the way rosidl does.

Since Iron, a ROS 2 endpoint announces ``typehash=RIHS01_<sha256>;`` in its USER_DATA. DDS RMWs
use it only for graph information (``ros2 topic info -v``), never for matching; rmw_zenoh puts it
in the data key, so it must be exact. The hash is REP-2011's: SHA-256 of the JSON text of the
type's full description (the type and every type it refers to, sorted by name; field default
values left out), written with ``", "`` and ``": "`` separators and keys in the order below
(rosidl_generator_type_description ``calculate_type_hash``).

Each field is ``(name, type_id, capacity, nested type name)``: type ids are
type_description_interfaces/FieldType's (nested 1, uint8/byte 3/16, int32 6, uint32 7, double 11,
string 17; +48 for a fixed array, +144 for an unbounded sequence). The descriptions here are the
common_interfaces ones, the same on Humble and Jazzy; tests check the published hashes.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

NESTED = 1
BYTE = 16
UINT8 = 3
INT32 = 6
UINT32 = 7
DOUBLE = 11
STRING = 17
ARRAY = 48  # fixed-size array offset
SEQUENCE = 144  # unbounded sequence offset

#: name -> fields (name, type id, capacity, nested type name), in the .msg's order.
TYPES: dict[str, tuple[tuple[str, int, int, str], ...]] = {
    "builtin_interfaces/msg/Time": (
        ("sec", INT32, 0, ""), ("nanosec", UINT32, 0, "")),
    "std_msgs/msg/Header": (
        ("stamp", NESTED, 0, "builtin_interfaces/msg/Time"), ("frame_id", STRING, 0, "")),
    "geometry_msgs/msg/Point": (
        ("x", DOUBLE, 0, ""), ("y", DOUBLE, 0, ""), ("z", DOUBLE, 0, "")),
    "geometry_msgs/msg/Vector3": (
        ("x", DOUBLE, 0, ""), ("y", DOUBLE, 0, ""), ("z", DOUBLE, 0, "")),
    "geometry_msgs/msg/Quaternion": (
        ("x", DOUBLE, 0, ""), ("y", DOUBLE, 0, ""), ("z", DOUBLE, 0, ""), ("w", DOUBLE, 0, "")),
    "geometry_msgs/msg/Pose": (
        ("position", NESTED, 0, "geometry_msgs/msg/Point"),
        ("orientation", NESTED, 0, "geometry_msgs/msg/Quaternion")),
    "geometry_msgs/msg/PoseWithCovariance": (
        ("pose", NESTED, 0, "geometry_msgs/msg/Pose"),
        ("covariance", DOUBLE + ARRAY, 36, "")),
    "geometry_msgs/msg/PoseWithCovarianceStamped": (
        ("header", NESTED, 0, "std_msgs/msg/Header"),
        ("pose", NESTED, 0, "geometry_msgs/msg/PoseWithCovariance")),
    "geometry_msgs/msg/PoseArray": (
        ("header", NESTED, 0, "std_msgs/msg/Header"),
        ("poses", NESTED + SEQUENCE, 0, "geometry_msgs/msg/Pose")),
    "geometry_msgs/msg/Twist": (
        ("linear", NESTED, 0, "geometry_msgs/msg/Vector3"),
        ("angular", NESTED, 0, "geometry_msgs/msg/Vector3")),
    "geometry_msgs/msg/TwistWithCovariance": (
        ("twist", NESTED, 0, "geometry_msgs/msg/Twist"),
        ("covariance", DOUBLE + ARRAY, 36, "")),
    "nav_msgs/msg/Odometry": (
        ("header", NESTED, 0, "std_msgs/msg/Header"), ("child_frame_id", STRING, 0, ""),
        ("pose", NESTED, 0, "geometry_msgs/msg/PoseWithCovariance"),
        ("twist", NESTED, 0, "geometry_msgs/msg/TwistWithCovariance")),
    "diagnostic_msgs/msg/KeyValue": (
        ("key", STRING, 0, ""), ("value", STRING, 0, "")),
    "diagnostic_msgs/msg/DiagnosticStatus": (
        ("level", BYTE, 0, ""), ("name", STRING, 0, ""), ("message", STRING, 0, ""),
        ("hardware_id", STRING, 0, ""),
        ("values", NESTED + SEQUENCE, 0, "diagnostic_msgs/msg/KeyValue")),
    "diagnostic_msgs/msg/DiagnosticArray": (
        ("header", NESTED, 0, "std_msgs/msg/Header"),
        ("status", NESTED + SEQUENCE, 0, "diagnostic_msgs/msg/DiagnosticStatus")),
}


def _individual(name: str) -> dict[str, Any]:
    return {"type_name": name, "fields": [
        {"name": f, "type": {"type_id": tid, "capacity": cap, "string_capacity": 0,
                             "nested_type_name": nested}}
        for f, tid, cap, nested in TYPES[name]]}


def description(name: str) -> dict[str, Any]:
    """The full type description (without default values) of ``pkg/msg/Name``."""
    refs: set[str] = set()
    todo = [n for *_, n in TYPES[name] if n]
    while todo:
        t = todo.pop()
        if t not in refs:
            refs.add(t)
            todo.extend(n for *_, n in TYPES[t] if n)
    return {"type_description": _individual(name),
            "referenced_type_descriptions": [_individual(t) for t in sorted(refs)]}


def type_hash(name: str) -> str:
    """``RIHS01_<hex>`` of ``pkg/msg/Name`` (REP-2011)."""
    text = json.dumps(description(name), ensure_ascii=True, allow_nan=False, indent=None,
                      separators=(", ", ": "), sort_keys=False)
    return "RIHS01_" + hashlib.sha256(text.encode("utf-8")).hexdigest()


def dds_type_name(name: str) -> str:
    """``geometry_msgs/msg/Pose`` -> ``geometry_msgs::msg::dds_::Pose_`` (rosidl_dds)."""
    pkg, kind, base = name.split("/")
    return f"{pkg}::{kind}::dds_::{base}_"

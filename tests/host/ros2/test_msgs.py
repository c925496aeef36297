"""ROS 2 messages byte for byte as stock ROS 2 encodes them; type hashes as rosidl publishes
them; a daemon Pose in ROS conventions (metres, map, 6x6 covariance, yaw)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

pytest.importorskip("cyclonedds")
mcap_dynamic = pytest.importorskip("mcap_ros2._dynamic")

from host.daemon.config import BeaconConfig  # noqa: E402
from host.daemon.sinks import Pose  # noqa: E402
from host.ros2 import msgs  # noqa: E402
from host.ros2.typehash import dds_type_name, type_hash  # noqa: E402
from tests.host.ros2.rosmsgs import SCHEMAS  # noqa: E402

#: From rosidl-generated headers (``<type>__TYPE_HASH``) of Humble/Jazzy-era builds.
PUBLISHED = {
    "geometry_msgs/msg/PoseWithCovarianceStamped":
        "26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e",
    "nav_msgs/msg/Odometry": "3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "diagnostic_msgs/msg/DiagnosticArray":
        "5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e",
    "geometry_msgs/msg/PoseArray":
        "af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0",
    "builtin_interfaces/msg/Time":
        "b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
    "geometry_msgs/msg/Point": "6963084842a9b04494d6b2941d11444708d892da2f4b09843b9c43f42a7f6881",
    "geometry_msgs/msg/Vector3":
        "cc12fe83e4c02719f1ce8070bfd14aecd40f75a96696a67a2a1f37f7dbb0765d",
}


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_type_hash_is_the_published_one(name):
    assert type_hash(name) == "RIHS01_" + PUBLISHED[name]


def test_dds_type_names_follow_rosidl_dds():
    assert dds_type_name("geometry_msgs/msg/PoseWithCovarianceStamped") == \
        "geometry_msgs::msg::dds_::PoseWithCovarianceStamped_"
    for cls, ros in msgs.ROS_TYPES.items():
        assert cls.__idl_typename__ == dds_type_name(ros).replace("::", ".") or \
            cls.__idl_typename__ == dds_type_name(ros)


def _encode(ros_type: str, d: dict) -> bytes:
    enc = mcap_dynamic.serialize_dynamic(ros_type, SCHEMAS[ros_type])
    return bytes(enc[ros_type](d))


def _pose(**kw) -> Pose:
    base = dict(seq=7, time=1765900000.123456789, x=1.25, y=-2.5, vx=0.1, vy=0.2,
                cov=[[0.01, 0.002, 0.0, 0.0], [0.002, 0.03, 0.0, 0.0],
                     [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
                method="mins-fixed", status="ok", age=0.01)
    base.update(kw)
    return Pose(**base)


def test_pose_bytes_equal_mcap_ros2_serializer():
    m = msgs.pose_message(_pose(), 0.23)
    d = {"header": {"stamp": {"sec": m.header.stamp.sec, "nanosec": m.header.stamp.nanosec},
                    "frame_id": "map"},
         "pose": {"pose": {"position": {"x": m.pose.pose.position.x,
                                        "y": m.pose.pose.position.y, "z": 0.0},
                           "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                  "covariance": list(m.pose.covariance)}}
    ours = m.serialize()
    assert ours[:4] == b"\x00\x01\x00\x00"  # CDR_LE, XCDR1: what rmw sends
    assert len(ours) == 364  # ROS2.md A1: 364 bytes with frame_id "map"
    assert ours == _encode("geometry_msgs/msg/PoseWithCovarianceStamped", d)


def test_pose_array_bytes_equal_mcap_ros2_serializer():
    beacons = (BeaconConfig(1, (-3.0, -3.0), 0.5), BeaconConfig(7, (0.0, 2.0), -1.0))
    m = msgs.beacons_message(beacons, 0.23, 12.5, "map")
    d = {"header": {"stamp": {"sec": 12, "nanosec": 500_000_000}, "frame_id": "map"},
         "poses": [{"position": {"x": p.position.x, "y": p.position.y, "z": 0.0},
                    "orientation": {"x": 0.0, "y": 0.0, "z": p.orientation.z,
                                    "w": p.orientation.w}} for p in m.poses]}
    assert m.serialize() == _encode("geometry_msgs/msg/PoseArray", d)
    assert [msgs.quaternion_yaw(p.orientation) for p in m.poses] == pytest.approx([0.5, -1.0])


def test_diagnostics_bytes_equal_mcap_ros2_serializer():
    node = {"address": 2, "online": True, "state": "LOST", "frames": 10, "drift": 1.5,
            "nested": {"x": 1}}
    st = msgs.node_status(node, "site_a/")
    m = msgs.DiagnosticArray(header=msgs.Header(stamp=msgs.Time(3, 4), frame_id=""),
                             status=[st, msgs.estimator_status(None, "site_a/")])
    d = {"header": {"stamp": {"sec": 3, "nanosec": 4}, "frame_id": ""},
         "status": [{"level": s.level, "name": s.name, "message": s.message,
                     "hardware_id": s.hardware_id,
                     "values": [{"key": kv.key, "value": kv.value} for kv in s.values]}
                    for s in m.status]}
    assert m.serialize() == _encode("diagnostic_msgs/msg/DiagnosticArray", d)
    assert st.level == msgs.WARN and st.name == "site_a/node 2" and st.message == "lost"
    assert "nested" not in {kv.key for kv in st.values}
    assert msgs.node_status({"address": 1, "online": False}, "").level == msgs.ERROR
    assert msgs.node_status({"address": 1, "online": True, "state": "TRACKING"},
                            "").level == msgs.OK


def test_odometry_decodes_from_mcap_ros2_bytes():
    z36 = [0.0] * 36
    d = {"header": {"stamp": {"sec": 100, "nanosec": 250_000_000}, "frame_id": "odom"},
         "child_frame_id": "base_link",
         "pose": {"pose": {"position": {"x": 1.0, "y": 2.0, "z": 0.0},
                           "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                  "covariance": z36},
         "twist": {"twist": {"linear": {"x": 0.4, "y": 0.0, "z": 0.0},
                             "angular": {"x": 0.0, "y": 0.0, "z": -0.3}},
                   "covariance": z36}}
    raw = _encode("nav_msgs/msg/Odometry", d)
    m = msgs.Odometry.deserialize(raw)
    assert m.serialize() == raw
    assert msgs.odometry_input(m) == (100.25, 0.4, -0.3)


def test_pose_in_ros_conventions():
    g = 0.23
    m = msgs.pose_message(_pose(), g)
    assert m.header.frame_id == "map"
    ns = round(1765900000.123456789 * 1e9)
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == divmod(ns, 1_000_000_000)
    assert m.pose.pose.position.x == 1.25 * g and m.pose.pose.position.y == -2.5 * g
    c = m.pose.covariance
    assert c[0] == 0.01 * g * g and c[1] == c[6] == 0.002 * g * g and c[7] == 0.03 * g * g
    assert c[14] == c[21] == c[28] == 0.0  # z, roll, pitch: fixed (a robot on the floor)
    assert c[35] == msgs.UNKNOWN_VAR  # no heading: yaw unknown
    assert (m.pose.pose.orientation.z, m.pose.pose.orientation.w) == (0.0, 1.0)


@dataclass
class _HeadingPose:
    time: float = 5.0
    x: float = 1.0
    y: float = 1.0
    cov: tuple = ((1.0, 0.0), (0.0, 1.0))
    heading: float = 2.5
    heading_sigma: float = 0.05


def test_heading_goes_into_the_quaternion_and_its_variance_into_yaw():
    m = msgs.pose_message(_HeadingPose(), 1.0)
    assert msgs.quaternion_yaw(m.pose.pose.orientation) == pytest.approx(2.5, abs=1e-12)
    assert m.pose.covariance[35] == pytest.approx(0.05 ** 2)


@pytest.mark.parametrize("frame_id", ["map", "m", "odom", "abcdefgh", "site_a/map"])
@pytest.mark.parametrize("heading", [None, 0.7, -3.0])
def test_the_packed_pose_equals_the_binding_serializer(frame_id, heading):
    p = _HeadingPose(time=1765900000.987654321, x=-1.5, y=0.25, heading=heading) \
        if heading is not None else _pose()
    m = msgs.pose_message(p, 0.23, frame_id)
    data = msgs.pose_bytes(p, 0.23, frame_id)
    assert data == m.serialize()
    assert msgs.PoseWithCovarianceStamped.deserialize(data) == m
    assert msgs.Preencoded(data).serialize(use_version_2=False) == data


def test_non_finite_values_never_reach_the_wire():
    with pytest.raises(ValueError):
        msgs.pose_message(_pose(x=math.nan), 0.23)
    with pytest.raises(ValueError):
        msgs.pose_bytes(_pose(y=math.inf), 0.23)
    m = msgs.pose_message(_pose(cov=[[math.inf, math.nan, 0, 0], [0, 1, 0, 0],
                                     [0, 0, 1, 0], [0, 0, 0, 1]]), 0.23)
    assert m.pose.covariance[0] == msgs.UNKNOWN_VAR and m.pose.covariance[1] == 0.0
    assert all(math.isfinite(v) for v in m.pose.covariance)

"""The .msg texts of the messages optiloc speaks (common_interfaces, Humble = Jazzy), in the
concatenated form MCAP's ros2msg schemas use, for mcap_ros2's independent serializer."""

TIME = "int32 sec\nuint32 nanosec\n"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
POINT = "float64 x\nfloat64 y\nfloat64 z\n"
QUAT = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
POSE = "Point position\nQuaternion orientation\n"
PWC = "Pose pose\nfloat64[36] covariance\n"
TWIST = "Vector3 linear\nVector3 angular\n"
TWC = "Twist twist\nfloat64[36] covariance\n"
SEP = "=" * 80 + "\n"


def _join(top: str, *deps: tuple[str, str]) -> str:
    return top + "".join(f"{SEP}MSG: {name}\n{text}" for name, text in deps)


SCHEMAS = {
    "geometry_msgs/msg/PoseWithCovarianceStamped": _join(
        "std_msgs/Header header\nPoseWithCovariance pose\n",
        ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
        ("geometry_msgs/PoseWithCovariance", PWC), ("geometry_msgs/Pose", POSE),
        ("geometry_msgs/Point", POINT), ("geometry_msgs/Quaternion", QUAT)),
    "geometry_msgs/msg/PoseArray": _join(
        "std_msgs/Header header\nPose[] poses\n",
        ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
        ("geometry_msgs/Pose", POSE), ("geometry_msgs/Point", POINT),
        ("geometry_msgs/Quaternion", QUAT)),
    "nav_msgs/msg/Odometry": _join(
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist\n",
        ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
        ("geometry_msgs/PoseWithCovariance", PWC), ("geometry_msgs/Pose", POSE),
        ("geometry_msgs/Point", POINT), ("geometry_msgs/Quaternion", QUAT),
        ("geometry_msgs/TwistWithCovariance", TWC), ("geometry_msgs/Twist", TWIST),
        ("geometry_msgs/Vector3", POINT)),
    "diagnostic_msgs/msg/DiagnosticArray": _join(
        "std_msgs/Header header\nDiagnosticStatus[] status\n",
        ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
        ("diagnostic_msgs/DiagnosticStatus",
         "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\n"
         "string message\nstring hardware_id\nKeyValue[] values\n"),
        ("diagnostic_msgs/KeyValue", "string key\nstring value\n")),
}

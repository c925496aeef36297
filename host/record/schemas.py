"""Topics, JSON schemas and message builders of an optiloc recording (MCAP, JSON encoding).

One place names every channel so the recorder, the reader, the replay source and Foxglove agree:

    /bus/frames       every raw bus frame, both directions, with host time (base64 bytes)
    /bearings         every bearing handed to the estimator (global rad, host time)
    /pose             foxglove.PoseInFrame (metres, so Foxglove's 3D panel draws the path)
    /pose/state       the served pose in full: state, 4x4 covariance, pair, S, status (grid units)
    /nodes/status     node health and bus events (online, offline, rebooted, port lost)
    /inputs/odom      every odometry sample the fusion glue took (host.daemon.inputs), in order
    /inputs/imu       every gyro sample it took
    /cycles           every POLL's beginning and end as the fusion glue was told, between the
                      bearings (one pose per POLL: when the poses were published)

Floats are written with Python's shortest round-trip repr, so a value read back is the same
double, bit for bit: the replay check compares against what was served.
"""

from __future__ import annotations

import base64
import json
import math
from typing import Any

RECORDING_FORMAT = 1  # bump on an incompatible change of topics or fields
METADATA_NAME = "optiloc"  # the MCAP metadata record that marks an optiloc recording
PROFILE = ""  # no ROS profile: plain JSON channels
FRAME_ID = "optiloc"

T_FRAMES = "/bus/frames"
T_BEARINGS = "/bearings"
T_POSE = "/pose"
T_POSE_STATE = "/pose/state"
T_NODES = "/nodes/status"
T_ODOM = "/inputs/odom"
T_IMU = "/inputs/imu"
T_CYCLES = "/cycles"

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}

SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    T_FRAMES: ("optiloc.BusFrame", {
        "type": "object",
        "description": "One raw bus frame as on the wire (COBS, trailing 0x00), host view.",
        "properties": {
            "t": {**_NUM, "description": "host Unix time, s (rx: last byte in; tx: written)"},
            "dir": {"type": "string", "enum": ["rx", "tx"]},
            "data": {**_STR, "contentEncoding": "base64"},
        },
        "required": ["t", "dir", "data"],
    }),
    T_BEARINGS: ("optiloc.Bearing", {
        "type": "object",
        "description": "One bearing as the estimator got it: observe(t, beacon, theta).",
        "properties": {
            "t": {**_NUM, "description": "measurement time, host Unix s"},
            "node": {**_INT, "description": "bus address"},
            "beacon": {**_INT, "description": "index into the configured beacons"},
            "theta": {**_NUM, "description": "global bearing, rad, CCW from +x"},
            "info": {"type": "object", "description": "amp, q, n, raw angle... as decoded"},
        },
        "required": ["t", "node", "beacon", "theta"],
    }),
    T_POSE: ("foxglove.PoseInFrame", {
        "type": "object",
        "title": "foxglove.PoseInFrame",
        "description": "A timestamped pose in a named frame (position in metres).",
        "properties": {
            "timestamp": _TIME,
            "frame_id": _STR,
            "pose": {"type": "object", "title": "foxglove.Pose", "properties": {
                "position": {"type": "object", "title": "foxglove.Vector3", "properties": {
                    "x": _NUM, "y": _NUM, "z": _NUM}},
                "orientation": {"type": "object", "title": "foxglove.Quaternion",
                                "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}},
            }},
        },
    }),
    T_POSE_STATE: ("optiloc.PoseState", {
        "type": "object",
        "description": "The served POSE in full (grid units, s): state, covariance, pair, S.",
        "properties": {
            "timestamp": _TIME, "frame_id": _STR,
            "seq": _INT, "time": _NUM, "x": _NUM, "y": _NUM, "vx": _NUM, "vy": _NUM,
            "cov": {"type": "array", "items": {"type": ["number", "null"]},
                    "minItems": 16, "maxItems": 16,
                    "description": "4x4 row-major, state order x, y, vx, vy"},
            "method": _STR, "status": _STR, "age": _NUM,
            "pair": {"type": ["array", "null"], "items": _INT},
            "S": {"type": ["number", "null"]},
            "beacons": {"type": "array", "items": _INT},
            "heading": {"type": ["number", "null"], "description": "rad, CCW from +x"},
            "heading_sigma": {"type": ["number", "null"]},
            "heading_cov": {"type": ["array", "null"], "items": _NUM,
                            "description": "[cov(x, heading), cov(y, heading)]"},
            "w": {"type": ["number", "null"], "description": "yaw rate, rad/s"},
        },
        "required": ["seq", "time", "x", "y", "vx", "vy", "cov"],
    }),
    T_ODOM: ("optiloc.Odometry", {
        "type": "object",
        "description": "One odometry sample as the fusion glue took it (host.daemon.inputs).",
        "properties": {
            "t": {**_NUM, "description": "measurement time, host Unix s"},
            "v": {**_NUM, "description": "forward speed, grid units/s"},
            "w": {**_NUM, "description": "yaw rate, rad/s"},
            "var_v": _NUM, "var_w": _NUM, "cov_vw": _NUM,
            "source": _STR,
        },
        "required": ["t", "v", "w", "var_v", "var_w", "cov_vw"],
    }),
    T_IMU: ("optiloc.GyroRate", {
        "type": "object",
        "description": "One gyro yaw rate as the fusion glue took it (host.daemon.inputs).",
        "properties": {
            "t": {**_NUM, "description": "measurement time, host Unix s"},
            "wz": {**_NUM, "description": "yaw rate, rad/s"},
            "var": _NUM, "source": _STR,
        },
        "required": ["t", "wz", "var"],
    }),
    T_CYCLES: ("optiloc.Cycle", {
        "type": "object",
        "description": "A POLL begins or is over, as the fusion glue was told (Fusion.cycle).",
        "properties": {
            "t": {**_NUM, "description": "host Unix time, s"},
            "begins": {"type": "boolean", "description": "true: it begins; false: it is over"},
        },
        "required": ["t", "begins"],
    }),
    T_NODES: ("optiloc.NodeEvent", {
        "type": "object",
        "description": "Node health or a bus event (online, offline, rebooted, port lost...).",
        "properties": {"t": _NUM, "name": _STR, "info": {"type": "object"}},
        "required": ["t", "name"],
    }),
}


def dumps(obj: dict[str, Any]) -> bytes:
    """Compact JSON; non-finite floats become null (JSON has no inf/nan)."""
    return json.dumps(finite(obj), separators=(",", ":"), allow_nan=False).encode()


def finite(v: Any) -> Any:
    """``v`` with every non-finite float as None (JSON has no NaN), numpy arrays as lists."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {str(k): finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [finite(x) for x in v]
    if hasattr(v, "tolist"):  # numpy scalars and arrays
        return finite(v.tolist())
    return v


def stamp(t: float) -> dict[str, int]:
    """foxglove time {sec, nsec} of Unix seconds (nanoseconds rounded, never negative)."""
    ns = max(0, int(round(t * 1e9)))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def frame_msg(t: float, direction: str, data: bytes) -> dict[str, Any]:
    return {"t": t, "dir": direction, "data": base64.b64encode(bytes(data)).decode("ascii")}


def pose_in_frame(t: float, x: float, y: float, grid_unit_m: float,
                  heading: float | None = None) -> dict[str, Any]:
    """foxglove.PoseInFrame; the orientation is the heading about +z (identity when no
    heading is known)."""
    qz, qw = (0.0, 1.0) if heading is None else (math.sin(heading / 2), math.cos(heading / 2))
    return {"timestamp": stamp(t), "frame_id": FRAME_ID,
            "pose": {"position": {"x": x * grid_unit_m, "y": y * grid_unit_m, "z": 0.0},
                     "orientation": {"x": 0.0, "y": 0.0, "z": qz, "w": qw}}}

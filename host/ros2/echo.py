"""A stand-in for ``ros2 topic echo`` with no ROS install: subscribe as a stock ROS 2 node does.

    python -m host.ros2.echo /optiloc/pose [/site_b/optiloc/pose ...] [--count N]
                             [--timeout S] [--domain D] [--profile P] [--cyclone-xml XML] [--raw]

Each sample becomes one JSON line on stdout: ``{"topic": ..., "stamp": s, "x": m, "y": m,
"yaw": rad, "cov": [36], "frame_id": ...}`` for poses, the fields of the others
(``/optiloc/beacons``, ``/diagnostics``), or with ``--raw`` the sample's XCDR1 bytes in hex.
The reader has rmw_qos_profile_default (reliable, volatile, keep-last 10; transient-local for
a ``beacons`` topic, as ``ros2 topic echo`` picks it to match a latched publisher) and, unless
``--profile``/``--cyclone-xml`` say otherwise, the Cyclone configuration rmw_cyclonedds
generates for a Humble node with ``ROS_LOCALHOST_ONLY=1``. The fleet example and the tests use
it as the ROS-side process.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from typing import Any

from cyclonedds.core import Listener
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.internal import InvalidSample
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from host.ros2 import msgs
from host.ros2.dds import dds_topic, delete, ros_qos

#: The Cyclone configurations rmw_cyclonedds generates for stock nodes (shared/ros2/*.xml).
PROFILES = {
    # Humble, ROS_LOCALHOST_ONLY=1
    "humble-localhost": '<CycloneDDS><Domain><General><Interfaces><NetworkInterface '
                        'address="127.0.0.1"/></Interfaces></General></Domain></CycloneDDS>',
    # Jazzy, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    "jazzy-localhost": "<CycloneDDS><Domain><General><AllowMulticast>false</AllowMulticast>"
                       "</General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
                       "<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex><Peers><Peer "
                       'address="localhost"/></Peers></Discovery></Domain></CycloneDDS>',
    # Humble with nothing set: the NIC, multicast (see the README: not matched with Cyclone 11)
    "humble-default": "<CycloneDDS/>",
}


def type_for(topic: str) -> type:
    """The message type of an optiloc topic, by its last name token."""
    last = topic.rstrip("/").rsplit("/", 1)[-1]
    return {"beacons": msgs.PoseArray, "diagnostics": msgs.DiagnosticArray,
            "odom": msgs.Odometry}.get(last, msgs.PoseWithCovarianceStamped)


def as_dict(topic: str, s: Any) -> dict[str, Any]:
    """A sample as a JSON-able dict (the fields a test compares)."""
    if isinstance(s, msgs.PoseWithCovarianceStamped):
        p = s.pose.pose
        return {"topic": topic, "frame_id": s.header.frame_id,
                "sec": s.header.stamp.sec, "nanosec": s.header.stamp.nanosec,
                "x": p.position.x, "y": p.position.y, "z": p.position.z,
                "q": [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w],
                "yaw": msgs.quaternion_yaw(p.orientation), "cov": list(s.pose.covariance)}
    if isinstance(s, msgs.PoseArray):
        return {"topic": topic, "frame_id": s.header.frame_id,
                "poses": [[p.position.x, p.position.y, msgs.quaternion_yaw(p.orientation)]
                          for p in s.poses]}
    if isinstance(s, msgs.DiagnosticArray):
        return {"topic": topic, "status": [
            {"level": st.level, "name": st.name, "message": st.message,
             "hardware_id": st.hardware_id, "values": {kv.key: kv.value for kv in st.values}}
            for st in s.status]}
    return {"topic": topic, "repr": repr(s)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host.ros2.echo", description=__doc__.split(
        "\n\n")[0])
    ap.add_argument("topics", nargs="+", metavar="TOPIC", help="fully qualified ROS names")
    ap.add_argument("--count", type=int, default=0,
                    help="exit after N samples on every topic (0 = run until --timeout)")
    ap.add_argument("--timeout", type=float, default=0.0, help="exit after S seconds (0 = never)")
    ap.add_argument("--domain", type=int, default=None,
                    help="DDS domain (default ROS_DOMAIN_ID or 0)")
    ap.add_argument("--profile", choices=sorted(PROFILES), default="humble-localhost",
                    help="the stock node's Cyclone configuration (default humble-localhost: "
                         "Humble with ROS_LOCALHOST_ONLY=1)")
    ap.add_argument("--cyclone-xml", default=None,
                    help="any other Cyclone configuration (XML text or file:// URL)")
    ap.add_argument("--depth", type=int, default=10,
                    help="reader history depth (keep-last; default 10, rmw's default)")
    ap.add_argument("--raw", action="store_true", help="print the XCDR1 bytes in hex")
    args = ap.parse_args(argv)
    domain_id = args.domain if args.domain is not None else int(
        os.environ.get("ROS_DOMAIN_ID", "0") or 0)
    for t in args.topics:
        if not t.startswith("/"):
            print(f"echo: {t}: give the fully qualified name (/ns/optiloc/pose)", file=sys.stderr)
            return 2

    lock = threading.Lock()
    counts = {t: 0 for t in args.topics}
    done = threading.Event()
    out = sys.stdout

    def on_data(topic: str) -> Any:
        def cb(reader: DataReader) -> None:
            for s in reader.take(N=256):
                if isinstance(s, InvalidSample):  # a writer went away: no data
                    continue
                if args.raw:
                    line = {"topic": topic, "hex": s.serialize().hex()}
                else:
                    line = as_dict(topic, s)
                with lock:
                    out.write(json.dumps(line) + "\n")
                    out.flush()
                    counts[topic] += 1
                    if args.count and all(c >= args.count for c in counts.values()):
                        done.set()
        return cb

    domain = Domain(domain_id, args.cyclone_xml or PROFILES[args.profile])
    dp = DomainParticipant(domain_id)
    readers = []
    for t in args.topics:
        cls = type_for(t)
        latched = cls is msgs.PoseArray
        topic = Topic(dp, dds_topic(t), cls)
        readers.append(DataReader(dp, topic, qos=ros_qos(msgs.ROS_TYPES[cls], latched=latched,
                                                             depth=args.depth),
                                  listener=Listener(on_data_available=on_data(t))))
    print(json.dumps({"ready": args.topics, "pid": os.getpid()}), file=sys.stderr, flush=True)
    deadline = time.monotonic() + args.timeout if args.timeout > 0 else None
    unmatched = set(range(len(readers)))
    try:
        while not done.is_set():
            for i in sorted(unmatched):
                if readers[i].get_matched_publications():
                    unmatched.discard(i)
                    print(json.dumps({"matched": args.topics[i]}), file=sys.stderr, flush=True)
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                break
            done.wait(0.05 if left is None else min(0.05, left))
    except KeyboardInterrupt:
        pass
    finally:
        readers.clear()
        delete(dp)
        delete(domain)
    with lock:
        print(json.dumps({"counts": counts}), file=sys.stderr, flush=True)
    return 0 if not args.count or done.is_set() else 1


if __name__ == "__main__":
    sys.exit(main())

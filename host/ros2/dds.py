"""A pose sink that speaks ROS 2 over DDS (Cyclone DDS), with no ROS install.

    Ros2Sink(cfg.ros2, cfg, nodes=lambda: daemon.nodes_info(), odom=submit)   # a Sink

What a ROS 2 node sees (names resolved against ``ros2.namespace``, ROS's rules):

    <ns>/optiloc/pose      geometry_msgs/msg/PoseWithCovarianceStamped  every fresh pose
    <ns>/optiloc/beacons   geometry_msgs/msg/PoseArray   once, latched (transient-local, depth 1)
    /diagnostics           diagnostic_msgs/msg/DiagnosticArray   1 Hz: each node, the estimator
    ros2.odom_topic        nav_msgs/msg/Odometry, subscribed when set: each message goes to
                           the daemon's odometry input on the event loop

On the wire it is what rmw_cyclonedds does (shared/ROS2.md): DDS topic ``rt`` + the ROS name,
type ``pkg::msg::dds_::Name_``, XCDR1, QoS reliable / volatile / keep-last 10 / automatic
liveliness / autodispose off (rmw_qos_profile_default), ``typehash=RIHS01_...;`` in each
endpoint's USER_DATA. The domain is ``ROS_DOMAIN_ID`` (or ``ros2.domain_id``). By default the
participant stays on the loopback interface (``LOOPBACK_XML``: multicast on ``lo`` plus unicast
peers 127.0.0.1, 1 s SPDP), which stock Humble and Jazzy nodes on the same host find in both
start orders; ``ros2.localhost_only = false`` uses every interface Cyclone picks.

Stale heartbeats (a pose re-issued while no bearing arrives) are not published on the pose
topic (a ROS consumer would take an old stamp for a new fix); the staleness shows in
/diagnostics. ``write`` never waits on a reader: the writer history is keep-last, so a reader
that cannot keep up loses the oldest samples, never the daemon's time.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from typing import Any

from cyclonedds.core import DDSException, Listener, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.internal import InvalidSample
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from host.daemon.sinks import Pose, Sink
from host.ros2 import msgs
from host.ros2.typehash import type_hash

log = logging.getLogger(__name__)

#: Loopback only (shared/ros2/optiloc-loopback.xml): SPDP by multicast on lo AND unicast to
#: 127.0.0.1's participant ports; a 1 s SPDP interval so a late `ros2 topic echo` finds us fast.
LOOPBACK_XML = """<CycloneDDS xmlns="https://cdds.io/config"><Domain Id="any">
<General><Interfaces><NetworkInterface name="lo" multicast="true"/></Interfaces></General>
<Discovery><ParticipantIndex>auto</ParticipantIndex>
<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>
<Peers><Peer address="127.0.0.1"/></Peers><SPDPInterval>1s</SPDPInterval></Discovery>
</Domain></CycloneDDS>"""
#: Open to the network: Cyclone's own interface choice, Jazzy's participant index settings.
OPEN_XML = """<CycloneDDS xmlns="https://cdds.io/config"><Domain Id="any">
<Discovery><ParticipantIndex>auto</ParticipantIndex>
<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex><SPDPInterval>1s</SPDPInterval>
</Discovery></Domain></CycloneDDS>"""


def resolve(name: str, namespace: str) -> str:
    """The fully qualified ROS name: absolute names as they are, relative ones under the
    namespace (``optiloc/pose`` in ``site_a`` -> ``/site_a/optiloc/pose``)."""
    if name.startswith("/"):
        return name
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{name}"


def dds_topic(ros_name: str) -> str:
    """``/optiloc/pose`` -> ``rt/optiloc/pose`` (rmw's ROS_TOPIC_PREFIX)."""
    return "rt" + ros_name


def ros_qos(ros_type: str, *, latched: bool = False, depth: int = 10) -> Qos:
    """rmw_qos_profile_default as rmw_cyclonedds builds it (transient-local depth 1 when
    ``latched``), with the type hash in USER_DATA."""
    return Qos(
        Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
        Policy.Durability.TransientLocal if latched else Policy.Durability.Volatile,
        Policy.History.KeepLast(1 if latched else depth),
        Policy.Liveliness.Automatic(lease_duration=duration(infinite=True)),
        Policy.WriterDataLifecycle(autodispose=False),
        Policy.DataRepresentation(use_cdrv0_representation=True),
        Policy.Userdata(f"typehash={type_hash(ros_type)};".encode()),
    )


def delete(entity: Any) -> None:
    """Delete a Cyclone entity (and its children) now, not whenever Python collects it: the
    binding ties an entity's life to its object and deletes in ``__del__`` (idempotent)."""
    if entity is not None:
        entity.__del__()


class Ros2Sink(Sink):
    """Publishes poses, beacons and node health over DDS; feeds ROS odometry back in.

    ros2: the ``[ros2]`` config (host.daemon.config.Ros2Config); cfg: the whole Config (beacons,
    grid unit). nodes(): ``?NODES``-style health; current(): the latest pose with its status
    (for /diagnostics). odom(t, v, w): the daemon's odometry input, called on the event loop.
    """

    def __init__(self, ros2: Any, cfg: Any, *,
                 nodes: Callable[[], list[dict[str, Any]]] | None = None,
                 current: Callable[[], Pose | None] | None = None,
                 odom: Callable[[float, float, float], Any] | None = None) -> None:
        self.ros2 = ros2
        self.cfg = cfg
        self.grid = float(cfg.grid_unit_m)
        self.nodes = nodes or (lambda: [])
        self.current = current or (lambda: None)
        self.odom = odom
        prefix = ros2.namespace.strip("/")
        self.prefix = f"{prefix}/" if prefix else "optiloc: "
        self.pose_topic = resolve(ros2.pose_topic, ros2.namespace)
        self.beacons_topic = resolve(ros2.beacons_topic, ros2.namespace)
        self.diagnostics_topic = resolve(ros2.diagnostics_topic, ros2.namespace)
        self.odom_topic = resolve(ros2.odom_topic, ros2.namespace) if ros2.odom_topic else ""
        self.domain: Domain | None = None
        self.participant: DomainParticipant | None = None
        self._pose_w: DataWriter | None = None
        self._diag_w: DataWriter | None = None
        self._beacons_w: DataWriter | None = None
        self._odom_r: DataReader | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._diag_task: asyncio.Task[None] | None = None
        self.published = 0
        self.skipped_reissues = 0
        self.skipped_invalid = 0
        self.odom_received = 0
        self.odom_bad = 0
        self.write_errors = 0
        #: the one pose sample, its bytes replaced per pose (building the binding's object
        #: costs more than packing the bytes; write() is synchronous, so reuse is safe)
        self._sample = msgs.Preencoded(b"")
        #: optional hook (bench): called with each pose right after its sample is written
        self.after_write: Callable[[Pose], None] | None = None

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        r = self.ros2
        try:
            self.domain = Domain(r.domain_id, LOOPBACK_XML if r.localhost_only else OPEN_XML)
            p = DomainParticipant(r.domain_id, qos=Qos(Policy.Userdata(b"enclave=/;")))
        except DDSException as err:
            await self.close()
            raise OSError(f"--ros2: cannot join DDS domain {r.domain_id}: {err}") from err
        self.participant = p
        self._pose_w = self._writer(self.pose_topic, msgs.PoseWithCovarianceStamped)
        self._diag_w = self._writer(self.diagnostics_topic, msgs.DiagnosticArray)
        self._beacons_w = self._writer(self.beacons_topic, msgs.PoseArray, latched=True)
        self._beacons_w.write(msgs.beacons_message(self.cfg.beacons, self.grid, time.time(),
                                                   r.frame_id))
        if self.odom_topic and self.odom is not None:
            topic = Topic(p, dds_topic(self.odom_topic), msgs.Odometry)
            qos = ros_qos("nav_msgs/msg/Odometry")
            self._odom_r = DataReader(p, topic, qos=qos,
                                      listener=Listener(on_data_available=self._odom_ready))
        self._diag_task = asyncio.create_task(self._diagnostics(), name="optiloc-ros2-diag")
        log.info("ROS 2 (DDS domain %d, %s): %s, %s, %s%s", r.domain_id,
                 "loopback only" if r.localhost_only else "all interfaces", self.pose_topic,
                 self.beacons_topic, self.diagnostics_topic,
                 f"; odometry from {self.odom_topic}" if self._odom_r is not None else "")

    def _writer(self, ros_name: str, cls: type, *, latched: bool = False) -> DataWriter:
        ros_type = msgs.ROS_TYPES[cls]
        topic = Topic(self.participant, dds_topic(ros_name), cls)
        return DataWriter(self.participant, topic,
                          qos=ros_qos(ros_type, latched=latched, depth=self.ros2.history_depth))

    async def close(self) -> None:
        if self._diag_task is not None:
            self._diag_task.cancel()
            try:
                await self._diag_task
            except asyncio.CancelledError:
                pass
            self._diag_task = None
        self._pose_w = self._diag_w = self._beacons_w = self._odom_r = None
        delete(self.participant)  # its readers, writers and topics with it
        self.participant = None
        delete(self.domain)
        self.domain = None

    # ------------------------------------------------------------------ poses
    def pose(self, pose: Pose) -> None:
        w = self._pose_w
        if w is None:
            return
        if pose.reissue:
            self.skipped_reissues += 1
            return
        try:
            self._sample._data = msgs.pose_bytes(pose, self.grid, self.ros2.frame_id)
        except ValueError:
            self.skipped_invalid += 1
            return
        try:
            w.write(self._sample)  # on this thread, now: Cyclone sends before it returns
        except Exception as err:  # a DDS error must not stop the daemon's other sinks
            self.write_errors += 1
            if self.write_errors == 1:
                log.error("ROS 2: writing a pose failed: %s", err)
            return
        self.published += 1
        if self.after_write is not None:
            self.after_write(pose)

    # ------------------------------------------------------------------ diagnostics
    def diagnostics(self) -> msgs.DiagnosticArray:
        status = [msgs.node_status(n, self.prefix) for n in self.nodes()]
        status.append(msgs.estimator_status(self.current(), self.prefix))
        return msgs.DiagnosticArray(
            header=msgs.Header(stamp=msgs.stamp(time.time()), frame_id=""), status=status)

    async def _diagnostics(self) -> None:
        while True:
            w = self._diag_w
            if w is not None:
                try:
                    w.write(self.diagnostics())
                except Exception as err:
                    log.error("ROS 2: publishing diagnostics failed: %s", err)
            await asyncio.sleep(self.ros2.diagnostics_period_s)

    # ------------------------------------------------------------------ odometry in
    def _odom_ready(self, reader: DataReader) -> None:
        """On a Cyclone thread: take what arrived and hand it to the event loop."""
        loop = self._loop
        try:
            samples = reader.take(N=64)
        except Exception:  # reader deleted during shutdown
            return
        if loop is None or loop.is_closed():
            return
        for s in samples:
            if isinstance(s, InvalidSample):  # a writer went away: no data
                continue
            try:
                loop.call_soon_threadsafe(self._odom_in, s)
            except RuntimeError:  # the loop closed meanwhile
                return

    def _odom_in(self, msg: msgs.Odometry) -> None:
        try:
            t, v, w = msgs.odometry_input(msg)
        except (AttributeError, TypeError, ValueError):
            self.odom_bad += 1
            return
        self.odom_received += 1
        if self.odom is not None:
            self.odom(t, v / self.grid, w)  # m/s -> grid units/s

    def matched(self) -> int:
        """How many readers the pose writer is matched with now."""
        w = self._pose_w
        return len(w.get_matched_subscriptions()) if w is not None else 0

    def stats(self) -> dict[str, Any]:
        return {"published": self.published, "skipped_reissues": self.skipped_reissues,
                "skipped_invalid": self.skipped_invalid,
                "odom_received": self.odom_received, "odom_bad": self.odom_bad,
                "write_errors": self.write_errors}

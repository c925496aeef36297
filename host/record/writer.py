"""MCAP recorder: a daemon sink that writes every frame, bearing, pose and node event to a file.

``Recorder(path, session)`` is a ``host.daemon.sinks.Sink``. Chunks are small (32 kB before
compression) and the file is flushed at least once a second, so a crash loses at most the last
chunk; ``close()`` (the daemon calls it on SIGINT/SIGTERM) writes the summary and footer, without
which readers refuse the file. The session (protocol version, configuration, the estimator's
exact arguments) goes into an ``optiloc`` metadata record at the start so a replay can rebuild the
same pipeline and a reader can tell an optiloc recording from any other MCAP.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from host.record import schemas as S

try:
    from host.daemon.sinks import Sink
except ImportError:  # the daemon has not landed: the recorder still works on its own
    class Sink:  # type: ignore[no-redef]
        """Stand-in with the daemon's sink interface."""

        async def start(self) -> None: ...

        async def close(self) -> None: ...

log = logging.getLogger(__name__)

CHUNK_SIZE = 32 * 1024
FLUSH_INTERVAL_S = 1.0


def optiloc_version() -> str:
    try:
        return version("optiloc")
    except PackageNotFoundError:
        return "0+unknown"


def protocol_version() -> int:
    from protocol.messages import PROTOCOL_VERSION
    return int(PROTOCOL_VERSION)


class RecorderError(OSError):
    """The recording file cannot be created (exists, folder missing, not writable)."""


class Recorder(Sink):
    """Writes one session to an MCAP file.

    session: JSON-able description of the run (``host.record.session.session_from_config``),
    or a callable giving it, called at open() (when the daemon knows its link's byte time).
    overwrite: replace an existing file.
    """

    def __init__(self, path: str | Path,
                 session: dict[str, Any] | Callable[[], dict[str, Any]] | None = None, *,
                 grid_unit_m: float = 0.23, overwrite: bool = False,
                 chunk_size: int = CHUNK_SIZE, flush_interval_s: float = FLUSH_INTERVAL_S,
                 compression: str = "zstd") -> None:
        self.path = Path(path)
        self._session_source = session
        self.session: dict[str, Any] = {} if callable(session) else dict(session or {})
        self.grid_unit_m = grid_unit_m
        self.overwrite = overwrite
        self.chunk_size = chunk_size
        self.flush_interval_s = flush_interval_s
        self.compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                            "none": CompressionType.NONE}[compression]
        self._fh: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._last_flush = 0.0
        self._failed = False
        self.counts: dict[str, int] = {t: 0 for t in S.SCHEMAS}
        self.closed = False

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Create the file and write the header, schemas, channels and the session record."""
        if self._writer is not None:
            return
        if callable(self._session_source):
            self.session = dict(self._session_source())
        self.grid_unit_m = float(self.session.get("grid_unit_m", self.grid_unit_m))
        if self.path.exists() and not self.overwrite:
            raise RecorderError(f"--record {self.path}: file exists; not overwritten "
                                "(choose another name or remove it)")
        if not self.path.parent.is_dir():
            raise RecorderError(f"--record {self.path}: folder {self.path.parent} does not exist")
        try:
            self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as err:
            raise RecorderError(f"--record {self.path}: {err.strerror or err}") from err
        w = Writer(self._fh, chunk_size=self.chunk_size, compression=self.compression,
                   enable_data_crcs=True)
        w.start(profile=S.PROFILE, library=f"optiloc-recorder/{optiloc_version()}")
        meta = {
            "format": str(S.RECORDING_FORMAT),
            "protocol_version": str(protocol_version()),
            "optiloc_version": optiloc_version(),
            "created_unix": repr(time.time()),
            "session": json.dumps(S.finite(self.session), separators=(",", ":")),
        }
        w.add_metadata(S.METADATA_NAME, meta)
        for topic, (name, schema) in S.SCHEMAS.items():
            sid = w.register_schema(name=name, encoding="jsonschema",
                                    data=json.dumps(schema, separators=(",", ":")).encode())
            self._channels[topic] = w.register_channel(topic=topic, message_encoding="json",
                                                       schema_id=sid)
            self._seq[topic] = 0
        self._writer = w
        self._fh.flush()
        # wall time on purpose (not the event loop's, which an emulated board slows down): a
        # crash loses at most flush_interval_s of real time
        self._last_flush = time.monotonic()

    async def start(self) -> None:
        self.open()

    def close_sync(self) -> None:
        """Finish the file (summary, footer) and close it; safe to call twice."""
        if self.closed:
            return
        self.closed = True
        w, fh = self._writer, self._fh
        self._writer = None
        self._fh = None
        try:
            if w is not None:
                w.finish()
        except (OSError, ValueError) as err:
            log.error("recording %s could not be finished: %s", self.path, err)
        finally:
            if fh is not None:
                try:
                    fh.flush()
                    os.fsync(fh.fileno())
                except OSError:
                    pass
                fh.close()
        log.info("recording %s closed: %s", self.path,
                 ", ".join(f"{k} {v}" for k, v in self.counts.items()))

    async def close(self) -> None:
        self.close_sync()

    # ------------------------------------------------------------------ writing
    def _write(self, topic: str, t: float, msg: dict[str, Any]) -> None:
        w = self._writer
        if w is None or self._failed:
            return
        ns = max(0, int(round(t * 1e9)))
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        try:
            w.add_message(self._channels[topic], log_time=ns, data=S.dumps(msg),
                          publish_time=ns, sequence=seq)
            self.counts[topic] += 1
            now = time.monotonic()
            if now - self._last_flush >= self.flush_interval_s and self._fh is not None:
                self._fh.flush()
                self._last_flush = now
        except OSError as err:  # disk full, file gone: stop recording, keep the daemon up
            self._failed = True
            log.error("recording %s stopped: %s", self.path, err.strerror or err)

    def write_json(self, topic: str, schema_name: str, schema: dict[str, Any], t: float,
                   data: bytes) -> None:
        """Another sink's JSON message (the live scene, host.live.scene): its channel is
        registered on first use; ``data`` is the encoded JSON, written as it is."""
        w = self._writer
        if w is None or self._failed:
            return
        if topic not in self._channels:
            sid = w.register_schema(name=schema_name, encoding="jsonschema",
                                    data=json.dumps(schema, separators=(",", ":")).encode())
            self._channels[topic] = w.register_channel(topic=topic, message_encoding="json",
                                                       schema_id=sid)
            self._seq[topic] = 0
            self.counts.setdefault(topic, 0)
        ns = max(0, int(round(t * 1e9)))
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        try:
            w.add_message(self._channels[topic], log_time=ns, data=data, publish_time=ns,
                          sequence=seq)
            self.counts[topic] += 1
        except OSError as err:
            self._failed = True
            log.error("recording %s stopped: %s", self.path, err.strerror or err)

    def wire(self, t: float, direction: str, data: bytes) -> None:
        """Raw bus bytes at host Unix time ``t``: tx one frame, rx a chunk as read."""
        self._write(S.T_FRAMES, t, S.frame_msg(t, direction, data))

    frame = wire  # the sink interface's earlier name

    def bearing(self, b: Any) -> None:
        """A bearing exactly as the fusion glue got it (``host.daemon.fusion.Bearing``)."""
        msg: dict[str, Any] = {"t": float(b.t), "node": int(b.address), "beacon": int(b.index),
                               "theta": float(b.theta)}
        info = {k: getattr(b, k) for k in ("quality", "amplitude", "rx_mono")
                if getattr(b, k, None) is not None}
        if info:
            msg["info"] = info
        self._write(S.T_BEARINGS, float(b.t), msg)

    def pose(self, pose: Any) -> None:
        """A served pose (``host.daemon.sinks.Pose``): PoseInFrame plus the full state."""
        t = float(pose.time)
        heading = getattr(pose, "heading", None)
        self._write(S.T_POSE, t, S.pose_in_frame(t, float(pose.x), float(pose.y),
                                                 self.grid_unit_m, heading))
        cov = [float(c) for row in pose.cov for c in row]
        state: dict[str, Any] = {
            "timestamp": S.stamp(t), "frame_id": S.FRAME_ID,
            "seq": int(pose.seq), "time": t, "x": float(pose.x), "y": float(pose.y),
            "vx": float(pose.vx), "vy": float(pose.vy), "cov": cov,
            "method": pose.method, "status": pose.status, "age": float(pose.age),
            "pair": list(pose.pair) if pose.pair is not None else None,
            "S": pose.S, "beacons": list(pose.beacons),
        }
        if heading is not None:
            state["heading"] = float(heading)
            state["heading_sigma"] = pose.heading_sigma
            state["heading_cov"] = list(pose.heading_cov) if pose.heading_cov else None
            state["w"] = pose.w
        for extra in ("reissue", "reissued"):  # a stale heartbeat re-issuing an old estimate
            if getattr(pose, extra, None) is not None:
                state["reissue"] = bool(getattr(pose, extra))
        self._write(S.T_POSE_STATE, t, state)

    def robot_input(self, inp: Any) -> None:
        """An odometry or gyro sample as the fusion glue took it (host.daemon.inputs)."""
        if hasattr(inp, "wz"):
            self._write(S.T_IMU, float(inp.t), {"t": float(inp.t), "wz": float(inp.wz),
                                                "var": float(inp.var), "source": inp.source})
        else:
            self._write(S.T_ODOM, float(inp.t), {
                "t": float(inp.t), "v": float(inp.v), "w": float(inp.w),
                "var_v": float(inp.var_v), "var_w": float(inp.var_w),
                "cov_vw": float(inp.cov_vw), "source": inp.source})

    def cycle(self, t: float, begins: bool) -> None:
        """A POLL's beginning or end as the fusion glue was told (``Fusion.cycle``)."""
        self._write(S.T_CYCLES, t, {"t": float(t), "begins": bool(begins)})

    def event(self, t: float, name: str, info: dict[str, Any]) -> None:
        """A node or bus event (online, offline, rebooted, status, port lost...)."""
        self._write(S.T_NODES, t, {"t": t, "name": name, "info": dict(info)})

    def node_status(self, t: float, node: int, status: dict[str, Any]) -> None:
        """A node's STATUS reply, decoded."""
        self.event(t, "status", {"node": node, **status})

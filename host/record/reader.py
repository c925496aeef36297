"""Read and validate an optiloc MCAP recording; every kind of bad file gets one clear message.

``read_recording(path)`` returns a ``Recording``: the session metadata and every message in
file order (the order they were written, which is the order the daemon saw them). It refuses,
with a ``RecordingError`` of one line:

- a file that is not MCAP at all, or is empty;
- a truncated file (no footer: the recorder was killed or lost power); with
  ``allow_truncated=True`` the complete chunks before the cut are returned instead;
- a corrupted file (a record, chunk, data-section or summary CRC fails, or a chunk does not
  decompress, or a message is not the JSON its channel promises);
- an MCAP written by another program (no ``optiloc`` metadata record);
- a recording of another protocol version or recording format.
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, DataEnd, Footer, Header, Message, Metadata, Schema, Statistics
from mcap.stream_reader import CRCValidationError, StreamReader

from host.record import schemas as S

MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc


class RecordingError(ValueError):
    """The file is not a usable optiloc recording; the message says why in one line."""


@dataclass(frozen=True)
class RecordedMessage:
    """One message: its topic, log time (ns), per-channel sequence and decoded JSON body."""

    topic: str
    log_time: int
    sequence: int
    data: dict[str, Any]


@dataclass
class Recording:
    """A validated recording."""

    path: Path
    metadata: dict[str, str]
    session: dict[str, Any]
    messages: list[RecordedMessage]
    library: str = ""
    truncated: bool = False
    complete_bytes: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    topics: frozenset[str] = frozenset()  # every channel's topic, with messages or not

    @property
    def protocol_version(self) -> int:
        return int(self.metadata.get("protocol_version", "0"))

    def topic(self, name: str) -> list[RecordedMessage]:
        return [m for m in self.messages if m.topic == name]

    def time_range(self) -> tuple[float, float]:
        if not self.messages:
            return (0.0, 0.0)
        ts = [m.log_time for m in self.messages]
        return (min(ts) * 1e-9, max(ts) * 1e-9)


def _expected_protocol() -> int:
    from protocol.messages import PROTOCOL_VERSION
    return int(PROTOCOL_VERSION)


def _check_summary_crc(data: bytes, name: str) -> None:
    """The footer's CRC over the summary section (the library does not check it)."""
    if len(data) < len(MAGIC) * 2 + _FOOTER_LEN:
        return
    foot = len(data) - len(MAGIC) - _FOOTER_LEN
    if data[foot] != Opcode.FOOTER:
        raise RecordingError(f"{name}: corrupted: no footer record before the closing magic")
    _len, summary_start, summary_offset_start, crc = struct.unpack_from(
        "<QQQI", data, foot + 1)
    if crc == 0:
        return
    start = summary_start if summary_start else foot
    actual = zlib.crc32(data[start:foot])
    actual = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                    summary_offset_start), actual)
    if actual != crc:
        raise RecordingError(f"{name}: corrupted: the summary section fails its CRC "
                             f"(bytes {start}..{foot})")


def read_recording(path: str | Path, *, allow_truncated: bool = False,
                   check_version: bool = True) -> Recording:
    """Read and validate ``path``; RecordingError (one line) for any bad file."""
    p = Path(path)
    name = str(p)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise RecordingError(f"{name}: no such file") from None
    except IsADirectoryError:
        raise RecordingError(f"{name}: is a folder, not a recording") from None
    except OSError as err:
        raise RecordingError(f"{name}: cannot read: {err.strerror or err}") from err
    if not data:
        raise RecordingError(f"{name}: empty file, not a recording")
    if data[:8] != MAGIC:
        raise RecordingError(f"{name}: not an MCAP file (it does not start with the MCAP magic)")
    closed = len(data) >= 16 and data[-8:] == MAGIC

    header: Header | None = None
    meta: dict[str, dict[str, str]] = {}
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[RecordedMessage] = []
    stats: Statistics | None = None
    saw_footer = False
    saw_data_end = False
    stream = io.BytesIO(data)
    reader = StreamReader(stream, validate_crcs=True)
    complete = 0
    problem: str | None = None
    try:
        for rec in reader.records:
            if isinstance(rec, Header):
                header = rec
            elif isinstance(rec, Metadata):
                meta[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    raise RecordingError(f"{name}: corrupted: a message on channel "
                                         f"{rec.channel_id}, which was never declared")
                messages.append(_decode(name, ch, rec))
            elif isinstance(rec, DataEnd):
                saw_data_end = True
            elif isinstance(rec, Statistics):
                stats = rec
            elif isinstance(rec, Footer):
                saw_footer = True
            if not saw_data_end:
                complete = stream.tell()
    except RecordingError:
        raise
    except CRCValidationError as err:
        problem = f"corrupted: {err}"
    except (McapError, struct.error, EOFError, UnicodeDecodeError, ValueError, KeyError,
            IndexError, MemoryError, OverflowError) as err:
        problem = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
    except Exception as err:  # noqa: BLE001 - zstandard/lz4 raise their own error classes
        problem = f"a chunk does not decompress ({type(err).__name__}: {err})"

    if problem is not None or not saw_footer:
        if closed:  # it ends like a finished file, so the damage is inside
            raise RecordingError(f"{name}: corrupted at or after byte {complete} of "
                                 f"{len(data)}: {problem or 'no footer record'}")
        if not allow_truncated:
            raise RecordingError(
                f"{name}: truncated at byte {len(data)} (no footer: the recorder did not close "
                f"-- killed, crashed or lost power); {len(messages)} messages in complete "
                "chunks are readable with --allow-truncated")
    else:
        _check_summary_crc(data, name)
        if stats is not None and stats.message_count != len(messages):
            raise RecordingError(f"{name}: corrupted: the summary counts {stats.message_count} "
                                 f"messages, the data section holds {len(messages)}")

    library = header.library if header is not None else ""
    if S.METADATA_NAME not in meta and not saw_footer:
        raise RecordingError(f"{name}: truncated at byte {len(data)}, before its session "
                             "record: nothing to replay")
    if S.METADATA_NAME not in meta:
        topics = sorted({c.topic for c in channels.values()})
        shown = ", ".join(topics[:4]) + (", ..." if len(topics) > 4 else "")
        profile = header.profile if header is not None else ""
        raise RecordingError(
            f"{name}: an MCAP from another program, not an optiloc recording (library "
            f"{library or '?'!r}, profile {profile or 'none'!r}, topics: {shown or 'none'})")
    md = meta[S.METADATA_NAME]
    fmt = md.get("format", "?")
    if fmt != str(S.RECORDING_FORMAT):
        raise RecordingError(f"{name}: recording format {fmt}; this optiloc reads format "
                             f"{S.RECORDING_FORMAT} (written by optiloc "
                             f"{md.get('optiloc_version', '?')})")
    proto = md.get("protocol_version", "?")
    if check_version and proto != str(_expected_protocol()):
        raise RecordingError(
            f"{name}: recorded with protocol version {proto}; this optiloc speaks protocol "
            f"version {_expected_protocol()} (recorded by optiloc "
            f"{md.get('optiloc_version', '?')}); replay it with that version")
    try:
        session = json.loads(md.get("session", "{}"))
    except json.JSONDecodeError as err:
        raise RecordingError(f"{name}: corrupted: the session metadata is not JSON ({err.msg})"
                             ) from err
    if not isinstance(session, dict):
        raise RecordingError(f"{name}: corrupted: the session metadata is not a JSON object")
    counts: dict[str, int] = {}
    for m in messages:
        counts[m.topic] = counts.get(m.topic, 0) + 1
    return Recording(path=p, metadata=md, session=session, messages=messages, library=library,
                     truncated=not saw_footer, complete_bytes=complete, counts=counts,
                     topics=frozenset(c.topic for c in channels.values()))


_REQUIRED = {topic: tuple(schema.get("required", ())) for topic, (_, schema) in
             S.SCHEMAS.items()}


def _decode(name: str, ch: Channel, rec: Message) -> RecordedMessage:
    """Decode one JSON message and check its required fields (optiloc topics only)."""
    if ch.message_encoding != "json":
        body: dict[str, Any] = {"_raw": bytes(rec.data)}
        return RecordedMessage(ch.topic, rec.log_time, rec.sequence, body)
    try:
        body = json.loads(rec.data)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise RecordingError(f"{name}: corrupted: message {rec.sequence} on {ch.topic} is not "
                             "JSON") from err
    if not isinstance(body, dict):
        raise RecordingError(f"{name}: corrupted: message {rec.sequence} on {ch.topic} is not "
                             "a JSON object")
    missing = [k for k in _REQUIRED.get(ch.topic, ()) if k not in body]
    if missing:
        raise RecordingError(f"{name}: corrupted: message {rec.sequence} on {ch.topic} lacks "
                             f"{', '.join(missing)}")
    return RecordedMessage(ch.topic, rec.log_time, rec.sequence, body)

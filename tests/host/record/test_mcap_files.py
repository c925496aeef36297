"""The recorder writes valid MCAP; the reader gives one clear message for every bad file."""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest
from mcap.writer import Writer

from host.daemon.buscore import Bearing
from host.daemon.sinks import Pose
from host.record import schemas as S
from host.record import writer as W
from host.record.reader import RecordingError, read_recording
from host.record.writer import Recorder, RecorderError


def _pose(k: int) -> Pose:
    t = 1_700_000_000.0 + k * 0.02
    return Pose(seq=k + 1, time=t, x=0.1 * k + 1e-17, y=-2.0 + 1 / 3, vx=0.5, vy=-0.25,
                cov=[[0.01 * (i == j) + 1e-20 * i for j in range(4)] for i in range(4)],
                method="mins-fixed", status="ok", age=0.003, pair=(1, 3), S=2.5,
                beacons=(1, 2, 3))


def make_recording(path: Path, n: int = 200, chunk_size: int = 4096) -> Recorder:
    rec = Recorder(path, {"grid_unit_m": 0.23, "estimator": {"method": "mins-fixed"}},
                   chunk_size=chunk_size)
    rec.open()
    for k in range(n):
        t = 1_700_000_000.0 + k * 0.02
        rec.wire(t, "tx", bytes([2, 1, 1, k % 255 + 1, 7, 0]))
        rec.wire(t + 0.001, "rx", bytes([3, 0, 1, 2, 0x87, 0]))
        rec.bearing(Bearing(address=1 + k % 3, index=k % 3, t=t, theta=0.123456789 * k,
                            rx_mono=k * 0.02, quality=0, amplitude=900))
        rec.pose(_pose(k))
        if k % 50 == 0:
            rec.event(t, "online", {"node": 1})
    rec.close_sync()
    return rec


def test_round_trip_is_bit_exact(tmp_path: Path) -> None:
    f = tmp_path / "s.mcap"
    make_recording(f)
    r = read_recording(f)
    assert r.counts == {S.T_FRAMES: 400, S.T_BEARINGS: 200, S.T_POSE: 200,
                        S.T_POSE_STATE: 200, S.T_NODES: 4}
    assert r.session["estimator"]["method"] == "mins-fixed"
    states = r.topic(S.T_POSE_STATE)
    for k, m in enumerate(states):
        p = _pose(k)
        assert m.data["x"] == p.x and m.data["y"] == p.y and m.data["time"] == p.time
        assert m.data["cov"] == [c for row in p.cov for c in row]
    bearings = r.topic(S.T_BEARINGS)
    assert [m.data["theta"] for m in bearings] == [0.123456789 * k for k in range(200)]
    # file order is write order: tx, rx, bearing, pose, state for every k
    assert [m.topic for m in r.messages[:5]] == [S.T_FRAMES, S.T_FRAMES, S.T_BEARINGS,
                                                 S.T_POSE, S.T_POSE_STATE]


def test_foxglove_pose_in_frame_shape(tmp_path: Path) -> None:
    f = tmp_path / "s.mcap"
    make_recording(f, n=3)
    r = read_recording(f)
    m = r.topic(S.T_POSE)[1].data
    assert set(m) == {"timestamp", "frame_id", "pose"}
    assert m["pose"]["position"]["x"] == pytest.approx(0.1 * 0.23)
    assert m["pose"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    assert m["timestamp"] == {"sec": 1_700_000_000, "nsec": 20_000_000}


def test_schemas_are_json_schema(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    f = tmp_path / "s.mcap"
    make_recording(f, n=2)
    with f.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    names = {s.name: s for s in summary.schemas.values()}
    assert "foxglove.PoseInFrame" in names
    for s in names.values():
        assert s.encoding == "jsonschema"
        assert json.loads(s.data)["type"] == "object"
    assert {c.message_encoding for c in summary.channels.values()} == {"json"}


def test_existing_file_is_not_overwritten(tmp_path: Path) -> None:
    f = tmp_path / "s.mcap"
    f.write_bytes(b"precious")
    with pytest.raises(RecorderError, match="file exists; not overwritten"):
        Recorder(f).open()
    assert f.read_bytes() == b"precious"


def test_missing_folder_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(RecorderError, match="does not exist"):
        Recorder(tmp_path / "no" / "s.mcap").open()


@pytest.mark.parametrize("cut", [0.3, 0.6, 0.999])
def test_truncated_file(tmp_path: Path, cut: float) -> None:
    f = tmp_path / "s.mcap"
    make_recording(f, n=400, chunk_size=2048)
    data = f.read_bytes()
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(RecordingError, match=r"truncated at byte \d+ \(no footer"):
        read_recording(bad)
    salvaged = read_recording(bad, allow_truncated=True)
    assert salvaged.truncated
    n_full = len(read_recording(f).messages)
    assert 0 < len(salvaged.messages) <= n_full
    if cut < 0.7:  # well inside the data section: the last chunks are lost
        assert len(salvaged.messages) < n_full
    # what was salvaged is a prefix of the real thing, intact
    full = read_recording(f).messages
    assert salvaged.messages == full[: len(salvaged.messages)]


def test_truncated_before_the_session(tmp_path: Path) -> None:
    f = tmp_path / "s.mcap"
    make_recording(f, n=5)
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(f.read_bytes()[:40])
    with pytest.raises(RecordingError, match="before its session record"):
        read_recording(bad, allow_truncated=True)


def test_every_flipped_bit_is_caught(tmp_path: Path) -> None:
    """200 random single-bit flips anywhere in the file: each gives a RecordingError."""
    f = tmp_path / "s.mcap"
    make_recording(f, n=60, chunk_size=1024)
    data = f.read_bytes()
    rng = random.Random(7)
    bad = tmp_path / "bad.mcap"
    for _ in range(200):
        b = bytearray(data)
        pos = rng.randrange(len(b))
        b[pos] ^= 1 << rng.randrange(8)
        bad.write_bytes(bytes(b))
        with pytest.raises(RecordingError):
            read_recording(bad)


def test_not_mcap_and_empty(tmp_path: Path) -> None:
    f = tmp_path / "x.mcap"
    f.write_text("this is a log file\n")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        read_recording(f)
    f.write_bytes(b"")
    with pytest.raises(RecordingError, match="empty file"):
        read_recording(f)
    with pytest.raises(RecordingError, match="no such file"):
        read_recording(tmp_path / "none.mcap")


def test_mcap_from_another_program(tmp_path: Path) -> None:
    f = tmp_path / "ros.mcap"
    with f.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="rosbag2")
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        ch = w.register_channel("/chatter", "cdr", sid)
        w.add_message(ch, log_time=1, data=b"\x00\x01\x00\x00", publish_time=1)
        w.finish()
    with pytest.raises(RecordingError, match=r"another program.*'rosbag2'.*ros2.*/chatter"):
        read_recording(f)


def test_other_protocol_version(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "v2.mcap"
    monkeypatch.setattr(W, "protocol_version", lambda: 2)
    make_recording(f, n=3)
    monkeypatch.undo()
    with pytest.raises(RecordingError, match="recorded with protocol version 2; this optiloc "
                                             "speaks protocol version 1"):
        read_recording(f)


def test_close_twice_and_write_after_close_are_harmless(tmp_path: Path) -> None:
    f = tmp_path / "s.mcap"
    rec = make_recording(f, n=3)
    rec.close_sync()
    rec.frame(0.0, "rx", b"\x01\x00")
    assert len(read_recording(f).messages) == 3 * 5 + 1

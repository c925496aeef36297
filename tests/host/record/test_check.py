"""host-replay --check: a faithful recording passes; any altered pose is named and fails."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from host.record import schemas as S
from host.record.check import check_recording
from host.record.reader import read_recording
from host.record.writer import Recorder
from host.replay import main
from tests.host.record.synth import record_synthetic


@pytest.mark.parametrize("method", ["mins-fixed", "avg-variable", "bearing-filter"])
def test_recording_checks_out_bit_for_bit(tmp_path: Path, method: str) -> None:
    f = tmp_path / "s.mcap"
    record_synthetic(f, method=method)
    res = check_recording(read_recording(f))
    assert res.ok, res.first_difference
    assert res.compared == res.recorded > 100
    assert res.max_abs_diff == 0.0  # same inputs, same code: the same doubles


def test_heartbeats_are_skipped(tmp_path: Path) -> None:
    f = tmp_path / "s.mcap"
    record_synthetic(f, heartbeat_every=10)
    rec = read_recording(f)
    states = rec.topic(S.T_POSE_STATE)
    assert any(m.data["status"] == "stale" for m in states)
    res = check_recording(rec)
    assert res.ok, res.first_difference
    assert res.recorded < len(states)


def _rewrite(src: Path, dst: Path, change: int, field: str, delta: float) -> None:
    """Copy a recording, altering one field of the change-th /pose/state message."""
    rec = read_recording(src)
    out = Recorder(dst, rec.session)
    out.open()
    k = 0
    for m in rec.messages:
        data = dict(m.data)
        if m.topic == S.T_POSE_STATE:
            if k == change:
                if field == "cov":
                    data["cov"] = list(data["cov"])
                    data["cov"][5] += delta
                else:
                    data[field] += delta
            k += 1
        out._write(m.topic, m.log_time * 1e-9, data)
    out.close_sync()


@pytest.mark.parametrize("field, delta, named", [
    ("x", 1e-8, "x recorded"), ("vy", 2e-9, "vy recorded"), ("cov", 1e-7, "cov[1][1]")])
def test_difference_beyond_tolerance_is_named(tmp_path: Path, field: str, delta: float,
                                              named: str, capsys: pytest.CaptureFixture) -> None:
    good = tmp_path / "good.mcap"
    record_synthetic(good, seconds=1.0)
    bad = tmp_path / "bad.mcap"
    _rewrite(good, bad, 17, field, delta)
    assert main(["--check", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "pose 18 (seq 18," in err and named in err and "DIFFERENT" in err


def test_difference_within_tolerance_passes(tmp_path: Path, capsys) -> None:
    good = tmp_path / "good.mcap"
    record_synthetic(good, seconds=1.0)
    bad = tmp_path / "bad.mcap"
    _rewrite(good, bad, 3, "x", 1e-12)
    assert main(["--check", str(bad)]) == 0
    assert "OK:" in capsys.readouterr().out


def test_missing_pose_is_named(tmp_path: Path, capsys) -> None:
    good = tmp_path / "good.mcap"
    record_synthetic(good, seconds=1.0)
    rec = read_recording(good)
    bad = tmp_path / "bad.mcap"
    out = Recorder(bad, rec.session)
    out.open()
    for m in rec.messages[:-2]:  # drop the last pose, keep its bearing
        out._write(m.topic, m.log_time * 1e-9, m.data)
    out.close_sync()
    assert main(["--check", str(bad)]) == 1
    assert "produced by the replay but not recorded" in capsys.readouterr().err


def test_cli_bad_files_exit_2_with_one_line(tmp_path: Path, capsys) -> None:
    f = tmp_path / "x.mcap"
    f.write_text("nope")
    assert main(["--check", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not an MCAP file" in err


def test_cli_info_and_poses(tmp_path: Path, capsys) -> None:
    f = tmp_path / "s.mcap"
    record_synthetic(f, seconds=1.0)
    assert main(["--info", str(f)]) == 0
    assert "/pose/state" in capsys.readouterr().out
    assert main(["--poses", str(f)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == read_recording(f).counts[S.T_POSE_STATE]
    assert json.loads(lines[0])["class"] == "POSE"


def test_truncated_recording_checks_with_allow_truncated(tmp_path: Path, capsys) -> None:
    f = tmp_path / "s.mcap"
    record_synthetic(f, seconds=8.0)
    data = f.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert main(["--check", str(cut)]) == 2
    assert "truncated" in capsys.readouterr().err
    assert main(["--check", str(cut), "--allow-truncated"]) == 0
    assert "[truncated file]" in capsys.readouterr().out


GOLDEN_V2 = Path(__file__).parent / "golden" / "odometry.mcap"  # v2 POLLs, one pose per POLL


def _copy_without_marks(dst: Path, drop_channel: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """The v2 golden recording without its /cycles marks (and without the channel: as written
    before it existed)."""
    rec = read_recording(GOLDEN_V2)
    if drop_channel:
        monkeypatch.setattr(S, "SCHEMAS", {k: v for k, v in S.SCHEMAS.items()
                                           if k != S.T_CYCLES})
    out = Recorder(dst, rec.session)
    out.open()
    for m in rec.messages:
        if m.topic != S.T_CYCLES:
            out._write(m.topic, m.log_time * 1e-9, dict(m.data))
    out.close_sync()


def test_one_pose_per_poll_checks_out_with_the_poll_marks() -> None:
    rec = read_recording(GOLDEN_V2)
    assert rec.session["config"]["estimator"]["publish"] == "cycle"
    marks = rec.topic(S.T_CYCLES)
    assert len(marks) >= 2 * rec.counts[S.T_POSE_STATE] and marks[0].data["begins"] is True
    res = check_recording(rec)
    assert res.ok, res.first_difference
    assert res.compared == res.recorded > 50 and res.max_abs_diff == 0.0


def test_without_the_poll_marks_the_poses_differ(tmp_path: Path, capsys,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "no_marks.mcap"
    _copy_without_marks(f, drop_channel=False, monkeypatch=monkeypatch)
    assert main(["--check", str(f)]) == 1  # a pose per bearing: not what was served
    assert "DIFFERENT" in capsys.readouterr().err


def test_a_v2_recording_from_before_the_marks_says_how_to_check_it(
        tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "old.mcap"
    _copy_without_marks(f, drop_channel=True, monkeypatch=monkeypatch)
    monkeypatch.undo()
    assert S.T_CYCLES not in read_recording(f).topics
    assert main(["--check", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "recorded before /cycles" in err and "host-replay" in err

"""The golden recordings replay to the poses committed next to them, every time, to the bit.

Four short sessions recorded from the real daemon (tests/host/record/make_golden.py): clean,
with corrupted bytes on the line, with node 2 dropping out for 1.5 s, and with the robot's
odometry and gyro sent over the pose socket (inputs fused by the pose filter, some late).
Each must (1) pass ``host-replay --check`` (the recorded bearings re-run through the fusion
glue give the recorded poses exactly), (2) replay from its raw bus bytes through the
daemon's input path to the poses in NAME.poses.jsonl (within 1e-9), and (3) give identical
doubles on a second replay.
"""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path

import pytest

from host.record import schemas as S
from host.record.check import check_recording
from host.record.reader import read_recording
from host.record.replay import replay_poses
from host.replay import main as replay_main
from tests.host.record.make_golden import SCENARIOS, pose_record

GOLDEN = Path(__file__).with_name("golden")


def _expected(name: str) -> list[dict]:
    return [json.loads(line) for line in (GOLDEN / f"{name}.poses.jsonl").read_text().splitlines()]


def _close(a: dict, b: dict, tol: float = 1e-9) -> str | None:
    for k in ("time", "x", "y", "vx", "vy"):
        if abs(a[k] - b[k]) > tol:
            return f"{k}: {a[k]!r} != {b[k]!r}"
    for j, (u, v) in enumerate(zip(a["cov"], b["cov"], strict=True)):
        if abs(u - v) > tol:
            return f"cov[{j}]: {u!r} != {v!r}"
    for k in ("pair", "status", "beacons"):
        if a[k] != b[k]:
            return f"{k}: {a[k]!r} != {b[k]!r}"
    if ("heading" in a) != ("heading" in b):
        return f"heading: {a.get('heading')!r} != {b.get('heading')!r}"
    for k in ("heading", "heading_sigma"):
        if k in a and abs(a[k] - b[k]) > tol:
            return f"{k}: {a[k]!r} != {b[k]!r}"
    if (a["S"] is None) != (b["S"] is None) or (a["S"] is not None
                                                and abs(a["S"] - b["S"]) > tol * max(1, a["S"])):
        return f"S: {a['S']!r} != {b['S']!r}"
    return None


@pytest.mark.parametrize("name", SCENARIOS)
def test_golden_is_small_and_valid(name: str) -> None:
    f = GOLDEN / f"{name}.mcap"
    assert f.stat().st_size < 200 * 1024
    rec = read_recording(f)
    assert not rec.truncated
    assert rec.counts[S.T_POSE_STATE] > 50 and rec.counts[S.T_FRAMES] > 200


@pytest.mark.parametrize("name", SCENARIOS)
def test_golden_checks_out(name: str, capsys: pytest.CaptureFixture) -> None:
    assert replay_main(["--check", str(GOLDEN / f"{name}.mcap")]) == 0
    assert "OK:" in capsys.readouterr().out
    res = check_recording(read_recording(GOLDEN / f"{name}.mcap"))
    assert res.max_abs_diff <= 1e-9


@pytest.mark.parametrize("name", SCENARIOS)
def test_golden_replays_to_its_poses_deterministically(name: str) -> None:
    rec = read_recording(GOLDEN / f"{name}.mcap")
    first, stats = asyncio.run(replay_poses(rec))
    second, _ = asyncio.run(replay_poses(rec))
    got = [pose_record(p) for p in first]
    assert got == [pose_record(p) for p in second]  # same file, same doubles
    want = _expected(name)
    assert len(got) == len(want)
    for k, (a, b) in enumerate(zip(got, want, strict=True)):
        problem = _close(a, b)
        assert problem is None, f"{name} pose {k + 1}: {problem}"
    assert stats.bearings == rec.counts[S.T_BEARINGS]


def test_faults_golden_has_damaged_frames() -> None:
    rec = read_recording(GOLDEN / "faults.mcap")
    _, stats = asyncio.run(replay_poses(rec))
    assert stats.bad_frames > 0
    clean = read_recording(GOLDEN / "clean.mcap")
    _, clean_stats = asyncio.run(replay_poses(clean))
    assert clean_stats.bad_frames == 0


def test_dropout_golden_degrades_and_recovers() -> None:
    rec = read_recording(GOLDEN / "dropout.mcap")
    events = [m.data["name"] for m in rec.topic(S.T_NODES)]
    assert "node_offline" in events
    assert events.count("node_online") >= 4  # three at start, node 2 again after the outage
    poses = _expected("dropout")
    status = [p["status"] for p in poses]
    start = status.index("ok")  # the very first poses may lack a beacon still starting up
    outage = [p for p in poses[start:] if p["status"] == "degraded"]
    assert len(outage) > 10 and all(p["beacons"] == [1, 3] for p in outage)
    last_degraded = max(k for k, s in enumerate(status) if s == "degraded")
    assert "ok" in status[last_degraded:]  # node 2 came back


def test_odometry_golden_carries_the_inputs_and_a_heading() -> None:
    rec = read_recording(GOLDEN / "odometry.mcap")
    assert rec.counts[S.T_ODOM] > 100 and rec.counts[S.T_IMU] > 100
    poses = _expected("odometry")
    with_heading = [p for p in poses if "heading" in p]
    assert len(with_heading) > 0.5 * len(poses)  # the track starts ~1 s after the first fix
    assert all(0 < p["heading_sigma"] < 0.2 for p in with_heading[-10:])
    _, stats = asyncio.run(replay_poses(rec))
    assert stats.inputs == rec.counts[S.T_ODOM] + rec.counts[S.T_IMU]
    # the robot drives the loopback's circle counter-clockwise: heading = position angle + 90°
    for p in with_heading[-10:]:
        expect = math.atan2(p["y"] + 2.0, p["x"]) + math.pi / 2
        err = (p["heading"] - expect + math.pi) % (2 * math.pi) - math.pi
        assert abs(err) < math.radians(10), (p, math.degrees(err))

"""The hostless master (firmware/hostless.py) on CPython: as the host side of the CPython
loopback (three SimBoard nodes, virtual time) it brings the nodes up, polls them under the
bus contract, and prints POSE lines with the daemon's fields that track the robot; its
integer helpers (decimal output, bearing rate, align) against float references; its bad
configurations and the flash tool's --hostless options fail with one clear line."""

from __future__ import annotations

import json
import math
import random

import pytest

from firmware import hostless as H
from firmware.flash import UsageError, hostless_settings
from firmware.flash import main as flash_main
from host.daemon.sinks import Pose
from tests.firmware.hostless_harness import cpython_run, fixed_r, parse_poses

PAPER = [(-3.0, -3.0), (0.0, 0.0), (3.0, -3.0)]


@pytest.fixture(scope="module")
def session():
    eng, master, out = cpython_run(seconds=4.0, seed=3)
    return eng, master, out.getvalue()


def _errors(eng, poses):
    return [math.hypot(p["x"] - eng.world.pose(p["time"])[0],
                       p["y"] - eng.world.pose(p["time"])[1]) for p in poses]


def test_master_tracks_the_robot_at_more_than_20_poses_per_second(session):
    eng, m, text = session
    poses = parse_poses(text)
    assert m.phase == [H.PH_TRACK] * 3, m.phase
    assert len(poses) > 50, text[:500]
    t0 = poses[0]["time"]
    late = [p for p in poses if p["time"] >= t0 + 0.5]
    span = late[-1]["time"] - late[0]["time"]
    assert span > 0.8
    rate = (len(late) - 1) / span
    errs = _errors(eng, late)
    mean = sum(errs) / len(errs)
    print(f"CPython loopback: {rate:.0f} poses/s, mean error {mean:.5f} gu, hints {m.hints}")
    assert rate >= 20
    assert mean < 0.003, f"mean error {mean:.5f} gu"
    assert all(p["status"] == "ok" for p in late)
    assert all(b["seq"] == a["seq"] + 1 and b["time"] >= a["time"]
               for a, b in zip(poses, poses[1:], strict=False))
    # the bus: no collisions, every request answered, nothing unmatched
    st = eng.stats
    assert (st["collisions"], st["host_collisions"]) == (0, 0)
    assert (m.timeouts, m.bad, m.errors) == (0, 0, 0)
    assert m.hints > 0


def test_master_is_within_1_2x_of_the_daemon_on_the_same_bus_exchange(session):
    """The daemon's bus core and fusion (host-daemon --replay's code) fed the very frames the
    master exchanged, with its R_c and q: the master's mean error is within 1.2x of the
    daemon's mins-fixed (float, with align), and far below the daemon's mins-fixed-int
    (which has no align)."""
    from tests.firmware.hostless_harness import daemon_replay

    eng, m, text = session
    poses = parse_poses(text)
    start = poses[0]["time"] + 0.5
    mine = _errors(eng, [p for p in poses if p["time"] >= start])
    beacons = [tuple(map(float, b)) for b in eng.world.beacons]
    r = fixed_r(beacons, 0.02)
    got = {}
    for method in ("mins-fixed", "mins-fixed-int"):
        theirs = [p for p in daemon_replay(m.board.wire, beacons, r, method, eng.byte_us / 1e6)
                  if p.time >= start]
        assert len(theirs) >= 0.9 * len(mine)
        errs = [math.hypot(p.x - eng.world.pose(p.time)[0], p.y - eng.world.pose(p.time)[1])
                for p in theirs]
        got[method] = sum(errs) / len(errs)
    ours = sum(mine) / len(mine)
    print(f"same bus exchange: hostless {ours:.5f}, daemon {got}")
    assert ours <= 1.2 * got["mins-fixed"]
    assert ours < got["mins-fixed-int"]


def test_pose_lines_have_the_daemons_fields(session):
    _, _, text = session
    poses = parse_poses(text)
    ref = Pose(seq=1, time=0.0, x=0.0, y=0.0, vx=0.0, vy=0.0, cov=[[0.0] * 4] * 4,
               method="mins-fixed-int", status="ok", age=0.0, pair=(1, 2), S=1.0,
               beacons=(1, 2, 3)).to_dict()
    for p in poses[:20]:
        assert set(p) == set(ref)
        assert p["class"] == "POSE" and p["method"] == "mins-fixed-int"
        assert len(p["cov"]) == 4 and all(len(row) == 4 for row in p["cov"])
        assert p["cov"][0][1] == p["cov"][1][0] and p["cov"][0][0] > 0
        assert p["pair"][0] in (1, 2, 3) and p["S"] > 0
        assert (p["beacons"] == [1, 2, 3]) == (p["status"] == "ok")
        assert len(p["beacons"]) >= 2 and set(p["beacons"]) <= {1, 2, 3}
    first = text.splitlines()[0]
    assert json.loads(first)["class"] == "VERSION"
    stats = [json.loads(x) for x in text.splitlines() if '"STATS"' in x]
    assert stats and stats[-1]["poses"] <= len(poses) and stats[-1]["bearings"] > 0


def test_one_beacon_lost_makes_poses_degraded_then_ok_again():
    eng, m, out = cpython_run(seconds=5.0, seed=3, faults="silent=3@3.5s+0.6s")
    poses = parse_poses(out.getvalue())
    during = [p for p in poses if 3.75 <= p["time"] <= 4.0]
    after = [p for p in poses if p["time"] >= 4.6]
    assert during and all(p["status"] == "degraded" and 3 not in p["beacons"]
                          for p in during)
    assert after and after[-1]["status"] == "ok"
    assert m.timeouts > 0


@pytest.mark.parametrize("v", [0, 1, -1, 65535, 65536, -65537, 123456789, -(1 << 29),
                               (1 << 29) + 12345])
def test_q16_decimal(v):
    out: list[str] = []
    H._q16(v, out)
    assert abs(float("".join(out)) - v / 65536) <= 0.5e-6 + 1e-12


def test_q22_decimal_matches_float_to_its_last_place():
    rng = random.Random(5)
    for v in [0, 1, -1, (1 << 22) - 1, 1 << 22, -(1 << 27)] + [
            rng.randrange(-(1 << 29), 1 << 29) for _ in range(2000)]:
        out: list[str] = []
        H._q22(v, out)
        text = "".join(out)
        assert len(text.split(".")[1]) == 7
        assert abs(float(text) - v / (1 << 22)) <= 0.5e-7 + 1e-12, (v, text)


def test_bearing_rate_and_its_bau_against_floats():
    class Est:
        bx = [round(-3 * 65536)]
        by = [round(-3 * 65536)]
        x = [0, 0, 0, 0]

    m = H.Master.__new__(H.Master)
    m.ip = Est()
    rng = random.Random(9)
    worst = 0.0
    for _ in range(3000):
        px, py = rng.uniform(-60, 60), rng.uniform(-60, 60)
        vx, vy = rng.uniform(-15, 15), rng.uniform(-15, 15)
        Est.x = [round(px * 65536), round(py * 65536), round(vx * 65536), round(vy * 65536)]
        dx, dy = px + 3, py + 3
        got = m._rate(0)
        if math.hypot(dx, dy) < 0.3:
            continue
        want = (dx * vy - dy * vx) / (dx * dx + dy * dy)
        if abs(want) > math.pi:
            assert got == pytest.approx(math.copysign(H._RATE_LIM, want), abs=1)
            continue
        assert got is not None
        worst = max(worst, abs(got / 65536 - want) / max(abs(want), 0.05))
        age = rng.randrange(0, 150001)
        bau = H._bau(got, age)
        # the age in Q15 s (to 16 µs), Q20 rad (2.5 BAU) and 163/64 for 2**24 / (2π 2**20)
        want_bau = got / 65536 * age * 1e-6 * (1 << 24) / (2 * math.pi)
        tol = abs(got / 65536) * 16e-6 * (1 << 24) / (2 * math.pi) + 2e-4 * abs(want_bau) + 2
        assert abs(bau - want_bau) <= tol
    assert worst < 0.02
    Est.x = [round(70 * 65536), 0, 0, 0]  # beyond 64 gu: no rate (small ints not assured)
    assert m._rate(0) is None


def test_bad_configurations_are_one_line_errors():
    r = fixed_r(PAPER, 0.05)
    good = hostless_settings([1, 2, 3], PAPER, [0.0] * 3, r)
    for change, msg in [({"nodes": [1]}, "at least 2"), ({"nodes": [1, 2, 300]}, "1..254"),
                        ({"beacons": good["beacons"][:2]}, "one beacon")]:
        with pytest.raises(ValueError, match=msg):
            H.Master(None, {**good, **change})
    with pytest.raises(UsageError, match="positive definite"):
        hostless_settings([1, 2, 3], PAPER, [0.0] * 3, [[0.0, 0.0], [0.0, 0.0]])
    with pytest.raises(UsageError, match="one beacon position"):
        hostless_settings([1, 2], PAPER, [0.0] * 3, r)


def test_flash_hostless_dry_run_writes_the_master_config(tmp_path, capsys):
    build = tmp_path / "b"
    (build / "firmware").mkdir(parents=True)
    (build / "protocol").mkdir()
    files = {"firmware/node.mpy": "x", "protocol/frames.mpy": "x", "firmware/hostless.mpy": "x"}
    for f in files:
        (build / f).write_text("x")
    (build / "manifest.json").write_text(json.dumps({"files": files}))
    rc = flash_main(["--port", "/dev/null", "--hostless", "1,2,3", "--build", str(build),
                     "--r", "1e-4,0,1e-4", "--baud", "230400", "--dry-run"])
    out = capsys.readouterr().out
    assert rc == 0
    line = next(x for x in out.splitlines() if x.startswith("HOSTLESS = "))
    cfg = eval(line[len("HOSTLESS = "):])  # noqa: S307 - the literal the tool wrote
    assert cfg["nodes"] == [1, 2, 3] and cfg["r"] == [419, 0, 419]
    assert cfg["beacons"] == [[-196608, -196608], [0, 0], [196608, -196608]]
    assert "BOARD = {'baud': 230400}" in out and "ADDRESS = 0" in out
    for bad, msg in [(["--r", "1,2"], "expected 3 numbers"),
                     (["--beacons", "0,0;1"], "expected 2 numbers"),
                     (["--r", "0,0,0"], "positive definite"), (["--rate", "0"], "1..1000"),
                     (["--baud", "5"], "1200..4000000")]:
        rc = flash_main(["--port", "/dev/null", "--hostless", "1,2,3", "--build", str(build),
                         "--dry-run", *bad])
        err = capsys.readouterr().err
        assert rc == 2 and msg in err and len(err.strip().splitlines()) == 1, err


@pytest.fixture
def fake_machine():
    """The stand-in machine module of tests/mp/test_fw_board.py (main.py on CPython)."""
    import sys

    saved = {k: sys.modules.get(k) for k in ("machine", "node_config", "firmware.main")}
    from tests.mp import test_fw_board as fb

    fb._install()
    yield fb
    for k, v in saved.items():
        if v is None:
            sys.modules.pop(k, None)
        else:
            sys.modules[k] = v


def test_main_runs_the_master_for_a_hostless_config(fake_machine, capsys):
    import sys

    from protocol import messages as M
    from protocol.frames import FrameDecoder

    fb = fake_machine
    hl = hostless_settings([4, 5, 6], PAPER, [0.0] * 3, fixed_r(PAPER, 0.05))

    class Cfg:
        ADDRESS = 0
        BOARD = {"baud": 230400}
        WDT_MS = 1500
        HOSTLESS = hl

    sys.modules["node_config"] = Cfg
    import firmware.main as fm

    fm.GRACE_MS = 0
    fb.FakeWDT.feeds = 0
    fb.FakeWDT.limit = 40  # then the stand-in watchdog stops the loop
    with pytest.raises(fb._Stop):
        fm.main()
    out = capsys.readouterr().out
    assert "optiloc hostless master of nodes [4, 5, 6]" in out
    assert '{"class":"VERSION","release":"optiloc-hostless' in out
    frames = FrameDecoder().feed(bytes(fb.FakeUART.last.out))
    assert frames and all(f.kind == M.PING and f.src == M.ADDR_HOST for f in frames)
    # nobody answers: node 4 first, the others after its reply timeout (wall-clock ticks here)
    assert frames[0].dst == 4 and {f.dst for f in frames} <= {4, 5, 6}
    assert fb.FakeUART.last.baudrate == 230400 and fb.FakePin.made[2].v == 0  # DE low


def test_main_refuses_a_broken_hostless_config_with_one_line(fake_machine, capsys):
    import sys

    class Cfg:
        ADDRESS = 0
        HOSTLESS = {"nodes": [1, 2], "beacons": [[0, 0]]}

    sys.modules["node_config"] = Cfg
    import firmware.main as fm

    def stop(*_a):
        raise fake_machine._Stop

    fm._blink_forever = stop
    with pytest.raises(fake_machine._Stop):
        fm.main()
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and "HOSTLESS is not usable" in out[0], out

"""`make demo` (python -m host.demo): the daemon on the built-in loopback and a watching client
serve live poses; a timed run, Ctrl-C and SIGTERM each stop both children and leave nothing
running (the children run in their own sessions, so only the demo can stop them)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.timeout(240)


def _running_with(token: str) -> list[int]:
    """PIDs of processes whose command line holds token (the demo's private socket dir)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        if token.encode() in cmd:
            pids.append(int(d.name))
    return pids


def _start() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "host.demo", "--json"], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _poses_then_tmpdir(p: subprocess.Popen, n: int) -> tuple[list[dict], str]:
    """Read the demo's output until n POSE lines have arrived; (poses, its socket dir)."""
    assert p.stdout is not None
    tmp, poses = "", []
    deadline = time.monotonic() + 120  # a loaded machine: the wait ends as soon as poses come
    while len(poses) < n and time.monotonic() < deadline:
        line = p.stdout.readline()
        if not line:
            break
        if line.startswith("demo: host-daemon"):
            tmp = os.path.dirname(line.split(" and ", 1)[1].strip())
        elif line.startswith("{"):
            msg = json.loads(line)
            if msg.get("class") == "POSE":
                poses.append(msg)
    return poses, tmp


def _stop(p: subprocess.Popen, tmp: str) -> None:
    """However the test ended: the demo asked to stop (it stops its children), then killed;
    and any child it left behind killed too (never orphans on a failed run)."""
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(10)
    for pid in _running_with(tmp) if tmp else []:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, (signal.SIGTERM, signal.SIGINT)],
                         ids=["SIGINT", "SIGTERM", "SIGTERM then SIGINT"])
def test_demo_serves_poses_and_a_signal_stops_everything(sig):
    """Session 12: `timeout 25 make demo` printed a traceback: make and timeout each passed a
    signal on, and the second interrupted the stop. Now the second is ignored."""
    p = _start()
    try:
        poses, tmp = _poses_then_tmpdir(p, 10)
        assert tmp and len(poses) == 10, f"{len(poses)} poses; stderr: {p.stderr.read()[-500:]}"
        # a loaded machine lags the wall-clock loopback: a pose may be "stale", not all
        assert all(m["status"] in ("ok", "degraded", "init", "stale") for m in poses)
        assert any(m["status"] in ("ok", "degraded") for m in poses), poses
        assert poses[-1]["seq"] > poses[0]["seq"]
        assert len(_running_with(tmp)) == 2  # the daemon and the client
        for one in sig if isinstance(sig, tuple) else (sig,):
            p.send_signal(one)  # back to back: the second comes while the first is handled
        rc = p.wait(60)
    finally:
        _stop(p, tmp)
    assert rc == 0
    assert _running_with(tmp) == [], "the demo left its daemon or client running"
    assert not os.path.exists(tmp)
    assert "Traceback" not in p.stderr.read()


def test_demo_seconds_ends_by_itself():
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "host.demo", "--json", "--seconds", "6"], cwd=REPO,
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-500:]
    assert time.monotonic() - t0 >= 6
    # the client was watching (the daemon answered it); poses are the other test's (a loaded
    # machine may not bring the loopback's nodes up within the run)
    assert "demo: watching poses" in p.stdout, p.stdout[-500:]
    tmp = next((os.path.dirname(x.split(" and ", 1)[1].strip()) for x in p.stdout.splitlines()
                if x.startswith("demo: host-daemon")), "")
    assert tmp and _running_with(tmp) == [] and not os.path.exists(tmp)

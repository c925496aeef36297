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


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_demo_serves_poses_and_a_signal_stops_everything(sig):
    p = _start()
    try:
        poses, tmp = _poses_then_tmpdir(p, 10)
        assert tmp and len(poses) == 10, f"{len(poses)} poses; stderr: {p.stderr.read()[-500:]}"
        assert all(m["status"] in ("ok", "degraded", "init") for m in poses)
        assert poses[-1]["seq"] > poses[0]["seq"]
        assert len(_running_with(tmp)) == 2  # the daemon and the client
        p.send_signal(sig)
        rc = p.wait(60)
    finally:
        if p.poll() is None:
            p.kill()
    assert rc == 0
    assert _running_with(tmp) == [], "the demo left its daemon or client running"
    assert not os.path.exists(tmp)
    assert "Traceback" not in p.stderr.read()


def test_demo_seconds_ends_by_itself():
    p = subprocess.run([sys.executable, "-m", "host.demo", "--json", "--seconds", "4"], cwd=REPO,
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-500:]
    lines = [json.loads(x) for x in p.stdout.splitlines() if x.startswith("{")]
    assert any(m.get("class") == "POSE" for m in lines)

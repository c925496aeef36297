"""host-loopback on the command line: the port on line 1, serve until a signal, counts on exit;
bad options: one line, exit code 2."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import serial

REPO = Path(__file__).resolve().parents[3]
FAKE = "tests.host.loopback.fakes:echo_node"


def run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    # (a generous bound: a loaded machine can take 20 s just to start Python and numpy)
    return subprocess.run([sys.executable, "-m", "host.loopback.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--bogus"], "unrecognized arguments"),
        (["--nodes", "0"], "nodes=0"),
        (["--nodes", "x"], "invalid int"),
        (["--path", "circle:1"], "circle"),
        (["--path", "spiral:1,2"], "spiral"),
        (["--faults", "corrupt=7"], "0..1"),
        (["--faults", "silent=4"], "no node at address 4"),
        (["--beacons", "1,2;3"], "bad position"),
        (["--headings", "a,b"], "expected numbers"),
        (["--nodes", "2", "--beacons", "0,0;1,1;2,2"], "3 positions for 2 nodes"),
        (["--speed", "-1"], "speed"),
        (["--time-scale", "0"], "time_scale=0.0: expected a number in (0, 1]"),
        (["--time-scale", "1.5"], "time_scale=1.5"),
        (["--clock", "/tmp/x.clock"], "only with the emulated clock"),
        (["--rp2040", "--faults", "corrupt=0.1"], "not available with rp2040"),
        (["--rp2040", "--micropython"], "pick one kind of node"),
        (["--tick-ms", "0"], "tick_ms=0.0"),
    ],
)
def test_bad_options_one_line_exit_2(args, words):
    r = run_cli(*args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in r.stderr
    assert r.stdout == ""


def test_help_lists_the_fault_grammar():
    r = run_cli("--help")
    assert r.returncode == 0 and "silent=A[@T][+D]" in r.stdout and "--micropython" in r.stdout


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_serves_until_signalled_and_prints_counts(sig):
    p = subprocess.Popen(
        [sys.executable, "-m", "host.loopback.cli", "--nodes", "2", "--node-factory", FAKE,
         "--faults", "noise=200"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        r, _, _ = select.select([p.stdout], [], [], 15)
        assert r, "no port line"
        link = p.stdout.readline().strip()
        assert os.path.islink(link) and os.readlink(link).startswith("/dev/pts/")
        with serial.Serial(link, 115200, timeout=1) as s:
            s.write(b"\0" + b"2:cli\0")
            assert s.read_until(b"R2:cli\0").endswith(b"R2:cli\0")
        p.send_signal(sig)
        out, err = p.communicate(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, err
    assert "collisions 0" in out and "frames host->nodes 1" in out and "noise" in out
    assert "Traceback" not in err
    assert not os.path.lexists(link)


def test_monitor_prints_frames_and_duration_stops_it():
    from protocol import messages as m
    from protocol.frames import encode_frame

    p = subprocess.Popen(
        [sys.executable, "-m", "host.loopback.cli", "--nodes", "1", "--monitor", "--duration",
         "1.5", "--node-factory", "tests.host.loopback.fakes:chatty_node"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        r, _, _ = select.select([p.stdout], [], [], 15)
        assert r, "no port line"
        link = p.stdout.readline().strip()
        with serial.Serial(link, 115200, timeout=1) as s:
            s.write(encode_frame(1, 0, 9, m.PING, {}))
            assert s.read_until(b"\0")
        out, err = p.communicate(timeout=10)  # --duration ends it
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0
    assert "host ->    1  seq   9  PING" in err and "node 1 ->    0  seq   9  PONG" in err
    assert "frames host->nodes 1" in out

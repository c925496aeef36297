"""host-daemon and host-client as commands: user errors, clean SIGTERM/SIGINT, output."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import sys

import pytest

from tests.host.daemon.fakenode import FakeBus, FakeNode

PY = sys.executable
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(__file__))))


async def run(*args: str, timeout: float = 20.0) -> tuple[int, str, str]:
    p = await asyncio.create_subprocess_exec(PY, *args, cwd=REPO,
                                             stdout=asyncio.subprocess.PIPE,
                                             stderr=asyncio.subprocess.PIPE)
    out, err = await asyncio.wait_for(p.communicate(), timeout)
    return p.returncode, out.decode(), err.decode()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def test_invalid_config_exits_2_naming_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[bus]\nrate_hz = -5\n")
    rc, _out, err = await run("-m", "host.daemon.cli", "--config", str(bad))
    assert rc == 2
    assert err.strip().count("\n") == 0, err  # one line
    assert "bus.rate_hz" in err and "Traceback" not in err


async def test_bad_option_value_exits_2(tmp_path):
    rc, _out, err = await run("-m", "host.daemon.cli", "--listen", "nowhere")
    assert rc == 2 and "server.listen" in err and "Traceback" not in err


@pytest.mark.parametrize("url, text", [
    ("/dev/optiloc-does-not-exist", "no such device"),
    ("nosuch://x", "unknown URL scheme"),
    ("sim://?nodes=zero", "nodes"),
])
async def test_bus_that_does_not_exist_exits_2(tmp_path, url, text):
    rc, _out, err = await run("-m", "host.daemon.cli", "--bus", url, "--listen", "",
                              "--unix", str(tmp_path / "s.sock"))
    assert rc == 2, err
    assert text in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "s.sock").exists()


@pytest.fixture
async def fakebus(tmp_path):
    bus = FakeBus([FakeNode(a, p, seed=2) for a, p in
                   [(1, (-3.0, -3.0)), (2, (0.0, 0.0)), (3, (3.0, -3.0))]],
                  str(tmp_path / "bus"))
    bus.start()
    yield bus
    bus.close()


async def start_daemon(bus: FakeBus, tmp_path, *extra: str):
    port = free_port()
    sock = str(tmp_path / "d.sock")
    p = await asyncio.create_subprocess_exec(
        PY, "-m", "host.daemon.cli", "--bus", bus.port, "--listen", f"127.0.0.1:{port}",
        "--unix", sock, "--log-level", "warning", *extra, cwd=REPO,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    await wait_for_socket(sock, p)
    return p, port, sock


async def wait_for_socket(path: str, proc, timeout_s: float = 60.0) -> None:
    """Until the daemon's unix socket exists (a daemon starting on a loaded machine — numpy's
    import, two pytest workers, a CPU hog — can take many seconds: the wait ends early)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not os.path.exists(path) and proc.returncode is None and loop.time() < end:
        await asyncio.sleep(0.05)
    assert os.path.exists(path), f"daemon did not come up (exit status {proc.returncode})"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
async def test_signal_is_a_clean_shutdown(fakebus, tmp_path, sig):
    p, port, sock = await start_daemon(fakebus, tmp_path)
    r, w = await asyncio.open_unix_connection(sock)
    assert json.loads(await r.readline())["class"] == "VERSION"
    w.write(b'?WATCH={"enable":true}\n')
    await r.readline()
    pose = json.loads(await asyncio.wait_for(r.readline(), 10))
    assert pose["class"] == "POSE"
    p.send_signal(sig)
    _out, err = await asyncio.wait_for(p.communicate(), 10)
    assert p.returncode == 0, err.decode()
    assert not os.path.exists(sock)
    assert b"Traceback" not in err
    w.close()


async def test_address_in_use_exits_2(fakebus, tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        rc, _out, err = await run("-m", "host.daemon.cli", "--bus", fakebus.port,
                                  "--listen", f"127.0.0.1:{port}", "--unix", "")
    assert rc == 2 and "cannot serve poses" in err and "Traceback" not in err


async def test_host_client_json_table_poll_nodes(fakebus, tmp_path):
    p, port, sock = await start_daemon(fakebus, tmp_path)
    try:
        rc, out, err = await run("-m", "host.client", "--connect", f"127.0.0.1:{port}",
                                 "--watch", "--json", "--count", "5")
        assert rc == 0, err
        lines = [json.loads(x) for x in out.splitlines()]
        assert len(lines) == 5 and all(x["class"] == "POSE" for x in lines)
        assert [x["seq"] for x in lines] == sorted(x["seq"] for x in lines)
        rc, out, err = await run("-m", "host.client", "--unix", sock, "--count", "3")
        assert rc == 0, err
        rows = out.splitlines()
        assert rows[0].split()[:3] == ["seq", "time", "x"] and len(rows) == 4
        assert all(r.split()[8] in ("ok", "degraded") for r in rows[1:])
        rc, out, err = await run("-m", "host.client", "--unix", sock, "--poll", "--json")
        assert rc == 0 and json.loads(out)["class"] == "POSE"
        rc, out, err = await run("-m", "host.client", "--unix", sock, "--nodes", "--json")
        nodes = json.loads(out)["nodes"]
        assert rc == 0 and [n["address"] for n in nodes] == [1, 2, 3]
    finally:
        p.send_signal(signal.SIGTERM)
        await asyncio.wait_for(p.communicate(), 10)
    assert p.returncode == 0


async def test_host_client_cannot_connect_exits_2():
    rc, _out, err = await run("-m", "host.client", "--connect", f"127.0.0.1:{free_port()}",
                              "--count", "1")
    assert rc == 2 and "cannot connect" in err and "Traceback" not in err
    rc, _out, err = await run("-m", "host.client", "--connect", "nohost")
    assert rc == 2 and "HOST:PORT" in err


async def test_record_then_replay_serves_the_same_poses(fakebus, tmp_path):
    rec = tmp_path / "run.mcap"
    p, port, sock = await start_daemon(fakebus, tmp_path, "--record", str(rec))
    await asyncio.sleep(2.0)
    p.send_signal(signal.SIGTERM)
    _out, err = await asyncio.wait_for(p.communicate(), 10)
    assert p.returncode == 0, err.decode()
    assert rec.stat().st_size > 1000
    # the same file again is refused in one line (never overwritten)
    rc, _o, e = await run("-m", "host.daemon.cli", "--bus", fakebus.port, "--listen", "",
                          "--unix", str(tmp_path / "x.sock"), "--record", str(rec),
                          "--log-level", "warning")
    assert rc == 2 and "exists" in e and len(e.strip().splitlines()) == 1
    # replay: no bus; the recorded bytes go through the same path and poses are served
    port2 = free_port()
    sock2 = str(tmp_path / "r.sock")
    q = await asyncio.create_subprocess_exec(
        PY, "-m", "host.daemon.cli", "--replay", str(rec), "--speed", "1",
        "--listen", f"127.0.0.1:{port2}", "--unix", sock2, "--log-level", "warning", cwd=REPO,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    try:
        await wait_for_socket(sock2, q)
        r, w = await asyncio.open_unix_connection(sock2)
        assert json.loads(await r.readline())["class"] == "VERSION"
        w.write(b'?WATCH={"enable":true}\n')
        await r.readline()
        pose = json.loads(await asyncio.wait_for(r.readline(), 10))
        assert pose["class"] == "POSE" and pose["method"] == "mins-fixed"
        w.close()
    finally:
        q.send_signal(signal.SIGTERM)
        _o, e = await asyncio.wait_for(q.communicate(), 10)
    assert q.returncode == 0, e.decode()
    rc, _o, e = await run("-m", "host.daemon.cli", "--replay", str(tmp_path / "none.mcap"))
    assert rc == 2 and len(e.strip().splitlines()) == 1 and "Traceback" not in e


async def test_sighup_stops_cleanly_and_the_recording_has_its_footer(fakebus, tmp_path):
    pytest.importorskip("mcap")
    from host.record.reader import read_recording

    rec = tmp_path / "hup.mcap"
    p, _port, sock = await start_daemon(fakebus, tmp_path, "--record", str(rec))
    r, w = await asyncio.open_unix_connection(sock)
    assert json.loads(await r.readline())["class"] == "VERSION"
    w.write(b'?WATCH={"enable":true}\n')
    await r.readline()
    assert json.loads(await asyncio.wait_for(r.readline(), 10))["class"] == "POSE"
    p.send_signal(signal.SIGHUP)  # killed by default action before: no footer, socket left
    _out, err = await asyncio.wait_for(p.communicate(), 10)
    assert p.returncode == 0, err.decode()
    assert not os.path.exists(sock)
    assert b"Traceback" not in err
    recording = read_recording(rec)  # strict: a file without its footer is refused
    assert not recording.truncated and recording.messages
    assert rec.read_bytes()[-8:] == b"\x89MCAP0\r\n"  # the closing magic after the footer
    w.close()


async def test_help_says_what_sighup_does():
    rc, out, _err = await run("-m", "host.daemon.cli", "--help")
    assert rc == 0 and "SIGHUP" in out and "reload" in out


@pytest.mark.parametrize("path", ["/dev/zero", "/dev/urandom"])
async def test_a_config_without_end_exits_2_at_once(path):
    rc, _out, err = await run("-m", "host.daemon.cli", "--config", path, "--bus", "sim://")
    assert rc == 2 and "--config" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("args, text", [
    (["--bus", "/dev/null", "--clock", "/nonexistent/bus.clock"], "--clock: emulated clock"),
    (["--bus", "sim://?time_scale=0.5", "--clock", "/tmp/x.clock"], "starts its own"),
    (["--bus", "sim://?time_scale=2"], "time_scale=2.0: expected a number in (0, 1]"),
    (["--bus", "sim://?rp2040=1&faults=corrupt=0.1"], "not available with rp2040"),
    (["--bus", "sim://?rp2040=1&micropython=1"], "pick one kind of node"),
])
async def test_emulated_clock_user_errors_exit_2_with_one_line(tmp_path, args, text):
    rc, _out, err = await run("-m", "host.daemon.cli", *args, "--listen", "",
                              "--unix", str(tmp_path / "s.sock"))
    assert rc == 2, err
    assert text in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err


async def test_help_states_the_clock_rule():
    rc, out, _err = await run("-m", "host.daemon.cli", "--help")
    assert rc == 0
    text = " ".join(out.split())
    assert "event loop runs on it" in text and "--clock PATH" in text
    rc, out, _err = await run("-m", "host.loopback.cli", "--help")
    assert rc == 0
    text = " ".join(out.split())
    assert "emulated clock" in text and "--time-scale" in text and "--rp2040" in text

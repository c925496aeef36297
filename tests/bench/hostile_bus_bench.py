"""The daemon against a hostile bus (issue 12, bus side), printed, never asserted: CPU and log
bytes under an unpaced 2.3 MB/s socket:// flood of resync garbage, opens and log bytes per
minute against a port that hangs up on every connection, and the longest pose gap with a
forged BEARING time (virtual time, tests/host/daemon/test_buscore.py's rig).

    python -m tests.bench.hostile_bus_bench       (``make bench`` runs it with the others)
"""

from __future__ import annotations

import asyncio
import io
import logging
import subprocess
import sys
import time

from host.daemon.app import Daemon, DaemonSettings
from host.daemon.config import load_config

FLOOD_SERVER = r"""
import random, socket, sys, time
rng = random.Random(1)
junk = bytearray(rng.randrange(1, 256) for _ in range(23000))
for i in range(0, len(junk), 23):
    junk[i] = 0                      # a delimiter every 23 bytes: a "frame" to try each time
junk = bytes(junk)
s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind(("127.0.0.1", 0)); s.listen(1)
print(s.getsockname()[1], flush=True)
while True:
    c, _ = s.accept()
    t0, k = time.monotonic(), 0
    try:
        while True:
            c.sendall(junk); k += 1
            d = t0 + k * 0.01 - time.monotonic()   # 2.3 MB/s
            if d > 0:
                time.sleep(d)
    except OSError:
        c.close()
"""


async def _run_daemon(url: str, seconds: float, **over: float) -> tuple[Daemon, float, int]:
    """(daemon, CPU share of one core, log bytes) for ``seconds`` against ``url``."""
    buf = io.StringIO()
    handler = logging.StreamHandler(buf)
    root = logging.getLogger()
    root.addHandler(handler)
    old_level = root.level
    root.setLevel(logging.INFO)
    try:
        cfg = load_config(None, {"bus.url": url, "server.listen": "127.0.0.1:0",
                                 "server.unix": "", **over})
        d = Daemon(DaemonSettings(config=cfg))
        await d.start()
        task = asyncio.create_task(d.serve_forever())
        c0, w0 = time.process_time(), time.monotonic()
        await asyncio.sleep(seconds)
        cpu = (time.process_time() - c0) / (time.monotonic() - w0)
        d.shutdown()
        await task
    finally:
        root.removeHandler(handler)
        root.setLevel(old_level)
    return d, cpu, len(buf.getvalue())


async def flood(seconds: float = 10.0) -> None:
    proc = subprocess.Popen([sys.executable, "-c", FLOOD_SERVER], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout is not None
        port = int(proc.stdout.readline())
        d, cpu, logged = await _run_daemon(f"socket://127.0.0.1:{port}", seconds)
    finally:
        proc.kill()
        proc.wait()
    info = d.bus_info()
    print(f"  unpaced socket:// flood, 2.3 MB/s of resync garbage, {seconds:.0f} s: daemon CPU "
          f"{cpu * 100:.1f}% of a core; discarded unread {info['rx_flood_discarded'] / 1e6:.1f}"
          f" MB, decoded {info['discarded_bytes'] / 1e6:.2f} MB of garbage; log {logged} bytes "
          "in all (the first report of each kind)")


async def hangup(seconds: float = 10.0) -> None:
    async def slam(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writer.close()

    srv = await asyncio.start_server(slam, "127.0.0.1", 0)
    port = srv.sockets[0].getsockname()[1]
    try:
        d, cpu, logged = await _run_daemon(f"socket://127.0.0.1:{port}", seconds,
                                           **{"bus.reopen_min_s": 0.2, "bus.reopen_max_s": 5.0})
    finally:
        srv.close()
        await srv.wait_closed()
    assert d.bus is not None
    print(f"  a port that hangs up on every connection, {seconds:.0f} s (reopen 0.2..5 s): "
          f"{d.bus.link_opens} opens, CPU {cpu * 100:.1f}%, log {logged} bytes in all (each "
          "failure said once)")


def forged() -> None:
    from tests.host.daemon.test_buscore import POLL_HZ, longest_gap, run_bus

    logging.getLogger("host.daemon.buscore").setLevel(logging.ERROR)  # its one warning each
    for kind in ("future", "past"):
        core, _, sink, _ = run_bus(6.0, forge_at=1003.0, forge=kind)
        gap = longest_gap(sink, after=1001.0)
        print(f"  one forged BEARING time ({kind}), 3 nodes at {POLL_HZ:.0f} Hz: longest pose gap "
              f"{gap * 1e3:.1f} ms (target <= {2e3 / POLL_HZ:.0f} ms = 2 poll periods); "
              f"node 2 bad_time {core.tracks[2].stats.bad_time}")


def main() -> int:
    print("hostile bus (issue 12): figures from one run")
    forged()
    asyncio.run(hangup())
    asyncio.run(flood())
    return 0


if __name__ == "__main__":
    sys.exit(main())

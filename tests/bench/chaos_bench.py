"""Chaos benchmark: the daemon against fault-injecting nodes and hostile clients at once.

    python -m tests.bench.chaos_bench [--minutes 10] [--baseline-s 30] [--watchers 5]
                                      [--bus sim://...] [--rate 50]

The daemon runs as its own process (``host-daemon`` on the loopback with byte corruption,
drops, split replies and line noise), so its RSS, CPU and log are its own. The good watchers
run in a child process (selectors; they read everything at once); the hostile clients run in
this process's asyncio loop. First a baseline with only the good watchers, then the chaos:

- flooders that pipeline 4 KB lines of ``?NODES;`` as fast as the socket takes them (two read
  the replies, one never reads);
- stallers: watchers with a 4 KB receive buffer that never read (dropped after drop_after_s,
  they come back);
- nested JSON (``?WATCH=[[[[...``), random binary, overlong lines;
- churn: connect and close (some with a TCP reset) ~50 times a second;
- slow readers: watchers reading 200 bytes every half second;
- amplification: every 30 s, 200 connections each send one 4 KB line of ``?NODES;`` and never
  read, held 10 s.

Printed: poses lost by the good watchers (gaps in ``seq``: every POSE, heartbeats too, takes
the next one), longest gap between two poses at a good watcher, bearings per node per second
in the baseline and under chaos (target >= 90% of the baseline), daemon RSS (start, max, end;
target <= 100 MB), daemon CPU, log bytes per minute (target <= 10 KB/min after the first
minute) and the most repeated log lines. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import json
import os
import random
import re
import selectors
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FAULTS = "corrupt=0.0005,drop=0.0005,split=0.05,noise=2"
DEFAULT_BUS = f"sim://?nodes=3&seed=1&baud=230400&faults={FAULTS}"
PAGE = os.sysconf("SC_PAGE_SIZE")
HZ = os.sysconf("SC_CLK_TCK")


# ---------------------------------------------------------------------- good watchers

def _watchers(port: int, n: int, seconds: float, out: str) -> None:
    """n watchers that read everything; per watcher the seqs and their arrival times."""
    sel = selectors.DefaultSelector()
    state = []
    for k in range(n):
        s = socket.create_connection(("127.0.0.1", port))
        s.sendall(b'?WATCH={"enable":true}\n')
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ, k)
        state.append({"buf": b"", "seq": [], "t": [], "closed": False})
    print("ready", flush=True)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for key, _ev in sel.select(0.2):
            st = state[key.data]
            try:
                data = key.fileobj.recv(1 << 16)
            except BlockingIOError:
                continue
            except OSError:
                data = b""
            if not data:
                st["closed"] = True
                sel.unregister(key.fileobj)
                continue
            now = time.monotonic()
            *lines, st["buf"] = (st["buf"] + data).split(b"\n")
            for line in lines:
                if line.startswith(b'{"class":"POSE"'):
                    i = line.find(b'"seq":') + 6
                    st["seq"].append(int(line[i:line.find(b",", i)]))
                    st["t"].append(now)
    res = []
    for st in state:
        seq, t = st["seq"], st["t"]
        missing = sum(b - a - 1 for a, b in zip(seq, seq[1:], strict=False) if b > a + 1)
        gaps = [b - a for a, b in zip(t, t[1:], strict=False)]
        res.append({"poses": len(seq), "missing": missing, "closed": st["closed"],
                    "max_gap": max(gaps) if gaps else None,
                    "max_gap_at": (t[gaps.index(max(gaps))] - t[0]) if gaps else None})
    with open(out, "w") as fh:
        json.dump(res, fh)


# ---------------------------------------------------------------------- hostile clients

class Hostile:
    """Every hostile behaviour, as coroutines on one loop, until ``stop`` is set."""

    def __init__(self, port: int, seed: int = 1) -> None:
        self.port = port
        self.stop = asyncio.Event()
        self.rng = random.Random(seed)
        self.counts: collections.Counter[str] = collections.Counter()

    async def _raw(self, rcvbuf: int | None = None) -> socket.socket:
        s = socket.socket()
        if rcvbuf:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        s.setblocking(False)
        await asyncio.get_running_loop().sock_connect(s, ("127.0.0.1", self.port))
        return s

    async def _sleep(self, s: float) -> bool:
        """Sleep ``s``; True if it is time to stop."""
        try:
            await asyncio.wait_for(self.stop.wait(), s)
            return True
        except TimeoutError:
            return False

    async def _guard(self, name: str, coro_fn) -> None:
        while not self.stop.is_set():
            try:
                await coro_fn()
            except (OSError, asyncio.IncompleteReadError, TimeoutError):
                self.counts[name + "_reconnects"] += 1
                if await self._sleep(0.2):
                    return

    async def flood(self, read: bool) -> None:
        line = b"?NODES;" * 585 + b"\n"
        name = "flood_read" if read else "flood_noread"

        async def once() -> None:
            r, w = await asyncio.open_connection("127.0.0.1", self.port)
            drain = None
            if read:
                async def sink() -> None:
                    while await r.read(1 << 16):
                        self.counts["flood_reply_bytes"] += 1
                drain = asyncio.create_task(sink())
            try:
                while not self.stop.is_set():
                    w.write(line)
                    self.counts[name + "_lines"] += 1
                    await asyncio.wait_for(w.drain(), 10.0)
            finally:
                w.transport.abort()
                if drain is not None:
                    drain.cancel()

        await self._guard(name, once)

    async def staller(self) -> None:
        async def once() -> None:
            s = await self._raw(rcvbuf=4096)
            try:
                await asyncio.get_running_loop().sock_sendall(s, b'?WATCH={"enable":true}\n')
                while not self.stop.is_set():  # never read; notice being dropped
                    if await self._sleep(1.0):
                        return
                    try:  # b"" is the end of the stream; pending data stays unread
                        if s.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b"":
                            raise OSError("dropped")
                    except BlockingIOError:
                        pass
            finally:
                s.close()
                self.counts["staller_sessions"] += 1

        await self._guard("staller", once)

    async def slow_reader(self) -> None:
        async def once() -> None:
            r, w = await asyncio.open_connection("127.0.0.1", self.port)
            try:
                w.write(b'?WATCH={"enable":true}\n')
                while not self.stop.is_set():
                    if not await r.read(200):
                        raise OSError("dropped")
                    if await self._sleep(0.5):
                        return
            finally:
                w.transport.abort()

        await self._guard("slow", once)

    async def talker(self, name: str, make_line, per_s: float) -> None:
        async def once() -> None:
            r, w = await asyncio.open_connection("127.0.0.1", self.port)

            async def sink() -> None:
                while await r.read(1 << 16):
                    pass
            drain = asyncio.create_task(sink())
            try:
                while not self.stop.is_set():
                    w.write(make_line())
                    self.counts[name] += 1
                    await asyncio.wait_for(w.drain(), 10.0)
                    if await self._sleep(1.0 / per_s):
                        return
            finally:
                w.transport.abort()
                drain.cancel()

        await self._guard(name, once)

    async def churn(self, per_s: float = 50.0) -> None:
        while not await self._sleep(1.0 / per_s):
            try:
                s = await self._raw()
            except OSError:
                self.counts["churn_refused"] += 1
                continue
            k = self.rng.randrange(3)
            if k == 1:  # a reset
                s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            elif k == 2:
                with _quiet():
                    s.send(b'?WATCH={"enable":true}\n?POLL;' + os.urandom(64))
            s.close()
            self.counts["churn"] += 1

    async def amplify(self, every_s: float = 30.0, n: int = 200, hold_s: float = 10.0) -> None:
        line = b"?NODES;" * 585 + b"\n"
        while not await self._sleep(every_s):
            socks = []
            for _ in range(n):
                try:
                    s = await self._raw(rcvbuf=4096)
                    s.send(line)
                    socks.append(s)
                except OSError:
                    self.counts["amplify_refused"] += 1
            self.counts["amplify_rounds"] += 1
            await self._sleep(hold_s)
            for s in socks:
                s.close()

    def tasks(self, mix: str = "all") -> list[asyncio.Task]:
        if mix == "flood":  # only the request flood of issue 12 #2
            return [asyncio.create_task(j) for j in
                    (self.flood(True), self.flood(True), self.flood(False))]
        nested = b"?WATCH=" + b"[" * 4000 + b"\n"
        rng = self.rng
        jobs = [self.flood(True), self.flood(True), self.flood(False),
                *[self.staller() for _ in range(20)],
                *[self.slow_reader() for _ in range(5)],
                self.talker("nested", lambda: nested, 10.0),
                self.talker("binary", lambda: bytes(rng.randrange(256) for _ in range(300))
                            + b"\n", 10.0),
                self.talker("overlong", lambda: b"?" + b"A" * 20_000 + b"\n", 2.0),
                self.churn(), self.amplify()]
        return [asyncio.create_task(j) for j in jobs]


class _quiet:
    def __enter__(self) -> None: ...

    def __exit__(self, *exc: object) -> bool:
        return exc[0] is not None and issubclass(exc[0], OSError)


# ---------------------------------------------------------------------- the daemon process

def _proc_sample(pid: int) -> tuple[float, float]:
    """(RSS MB, CPU seconds) of a process from /proc."""
    with open(f"/proc/{pid}/statm") as fh:
        rss = int(fh.read().split()[1]) * PAGE / 1e6
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / HZ
    return rss, cpu


async def _nodes(port: int) -> dict[int, int]:
    """Bearings counted per node, from ?NODES (a good, patient client)."""
    r, w = await asyncio.open_connection("127.0.0.1", port)
    try:
        await asyncio.wait_for(r.readline(), 10)
        w.write(b"?NODES;\n")
        while True:
            obj = json.loads(await asyncio.wait_for(r.readline(), 10))
            if obj.get("class") == "NODES":
                return {n["address"]: n.get("bearings", 0) for n in obj["nodes"]}
    finally:
        w.close()


async def _run(a: argparse.Namespace) -> dict:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    tmp = tempfile.mkdtemp(prefix="optiloc-chaos-")
    sock = os.path.join(tmp, "d.sock")
    log_path = os.path.join(tmp, "daemon.log")
    chaos_s = a.minutes * 60.0
    log_fh = open(log_path, "wb")
    daemon = subprocess.Popen([sys.executable, "-m", "host.daemon.cli", "--bus", a.bus,
                               "--rate", str(a.rate), "--listen", f"127.0.0.1:{port}",
                               "--unix", sock, "--log-level", "info"],
                              cwd=REPO, stdout=subprocess.DEVNULL, stderr=log_fh)
    res: dict = {"port": port}
    try:
        for _ in range(400):
            if os.path.exists(sock):
                break
            await asyncio.sleep(0.05)
        else:
            raise RuntimeError("the daemon did not come up")
        await asyncio.sleep(3.0)  # bring-up: nodes homed and tracking
        out = os.path.join(tmp, "watchers.json")
        total = a.baseline_s + chaos_s + 2.0
        wproc = subprocess.Popen([sys.executable, "-m", "tests.bench.chaos_bench",
                                  "--watchers-child", str(port), str(a.watchers), str(total),
                                  out], cwd=REPO, stdout=subprocess.PIPE, text=True)
        assert wproc.stdout is not None
        loop = asyncio.get_running_loop()
        ready = await loop.run_in_executor(None, wproc.stdout.readline)
        assert ready.strip() == "ready", ready
        rss: list[float] = []

        async def sample_until(t_end: float) -> None:
            while time.monotonic() < t_end:
                rss.append(_proc_sample(daemon.pid)[0])
                await asyncio.sleep(1.0)

        # baseline: good watchers only
        t0 = time.monotonic()
        n0, (rss0, cpu0) = await _nodes(port), _proc_sample(daemon.pid)
        await sample_until(t0 + a.baseline_s)
        t1 = time.monotonic()
        n1, (_r1, cpu1) = await _nodes(port), _proc_sample(daemon.pid)
        log1 = os.path.getsize(log_path)
        res["baseline"] = {"hz": {k: (n1[k] - n0[k]) / (t1 - t0) for k in n1},
                           "cpu": (cpu1 - cpu0) / (t1 - t0), "rss": rss0}
        rss.clear()
        # chaos
        hostile = Hostile(port)
        tasks = hostile.tasks(a.mix)
        per_min: list[int] = []
        t_min = t1
        while time.monotonic() < t1 + chaos_s:
            await sample_until(min(t_min + 60.0, t1 + chaos_s))
            t_min = time.monotonic()
            per_min.append(os.path.getsize(log_path))
        hostile.stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
        t2 = time.monotonic()
        n2, (_r2, cpu2) = await _nodes(port), _proc_sample(daemon.pid)
        res["chaos"] = {"hz": {k: (n2[k] - n1[k]) / (t2 - t1) for k in n2},
                        "cpu": (cpu2 - cpu1) / (t2 - t1), "rss_max": max(rss),
                        "rss_end": rss[-1], "seconds": t2 - t1, "counts": dict(hostile.counts)}
        res["log_per_min"] = [b - a_ for a_, b in zip([log1, *per_min[:-1]], per_min, strict=True)]
        res["log_before_chaos"] = log1
        await loop.run_in_executor(None, wproc.wait)
        with open(out) as fh:
            res["watchers"] = json.load(fh)
    finally:
        daemon.terminate()
        try:
            daemon.wait(15)
        except subprocess.TimeoutExpired:
            daemon.kill()
            daemon.wait()
        log_fh.close()
    res["rc"] = daemon.returncode
    with open(log_path, "rb") as fh:
        text = fh.read().decode("utf-8", "replace")
    res["log_bytes"] = len(text)
    kinds: collections.Counter[str] = collections.Counter()
    for line in text.splitlines():
        kinds[re.sub(r"[0-9]+", "N", line.split(" ", 2)[-1])[:90]] += 1
    res["log_top"] = kinds.most_common(6)
    res["socket_left"] = os.path.exists(sock)
    for name in os.listdir(tmp):
        os.unlink(os.path.join(tmp, name))
    os.rmdir(tmp)
    return res


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--watchers-child":
        _watchers(int(argv[1]), int(argv[2]), float(argv[3]), argv[4])
        return 0
    ap = argparse.ArgumentParser(prog="chaos_bench")
    ap.add_argument("--minutes", type=float, default=10.0, help="chaos phase (default 10)")
    ap.add_argument("--baseline-s", type=float, default=30.0,
                    help="good watchers only, first (default 30 s)")
    ap.add_argument("--watchers", type=int, default=5, help="good watchers (default 5)")
    ap.add_argument("--bus", default=DEFAULT_BUS)
    ap.add_argument("--rate", type=float, default=50.0, help="polls per node per second")
    ap.add_argument("--mix", choices=("all", "flood"), default="all",
                    help="every hostile client (default), or only the three flooders")
    a = ap.parse_args(argv)
    r = _run_sync(a)
    b, c = r["baseline"], r["chaos"]
    print(f"bus {a.bus}, {a.rate:g} Hz/node; baseline {a.baseline_s:g} s, chaos ({a.mix}) "
          f"{c['seconds']:.0f} s, {a.watchers} good watchers; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    hz_b, hz_c = b["hz"], c["hz"]
    print("bearings per node per second, baseline -> chaos: " + ", ".join(
        f"{k}: {hz_b[k]:.1f} -> {hz_c[k]:.1f} ({100 * hz_c[k] / hz_b[k]:.0f}%)" for k in hz_b)
        + "   (target >= 90%)")
    w = r["watchers"]
    lost = sum(x["missing"] for x in w)
    dropped = sum(1 for x in w if x["closed"])
    gaps = [x["max_gap"] for x in w if x["max_gap"] is not None]
    print(f"good watchers: {sum(x['poses'] for x in w)} poses, {lost} lost (target 0), "
          f"{dropped} disconnected; longest pose gap {max(gaps) * 1e3:.0f} ms")
    print(f"daemon RSS: {b['rss']:.1f} MB at start, max {c['rss_max']:.1f} MB, "
          f"{c['rss_end']:.1f} MB at the end (target <= 100 MB)")
    print(f"daemon CPU: baseline {100 * b['cpu']:.1f}%, chaos {100 * c['cpu']:.1f}% of one core")
    per = r["log_per_min"]
    after = per[1:] if len(per) > 1 else per
    print(f"log: {r['log_before_chaos']} bytes before the chaos, per chaos minute {per} "
          f"(max after the first minute {max(after) if after else 0} B/min; target <= 10240)")
    print("most repeated log lines: " + "; ".join(f"{n} x {k!r}" for k, n in r["log_top"]))
    print(f"hostile activity: {json.dumps(c['counts'], sort_keys=True)}")
    print(f"daemon exit status {r['rc']} after SIGTERM, unix socket left behind: "
          f"{r['socket_left']}")
    return 0


def _run_sync(a: argparse.Namespace) -> dict:
    return asyncio.run(_run(a))


if __name__ == "__main__":
    sys.exit(main())

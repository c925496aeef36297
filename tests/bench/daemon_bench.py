"""Daemon benchmark: latency, CPU, pose loss and live accuracy on the loopback (prints figures).

    python -m tests.bench.daemon_bench [--seconds 60] [--clients 50] [--bus sim://...]
                                       [--method mins-fixed] [--rate 60]

The daemon runs in this process (main thread, its own asyncio loop); the loopback's nodes run in
their child process (host.loopback), the watching clients in another child process. Figures:

- latency: from the arrival of the BEARING frame at the daemon (monotonic clock, taken in the
  serial protocol's data_received) to the POSE line at each client: read by the client
  process (same system-wide monotonic clock), and arrived in the client's socket (the kernel's
  SO_TIMESTAMPNS receive time, which leaves out the client process's own scheduling); p50,
  p99 and max over all clients and poses;
- daemon CPU: process CPU time of this process over the run / wall time (one core = 100%);
- pose loss: per client, poses published while it watched and never received;
- accuracy: mean |pose - truth| against the loopback's ground truth, next to ``host-sim study``
  (run_study) for the same method, path, speed, rate and the bearing noise measured live.

Targets (issue 6): p50 <= 1 ms, p99 <= 3 ms, CPU <= 15%, no pose lost, mean error within 1.2x
of the study. They are printed beside the figures; nothing is asserted.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import selectors
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
# 230400 baud: at 115200 the bus itself carries only ~42 polls per node per second (a BEARING
# reply is 57 bytes, 5 ms on the wire), below the 50 Hz the targets assume.
DEFAULT_BUS = "sim://?nodes=3&seed=1&baud=230400"


# ---------------------------------------------------------------------- client process

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


def _clients(where: str, n: int, seconds: float, out: str) -> None:
    """n watching clients in one process (``where``: a TCP port or a unix socket path); per
    POSE: seq, kernel receive time (SO_TIMESTAMPNS, realtime) and the time this process read
    it (monotonic)."""
    sel = selectors.DefaultSelector()
    socks = []
    state = []
    for k in range(n):
        if where.isdigit():
            s = socket.create_connection(("127.0.0.1", int(where)))
        else:
            s = socket.socket(socket.AF_UNIX)
            s.connect(where)
        s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        s.sendall(b'?WATCH={"enable":true}\n')
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ, k)
        socks.append(s)
        state.append({"buf": b"", "seq": [], "kt": [], "ut": []})
    print("ready", flush=True)
    end = time.monotonic() + seconds
    cmsg = socket.CMSG_SPACE(16)
    while time.monotonic() < end:
        for key, _ev in sel.select(0.2):
            k = key.data
            st = state[k]
            try:
                data, anc, _flags, _addr = key.fileobj.recvmsg(65536, cmsg)
            except BlockingIOError:
                continue
            now = time.monotonic()
            kt = math.nan
            for level, typ, val in anc:
                if level == socket.SOL_SOCKET and typ == SO_TIMESTAMPNS and len(val) >= 16:
                    sec, ns = struct.unpack("qq", val[:16])
                    kt = sec + ns * 1e-9
            buf = st["buf"] + data
            *lines, st["buf"] = buf.split(b"\n")
            for line in lines:
                if line.startswith(b'{"class":"POSE"'):
                    i = line.find(b'"seq":') + 6
                    st["seq"].append(int(line[i:line.find(b",", i)]))
                    st["kt"].append(kt)
                    st["ut"].append(now)
    for s in socks:
        s.close()
    arrays = {}
    for k, st in enumerate(state):
        arrays[f"s{k}"] = np.array(st["seq"], dtype=np.int64)
        arrays[f"k{k}"] = np.array(st["kt"])
        arrays[f"u{k}"] = np.array(st["ut"])
    np.savez(out, **arrays)


def client_main(argv: list[str]) -> int:
    where, n, seconds, out = argv[0], int(argv[1]), float(argv[2]), argv[3]
    _clients(where, n, seconds, out)
    return 0


# ---------------------------------------------------------------------- the daemon side

def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _run_daemon(bus: str, method: str, rate: float, seconds: float, clients: int,
                      sigma_deg: float | None, warmup: float, unix: bool = False) -> dict:
    from host.daemon.app import Daemon, DaemonSettings
    from host.daemon.config import load_config

    port = _free_port()
    tmp = tempfile.mkdtemp(prefix="optiloc-bench-")
    sock_path = os.path.join(tmp, "optiloc.sock")
    over: dict = {"bus.url": bus, "server.listen": f"127.0.0.1:{port}", "server.unix": sock_path,
                  "estimator.method": method, "bus.rate_hz": rate, "log_level": "warning"}
    cfg = load_config(None, over)
    if bus.startswith("sim:"):  # R_c calibrated where the study calibrates it: on the path
        from dataclasses import replace

        from host.loopback.config import DEFAULT_SPEED
        from host.scene import DEFAULT_PATH, parse_path
        from host.sim.study import calibration_locations

        locs = calibration_locations(parse_path(DEFAULT_PATH), DEFAULT_SPEED,
                                     np.array([b.position for b in cfg.beacons]))
        cfg = replace(cfg, estimator=replace(
            cfg.estimator, options={**cfg.estimator.options, "calib_locations": locs.tolist()}))
    if sigma_deg is not None:
        from dataclasses import replace

        cfg = replace(cfg, beacons=tuple(replace(b, sigma_rad=math.radians(sigma_deg))
                                         for b in cfg.beacons))
    d = Daemon(DaemonSettings(config=cfg))
    rx: dict[int, float] = {}
    bearings: list[tuple[int, float, float]] = []  # (beacon index, t, theta)
    d.bearing_hooks.append(lambda b, p: (bearings.append((b.index, b.t, b.theta)),
                                         p is not None and rx.__setitem__(p.seq, b.rx_mono)))
    mono_to_real = time.time() - time.monotonic()
    poses: list = []

    class _Keep:
        async def start(self) -> None: ...

        async def close(self) -> None: ...

        def pose(self, p) -> None:
            if not p.reissue:
                poses.append(p)

        def bearing(self, b) -> None: ...

        def wire(self, *a) -> None: ...

        def event(self, *a) -> None: ...

    d.sinks.add(_Keep())  # type: ignore[arg-type]
    await d.start()
    task = asyncio.create_task(d.serve_forever())
    lb = getattr(d.backend, "loopback", None)  # None: a real port, no ground truth
    await asyncio.sleep(warmup)
    out = os.path.join(tmp, "clients.npz")
    proc = None
    if clients:
        where = sock_path if unix else str(port)
        proc = subprocess.Popen([sys.executable, "-m", "tests.bench.daemon_bench", "--client",
                                 where, str(clients), str(seconds), out], cwd=REPO,
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None
        line = await asyncio.get_running_loop().run_in_executor(None, proc.stdout.readline)
        assert line.strip() == "ready", line
        await asyncio.sleep(0.5)  # every client has sent ?WATCH
    n_pose0, n_bear0 = len(poses), len(bearings)
    seq0 = poses[-1].seq if poses else 0
    cpu0, wall0 = time.process_time(), time.monotonic()
    stats0 = {n["address"]: n["bearings"] for n in d.nodes_info()}
    await asyncio.sleep(seconds - 1.0 if clients else seconds)
    cpu1, wall1 = time.process_time(), time.monotonic()
    seq1 = poses[-1].seq if poses else 0
    stats1 = {n["address"]: n["bearings"] for n in d.nodes_info()}
    if proc is not None:
        await asyncio.get_running_loop().run_in_executor(None, proc.wait)
    res: dict = {"cpu": (cpu1 - cpu0) / (wall1 - wall0), "wall": wall1 - wall0,
                 "bearing_hz": {a: (stats1[a] - stats0[a]) / (wall1 - wall0) for a in stats1},
                 "nodes": d.nodes_info(), "bus": d.bus.bus_info() if d.bus else {},
                 "guard_waits": d.bus.guard_waits if d.bus else 0,
                 "server": d.server.stats() if d.server else {}}
    # accuracy against the loopback's truth, over the measured window
    win = poses[n_pose0:] if lb is not None else []
    errs = []
    for p in win:
        x, y, _, _ = lb.truth(p.time)
        errs.append(math.hypot(p.x - x, p.y - y))
    res["errors"] = np.array(errs)
    res["status"] = np.array([p.status for p in win])
    # bearing noise, per beacon, against the truth at each bearing's time
    beacons = np.array([b.position for b in cfg.beacons])
    resid: dict[int, list[float]] = {}
    for i, t, th in (bearings[n_bear0:] if lb is not None else []):
        x, y, _, _ = lb.truth(t)
        true = math.atan2(y - beacons[i, 1], x - beacons[i, 0])
        resid.setdefault(i, []).append(math.remainder(th - true, 2 * math.pi))
    res["sigma_deg"] = {int(i): float(np.degrees(np.std(v))) for i, v in resid.items()}
    res["bias_deg"] = {int(i): float(np.degrees(np.mean(v))) for i, v in resid.items()}
    res["timing_deg"] = {}
    if proc is not None:
        data = np.load(out)
        lat: list[np.ndarray] = []
        klat: list[np.ndarray] = []
        lost = 0
        for k in range(clients):
            s, t, kt = data[f"s{k}"], data[f"u{k}"], data[f"k{k}"]
            if len(s) == 0:
                lost += seq1 - seq0
                continue
            first, last = int(s[0]), int(s[-1])
            published = [q for q in range(first, last + 1) if q in rx]  # fresh poses only
            got = set(s.tolist())
            lost += sum(1 for q in published if q not in got)
            rxs = np.array([rx.get(int(q), np.nan) for q in s])
            lat.append(t - rxs)
            klat.append(kt - (rxs + mono_to_real))
        for name, parts in (("latency", lat), ("kernel_latency", klat)):
            v = np.concatenate(parts) if parts else np.array([])
            res[name] = v[np.isfinite(v)]
        res["lost"] = lost
        res["client_poses"] = int(sum(len(data[f"s{k}"]) for k in range(clients)))
        os.unlink(out)
    d.shutdown()
    await task
    os.rmdir(tmp)  # the daemon removed its socket
    return res


def _study_mean(method: str, sigma_deg: float, rate: float, seconds: float) -> tuple[float, float]:
    from host.loopback.config import DEFAULT_SPEED
    from host.scene import DEFAULT_PATH, parse_path
    from host.sim.study import StudyConfig, run_study

    lap = parse_path(DEFAULT_PATH).lap_time(DEFAULT_SPEED)
    cfg = StudyConfig(path=DEFAULT_PATH, speed=DEFAULT_SPEED, rate=rate, laps=seconds / lap,
                      sigmas_deg=(sigma_deg,), trials=50, methods=(method,), asynchronous=True)
    r = run_study(cfg).results[0]
    return r.mean_error, r.crlb_rmse


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--client":
        return client_main(argv[1:])
    ap = argparse.ArgumentParser(prog="daemon_bench")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--bus", default=DEFAULT_BUS)
    ap.add_argument("--method", default="mins-fixed")
    ap.add_argument("--rate", type=float, default=60.0, help="polls per node per second")
    ap.add_argument("--unix", action="store_true",
                    help="clients on the unix socket (default: TCP 127.0.0.1)")
    ap.add_argument("--sigma-deg", type=float, default=None,
                    help="bearing sigma the daemon is configured with (default: measured in a "
                         "10 s calibration run first)")
    a = ap.parse_args(argv)

    sigma = a.sigma_deg
    if sigma is None and a.bus.startswith("sim:"):
        cal = asyncio.run(_run_daemon(a.bus, a.method, a.rate, 10.0, 0, None, 2.0))
        sigma = float(np.sqrt(np.mean(np.square(list(cal["sigma_deg"].values())))))
        print(f"calibration run: bearing noise per beacon (deg) "
              f"{ {k: round(v, 3) for k, v in cal['sigma_deg'].items()} }, "
              f"bias {({k: round(v, 3) for k, v in cal['bias_deg'].items()})}; "
              f"daemon configured with sigma = {sigma:.3f} deg")
    r = asyncio.run(_run_daemon(a.bus, a.method, a.rate, a.seconds, a.clients, sigma, 3.0,
                                a.unix))
    hz = r["bearing_hz"]
    print(f"bus {a.bus}, method {a.method}, poll rate {a.rate:g} Hz/node, {a.clients} clients "
          f"on {'the unix socket' if a.unix else 'TCP'}, {r['wall']:.0f} s")
    print("bearings per node per second: " + ", ".join(f"{k}: {v:.1f}" for k, v in hz.items())
          + "   (target >= 50)")
    if "latency" in r and len(r["latency"]):
        lat = r["latency"] * 1e3
        print(f"latency frame->client read (ms): p50 {np.percentile(lat, 50):.3f} "
              f"(target <= 1), p99 {np.percentile(lat, 99):.3f} (target <= 3), "
              f"max {lat.max():.2f}, n = {len(lat)}")
        kl = r["kernel_latency"] * 1e3
        if len(kl):
            print(f"latency frame->client socket (kernel SO_TIMESTAMPNS, ms): p50 "
                  f"{np.percentile(kl, 50):.3f}, p99 {np.percentile(kl, 99):.3f}, "
                  f"max {kl.max():.2f}")
        print(f"poses lost by reading clients: {r['lost']} of {r['client_poses'] + r['lost']} "
              f"(target 0)")
    print(f"daemon CPU: {100 * r['cpu']:.1f}% of one core (target <= 15%)")
    e = r["errors"]
    if not len(e):
        print("accuracy: no ground truth on this bus (sim:// only)")
        return 0
    live_sigma = float(np.sqrt(np.mean(np.square(list(r["sigma_deg"].values())))))
    mean_hz = float(np.mean(list(hz.values())))
    study, crlb = _study_mean(a.method, live_sigma, mean_hz, r["wall"])
    print(f"live accuracy: mean error {e.mean():.4f} grid units (std {e.std():.4f}, "
          f"n = {len(e)}), bearing noise {live_sigma:.3f} deg")
    st = r["status"]
    for name in ("ok", "degraded"):
        sel = e[st == name]
        if len(sel):
            print(f"  {name}: {len(sel)} poses ({100 * len(sel) / len(e):.1f}%), mean error "
                  f"{sel.mean():.4f}")
    print(f"host-sim study, same method/path/speed, sigma {live_sigma:.3f} deg, "
          f"{mean_hz:.1f} Hz async: mean error {study:.4f}; CRLB {crlb:.4f}; "
          f"live/study = {e.mean() / study:.2f} (target <= 1.2)")
    print(json.dumps({"server": r["server"], "bus": {k: v for k, v in r["bus"].items()
                                                      if k in ("frames", "rejected",
                                                               "discarded_bytes")},
                      "guard_waits": r["guard_waits"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``host-loopback``: emulated beacon nodes on a pseudo-terminal, for running without hardware.

    host-loopback [--nodes 3] [--beacons "X,Y;X,Y;..."] [--headings H1,H2,...] [--path SPEC]
                  [--speed U_PER_S] [--noise ADC_COUNTS] [--faults SPEC] [--seed N]
                  [--micropython] [--addresses 1,2,3] [--baud 115200] [--ppm 20] [--echo]
                  [--link PATH] [--monitor] [--duration S]
                  [--rp2040] [--time-scale S] [--clock PATH] [--tick-ms MS] [--site FILE]

Prints the port (a stable symlink to the pty slave) on the first stdout line (and, on the
emulated clock, the clock's path on the second), then serves until SIGINT/SIGTERM and prints
traffic, collision and fault counts.

Point the daemon at it, e.g.
``host-loopback --link /tmp/optiloc-bus & host-daemon --bus /tmp/optiloc-bus``. The link
survives the port vanishing (``--faults vanish=...``): it is re-pointed at the new pty.
Bad options: one line, exit code 2.

Clock: CPython and WebAssembly nodes follow the wall clock. Nodes slower than real time
(``--rp2040``: the firmware on MicroPython's rp2 port in emulated Picos) run on an emulated
clock instead: the loopback advances as fast as the emulation allows (never ahead of the wall
clock; ``--time-scale S`` caps it at S x real time, also for CPython nodes) and publishes its
time in a clock file; ``host-daemon --bus PORT --clock PATH`` runs the daemon on that time, so
every timeout and pose time in the session is emulated time. ``--duration`` counts wall time.
"""

from __future__ import annotations

import argparse
import signal
import sys
import textwrap
from typing import NoReturn

from host.loopback.config import DEFAULT_PATH, DEFAULT_SPEED, LoopbackConfig, parse_beacons
from host.loopback.faults import __doc__ as _FAULTS_DOC

__all__ = ["main", "build_parser"]


_CLOCK_HELP = (
    "clock: CPython and WebAssembly nodes follow the wall clock. Nodes slower than real time "
    "(--rp2040) run on an emulated clock: the loopback advances as fast as the emulation "
    "allows (never ahead of the wall clock; --time-scale S caps it at S x real time, for any "
    "nodes) and publishes its time in a clock file (second stdout line); run the daemon on it "
    "with `host-daemon --bus PORT --clock PATH`, so every timeout, poll period and pose time "
    "is emulated time. --duration counts wall seconds.")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers, got {text!r}") from None


def _ints(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers, got {text!r}") from None


def _beacons(text: str) -> list[tuple[float, float]]:
    try:
        return parse_beacons(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def build_parser() -> argparse.ArgumentParser:
    faults_help = (_FAULTS_DOC or "").split("::", 1)[-1].split("``parse_faults``")[0]
    p = _Parser(
        prog="host-loopback",
        description="Emulated optiloc beacon nodes on a pseudo-terminal (a bus without hardware).",
        epilog=textwrap.fill(_CLOCK_HELP, 78) + "\n\nfault spec (--faults):" + faults_help,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--nodes", type=int, default=None, help="number of nodes (default 3)")
    p.add_argument("--beacons", type=_beacons, help='beacon positions "X,Y;X,Y;..." (grid units)')
    p.add_argument("--headings", type=_floats, help="heading offsets, degrees (default 0)")
    p.add_argument("--site", default=None, metavar="FILE",
                   help="a site file (TOML/JSON, host/site.py; 'warehouse' = the shipped "
                        "32-beacon one): beacons, headings, addresses, what each beacon can "
                        "see (range, field of view, obstacles) and the robot's route")
    p.add_argument("--path", default=None,
                   help=f"robot path: circle:CX,CY,R | lissajous:CX,CY,AX,AY,FX,FY | static:X,Y "
                        f"| polyline:X1,Y1,X2,Y2,... (default {DEFAULT_PATH}, or the site's)")
    p.add_argument("--speed", type=float, default=None,
                   help=f"robot speed, grid units/s (default {DEFAULT_SPEED}, or the site's)")
    p.add_argument("--noise", type=float, default=None,
                   help="photodiode noise sigma, ADC counts (default: the simboard's)")
    p.add_argument("--faults", default="", help="fault spec, e.g. corrupt=0.001,silent=2@5s+3s")
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    p.add_argument("--micropython", action="store_true",
                   help="run the nodes in the MicroPython WebAssembly port (Node.js)")
    p.add_argument("--addresses", type=_ints, help="node addresses (default 1..N)")
    p.add_argument("--baud", type=int, default=115200, help="bus bit rate (default 115200)")
    p.add_argument("--ppm", type=float, default=20.0,
                   help="node clocks drift within +-PPM (default 20)")
    p.add_argument("--echo", action="store_true", help="the host hears its own frames")
    p.add_argument("--link", default=None, help="path of the port symlink (default: temp dir)")
    p.add_argument("--monitor", action="store_true",
                   help="print every frame on the bus (both directions) on stderr")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--rp2040", action="store_true",
                   help="run the nodes as MicroPython's rp2 port in emulated Picos (rp2040js); "
                        "implies the emulated clock")
    p.add_argument("--time-scale", type=float, default=None, metavar="S",
                   help="emulated clock: at most S emulated seconds per wall second, 0 < S <= 1 "
                        "(default: the wall clock; 1 with --rp2040)")
    p.add_argument("--clock", default=None, metavar="PATH",
                   help="where to publish the emulated clock (default LINK.clock)")
    p.add_argument("--tick-ms", type=float, default=1.0, metavar="MS",
                   help="engine quantum, ms: on the emulated clock host bytes pass in and out "
                        "every MS of emulated time (default 1)")
    p.add_argument("--node-factory", default=None, help=argparse.SUPPRESS)  # tests' stand-in
    r = p.add_argument_group("the robot's own sensors (sent to the daemon's pose socket; the "
                             "daemon needs [inputs] enabled = true)")
    r.add_argument("--robot", metavar="ADDR", default=None,
                   help="the daemon's pose socket (unix path or HOST:PORT): send the robot's "
                        "wheel odometry and gyro there as ?ODOM / ?IMU")
    r.add_argument("--robot-rate", type=float, default=50.0, metavar="HZ",
                   help="odometry and gyro samples per second (50)")
    r.add_argument("--robot-lag-ms", type=float, default=0.0, metavar="MS",
                   help="each sample is sent this long after it was measured (0)")
    r.add_argument("--robot-jitter-ms", type=float, default=0.0, metavar="MS",
                   help="... +- this, uniform (0)")
    r.add_argument("--robot-slip", type=float, default=0.02,
                   help="wheel-speed noise, a fraction of each wheel's speed (0.02)")
    r.add_argument("--robot-track", type=float, default=1.0, help="wheel track, grid units (1)")
    r.add_argument("--robot-bias-dps", type=float, default=0.5, help="gyro bias, deg/s (0.5)")
    r.add_argument("--robot-wheels", action="store_true",
                   help="send left/right wheel speeds instead of v and w")
    return p


def config_from_args(ns: argparse.Namespace) -> LoopbackConfig:
    nodes = ns.nodes
    path, speed = ns.path, ns.speed
    if ns.site is not None:
        if ns.nodes is not None or ns.beacons is not None:
            raise ValueError("--site lists the beacons: no --nodes or --beacons with it")
        from host.loopback.config import site_route

        route, site_speed = site_route(ns.site)
        path = path or route
        speed = speed if speed is not None else site_speed
    if nodes is None:
        given = ns.beacons or ns.headings or ns.addresses
        nodes = len(given) if given else 3
    return LoopbackConfig(
        nodes=nodes, beacons=ns.beacons, headings_deg=ns.headings,
        path=path or DEFAULT_PATH, speed=DEFAULT_SPEED if speed is None else speed,
        site=ns.site, noise=ns.noise, faults=ns.faults, seed=ns.seed,
        micropython=ns.micropython, addresses=ns.addresses, baud=ns.baud, clock_ppm=ns.ppm,
        echo=ns.echo, link=ns.link, node_factory=ns.node_factory, rp2040=ns.rp2040,
        time_scale=ns.time_scale, clock=ns.clock, tick_ms=ns.tick_ms,
        robot=ns.robot, robot_rate_hz=ns.robot_rate, robot_lag_ms=ns.robot_lag_ms,
        robot_jitter_ms=ns.robot_jitter_ms, robot_slip=ns.robot_slip,
        robot_track=ns.robot_track, robot_bias_dps=ns.robot_bias_dps,
        robot_wheels=ns.robot_wheels,
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    try:
        cfg = config_from_args(ns)
    except ValueError as err:
        parser.error(str(err))
    from host.loopback.server import Server, format_stats

    if ns.duration is not None and not ns.duration > 0:
        parser.error(f"--duration {ns.duration}: expected seconds > 0")
    try:
        srv = Server(cfg)
    except (OSError, RuntimeError) as err:
        print(f"host-loopback: cannot start: {err}", file=sys.stderr)
        return 1
    if ns.monitor:
        if not hasattr(srv.engine, "monitor"):
            srv.engine.close()
            parser.error("--monitor: not available with --rp2040")
        srv.engine.monitor.log = lambda line: print(line, file=sys.stderr, flush=True)
    signal.signal(signal.SIGINT, srv.stop)
    signal.signal(signal.SIGTERM, srv.stop)
    if ns.duration is not None:
        signal.signal(signal.SIGALRM, srv.stop)
        signal.setitimer(signal.ITIMER_REAL, ns.duration)

    def ready(s: Server) -> None:
        print(s.port.link, flush=True)
        if s.clock_path is not None:
            print(s.clock_path, flush=True)
            print(f"host-loopback: emulated clock at {s.clock_path} (at most {cfg.scale:g}x "
                  f"real time); run the daemon on it: host-daemon --bus {s.port.link} --clock "
                  f"{s.clock_path}", file=sys.stderr, flush=True)
        mode = "rp2040" if cfg.rp2040 else "MicroPython" if cfg.micropython else "CPython"
        nodes = f"{cfg.nodes} {mode} node" + ("s" if cfg.nodes != 1 else "")
        print(f"host-loopback: {nodes} at {cfg.addresses} on {s.port.link} -> "
              f"{s.port.slave_path}, path {cfg.path} at {cfg.speed} u/s; stop with Ctrl-C",
              file=sys.stderr, flush=True)

    try:
        stats = srv.serve(ready)
    except BrokenPipeError:  # stdout closed (e.g. `| head -1`): keep quiet
        return 0
    try:
        print(format_stats(stats), flush=True)
    except BrokenPipeError:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""host-daemon's command line: parse, load the config, run the Daemon under asyncio.run.

    host-daemon --bus URL [--baud 115200] [--config FILE.toml] [--site FILE]
                [--listen HOST:PORT] [--unix PATH] [--method NAME] [--rate HZ] [--log-level LEVEL]
                [--record FILE.mcap] [--replay FILE.mcap [--speed 1|max]] [--clock PATH]

One clock rules a session. On a real bus it is the host's monotonic clock. Nodes emulated
slower than real time (``sim://?rp2040=1``: MicroPython in emulated Picos; or any ``sim://``
with ``time_scale=S``) publish an emulated clock, and the daemon's event loop runs on it
(host.daemon.emuloop): poll schedule, timeouts, retries, clock maps, stale checks and pose
times all count emulated time, and a pose's Unix time is the loopback's start time plus
emulated seconds. ``sim://`` starts the clock itself; for a separately started
``host-loopback --rp2040`` pass ``--clock`` (the path it prints).

Signals: SIGINT, SIGTERM and SIGHUP all stop the daemon cleanly (exit 0: the unix socket is
removed, a recording is closed with its footer). SIGHUP does not reload the configuration:
restart the daemon (``systemctl restart optiloc``) to take a new one.

Exit status: 0 after SIGINT/SIGTERM/SIGHUP (clean shutdown), 2 for a user error (invalid
config, a bus that does not exist, an address in use: one line on stderr), 1 for anything
unexpected.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
from typing import Any

from host.daemon.app import Daemon, DaemonSettings, release
from host.daemon.config import METHODS, Config, load_config
from host.daemon.link import Backend, open_backend
from host.errors import ConfigError, LinkError


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="host-daemon",
        description="Poll optiloc beacon nodes on a bus, fuse bearings into poses and serve "
                    "them as gpsd-style JSON on TCP and a unix socket.",
        epilog="SIGINT, SIGTERM and SIGHUP stop the daemon cleanly (exit 0; the unix socket is "
               "removed, a recording closed with its footer). SIGHUP does not reload the "
               "configuration: restart the daemon to take a new one. Listening beyond "
               "loopback (--listen 0.0.0.0:4747) serves poses to the network and is warned "
               "about. "
               "Clock: on hardware the daemon runs on the host's monotonic clock. Emulated "
               "nodes slower than real time (sim://?rp2040=1, or sim://?time_scale=S) publish "
               "an emulated clock and the daemon's event loop runs on it: every timeout, poll "
               "period, retry and pose time is then emulated time (pose Unix time = the "
               "loopback's start + emulated seconds). sim:// starts that clock itself; for a "
               "separate `host-loopback --rp2040` give --clock PATH (it prints the path).")
    ap.add_argument("--bus", metavar="URL", action="append",
                    help="serial device (/dev/ttyAMA0), socket://HOST:PORT or sim://...; "
                         "repeat it for more buses (bus 0, 1, ...: each beacon's `bus` in the "
                         "config says which it is on)")
    ap.add_argument("--site", metavar="FILE",
                    help="a site file (host/site.py; 'warehouse' = the shipped one): the "
                         "beacons, their headings and buses, and what each can see; one --bus "
                         "per bus label of the site, in the order they first appear (a single "
                         "sim:// emulates every bus of the site)")
    ap.add_argument("--baud", type=int, metavar="N", help="bit rate (default 115200)")
    ap.add_argument("--config", metavar="FILE.toml", help="configuration file")
    ap.add_argument("--listen", metavar="HOST:PORT",
                    help="TCP address for poses (default 127.0.0.1:4747; '' = none)")
    ap.add_argument("--unix", metavar="PATH", help="unix socket for poses ('' = none)")
    ap.add_argument("--method", choices=METHODS, help="estimator (default mins-fixed)")
    ap.add_argument("--rate", type=float, metavar="HZ", help="polls per node per second")
    ap.add_argument("--log-level", metavar="LEVEL",
                    help="debug, info, warning, error (default info)")
    ap.add_argument("--clock", metavar="PATH",
                    help="run on the emulated clock published at PATH (host-loopback --rp2040 "
                         "or --time-scale prints it); default: the host's own clock")
    ap.add_argument("--ros2", action="store_true",
                    help="publish ROS 2 topics over DDS (/optiloc/pose, /optiloc/beacons, "
                         "/diagnostics; needs the ros2 extra); domain ROS_DOMAIN_ID")
    ap.add_argument("--ros2-namespace", metavar="NS",
                    help="ROS namespace of the topics (/NS/optiloc/pose)")
    ap.add_argument("--live", metavar="[HOST:]PORT",
                    help="serve the live Foxglove view on ws://HOST:PORT (HOST 127.0.0.1 by "
                         "default; needs the live extra)")
    ap.add_argument("--version", action="version", version=f"host-daemon {release()}")
    try:
        from host.record import daemon_options
    except ImportError:  # recording needs the `record` extra (mcap)
        return ap
    daemon_options.add_arguments(ap)
    return ap


def config_from_args(args: argparse.Namespace) -> Config:
    urls = args.bus or []
    overrides: dict[str, Any] = {
        "bus.url": urls[0] if urls else None, "bus.baud": args.baud,
        "buses": [{"url": u} for u in urls] if len(urls) > 1 else None,
        "server.listen": args.listen,
        "server.unix": args.unix, "estimator.method": args.method, "bus.rate_hz": args.rate,
        "log_level": args.log_level, "site": args.site,
        "ros2.enabled": True if getattr(args, "ros2", False) else None,
        "ros2.namespace": getattr(args, "ros2_namespace", None),
        "live.listen": _live_address(getattr(args, "live", None)),
    }
    return load_config(args.config, overrides)


def _live_address(text: str | None) -> str | None:
    """``--live 8765`` -> ``127.0.0.1:8765``; ``HOST:PORT`` as given."""
    if text is None:
        return None
    text = text.strip()
    return f"127.0.0.1:{text}" if text.isdigit() else text


def _view_sinks(cfg: Config, daemon: Daemon, recorders: list[Any]) -> list[Any]:
    """The ROS 2 publisher (first: it is the one a robot's control loop waits on) and the
    live scene (for --live and into --record files).

    ImportError when an extra is missing (main() says which, exit 2)."""
    sinks: list[Any] = []
    if cfg.ros2.enabled:
        try:
            from host.ros2.dds import Ros2Sink
        except ImportError as err:
            raise ImportError("--ros2 needs the ros2 extra: pip install 'optiloc[ros2]'"
                              ) from err
        sinks.append(Ros2Sink(cfg.ros2, cfg, nodes=daemon.nodes_info,
                              current=lambda: daemon.fusion.current() if daemon.fusion else None,
                              odom=_odometry_input(daemon)))
    outlets = [r for r in recorders if hasattr(r, "write_json")]
    if cfg.live.listen:
        try:
            from host.live.server import LiveServer
        except ImportError as err:
            raise ImportError("--live needs the live extra: pip install 'optiloc[live]'"
                              ) from err
        from host.daemon.config import parse_hostport

        host, port = parse_hostport(cfg.live.listen, "--live")
        from host.live.scene import SCHEMAS

        server = LiveServer(host, port, schemas=SCHEMAS)
        outlets.append(server)
        sinks.append(server)
    if outlets:
        from host.live.scene import SceneSink

        scene = SceneSink(cfg, outlets, nodes=daemon.nodes_info,
                          current=lambda: daemon.fusion.current() if daemon.fusion else None,
                          now=daemon.clock.now)
        for o in outlets:
            if hasattr(o, "on_subscribe"):
                o.on_subscribe = scene.redraw
        sinks.append(scene)
    return sinks


def _odometry_input(daemon: Daemon) -> Any:
    """The daemon's odometry input (host.daemon.inputs) for ROS 2 Odometry messages."""
    warned = []

    def submit(t: float, v: float, w: float) -> None:
        inputs = getattr(daemon, "inputs", None)
        if inputs is None:
            if not warned:
                warned.append(1)
                logging.getLogger("host.daemon").warning(
                    "ROS 2 odometry arrives but this daemon has no odometry input: dropped")
            return
        try:
            inputs.submit_odom(t, v, w, source="ros2")
        except ValueError as err:  # InputError: counted as malformed by the inputs
            if not warned:
                warned.append(1)
                logging.getLogger("host.daemon").warning("ROS 2 odometry refused: %s", err)

    return submit


def _setup_logging(level: str) -> None:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        stream=sys.stderr)


def _record_replay(args: argparse.Namespace, cfg: Config) -> tuple[Config, Any, Any]:
    """(config, replay source or None, sinks factory) from --record/--replay/--speed."""
    if not hasattr(args, "record"):
        return cfg, None, lambda _daemon: []
    from host.record import daemon_options

    if getattr(args, "record", None) and len(cfg.buses) > 1:  # /bus/frames is one bus's bytes
        raise ValueError(f"--record {args.record}: recording more than one bus is not "
                         "supported yet (record one bus at a time)")
    cfg, replay = daemon_options.prepare(args, cfg)
    return cfg, replay, lambda daemon: daemon_options.recorder_sinks(args, cfg, lambda: daemon)


def _all_sinks(cfg: Config, record_sinks: Any) -> Any:
    """The ROS 2 publisher first (a pose reaches DDS before the recorder compresses a chunk:
    2-8 ms), then the recorder(s) (the scene writes into them from its start), then the
    scene."""
    def sinks_for(daemon: Daemon) -> list[Any]:
        recorders = list(record_sinks(daemon))
        views = _view_sinks(cfg, daemon, recorders)
        n = 1 if cfg.ros2.enabled else 0
        return views[:n] + recorders + views[n:]
    return sinks_for


#: Signals that stop the daemon cleanly. SIGHUP (a closed terminal, ``kill -HUP``) would
#: otherwise kill it by default action: socket file left behind, recording without a footer.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _stop(daemon: Daemon, sig: signal.Signals) -> None:
    logging.getLogger("host.daemon").info("%s: stopping", sig.name)
    daemon.shutdown()


async def _run(cfg: Config, replay: Any = None, sinks_for: Any = None,
               backend: Backend | None = None) -> int:
    daemon = Daemon(DaemonSettings(config=cfg, replay=replay, backend=backend))
    if sinks_for is not None:
        for sink in sinks_for(daemon):
            daemon.sinks.add(sink)
    loop = asyncio.get_running_loop()
    for sig in STOP_SIGNALS:
        loop.add_signal_handler(sig, _stop, daemon, sig)
    try:
        await daemon.serve_forever()
    finally:
        for sig in STOP_SIGNALS:
            loop.remove_signal_handler(sig)
    return 0


def _is_recorder_error(err: BaseException) -> bool:
    try:
        from host.record.writer import RecorderError
    except ImportError:
        return False
    return isinstance(err, RecorderError)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = config_from_args(args)
    except ConfigError as err:
        print(f"host-daemon: {err}", file=sys.stderr)
        return 2
    try:
        cfg, replay, sinks_for = _record_replay(args, cfg)
    except ValueError as err:  # RecordingError, a bad --speed: one line
        print(f"host-daemon: {err}", file=sys.stderr)
        return 2
    sinks_for = _all_sinks(cfg, sinks_for)
    _setup_logging(cfg.log_level)
    backend: Backend | None = None
    try:
        clock_path, backend = _emulated_clock(args, cfg, replay)
        if clock_path is None:
            return asyncio.run(_run(cfg, replay, sinks_for))
        from host.daemon import emuloop
        from host.emuclock import ClockError

        try:
            loop = emuloop.EmulatedClockLoop(emuloop.EmulatedClock(clock_path))
        except ClockError as err:
            print(f"host-daemon: --clock: {err.strerror}", file=sys.stderr)
            return 2
        with asyncio.Runner(loop_factory=lambda: loop) as runner:
            return runner.run(_run(cfg, replay, sinks_for, backend))
    except ConfigError as err:
        print(f"host-daemon: {err}", file=sys.stderr)
        return 2
    except LinkError as err:
        print(f"host-daemon: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        if _is_recorder_error(err):  # --record FILE: exists, no folder, not writable
            print(f"host-daemon: {err}", file=sys.stderr)
            return 2  # binding the pose server: address in use, permission...
        where = f" ({err.filename})" if getattr(err, "filename", None) else ""
        print(f"host-daemon: cannot serve poses: {err.strerror or err}{where}", file=sys.stderr)
        return 2
    except ImportError as err:  # --live / --ros2 without their extra
        print(f"host-daemon: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a second Ctrl-C during shutdown
        return 0
    finally:
        lb = getattr(backend, "loopback", None)
        if lb is not None:
            lb.stop()  # the daemon did not get to start (and stop) it


def _emulated_clock(args: argparse.Namespace, cfg: Config, replay: Any
                    ) -> tuple[str | None, Backend | None]:
    """(clock path, started backend): a sim:// loopback on the emulated clock starts here,
    before the event loop that runs on its clock; --clock names a clock started elsewhere."""
    if replay is not None:
        if args.clock:
            raise ConfigError("--clock", "a replay runs on the recording's clock")
        return None, None
    backend = open_backend(cfg.bus.url, cfg.bus.baud, cfg.bus.rs485)
    # a transport on an emulated clock says so (host.loopback.transport's sim://): duck-typed,
    # the daemon does not import the emulator
    if getattr(backend, "emulated_clock", False):
        if args.clock:
            raise ConfigError("--clock", "this sim:// loopback starts its own emulated clock")
        backend.start_now()  # type: ignore[attr-defined]
        return backend.clock_path, backend  # type: ignore[attr-defined]
    return args.clock, None


if __name__ == "__main__":
    sys.exit(main())

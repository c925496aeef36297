"""host-daemon's --record / --replay / --speed, ready for its CLI to call (three calls).

    add_arguments(parser)                       # in build_parser()
    cfg, replay = prepare(args, cfg)            # after the config is loaded (exit 2 on error)
    sinks = recorder_sinks(args, cfg, lambda: daemon)   # before Daemon(...) starts

``prepare`` reads and validates the recording (one-line ``RecordingError``), takes the recorded
configuration (beacons, headings, estimator) so the replay computes what the live run computed,
keeps this run's pose-server settings, and returns a ``ReplaySource`` for
``DaemonSettings(replay=...)``. ``recorder_sinks`` gives the ``Recorder`` for ``--record``; its
session is taken when it opens, after the daemon has created its link (the byte time matters).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable
from typing import Any

from host.record.reader import RecordingError, read_recording
from host.record.replay import ReplaySource, parse_speed
from host.record.session import config_from_session, session_from_config
from host.record.writer import Recorder


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--record", metavar="FILE.mcap",
                    help="record every frame, bearing, pose and node event (MCAP; Foxglove "
                         "opens it; attach it to a bug report)")
    ap.add_argument("--replay", metavar="FILE.mcap",
                    help="no bus: feed a recording through the same decode, estimator and "
                         "server path; poses are served as live")
    ap.add_argument("--speed", default="1", metavar="1|max",
                    help="replay speed: a factor (1 = as recorded) or max (default 1)")


def prepare(args: argparse.Namespace, cfg: Any) -> tuple[Any, ReplaySource | None]:
    """(config to run with, replay source or None); RecordingError/ValueError: one line."""
    if not getattr(args, "replay", None):
        return cfg, None
    speed = parse_speed(args.speed)
    rec = read_recording(args.replay)
    try:
        recorded = config_from_session(rec.session)
    except (KeyError, TypeError, ValueError) as err:
        raise RecordingError(f"{args.replay}: the session record has no usable configuration "
                             f"({type(err).__name__}: {err})") from err
    run_cfg = dataclasses.replace(recorded, server=cfg.server, log_level=cfg.log_level,
                                  ros2=cfg.ros2, live=cfg.live,
                                  bus=dataclasses.replace(recorded.bus,
                                                          url=f"replay:{args.replay}"))
    return run_cfg, ReplaySource(rec, speed=speed)


def recorder_sinks(args: argparse.Namespace, cfg: Any, daemon: Callable[[], Any]) -> list[Any]:
    """[Recorder] for --record (empty without it); ``daemon()`` gives the running Daemon."""
    path = getattr(args, "record", None)
    if not path:
        return []
    source = "replay" if getattr(args, "replay", None) else "live"

    def session() -> dict[str, Any]:
        backend = getattr(daemon(), "backend", None)
        bt = float(getattr(backend, "byte_time_s", 0.0) or 0.0)
        return session_from_config(cfg, byte_time_s=bt, source=source)

    return [Recorder(path, session)]

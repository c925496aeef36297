"""The session record of a recording: the daemon's exact configuration, and back again.

``session_from_config(cfg, ...)`` is what the daemon hands the recorder; ``config_from_session``
rebuilds the same ``host.daemon.config.Config`` (floats as the daemon held them, radians not
degrees, so the replayed estimator gets the same bits). Unknown fields from a newer optiloc are
ignored; missing ones take today's defaults.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from host.daemon.config import (
    BeaconConfig,
    BusConfig,
    Config,
    EstimatorConfig,
    InputsConfig,
    LiveConfig,
    Ros2Config,
    ServerConfig,
)


def session_from_config(cfg: Config, *, bus_url: str = "", byte_time_s: float = 0.0,
                        source: str = "live", **extra: Any) -> dict[str, Any]:
    """JSON-able description of a daemon run for the recording's metadata."""
    d: dict[str, Any] = {
        "config": dataclasses.asdict(cfg),
        "bus_url": bus_url or cfg.bus.url,
        "byte_time_s": byte_time_s,
        "grid_unit_m": cfg.grid_unit_m,
        "source": source,
    }
    d.update(extra)
    return d


def _pick(cls: type, raw: Any) -> dict[str, Any]:
    names = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in (raw or {}).items() if k in names}


def _tuples(v: Any) -> Any:
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def config_from_session(session: dict[str, Any]) -> Config:
    """The Config a recording was made with; KeyError/TypeError/ValueError if malformed."""
    raw = session["config"]
    beacons = tuple(
        BeaconConfig(**{**_pick(BeaconConfig, b), "position": tuple(b["position"])})
        for b in raw["beacons"])
    est_raw = _pick(EstimatorConfig, raw.get("estimator"))
    if est_raw.get("R") is not None:
        est_raw["R"] = _tuples(est_raw["R"])
    # recordings made before estimator.publish existed published a pose per bearing
    est_raw.setdefault("publish", "bearing")
    return Config(
        **{k: v for k, v in _pick(Config, raw).items()
           if k not in ("beacons", "bus", "estimator", "server", "inputs", "ros2",
                        "live", "extra_buses")},
        beacons=beacons,
        bus=BusConfig(**_pick(BusConfig, raw.get("bus"))),
        estimator=EstimatorConfig(**est_raw),
        server=ServerConfig(**_pick(ServerConfig, raw.get("server"))),
        ros2=Ros2Config(**_pick(Ros2Config, raw.get("ros2"))),
        live=LiveConfig(**_pick(LiveConfig, raw.get("live"))),
        inputs=InputsConfig(**_pick(InputsConfig, raw.get("inputs"))),
    )

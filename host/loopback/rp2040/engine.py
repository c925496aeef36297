"""Rp2040Engine: the loopback engine's interface (host.loopback.engine.Engine) on emulated Picos.

Each node is an emulated Raspberry Pi Pico (rp2040js, in one Node.js process: pico.mjs) running
the real MicroPython rp2 UF2 and the unmodified firmware from its emulated flash, flashed there
by ``python -m firmware.flash`` (host.loopback.rp2040.flashing, cached per build and address).
All boards run in lockstep on one emulated clock: world µs = emulated µs.

The interface (the same as Engine's; the daemon-clock and pty layers are built on it):

    eng = flashed_engine(cfg)        # host.loopback.rp2040.flashing: boards flashed, cached
    eng = Rp2040Engine(cfg, images={addr: IMAGE_PATH})  # None for a blank board
    eng.t                            # world (= emulated) µs, int
    eng.world                        # host.loopback.world.World: robot, beacons, headings
    eng.counters                     # Counter: bytes/frames each way, collisions, ...
    eng.host_write(data)             # the host's bytes enter the bus now (after earlier ones)
    eng.advance_to(t_us)             # run the emulation up to t_us (never backwards)
    eng.take_host_bytes()            # what reached the host up to eng.t (each byte once)
    eng.next_io(), eng.next_wakeup() # None / eng.t + quantum: the nodes always have work
    eng.stats                        # counters, time, per-node state (a property, as Engine)
    eng.close()                      # stop the Node.js process
    eng.group.addresses, eng.group.quantum_us

Beyond Engine: ``events`` (with ``record=True``: STEP, DE, UART start/stop edges, ADC
conversions and LED edges with exact emulated times, see pico.mjs), ``cdc_write``/
``cdc_take`` (a board's USB serial port), ``exec(addr, code)`` (raw REPL),
``reset_node(addr)`` (the reset button), ``state(addr)``, ``motor_angle(addr)`` (ground
truth).

The bus: bytes take the UART's programmed frame time each way; a node drives the line while
its DE pin is high and hears nothing then; two drivers at once collide (counted, garbled).
The optics: Python computes each beacon's target (stepper-frame angle and the 1/r**2 lobe
peak) from the World on a 1 ms grid; pico.mjs interpolates it linearly and evaluates
SimBoard's beam profile, ambient light and noise at every ADC conversion (one home for the
geometry: World; the lobe is the one of firmware/simboard.py, checked against it in a test).
Node clocks do not drift (the emulator's crystal is exact): clock_ppm is not applied.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np

from host.loopback.bus import frames_in
from host.loopback.config import LoopbackConfig
from host.loopback.nodes import NodeClock
from host.loopback.rp2040.pico import PicoError, PicoProcess
from host.loopback.world import World

__all__ = ["Rp2040Engine", "Rp2040Group", "PicoError", "GRID_US"]

GRID_US = 1000  # target grid (µs)
_AHEAD_US = 50_000  # target points sent this far ahead of the emulation
_SPT = 1600  # Board defaults: 200 full steps x 8 microsteps


class Rp2040Group:
    """What callers of Engine.group use: the addresses and a stepping hint."""

    def __init__(self, addresses: list[int], quantum_us: int) -> None:
        self.addresses = list(addresses)
        self.quantum_us = quantum_us

    def close(self) -> None:
        pass


def _optics(cfg: LoopbackConfig) -> dict[str, float]:
    """SimBoard's optics (its defaults, then the loopback's overrides): one home for them."""
    from firmware.simboard import SimBoard

    kw: dict[str, Any] = dict(cfg.optics)
    kw.pop("baud", None)
    if cfg.noise is not None:
        kw["noise"] = cfg.noise
    b = SimBoard(seed=0, **kw)
    return {"beam_rad": b.beam_rad, "amplitude": b.amplitude, "ambient": b.ambient,
            "noise": b.noise, "saturation": b.saturation, "min_range": b.min_range,
            "flicker": b.flicker, "flicker_hz": b.flicker_hz, "pwm": b.pwm,
            "pwm_duty": b.pwm_duty, "pwm_hz": b.pwm_hz}


class Rp2040Engine:
    """Emulated Picos on one bus (see the module docstring)."""

    def __init__(self, cfg: LoopbackConfig, *, images: dict[int, str] | None = None,
                 record: bool = False, quantum_us: float | None = None,
                 rotor0: list[int] | None = None) -> None:
        self.cfg = cfg
        self.world = World(cfg)
        self.byte_us = 1e7 / cfg.baud if cfg.baud else 0.0
        self.addresses = list(cfg.addresses or [])
        self.counters: Counter[str] = Counter()
        self.events: list[list] = []
        self.record = record
        self.t = 0
        self.host_rx = bytearray()
        self._host_last = 0
        self._node_last = 0
        self._cdc: dict[int, bytearray] = {a: bytearray() for a in self.addresses}
        self.optics = _optics(cfg)
        if images is None:  # flashing is a layer above the engine: it boots one to flash
            raise ValueError("Rp2040Engine needs the boards' flash images: "
                             "host.loopback.rp2040.flashing.flashed_engine(cfg) makes them")
        q = quantum_us if quantum_us is not None else min(20.0, max(2.0, self.byte_us / 4))
        self.group = Rp2040Group(self.addresses, max(100, int(self.byte_us)))
        self._grid_until = [0] * len(self.addresses)
        import random

        rng = random.Random(cfg.seed ^ 0x2040)
        self.rotor0 = list(rotor0) if rotor0 is not None else \
            [rng.randrange(_SPT) for _ in self.addresses]
        self.pico = PicoProcess()
        try:
            self.pico.call(
                "init", boards=[{"flash": images.get(a), "seed": cfg.seed * 7919 + a,
                                 "rotor": self.rotor0[i]} for i, a in enumerate(self.addresses)],
                spt=_SPT, optics=self.optics, quantum_us=q, record=record, echo=cfg.echo,
                host_byte_us=self.byte_us or 1.0)
        except Exception:
            self.pico.close()
            raise
        self.boots = {a: 1 for a in self.addresses}  # emulator starts of each board
        import os

        log = os.environ.get("OPTILOC_RP2040_CDC_LOG")
        self._cdc_log = open(log, "a", encoding="utf-8") if log else None  # noqa: SIM115

    # ----- the world at the photodiodes
    def _feed_targets(self, t_us: int) -> None:
        amp0 = self.optics["amplitude"]
        rmin = self.optics["min_range"]
        for i in range(len(self.addresses)):
            if self._grid_until[i] > t_us + GRID_US:
                continue
            start = self._grid_until[i]
            end = t_us + _AHEAD_US
            ts = np.arange(start, end + GRID_US, GRID_US, dtype=np.float64)
            angles, ranges = self.world.views(i, ts / 1e6)
            hidden = i in self.world.hidden
            pts = [[float(t), float(ang), 0.0 if hidden else amp0 / max(r, rmin) ** 2]
                   for t, ang, r in zip(ts.tolist(), angles, ranges, strict=True)]
            self.pico.call("target", board=i, pts=pts)
            self._grid_until[i] = int(ts[-1]) + GRID_US

    # ----- host side
    def host_write(self, data: bytes) -> None:
        """The host sends ``data`` now (after whatever it sent before has left)."""
        if not data:
            return
        self.counters["bytes_from_host"] += len(data)
        self.counters["frames_from_host"] += frames_in(data, self._host_last)
        self._host_last = data[-1]
        self.pico.call("host", data=bytes(data).hex())

    def take_host_bytes(self) -> bytes:
        """Everything that reached the host up to now (and forget it)."""
        out = bytes(self.host_rx)
        self.host_rx.clear()
        return out

    # ----- time
    def advance_to(self, t_us: int) -> None:
        """Run every board up to world µs ``t_us`` (never backwards)."""
        t_us = int(t_us)
        if t_us <= self.t:
            return
        self._feed_targets(t_us)
        r = self.pico.call("run", t=t_us)
        self.t = t_us
        got = r["host"]
        if got:
            data = bytes(b for _, b in got)
            self.counters["bytes_to_host"] += len(data)
            self.counters["frames_from_nodes"] += frames_in(data, self._node_last)
            self._node_last = data[-1]
            self.host_rx += data
            if self.record:
                self.events.extend([t, -1, "r", b] for t, b in got)
        for k, v in r["c"].items():
            self.counters["emu_" + k] = v
        for k in ("collisions", "host_collisions", "tx_without_de", "deaf_bytes",
                  "collided_bytes", "de_cut_bytes", "resets"):
            self.counters[k] = r["c"].get(k, 0)
        for i, n in enumerate(r["boots"]):
            self.boots[self.addresses[i]] = n
        for i, hx in r["cdc"].items():
            self._cdc[self.addresses[int(i)]] += bytes.fromhex(hx)
            if self._cdc_log is not None:  # OPTILOC_RP2040_CDC_LOG: what the boards print
                self._cdc_log.write(f"[{t_us / 1e6:.3f} node {self.addresses[int(i)]}] "
                                    f"{bytes.fromhex(hx).decode(errors='replace')}")
                self._cdc_log.flush()
        if self.record and "ev" in r:
            self.events.extend(r["ev"])

    def next_io(self) -> float | None:
        return None  # the emulated nodes' next transmission is not known in advance

    def next_wakeup(self) -> float | None:
        return self.t + self.group.quantum_us

    def pending_host_bytes(self) -> bool:
        return False

    # ----- boards
    def _index(self, addr: int) -> int:
        if addr not in self.addresses:
            raise ValueError(f"no node at address {addr}")
        return self.addresses.index(addr)

    def state(self, addr: int) -> dict[str, Any]:
        return self.pico.call("state", board=self._index(addr))

    def motor_angle(self, addr: int) -> float:
        """Ground truth: the rotor's angle in the stepper frame (radians, not wrapped)."""
        return self.state(addr)["rotor"] * 2 * math.pi / _SPT

    def clock(self, addr: int) -> NodeClock:
        """ticks_us of node ``addr``: µs since its last boot, no drift."""
        return NodeClock.booting_at(self.state(addr)["t0"], 0.0)

    def reset_node(self, addr: int) -> None:
        """Press the board's reset button (a fresh emulator, the flash kept)."""
        self.pico.call("reset", board=self._index(addr))
        self._cdc[addr].clear()

    def dump_flash(self, addr: int, path: str) -> None:
        self.pico.call("dump", board=self._index(addr), path=str(path))

    def cdc_write(self, addr: int, data: bytes) -> None:
        """Bytes typed into board ``addr``'s USB serial port."""
        self.pico.call("cdc", board=self._index(addr), data=bytes(data).hex())

    def cdc_take(self, addr: int) -> bytes:
        """What board ``addr`` printed on its USB serial port since the last call."""
        out = bytes(self._cdc[addr])
        self._cdc[addr].clear()
        return out

    def exec(self, addr: int, code: str, timeout_us: int = 2_000_000,
             step_us: int = 2000) -> str:
        """Run ``code`` in board ``addr``'s raw REPL (interrupting what runs); its stdout.
        Raises PicoError with the traceback if it raised, or on timeout (emulated µs)."""
        from host.loopback.rp2040.repl import raw_exec

        return raw_exec(self, addr, code, timeout_us, step_us)

    @property
    def stats(self) -> dict:
        c = dict(self.counters)
        for k in ("frames_from_host", "frames_from_nodes", "bytes_from_host", "bytes_to_host",
                  "collisions", "host_collisions", "out_of_turn", "noise_hits", "tx_without_de"):
            c.setdefault(k, 0)
        c["time"] = self.t / 1e6
        c["faults"] = {}
        c["nodes"] = {a: "up" for a in self.addresses}
        return c

    def close(self) -> None:
        self.pico.close()
        if self._cdc_log is not None:
            self._cdc_log.close()
            self._cdc_log = None

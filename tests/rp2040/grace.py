"""An emulated Pico stopped in main.py's grace time, for tests that run code of their own on
the board over the raw REPL (the PIO step generator, the viper step and detector paths)."""

from __future__ import annotations

from collections.abc import Iterator

from host.loopback.config import LoopbackConfig
from host.loopback.rp2040.engine import Rp2040Engine
from host.loopback.rp2040.flashing import flash_image


def stopped_in_grace(record: bool = True) -> Iterator[Rp2040Engine]:
    """Yield one emulated Pico (address 1, rotor at 0) whose main.py has been stopped in its
    grace time (it prints "starting in"), closed after; ``record``: keep its pin events."""
    img = flash_image(1)
    cfg = LoopbackConfig(nodes=1, virtual_time=True)
    eng = Rp2040Engine(cfg, images={1: str(img)}, record=record, rotor0=[0])
    try:
        buf = bytearray()
        while b"starting in" not in buf and eng.t < 6_000_000:  # stop main.py in its grace
            eng.advance_to(eng.t + 20_000)
            buf += eng.cdc_take(1)
        yield eng
    finally:
        eng.close()

"""An emulated Pico stopped in main.py's grace time, for tests that run code of their own on
the board over the raw REPL (the PIO step generator, the viper step and detector paths), and
one where main.py built nothing (``make_bare``: the whole heap for a script's own Node)."""

from __future__ import annotations

from collections.abc import Iterator

from host.loopback.config import LoopbackConfig
from host.loopback.rp2040.engine import Rp2040Engine
from host.loopback.rp2040.flashing import flash_image
from host.loopback.rp2040.repl import raw_exec, wait_for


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


def make_bare(eng: Rp2040Engine, addr: int = 1) -> None:
    """Board ``addr``, stopped in main.py's grace time, reset with /BARE on its flash: main.py
    then builds neither a board nor a node (firmware/main.py), so a script's own Board and
    Node have the whole heap, not what main.py's (kept alive by its interrupts, or by a stale
    pointer the conservative GC sees) leave. Returns once main.py said so."""
    raw_exec(eng, addr, "open('BARE', 'w').close()\n")
    eng.reset_node(addr)
    buf = bytearray()
    wait_for(eng, addr, buf, b"nothing built", eng.t + 6_000_000, 20_000)

"""The loopback on emulated silicon: beacon nodes as emulated Raspberry Pi Picos (rp2040js)
running the real MicroPython rp2 UF2 and the unmodified firmware from their emulated flash.

images      where the UF2 and the boot ROM come from ($OPTILOC_RP2040_DIR)
pico        the Node.js process holding the emulated boards (pico.mjs) and its pipe protocol
repl        raw-REPL commands over a board's emulated USB serial port
flashing    the node's files flashed by ``python -m firmware.flash`` over a pty, cached images
engine      Rp2040Engine: host.loopback.engine.Engine's interface on emulated Picos
"""

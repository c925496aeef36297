"""The board's entry point (copied to the board as /main.py by `make flash`): build the
board and the node from /node_config.py, then poll the node forever and feed the watchdog.

node_config.py (written by firmware/flash.py) holds ADDRESS and, optionally, BOARD (keyword
arguments of firmware.board.Board), SETTINGS (overrides of firmware.settings.DEFAULTS) and
WDT_MS (watchdog timeout, 0 = none). With HOSTLESS (``flash --hostless``) the board is the
bus master of its beacon nodes instead (firmware.hostless.Master, which prints NDJSON poses on
the USB serial port); everything else below is the same for it.

Maintenance (re-flashing a running node): the watchdog keeps counting through mpremote's
Ctrl-C and soft reset, and copying the files takes longer than its timeout. So:
- a Ctrl-C (KeyboardInterrupt) in the poll loop stops the watchdog (on the RP2040 by
  clearing the ENABLE bit of the watchdog's CTRL register, which machine.WDT cannot do) and
  returns to the REPL;
- while /MAINTENANCE exists main.py starts neither the node nor the watchdog: flash.py
  creates it first and removes it last, so a flash cut short leaves a node that can be
  flashed again. GRACE_MS after reset nothing runs, so Ctrl-C always gets the REPL back.
- while /BARE exists main.py builds nothing at all (no board, no node, no watchdog) and
  returns to the REPL at once: the whole heap is left to a script that builds its own board
  and node (the emulated Pico's instrumented benchmarks and tests, which create the file and
  reset; a second node beside main.py's did not reliably fit the heap). flash.py removes it.
What reached the UART before the poll loop starts is read and not answered (too late).
On any exit, an error or a Ctrl-C, DE is forced low so a stopped node never jams the bus.
"""

import gc
import time

try:
    import micropython
except ImportError:  # CPython (tests)
    micropython = None

GRACE_MS = 2000
MAINTENANCE = "MAINTENANCE"  # a file in / : stay in the REPL, start nothing
BARE = "BARE"  # a file in / : build nothing, return to the REPL at once (benchmarks)

# RP2040 datasheet 4.7.6 / pico-sdk hardware/regs/watchdog.h: WATCHDOG_BASE 0x40058000,
# CTRL at offset 0, ENABLE is bit 30; +0x3000 is the register's atomic bit-clear alias.
# RP2350: WATCHDOG_BASE 0x400d8000, same layout.
_WDT_CTRL_CLR = {"RP2040": 0x40058000 + 0x3000, "RP2350": 0x400D8000 + 0x3000}
_WDT_ENABLE = 1 << 30


# The node's modules, loaded leaves first with a collection after each (preload): imported as
# one nest (firmware.node pulls in the rest) each module's load temporaries are left as holes
# between the next ones' code, and on the emulated Pico the node's 6.6 KB detector buffer then
# found no free block (MemoryError in Node()); loaded so, 55 KB stay free after the node is
# built, the largest block 39 KB (firmware/README.md, "The heap").
NODE_MODULES = ("protocol.messages", "protocol.minipack", "protocol.crc16", "protocol.cobs",
                "protocol.frames", "firmware.settings", "firmware.stepgen", "firmware.stepper",
                "firmware.steprun", "firmware.peakbase", "firmware.peak", "firmware.sweeps",
                "firmware.homing", "firmware.wire", "firmware.pack", "firmware.commands",
                "firmware.node", "firmware.board")


def preload(names=NODE_MODULES):
    """Import ``names`` in order, collecting after each (see NODE_MODULES)."""
    for name in names:
        __import__(name)
        gc.collect()


def _sleep_ms(ms):
    if hasattr(time, "sleep_ms"):
        time.sleep_ms(ms)
    else:  # CPython (tests)
        time.sleep(ms / 1000)




def _blink_forever(led_pin, period_ms):
    """No usable configuration: blink the onboard LED fast, never start the node."""
    from machine import Pin

    try:
        led = Pin(led_pin, Pin.OUT)
    except (ValueError, TypeError):
        led = None
    while True:
        if led is not None:
            led.toggle()
        _sleep_ms(period_ms)


def _exists(name):
    import os

    try:
        os.stat(name)
    except OSError:
        return False
    return True


def in_maintenance():
    """True if /MAINTENANCE exists (flash.py is, or was, writing files)."""
    return _exists(MAINTENANCE)


def bare():
    """True if /BARE exists: main.py builds nothing (the heap is left to a script)."""
    return _exists(BARE)


def _chip():
    import sys

    return getattr(sys.implementation, "_machine", "")


def stop_watchdog():
    """Stop a running watchdog (RP2040/RP2350 only; elsewhere nothing). True if stopped."""
    chip = _chip()
    for name in _WDT_CTRL_CLR:
        if name in chip:
            import machine

            machine.mem32[_WDT_CTRL_CLR[name]] = _WDT_ENABLE
            return True
    return False


def main():
    if hasattr(micropython, "alloc_emergency_exception_buf"):
        micropython.alloc_emergency_exception_buf(128)  # tracebacks from interrupts
    if bare():
        print("optiloc: /%s exists: nothing built, REPL" % BARE)
        return
    try:
        import node_config as cfg
    except ImportError:
        print("optiloc: no /node_config.py (flash with `make flash ADDR=N`)")
        _blink_forever("LED", 100)
        return
    addr = getattr(cfg, "ADDRESS", None)
    hostless = getattr(cfg, "HOSTLESS", None)
    if hostless is None and (not isinstance(addr, int) or not 1 <= addr <= 254):
        print("optiloc: node_config.ADDRESS must be 1..254, got %r" % (addr,))
        _blink_forever("LED", 100)
        return
    if hostless is None:
        preload()
    from firmware.board import Board

    board = Board(**getattr(cfg, "BOARD", {}))
    try:
        if hostless is not None:
            from firmware.hostless import Master

            try:
                node = Master(board, hostless)
            except (ValueError, TypeError, KeyError) as err:
                print("optiloc: node_config.HOSTLESS is not usable: %r (flash it again with "
                      "`firmware.flash --hostless`)" % (err,))
                board.bus_release()
                _blink_forever("LED", 100)
                return
            print("optiloc hostless master of nodes %s; starting in %d ms"
                  % (hostless["nodes"], GRACE_MS))
        else:
            from firmware.node import Node

            node = Node(board, addr, getattr(cfg, "SETTINGS", None))
            print("optiloc node %d: %d steps/turn; starting in %d ms"
                  % (addr, board.spt, GRACE_MS))
        _sleep_ms(GRACE_MS)
        if in_maintenance():
            print("optiloc: /%s exists: maintenance, node not started" % MAINTENANCE)
            return
        _run(node, getattr(cfg, "WDT_MS", 2000))
    except KeyboardInterrupt:
        stopped = stop_watchdog()
        print("optiloc: stopped%s" % (" (watchdog off)" if stopped else ""))
    finally:
        board.bus_release()


NODE = None  # the running node: at the REPL after a Ctrl-C, e.g. NODE.errors()


def _run(node, wdt_ms):
    global NODE
    NODE = node
    wdt = None
    if wdt_ms:
        from machine import WDT

        wdt = WDT(timeout=wdt_ms)
    gc.collect()
    # the host's requests of the last GRACE_MS (and of the set-up before it) wait in the
    # UART's buffer; answered now, every node would reply to each at once, seconds after the
    # host gave up on them (SPEC 1.1: a node answers a request within T_reply or not at all)
    if hasattr(node, "hello"):  # the hostless master: its replies to nobody, then VERSION
        node.discard()
        node.hello()
    else:
        node.commands.discard()
    poll = node.poll
    ticks = node.board.ticks_us  # time.ticks_us on a board
    if wdt is None:
        while True:
            poll(ticks())
    feed = wdt.feed
    n = 0
    while True:
        poll(ticks())
        n += 1
        if n >= 64:  # feeding costs a few µs; every 64 polls is still every few ms
            n = 0
            feed()


if __name__ == "__main__":  # MicroPython runs /main.py as __main__ at boot
    main()

"""MicroPython side of the loopback's MicroPython mode: runs the nodes inside the port.

host/loopback/mpbridge.mjs loads this module into the MicroPython WebAssembly port with
firmware/ and protocol/, and forwards JSON lines from the Python side to ``handle(line)``, whose
return value (a JSON line) goes back. Requests:

    {"op": "boot", "addr": A, "seed": S, "now": N, "factory": "firmware" | "module:function",
     "kw": {...}}                           create node A (SimBoard kwargs kw) at node time N
    {"op": "off", "addr": A}                power node A off
    {"op": "run", "nodes": [[A, N0, N1, RX_HEX, A0, R0, A1, R1, VIS], ...]}
        for each node: feed RX at node time N0 and poll at once, then poll at every
        next_due_us() up to N1. The target (angle, range) is interpolated linearly between its
        values at N0 and N1 (VIS: visible at both); answers
        {"tx": [[A, T, HEX], ...], "due": {A: DELAY_AFTER_N1_US or null}}
    {"op": "motor", "addr": A}              {"angle": rad}
    {"op": "light", "kw": {...}}            every board's set_light(**kw) (flicker, PWM)
    {"op": "stats"}                         {"polls": n, "mem_alloc": bytes}

MicroPython-compatible (no typing, no f-strings needing newer features); CPython can import it
for tests.
"""

import binascii
import gc
import json

from protocol.ticks import ticks_add, ticks_diff


class _Slot:
    def __init__(self, addr, board, node, now):
        self.addr = addr
        self.board = board
        self.node = node
        self.now = now
        self.n0 = now
        self.span = 1
        self.a0 = 0.0
        self.r0 = 0.0
        self.da = 0.0
        self.dr = 0.0
        self.vis = False

    def target(self, t_us):
        if not self.vis:
            return None
        f = ticks_diff(t_us, self.n0) / self.span
        return self.a0 + self.da * f, self.r0 + self.dr * f


_slots = {}
_polls = [0]


def _factory(name):
    if name == "firmware":
        from firmware.node import Node
        from firmware.simboard import SimBoard

        def make(addr, seed, target, now_us, kw):
            board = SimBoard(seed=seed, target=target, **kw)
            board.now_us = now_us
            return board, Node(board, addr)

        return make
    mod_name, _, fn_name = name.partition(":")
    mod = __import__(mod_name)
    for part in mod_name.split(".")[1:]:
        mod = getattr(mod, part)
    fn = getattr(mod, fn_name)

    def make2(addr, seed, target, now_us, kw):
        return fn(addr=addr, seed=seed, target=target, now_us=now_us, **kw)

    return make2


def _boot(req):
    addr = req["addr"]
    slot = _Slot(addr, None, None, req["now"])
    kw = req.get("kw") or {}
    board, node = _factory(req.get("factory") or "firmware")(addr, req["seed"], slot.target,
                                                             slot.now, kw)
    slot.board, slot.node = board, node
    _slots[addr] = slot
    return {"ok": True}


def _drain(slot, out):
    data = slot.board.uart.drain()
    if data:
        out.append([slot.addr, slot.now, binascii.hexlify(data).decode()])


def _run(req):
    out = []
    due_after = {}
    for item in req["nodes"]:
        addr, n0, n1, rx, a0, r0, a1, r1, vis = item
        slot = _slots.get(addr)
        if slot is None:
            continue
        slot.n0 = n0
        slot.span = ticks_diff(n1, n0) or 1
        slot.a0, slot.r0, slot.da, slot.dr, slot.vis = a0, r0, a1 - a0, r1 - r0, vis
        node, board = slot.node, slot.board
        slot.now = n0
        if rx:
            board.uart.feed(binascii.unhexlify(rx))
            board.now_us = n0
            node.poll(n0)
            _polls[0] += 1
            _drain(slot, out)
        now = n0
        while True:
            due = node.next_due_us()
            if due is None:
                break
            d = ticks_diff(due, now)
            if d <= 0:
                d = 1
            if ticks_diff(now + d, n1) > 0:
                break
            now = ticks_add(now, d)
            slot.now = now
            board.now_us = now
            node.poll(now)
            _polls[0] += 1
            _drain(slot, out)
        slot.now = n1
        due = node.next_due_us()
        due_after[str(addr)] = None if due is None else max(ticks_diff(due, n1), 0)
    return {"tx": out, "due": due_after}


def handle(line):
    """One JSON request line in, one JSON response line out (errors reported, not raised)."""
    try:
        req = json.loads(line)
        op = req["op"]
        if op == "run":
            res = _run(req)
        elif op == "boot":
            res = _boot(req)
        elif op == "off":
            _slots.pop(req["addr"], None)
            res = {"ok": True}
        elif op == "light":
            kw = req["kw"]
            for slot in _slots.values():
                fn = getattr(slot.board, "set_light", None)
                if fn is not None:
                    fn(**kw)
            res = {"ok": True}
        elif op == "motor":
            res = {"angle": _slots[req["addr"]].board.motor_angle_rad()}
        elif op == "stats":
            res = {"polls": _polls[0], "mem_alloc": gc.mem_alloc() if hasattr(gc, "mem_alloc")
                   else 0}
        else:
            res = {"error": "unknown op " + str(op)}
    except Exception as e:  # reported to the Python side, which raises it
        res = {"error": type(e).__name__ + ": " + str(e)}
    return json.dumps(res)

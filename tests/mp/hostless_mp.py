"""MicroPython half of the hostless master's check (template, not collected by itself).

tests/firmware/test_hostless_on_micropython.py writes ``hostless_vectors.py`` (a CPython
master's transcript: its config, the bytes it read at each 100 µs poll, the frames it sent and
the lines it wrote) next to a copy of this file named test_hostless_mp.py and runs it on the
MicroPython WebAssembly port (31-bit small ints, like the RP2040): fed the same bytes at the
same ticks, the master must send the same frames and write the same POSE lines.
"""

import binascii

import hostless_vectors as V

from firmware.hostless import Master

MP_DIRS = ("protocol", "firmware")
MP_TIMEOUT = 300


class Out:
    def __init__(self):
        self.parts = []

    def write(self, s):
        self.parts.append(s)


class ReplayBoard:
    def __init__(self, rx, byte_us):
        self.rx = rx
        self.byte_us = byte_us
        self.uart = self
        self.buf = b""
        self.pos = 0
        self.now = 0
        self.sent = []
        self.step = 0

    def any(self):
        return len(self.buf) - self.pos

    def readinto(self, buf, n):
        k = min(n, len(self.buf) - self.pos)
        for i in range(k):
            buf[i] = self.buf[self.pos + i]
        self.pos += k
        return k

    def send(self, buf):
        self.sent.append((self.step, binascii.hexlify(bytes(buf)).decode()))

    def ticks_us(self):
        return self.now


def test_same_frames_and_pose_lines_as_cpython():
    b = ReplayBoard(V.T["rx"], V.T["byte_us"])
    out = Out()
    m = Master(b, V.T["cfg"], out=out)
    m.hello()
    step_us = V.T["step_us"]
    rx = V.T["rx"]
    for k in range(V.T["steps"]):
        b.step = k
        b.now = (k * step_us) & ((1 << 30) - 1)
        h = rx.get(k)
        if h is not None:
            b.buf = b.buf[b.pos:] + binascii.unhexlify(h)
            b.pos = 0
        m.poll(b.now)
    want_tx = [tuple(x) for x in V.T["tx"]]
    assert len(b.sent) == len(want_tx), (len(b.sent), len(want_tx))
    for k in range(len(want_tx)):  # (MicroPython's zip has no strict=)
        assert b.sent[k] == want_tx[k], (b.sent[k], want_tx[k])
    lines = [x for x in "".join(out.parts).split("\n") if x and '"class":"STATS"' not in x]
    want = V.T["lines"]
    assert len(lines) == len(want), (len(lines), len(want))
    for k in range(len(want)):
        assert lines[k] == want[k], (lines[k], want[k])
    assert m.poses > 50, m.poses
    print("replayed", V.T["steps"], "polls:", len(b.sent), "frames sent,", m.poses,
          "POSE lines, the same as CPython's")

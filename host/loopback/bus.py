"""The bus monitor: what a logic analyser on the RS-485 pair would tell you.

Counts frames on the wire (0x00-delimited, across chunk boundaries) and decodes both directions
with protocol.frames to find replies nobody asked for (a node speaks only when addressed, once
per request) and replies whose source is not the node that sent them.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Collection

from host.loopback.nodes import Tx
from protocol import messages as M
from protocol.frames import FrameDecoder

__all__ = ["BusMonitor", "frames_in"]

_ADDR_HOST = 0x00
_ADDR_BROADCAST = 0xFF
_SEEN_MAX = 4096  # host frames remembered (3 nodes x 256 seqs x a few kinds fit)


def frames_in(data: bytes, last: int) -> int:
    """Frames ended in ``data``: 0x00 delimiters after a non-zero byte (``last`` = the byte
    before ``data``)."""
    zeros = data.count(0)
    if zeros == 0:
        return 0
    if zeros == 1 and data[-1] == 0:  # the usual chunk: one frame's end
        return 1 if last or len(data) > 1 else 0
    pieces = (bytes((last or 0,)) + data).split(b"\0")
    return sum(1 for p in pieces[:-1] if p)


class BusMonitor:
    """Decodes host and node streams to count frames and replies that nobody asked for.

    ``log(line)``, when set, gets one line per decoded frame (``--monitor`` in the CLI).
    """

    def __init__(self, log: Callable[[str], None] | None = None) -> None:
        self.host = FrameDecoder()
        self.node: dict[int, FrameDecoder] = {}
        self.owed: Counter[int] = Counter()
        self.log = log
        # the host repeats itself (a GET_BEARING per address and seq): a chunk that is one
        # whole frame, decoded from a clean state, is remembered with what it decoded to
        self._seen: dict[bytes, list] = {}

    def _host_feed(self, data: bytes) -> list:
        dec = self.host
        if dec.buffered or not isinstance(data, bytes):
            return dec.feed(data)
        frames = self._seen.get(data)
        if frames is not None:
            dec.frames += 1  # all that feeding it again would have counted
            return frames
        before = (dec.frames, dec.discarded, sum(dec.rejected.values()))
        frames = dec.feed(data)
        # remembered only if it was one whole good frame, nothing discarded or rejected
        if len(frames) == 1 and dec.buffered == 0 and data[-1] == 0 and data.count(0) == 1 \
                and (dec.frames - 1, dec.discarded, sum(dec.rejected.values())) == before:
            if len(self._seen) >= _SEEN_MAX:
                self._seen.clear()
            self._seen[data] = frames
        return frames

    def host_frames(self, t_us: float, data: bytes, listeners: Collection[int],
                    counters: Counter) -> None:
        for f in self._host_feed(data):
            if self.log:
                self.log(_line(t_us, "host", f))
            if f.src != _ADDR_HOST:
                continue
            if f.dst != _ADDR_BROADCAST:
                if f.dst in listeners:
                    self.owed[f.dst] = 1  # a node answers the latest request addressed to it
                continue
            if f.kind == M.POLL and isinstance(f.payload, list):  # v2: its named nodes' slots
                rounds = f.payload[M.P_ROUNDS]
                for a in f.payload[M.P_ADDRS:]:
                    if a in listeners:
                        self.owed[a] = rounds

    def node_frames(self, tx: Tx, counters: Counter) -> None:
        dec = self.node.get(tx.addr)
        if dec is None:
            dec = self.node[tx.addr] = FrameDecoder()
        for f in dec.feed(tx.data):
            counters["valid_frames_from_nodes"] += 1
            if self.log:
                self.log(_line(tx.start, f"node {tx.addr}", f))
            if f.src != tx.addr:
                counters["wrong_src"] += 1
            if self.owed[tx.addr] > 0:
                self.owed[tx.addr] -= 1
            else:
                counters["out_of_turn"] += 1
                if self.log:
                    self.log(f"{tx.start / 1e6:12.6f}  node {tx.addr}: OUT OF TURN")

    def forget(self, addr: int) -> None:
        self.owed[addr] = 0
        self.node.pop(addr, None)


def _line(t_us: float, who: str, f) -> str:
    dst = "all" if f.dst == _ADDR_BROADCAST else str(f.dst)
    return f"{t_us / 1e6:12.6f}  {who:>6} -> {dst:>4}  seq {f.seq:3d}  {f.name:<12} {f.payload}"

"""The bus side of firmware.node.Node: read the UART without blocking, take the frames
addressed to this node, run the command (SPEC section 4) and write its one reply.

    Commands(node, board)
    receive()     read what the UART holds (never more than any() says: rp2's readinto of
                  more waits timeout_char), answer each complete request
    discard()     read what the UART holds and answer nothing (at start: requests that came
                  while the node was not running yet, which the host has long given up on)

POLL (protocol version 2, SPEC 4.10) is answered later, in the node's slots: it sets
``slot_due`` (ticks, -1: none), and Node.poll calls ``slot(now)`` once that time has come,
which sends a BEARING2 if the node is at most the POLL's ``late_us`` late and otherwise skips
the slot (counted ``slot_late``), so a late node never overlaps a neighbour's slot. Any
request, and any damaged frame (it may have been one), voids the slots not used yet. A node
with the setting ``proto_max`` = 1 is a version-1 node: no POLL, version-2 headers refused.

A request is dispatched by a table indexed by its kind (request kinds are 1..9): a list of
bound methods made once, so a lookup and a call allocate nothing under heap_lock (proved
by tests/mp/test_fw_alloc.py). Broadcasts are acted on and never answered; a frame from
another node or to another node is checked (COBS, length, CRC) but not decoded. Times are
read from the board's clock when they are true: a request's time when it is taken, a
BEARING's ``now`` when the reply is written (SPEC 4.7, 7).
"""

from array import array

from firmware.pack import bearing2, map_ints, put_kv, put_raw, put_str
from firmware.wire import (
    INT_HUGE,
    INT_OK,
    POLL_RANGE,
    POLL_SHAPE,
    MapReader,
    RequestReader,
    encode_keys,
    poll_take,
)
from protocol import messages as M
from protocol.crc16 import TABLE
from protocol.frames import FrameWriter, end_frame
from protocol.minipack import packb
from protocol.ticks import TICKS_HALF, TICKS_MASK, const

FW_VERSION = "optiloc-fw 0.1.0"

RATE_LIMIT = const(8388608)  # HINT rate limit, BAU/s (half a turn per second)
_CHUNK = const(64)           # bytes read per readinto
_CHUNKS = const(8)           # chunks per poll at most (512 bytes); the rest waits a poll
_B2_BODY = const(32)  # a BEARING2's body: 5 + 24 + 2 bytes at most (SPEC 4.11), and a spare
# a request's payload starts after its 5-byte header: the handlers take its end only. Four
# arguments, not five: a call through a stored bound method with more than four arguments
# makes MicroPython (py/objboundmeth.c) take the arguments' array from the heap, and on the
# Pico that gc_alloc's search of the heap cost ~450 µs a request (a GET_BEARING's handling
# 861 -> 406 µs; under heap_lock it falls back to the C stack, so no allocation test saw it)
_P0 = const(5)
_R_BODY = const(64)  # a BEARING's or an ACK's body: 5 + 1 + 8 keys of 4 bytes and ints of 5 + 2

_K_HINT = encode_keys((M.F_ANGLE, M.F_RATE))
_K_SYNC = encode_keys((M.F_HOST_TIME,))
_K_CONFIG = encode_keys((M.F_SECTOR, M.F_SPEED, M.F_ACCEL, M.F_THRESH, M.F_LOST_K))
_K_NONE = ()
_CONFIG_NAMES = ("sector", "speed", "accel", "thr", "lostk")

# The replies' keys packed once, written with firmware.pack (machine code on the rp2 port, where
# a FrameWriter put_* call costs hundreds of µs: put_key("a") ~400 µs, a str walked char by
# char; a BEARING reply through put_raw/put_int took milliseconds): a key and its int are one
# call. A map's header byte goes in front of its first key.
# a BEARING's keys back to back, in its ints' order (Commands._reply_bearing, map_ints)
_B_KEYS = b"".join(packb(k) for k in (M.F_ANGLE, M.F_TIME, M.F_NOW, M.F_AMP, M.F_WIDTH,
                                      M.F_QUAL, M.F_MSEQ, M.F_STATE))
_S_KEYS = packb(M.F_STATE)  # the ACKs: {st: state}
_E_CODE = packb(M.F_CODE)  # ERROR: {c: code, m: text, k: the request's kind}
_E_TEXT = packb(M.F_TEXT)
_E_KIND = packb(M.F_REQ_KIND)
_ST_HEAD = bytes((0x84,)) + packb(M.F_STATE)  # STATUS: a map of 4, its first key
_ST_UP = packb(M.F_UPTIME)
_ST_ERR = packb(M.F_ERRORS)
_ST_LAST = packb(M.F_LAST_ERROR)
_C_HEAD = bytes((0x85,)) + packb(M.F_SECTOR)  # CONFIG_ACK: a map of 5, its first key
_C_SPEED = packb(M.F_SPEED)
_C_ACCEL = packb(M.F_ACCEL)
_C_THR = packb(M.F_THRESH)
_C_LOSTK = packb(M.F_LOST_K)
_P_FW = packb(M.F_FW) + packb(FW_VERSION)  # PONG's first entry (after its map header)
_P_PROTO = packb(M.F_PROTO)
_P_SPT = packb(M.F_SPT)
_P_ADDR = packb(M.F_ADDR)
_P_BOOT = packb(M.F_BOOT)
_P_PMAX = packb(M.F_PMAX)
_P_TFIRST = packb(M.F_TFIRST)
_P_TLATE = packb(M.F_TLATE)
_UPTIME_FAST = const(1 << 30)  # an uptime (ms) below this is a small int (12.4 days)

# STATUS "err" counters: the decoder's reasons (protocol/SPEC.md section 6; "shape" counts
# every request with a bad field), then the node's own. Only nonzero ones are sent.
ERROR_NAMES = ("cobs", "short", "long", "crc", "version", "kind", "shape", "discarded",
               "bad_state", "range", "missed", "lost", "saturated", "amb_sat", "homing",
               "late", "spikes", "overflow", "slot_late")
_K_ERR = tuple(packb(k) for k in ERROR_NAMES)  # STATUS "err"'s keys, packed


class Commands:
    def __init__(self, node, board):
        self.node = node
        self.reader = RequestReader(node.address)  # frames for other nodes: not decoded
        self._map = MapReader()
        self._writer = FrameWriter()
        # the reply of the next POLL slot, built when the POLL is taken (SPEC 4.10): sending
        # it at the slot's start is then one write, not a frame's encoding (~1.5 ms on the
        # emulated Pico), so the reply starts at its slot's start, not that much later
        self._b2_body = bytearray(_B2_BODY)
        self._b2_body[0] = M.PROTOCOL_V2  # the header but its seq, and the fixarray's
        self._b2_body[1] = M.ADDR_HOST
        self._b2_body[2] = node.address
        self._b2_body[4] = M.BEARING2
        self._b2_body[5] = 0x90 | M.B2_LEN
        self._b2_sc = array("i", bytes(4 * M.B2_LEN))
        self._b2_wire = bytearray(_B2_BODY + 2)
        mv = memoryview(self._b2_wire)
        self._b2_views = [mv[:i] for i in range(_B2_BODY + 3)]
        self._slot_frame = None
        # a BEARING's or an ACK's reply, built in place (map_ints) and ended with end_frame:
        # two calls of machine code on the Pico, not FrameWriter's bytecode (begin, eight
        # put_kv, finish: ~1 ms there); the header preset but its seq and kind
        self._r_body = bytearray(_R_BODY)
        self._r_body[0] = M.PROTOCOL_VERSION
        self._r_body[1] = M.ADDR_HOST
        self._r_body[2] = node.address
        self._r_sc = array("i", bytes(4 * 8))
        self._r_wire = self._writer.wire  # the writer's wire and views: no second set (heap)
        self._r_views = self._writer.views
        self._poll_out = array("i", bytes(4 * 5))  # a POLL's slot, first, late, rounds, count
        self._chunk = bytearray(_CHUNK)
        uart = board.uart
        self._any = uart.any
        self._readinto = uart.readinto
        self._send = board.send
        # a request's decode and reply hold the loop for milliseconds on the Pico: the step
        # queue is topped up inside them (Node.feed), so the motor does not run dry
        self._feed = node.feed
        self._waiting = node._waiting
        # what the board's timing needs of a POLL (SPEC 4.1 PONG tfirst/tlate): 0 on boards
        # whose loop is instant (SimBoard), measured on the emulated Pico (firmware/board.py)
        self._tfirst = getattr(board, "slot_first_us", 0)
        self._tlate = getattr(board, "slot_late_us", 0)
        self._ticks = board.ticks_us
        # A board whose loop can be busy for a pass when a POLL comes in (Board) bounds when
        # the POLL really ended: no earlier than the last time the UART was seen empty
        # (``rx_clear``, set by Node.poll) plus the bytes read since (``rx_n``) at a byte time
        # each. A reply starts no earlier than its slot counted from when the POLL was read,
        # and only if it is within late_us of its slot counted from that earliest end: a POLL
        # read a pass late never shifts a slot onto a neighbour's (SPEC 4.10). 0: a board
        # that reads every byte as it comes (SimBoard), the POLL's end is when it is read.
        self._byte_us = board.byte_us if getattr(board, "rx_bound", False) else 0
        # and a board with an RX-idle interrupt (Board.rx_idle) says when the POLL's last byte
        # came: the slots are then timed from that (32 bit times before the interrupt), not
        # from the read, so a POLL read a pass late still has its slots on time
        self._rx_idle = getattr(board, "rx_idle", None) if self._byte_us else None
        self._rt_us = getattr(board, "rx_idle_us", 0)
        # stamped reading (Board.rx_stamped): only the bytes the RX-idle stamps have counted
        # are read, so each frame read has a stamp at or after its end (_stamped_end). It
        # costs a request 32 bit times and its decode (read at once, not as it arrives: a
        # v1 request's reply p50 1.7 -> 2.6 ms at 115200), so it is on only while the host
        # polls this node with POLL: from a POLL taken until STAMPED_HOLD_US without one
        # (Node._slow turns it off)
        self._st_arr = self._rx_idle if getattr(board, "rx_stamped", False) else None
        self._st_rd = None
        self._st_t = 0  # when the last POLL was taken
        self._lock = getattr(board, "rx_lock", None)
        self._unlock = getattr(board, "rx_unlock", None)
        self.rx_clear = 0
        self.rx_n = 0
        self._rx_end = 0  # rx_n at the end of the frame being handled
        self._rx_mark = 0  # bytes received (mod 2**20) up to that frame's end
        self._s_unsure = 0  # µs the last POLL may have ended before it was read
        self._address = node.address
        # kind -> handler(bcast, seq, p1, t) (p1: the payload's end; four arguments: _P0);
        # None: unknown kind. The three queries (no fields, a reply that reports) share one
        # handler and a table of replies.
        q = self._query
        self._pmax = node.settings["proto_max"]
        self._table = [None, q, q, self._config, self._home, self._scan, self._hint, q,
                       self._sync]
        if self._pmax >= M.PROTOCOL_V2:
            self._table.append(self._poll)
            self._table.append(self._hints)
        # the slots of the last POLL (SPEC 1.1): next slot's start, the step to the one after,
        # how many are left, how late a reply may start, the POLL's seq
        self.slot_due = -1
        # a board with a slot timer (Board.arm_slot: a hard one-shot interrupt) sends each
        # slot's reply from the interrupt, so no pass of the loop can make it late; the loop
        # then never sees slot_due (it stays -1) and the slot waits in _irq_due
        self._arm = getattr(board, "arm_slot", None)
        self._irq_due = -1
        self._irq_cb = self._on_slot  # bound once: the interrupt allocates nothing
        self._irq_lead = getattr(board, "slot_irq_lead_us", 0)
        self._irq_send = getattr(board, "slot_irq_send_us", 0)
        self._slot_send = getattr(board, "slot_send_us", 0)
        self._bad_seen = 0
        self._s_step = 0
        self._s_left = 0
        self._s_late = 0
        self._s_seq = 0
        self._replies = [None, self._reply_pong, self._reply_status, None, None, None, None,
                         self._reply_bearing]
        self._kind = 0  # the request being handled
        # for benchmarks (allocation-free): how late each POLL slot came to be served, as
        # slot() counts it (from the earliest the POLL may have ended), in 25 µs bins (the
        # last: 1 ms or more), and how long after the POLL's end its first reply was ready,
        # in 100 µs bins (the last: 4 ms or more)
        self.slot_lat = array("i", bytes(4 * 41))
        self.slot_ready = array("i", bytes(4 * 41))
        # and how uncertain each POLL's end was (``_s_unsure``, 25 µs bins, the last: 1 ms
        # or more); [41]: POLLs whose end an RX-idle interrupt stamped
        self.slot_uns = array("i", bytes(4 * 42))
        self.stale = 0  # frames dropped unanswered at start (discard())

    # ------------------------------------------------------------------ receive
    def receive(self):
        rd = self.reader
        chunk = self._chunk
        sr = self._st_rd
        for _ in range(_CHUNKS):
            # stamped reading: the bytes the last stamp counted, not read yet (Node._waiting)
            n = self._any() if sr is None else self._waiting()
            if n <= 0:
                return
            if n > _CHUNK:
                n = _CHUNK
            st = self._rx_idle
            r0 = 0
            if sr is None:
                k = self._readinto(chunk, n)  # at most what has arrived: never waits
                if not k:
                    return
                if st is not None:
                    r0 = st[0]
                    st[0] = (r0 + k) & 0xFFFFF
            else:
                # the read and its count with the interrupts held off: a stamp between them
                # would count these bytes neither as read nor as waiting. The ring buffer
                # holds all n, so the read does not touch the FIFO
                s = self._lock()
                k = self._readinto(chunk, n) or 0
                r0 = sr[0]
                sr[0] = (r0 + k) & 0xFFFFF
                self._unlock(s)
                if not k:
                    return
            i = 0
            n0 = self.rx_n
            self.rx_n = n0 + k
            while i < k:
                i = rd.feed(chunk, i, k)
                if rd.ready:
                    rd.ready = False
                    self._rx_end = n0 + i
                    self._rx_mark = (r0 + i) & 0xFFFFF  # bytes received up to its end
                    self._feed()
                    self._frame()
            if rd.bad != self._bad_seen:
                # a damaged frame may have been the host's next request (a POLL garbled by a
                # late neighbour): the slots of the last POLL are void, as on any request
                self._bad_seen = rd.bad
                self.slot_due = -1
                self._irq_due = -1

    def discard(self):
        """Read what the UART holds without answering it; returns the frames dropped.

        Called once when the node starts: between the UART's set-up and the first poll
        (main.py's GRACE_MS, imports, building the node: seconds) the host's requests pile up
        in the UART's buffer, and answering them all at once would have every node drive the
        bus together, each reply long after the host gave up on it (SPEC 1.1: T_reply). The
        bytes go through the reader, so a request cut at the end is completed by what comes
        next and answered then."""
        rd = self.reader
        chunk = self._chunk
        dropped = 0
        for _ in range(_CHUNKS * 16):  # bounded: more than the rp2 port's UART buffer
            n = self._any()
            if n <= 0:
                break
            if n > _CHUNK:
                n = _CHUNK
            k = self._readinto(chunk, n)
            if not k:
                break
            self.rx_n += k
            if self._rx_idle is not None:
                self._rx_idle[0] = (self._rx_idle[0] + k) & 0xFFFFF
            i = 0
            while i < k:
                i = rd.feed(chunk, i, k)
                if rd.ready:
                    rd.ready = False
                    dropped += 1
        self.stale += dropped
        return dropped

    def _frame(self):
        rd = self.reader
        body = rd.body
        dst = body[1]
        bcast = dst == M.ADDR_BROADCAST
        if (dst != self._address and not bcast) or body[2] != M.ADDR_HOST:
            return  # not for this node, or not from the master: never answered
        seq = body[3]
        kind = body[4]
        self.slot_due = -1  # a new request from the host: the slots not used yet are void
        self._irq_due = -1
        v = body[0]
        if v < M.PROTOCOL_VERSION or v > self._pmax:
            self._error(bcast, seq, kind, M.E_VERSION, "protocol version", "version")
            return
        t = self._ticks() & TICKS_MASK  # the request's time: now, not the poll's start
        h = self._table[kind] if kind < len(self._table) else None
        self._kind = kind
        if h is None:
            self._error(bcast, seq, kind, M.E_UNKNOWN_KIND, "unknown kind", "kind")
        else:
            h(bcast, seq, rd.size - 2, t)

    def _plain_map(self, p0, p1):
        """True if the payload is a map of scalars (fields the kind does not use ignored)."""
        mp = self._map
        n = mp.begin(self.reader.body, _P0, p1)
        if n < 0:
            return False
        for _ in range(n):
            if mp.key(_K_NONE) == -2 or not mp.skip():
                return False
        return mp.done()

    # ------------------------------------------------------------------ commands
    def _query(self, bcast, seq, p1, t):
        """PING, STATUS, GET_BEARING: no fields (extra scalars ignored), one report back."""
        kind = self._kind
        if not self._plain_map(_P0, p1):
            self._bad_field(bcast, seq, kind)
        elif not bcast:
            self._replies[kind](seq)

    def _poll(self, bcast, seq, p1, t):
        """POLL (v2): find this node in the address list and schedule its slots. Never
        answered with ERROR (there is no slot for one): a bad POLL is only counted. A POLL
        addressed to this node alone is a bad field, answered at once (SPEC 4.10)."""
        if not bcast:
            self._bad_field(False, seq, M.POLL)
            return
        # the array's walk in one call (firmware.fastpack's machine code on the Pico: the
        # MapReader walk took ~1.3 ms there)
        out = self._poll_out
        k = poll_take(self.reader.body, _P0, p1, self._address, out)
        if k < 0:
            if k == POLL_SHAPE:
                self._error(True, seq, M.POLL, M.E_BAD_FIELD, "bad field", "shape")
            elif k == POLL_RANGE:
                self._error(True, seq, M.POLL, M.E_OUT_OF_RANGE, "poll out of range", "range")
            return  # (or not asked)
        slot = out[0]
        first = out[1]
        late = out[2]
        rounds = out[3]
        count = out[4]
        step = count * slot
        self._s_step = step
        self._s_left = rounds
        self._s_late = late
        self._s_seq = seq
        u = 0
        bu = self._byte_us
        if self._st_rd is not None:
            t = self._stamped_end(t)
            u = self._s_unsure
        elif bu:
            # the POLL's last byte came no earlier than this (the first byte read after the
            # UART was seen empty may have been on the wire already then: one byte less)
            e = self._rx_end - 1
            lo = (self.rx_clear + (e if e > 0 else 0) * bu) & TICKS_MASK
            st = self._rx_idle
            j = 0
            if st is not None:
                mark = self._rx_mark
                for i in range(3, 10, 2):
                    if st[i] == mark:
                        j = i - 1
            if j:
                # an RX-idle interrupt came after exactly the bytes up to the POLL's end: its
                # last byte ended rx_idle_us before it (a byte's slack for the latency)
                end = (st[j] - self._rt_us) & TICKS_MASK
                a = ((t - end + TICKS_HALF) & TICKS_MASK) - TICKS_HALF
                if 0 <= a < 100000:
                    self.slot_uns[41] += 1
                    t = end
                    e = ((end - bu - lo + TICKS_HALF) & TICKS_MASK) - TICKS_HALF
                    if e > 0:
                        lo = (end - bu) & TICKS_MASK
            u = ((t - lo + TICKS_HALF) & TICKS_MASK) - TICKS_HALF
            if u < 0:
                u = 0
        self._s_unsure = u
        self.slot_uns[u // 25 if u < 1000 else 40] += 1
        due = (t + first + k * slot) & TICKS_MASK
        self._feed()
        self._slot_frame = self._bearing2(seq, due)
        if self._arm is not None:
            self._irq_due = due
            self._arm_slot(due)
        else:
            self.slot_due = due
        r = ((self._ticks() - t + TICKS_HALF) & TICKS_MASK) - TICKS_HALF + u
        r = r // 100 if r > 0 else 0
        self.slot_ready[r if r < 40 else 40] += 1
        if self._st_arr is not None:  # polled with POLL: stamped reading from now on
            self._st_t = t
            if self._st_rd is None:
                self.stamped(True)

    def stamped(self, on):
        """Stamped reading on or off, here and in the node's copy (Node.poll reads it every
        pass); on a board without it, off whatever is asked."""
        arr = self._st_arr if on else None
        self._st_rd = arr
        self.node._st_rd = arr

    def _stamped_end(self, t):
        """When the POLL just read ended, from the RX-idle stamps (stamped reading): the
        latest it can have ended (returned: the slots are timed from it) and, in _s_unsure,
        how much earlier it may have. Every byte read was counted by a stamp, so one stamp
        (time s, count c >= the POLL's end m) came at least rx_idle_us after byte c ended:
        the POLL ended by s - rx_idle_us - (c - m) byte times. If c == m that stamp's own
        latency (a byte time allowed) is all that is unsure; else a stamp before it (count
        c' < m, time s') bounds the end from below: s' + (m - c' - 1) byte times. With
        neither (the stamps overwritten), the end is unknown: every slot is skipped."""
        st = self._rx_idle
        m = self._rx_mark
        bu = self._byte_us
        hd = 0x80000  # bytes from the POLL's end to the first stamp past it
        hs = 0
        ld = 0x80000  # bytes from the last stamp before it to its end
        ls = 0
        for i in range(3, 10, 2):
            c = st[i]
            if c < 0:
                continue  # not used yet
            d = (c - m) & 0xFFFFF
            if d < 0x80000:
                if d < hd:
                    hd = d
                    hs = st[i - 1]
            else:
                d = 0x100000 - d
                if d < ld:
                    ld = d
                    ls = st[i - 1]
        if hd == 0x80000:
            self._s_unsure = 100000
            return t
        end = (hs - self._rt_us - hd * bu) & TICKS_MASK
        a = ((t - end + TICKS_HALF) & TICKS_MASK) - TICKS_HALF
        if not 0 <= a < 100000:  # a stamp from another time (the clock wrapped)
            self._s_unsure = 100000
            return t
        u = bu if hd == 0 else 100000
        if ld < 0x80000:
            v = ((end - ls + TICKS_HALF) & TICKS_MASK) - TICKS_HALF - (ld - 1) * bu
            if v < u:
                u = v if v > 0 else 0
        self._s_unsure = u
        if hd == 0:
            self.slot_uns[41] += 1
        return end

    def _hints(self, bcast, seq, p1, t):
        """HINTS (v2): this node's (a, r) if it is named; never answered (SPEC 4.12). Addressed
        to this node alone it is a bad field, answered at once, like POLL."""
        if not bcast:
            self._bad_field(False, seq, M.HINTS)
            return
        mp = self._map
        n = mp.array_begin(self.reader.body, _P0, p1)
        if n < 3 or n % 3:
            self._error(True, seq, M.HINTS, M.E_BAD_FIELD, "bad field", "shape")
            return
        a = r = 0
        mine = False
        for i in range(n):
            res = mp.read_int()
            if res == INT_HUGE:
                v = -1 << 30
            elif res != INT_OK:
                self._error(True, seq, M.HINTS, M.E_BAD_FIELD, "bad field", "shape")
                return
            else:
                v = mp.value
            j = i % 3
            if j == 0:
                if mine:
                    break  # ours were the three before
                mine = v == self._address
            elif mine and j == 1:
                a = v
            elif mine:
                r = v
        if not mine:
            return
        if not 0 <= a <= M.BAU_MASK or not -RATE_LIMIT <= r <= RATE_LIMIT:
            self._error(True, seq, M.HINTS, M.E_OUT_OF_RANGE, "hint out of range", "range")
            return
        node = self.node
        if not node.sweeper.hint(a, r, t):
            self._error(True, seq, M.HINTS, M.E_BAD_STATE, "not scanning", "bad_state")
            return
        node.hints += 1

    def _arm_slot(self, due):
        """The slot timer fires slot_irq_lead_us before the handler's wait is to end (what
        a hard interrupt takes to reach Python, and some: the wait absorbs its jitter), at
        once if that has passed. (Until session 12 it fired slot_irq_lead_us before the
        write, 50 µs before the wait's end: the interrupt came later than that and the wait
        never waited.)"""
        d = ((due - self._slot_send - self._irq_send - self._ticks() + TICKS_HALF)
             & TICKS_MASK) - TICKS_HALF
        d -= self._irq_lead
        self._arm(d if d > 1 else 1, self._irq_cb)

    def _on_slot(self, _timer):
        """The slot timer's handler (a hard interrupt: allocates nothing): wait for the
        write's time in a tight loop, then the slot as the loop would serve it."""
        due = self._irq_due
        if due < 0:
            return  # void (a request came meanwhile)
        ticks = self._ticks
        t = (due - self._slot_send - self._irq_send) & TICKS_MASK
        while ((ticks() - t + TICKS_HALF) & TICKS_MASK) < TICKS_HALF:
            pass  # ticks_diff(ticks(), t) < 0: not yet
        self.slot_due = due
        # (the time its first start bit goes out: the lateness that counts on the bus)
        self.slot((ticks() + self._slot_send + self._irq_send) & TICKS_MASK)
        due = self.slot_due
        self.slot_due = -1
        self._irq_due = due
        if due >= 0:
            self._arm_slot(due)  # the next round's

    def slot(self, now):
        """A slot of the last POLL has come (Node.poll calls this, or the slot timer's
        interrupt): reply in it, or skip it if ``now`` is more than ``late_us`` past its
        start."""
        due = self.slot_due
        # late: past the slot's start counted from the earliest the POLL may have ended
        late = ((now - due + TICKS_HALF) & TICKS_MASK) - TICKS_HALF + self._s_unsure
        j = late // 25 if late > 0 else 0
        self.slot_lat[j if j < 40 else 40] += 1
        if late <= self._s_late:
            self._send(self._slot_frame)
            self.node.replies += 1
        else:
            self.node.err["slot_late"] += 1
        self._s_left -= 1
        if self._s_left > 0:
            due = (due + self._s_step) & TICKS_MASK
            self._slot_frame = self._bearing2(self._s_seq, due)
            self.slot_due = due
        else:
            self.slot_due = -1

    def _home(self, bcast, seq, p1, t):
        if not self._plain_map(_P0, p1):
            self._bad_field(bcast, seq, M.HOME)
            return
        self.node.homing.begin(t)
        if not bcast:
            self._reply_state(seq, M.HOME_ACK)

    def _scan(self, bcast, seq, p1, t):
        node = self.node
        st = node.state
        if not self._plain_map(_P0, p1):
            self._bad_field(bcast, seq, M.SCAN)
        elif st == M.ST_BOOT or st == M.ST_HOMING or st == M.ST_FAULT:
            self._error(bcast, seq, M.SCAN, M.E_BAD_STATE, "not homed", "bad_state")
        else:
            node.sweeper.aided = False
            node.sweeper.start(t, M.ST_SCANNING)
            if not bcast:
                self._reply_state(seq, M.SCAN_ACK)

    def _sync(self, bcast, seq, p1, t):
        mp = self._map
        n = mp.begin(self.reader.body, _P0, p1)
        ht = -1
        ok = n >= 0
        for _ in range(n if n > 0 else 0):
            j = mp.key(_K_SYNC)
            if j == 0:
                ht = mp.low30()
                if ht < 0:
                    ok = False
                    break
            elif j == -1:
                if not mp.skip():
                    ok = False
                    break
            else:
                ok = False
                break
        # SYNC is broadcast only and never answered (SPEC 4.8), even if addressed
        if ok and ht >= 0 and mp.done():
            node = self.node
            node.sync_host_low30 = ht
            node.sync_node_t = t
            node.syncs += 1
        else:
            self._error(True, seq, M.SYNC, M.E_BAD_FIELD, "bad field", "shape")

    def _hint(self, bcast, seq, p1, t):
        mp = self._map
        n = mp.begin(self.reader.body, _P0, p1)
        a = 0
        r = 0
        have = 0
        huge = False
        ok = n >= 0
        for _ in range(n if n > 0 else 0):
            j = mp.key(_K_HINT)
            if j >= 0:
                res = mp.read_int()
                if res == INT_OK:
                    if j == 0:
                        a = mp.value
                    else:
                        r = mp.value
                    have |= 1 << j
                elif res == INT_HUGE:
                    huge = True
                    have |= 1 << j
                else:
                    ok = False
                    break
            elif j == -1:
                if not mp.skip():
                    ok = False
                    break
            else:
                ok = False
                break
        if not ok or have != 3 or not mp.done():
            self._bad_field(bcast, seq, M.HINT)
            return
        if huge or not 0 <= a <= M.BAU_MASK or not -RATE_LIMIT <= r <= RATE_LIMIT:
            self._error(bcast, seq, M.HINT, M.E_OUT_OF_RANGE, "hint out of range", "range")
            return
        node = self.node
        if not node.sweeper.hint(a, r, t):
            self._error(bcast, seq, M.HINT, M.E_BAD_STATE, "not scanning", "bad_state")
            return
        node.hints += 1
        if not bcast:
            self._reply_state(seq, M.HINT_ACK)

    def _config(self, bcast, seq, p1, t):
        mp = self._map
        n = mp.begin(self.reader.body, _P0, p1)
        if n < 0:
            self._bad_field(bcast, seq, M.CONFIG)
            return
        vals = [None, None, None, None, None]
        for _ in range(n):
            j = mp.key(_K_CONFIG)
            if j < 0:  # CONFIG is closed: an unknown setting is an error, not ignored
                self._bad_field(bcast, seq, M.CONFIG)
                return
            res = mp.read_int()
            if res == INT_OK:
                vals[j] = mp.value
            elif res == INT_HUGE:
                vals[j] = -1 << 30
            else:
                self._bad_field(bcast, seq, M.CONFIG)
                return
        if not mp.done():
            self._bad_field(bcast, seq, M.CONFIG)
            return
        changes = {}
        for j in range(5):
            if vals[j] is not None:
                changes[_CONFIG_NAMES[j]] = vals[j]
        why = self.node.configure(changes)
        if why is not None:
            self._error(bcast, seq, M.CONFIG, M.E_OUT_OF_RANGE, why, "range")
        elif not bcast:
            self._reply_config(seq)

    # ------------------------------------------------------------------ replies
    def _put(self):
        self._feed()
        self._send(self._writer.finish())
        self.node.replies += 1

    def _bad_field(self, bcast, seq, kind):
        self._error(bcast, seq, kind, M.E_BAD_FIELD, "bad field", "shape")

    def _error(self, bcast, seq, kind, code, text, counter):
        node = self.node
        node.err[counter] += 1
        node.last_error = code
        if bcast:
            return
        b = self._r_body
        b[3] = seq
        b[4] = M.ERROR
        b[5] = 0x83  # a map of 3
        n = put_str(b, put_raw(b, put_kv(b, 6, _E_CODE, code), _E_TEXT), text)
        n = put_kv(b, n, _E_KIND, kind)
        if n > 0:  # (a text of 32 characters or more: the writer's own put_str below)
            self._send_r(n)
            return
        w = self._writer
        w.begin(M.ADDR_HOST, self._address, seq, M.ERROR)
        w.map_header(3)
        w.put_key(M.F_CODE)
        w.put_int(code)
        w.put_key(M.F_TEXT)
        w.put_str(text)
        w.put_key(M.F_REQ_KIND)
        w.put_int(kind)
        self._put()

    def _reply_bearing(self, seq):
        node = self.node
        sc = self._r_sc
        sc[0] = node.b_angle
        sc[1] = node.b_t
        sc[2] = self._ticks() & TICKS_MASK  # now: read as the reply is made
        sc[3] = node.b_amp
        sc[4] = node.b_width
        sc[5] = node.b_q
        sc[6] = node.b_n
        sc[7] = node.state
        self._put_map(seq, M.BEARING, 0x88, _B_KEYS, 8)

    def _put_map(self, seq, kind, head, keys, k):
        """Send the reply ``kind`` to ``seq`` whose payload is the map of ``k`` ints in
        ``self._r_sc`` under the packed ``keys`` (``head``: the fixmap's header byte)."""
        b = self._r_body
        b[3] = seq
        b[4] = kind
        b[5] = head
        self._send_r(map_ints(b, 6, keys, self._r_sc, k))

    def _send_r(self, n):
        """End the reply built in ``self._r_body[0:n]`` (CRC, COBS into the writer's wire)
        and send it, the step queue topped up first."""
        m = end_frame(self._r_body, n, self._r_wire, TABLE)
        self._feed()
        self._send(self._r_views[m])
        self.node.replies += 1

    def _bearing2(self, seq, now):
        """The BEARING2 (SPEC 4.11) of the last bearing for the slot starting at node time
        ``now`` (its ``now`` field: when it is sent), built ahead of the slot: its wire bytes
        (a view valid until the next call). Two calls of machine code on the Pico (the
        payload, then the frame's end): 592 µs through FrameWriter's bytecode before."""
        node = self.node
        b = self._b2_body
        n = bearing2(b, self._b2_sc, seq, node.b_angle, now, node.b_t, node.b_amp, node.b_q,
                     node.state, node.b_n)
        return self._b2_views[end_frame(b, n, self._b2_wire, TABLE)]

    def _reply_state(self, seq, kind):
        self._r_sc[0] = self.node.state
        self._put_map(seq, kind, 0x81, _S_KEYS, 1)

    def _reply_pong(self, seq):
        node = self.node
        w = self._writer
        w.begin(M.ADDR_HOST, self._address, seq, M.PONG)
        v2 = self._pmax > M.PROTOCOL_VERSION
        tf = self._tfirst if v2 else 0
        tl = self._tlate if v2 else 0
        b = w.buf
        n = w.tell()
        b[n] = 0x80 | (5 + v2 + (tf > 0) + (tl > 0))  # a fixmap's header
        n = put_raw(b, n + 1, _P_FW)
        n = put_kv(b, n, _P_PROTO, M.PROTOCOL_VERSION)
        n = put_kv(b, n, _P_SPT, node.spt)
        n = put_kv(b, n, _P_ADDR, self._address)
        n = put_kv(b, n, _P_BOOT, node.boot_id)
        if v2:
            n = put_kv(b, n, _P_PMAX, self._pmax)
        if tf > 0:
            n = put_kv(b, n, _P_TFIRST, tf)
        if tl > 0:
            n = put_kv(b, n, _P_TLATE, tl)
        w.seek(n)
        self._put()

    def _reply_status(self, seq):
        node = self.node
        e = node.errors()
        w = self._writer
        w.begin(M.ADDR_HOST, self._address, seq, M.STATUS_REPLY)
        b = w.buf
        n = put_kv(b, w.tell(), _ST_HEAD, node.state)
        up = node.uptime_ms
        if up < _UPTIME_FAST:
            n = put_kv(b, n, _ST_UP, up)
        else:  # past 12 days: no small int any more (the packer takes a machine word)
            w.seek(put_raw(b, n, _ST_UP))
            w.put_int(up)
            n = w.tell()
        n = put_raw(b, n, _ST_ERR)
        nz = 0
        for k in ERROR_NAMES:
            if e[k]:
                nz += 1
        b[n] = 0x80 | nz if nz < 16 else 0xDE  # fixmap, else map16 (at most 19 counters)
        if nz >= 16:
            b[n + 1] = 0
            b[n + 2] = nz
            n += 2
        n += 1
        i = 0
        for k in ERROR_NAMES:
            v = e[k]
            if v:
                if v < _UPTIME_FAST:
                    n = put_kv(b, n, _K_ERR[i], v)
                else:  # a counter past 2**30 (never in practice): the writer's own put
                    w.seek(put_raw(b, n, _K_ERR[i]))
                    w.put_int(v)
                    n = w.tell()
            i += 1
        w.seek(put_kv(b, n, _ST_LAST, node.last_error))
        self._put()

    def _reply_config(self, seq):
        node = self.node
        sp, ac = node.profile()
        w = self._writer
        w.begin(M.ADDR_HOST, self._address, seq, M.CONFIG_ACK)
        b = w.buf
        n = put_kv(b, w.tell(), _C_HEAD, node.sector)
        n = put_kv(b, n, _C_SPEED, sp)
        n = put_kv(b, n, _C_ACCEL, ac)
        n = put_kv(b, n, _C_THR, node.peak.fixed_thr)
        w.seek(put_kv(b, n, _C_LOSTK, node.lostk))
        self._put()

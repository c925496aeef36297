"""The node on a SimBoard whose UART behaves like the rp2 port's machine.UART (issue 10).

SimUart follows ports/rp2/machine_uart.c and py/stream.c: a read of more bytes than have
arrived waits ``timeout_char`` (>= 1 ms) of silence and the board's clock runs on meanwhile;
there is no ``byte_us`` on the UART (the board knows its baud rate); DE is the board's, and
a real board drops it from a timer interrupt, whatever the main loop is doing. Each test is
one defect of issue 10, and failed on the firmware before the fix.
"""

from __future__ import annotations

from firmware.node import Node
from firmware.simboard import SimBoard
from protocol import messages as M
from protocol.frames import FrameDecoder, encode_frame
from tests.mp.test_fw_behaviour import Bench, _static

_OTHER_REPLY = encode_frame(0, 7, 9, M.BEARING, {
    M.F_ANGLE: 123456, M.F_TIME: 1000, M.F_NOW: 2000, M.F_AMP: 300, M.F_WIDTH: 20000,
    M.F_QUAL: 0, M.F_MSEQ: 17, M.F_STATE: M.ST_TRACKING})


def _wire_time(b: Bench, frame_len: int) -> int:
    return frame_len * 10_000_000 // b.board.baud


def test_other_nodes_traffic_never_blocks_the_node() -> None:
    """Defect 1: reading what any() reports never waits for more bytes (no clock lost)."""
    b = Bench(seed=41, target=_static(0.7))
    assert b.tracking()
    uart = b.board.uart
    assert len(_OTHER_REPLY) > 40
    late0 = b.node.err["late"]
    for _ in range(30):
        for i in range(0, len(_OTHER_REPLY), 16):  # as it comes out of the 32-byte FIFO
            uart.feed(_OTHER_REPLY[i:i + 16])
            t_before = b.board.now_us
            b._poll()
            assert b.board.now_us == t_before, "a poll waited on the UART"
            b.run(1400)
    assert uart.blocked_us == 0 and uart.blocks == 0
    assert b.node.err["late"] == late0 and b.node.state == M.ST_TRACKING
    assert b.heard[-1].kind == M.SCAN_ACK  # another node's frame is never answered


def test_a_request_is_answered_without_waiting_on_the_uart() -> None:
    b = Bench(seed=42, target=_static(-0.4))
    assert b.tracking()
    for _ in range(10):
        b.ask(M.GET_BEARING, expect=M.BEARING)
        b.run(3000)
    assert b.board.uart.blocked_us == 0


def test_de_uses_the_boards_byte_time_at_1_mbaud() -> None:
    """Defect 2: DE follows the board's baud rate (1 Mbaud: 10 µs a byte, not 87)."""
    b = Bench(seed=43, target=_static(0.2), baud=1_000_000)
    assert b.tracking()
    de = b.board.de
    for _ in range(5):
        f = b.ask(M.GET_BEARING, expect=M.BEARING)
        n = len(encode_frame(0, 5, f.seq, M.BEARING, f.payload))
        b.run(2000)
        assert de.value() == 0
        assert _wire_time(b, n) <= de.last_high_us <= _wire_time(b, n) + b.board.byte_us


def test_de_drops_after_the_last_stop_bit_even_when_the_loop_is_held_up() -> None:
    """Defect 3: DE is released by the board's timer, not by the next poll (a GC, a long
    sweep end, a request: the main loop held up for 8 ms)."""
    b = Bench(seed=44, target=_static(1.1))
    assert b.tracking()
    de = b.board.de
    f = b.ask(M.GET_BEARING, expect=M.BEARING)
    n = len(encode_frame(0, 5, f.seq, M.BEARING, f.payload))
    b.t += 8000  # no polls for 8 ms
    b._poll()
    assert de.value() == 0
    assert de.last_high_us <= _wire_time(b, n) + b.board.byte_us


def test_two_replies_back_to_back_keep_de_high_for_both() -> None:
    b = Bench(seed=45, target=_static(0.0))
    assert b.tracking()
    de = b.board.de
    seq = b.seq
    wire = encode_frame(5, 0, seq + 1, M.PING, {}) + encode_frame(5, 0, seq + 2, M.STATUS, {})
    out = b.raw(wire)
    assert [f.kind for f in out] == [M.PONG, M.STATUS_REPLY]
    wire_us = sum(_wire_time(b, len(encode_frame(0, 5, f.seq, f.kind, f.payload)))
                  for f in out)
    b.run(30000)
    assert de.value() == 0 and wire_us <= de.last_high_us <= wire_us + b.board.byte_us


def test_the_reply_now_is_read_when_the_reply_is_written() -> None:
    """Defect 4: the BEARING's ``now`` is the node clock at the reply, not the poll's start
    (here the request shares a read with other nodes' traffic)."""
    b = Bench(seed=46, target=_static(0.9))
    assert b.tracking()
    uart = b.board.uart
    for _ in range(5):
        b.seq = (b.seq + 1) & 0xFF
        out = b.raw(_OTHER_REPLY + encode_frame(5, 0, b.seq, M.GET_BEARING, {}))
        assert len(out) == 1 and out[0].kind == M.BEARING
        assert out[0].payload[M.F_NOW] == uart.last_write_us
        b.run(3000)


def _board_logging_on_reads(**kw):
    board = SimBoard(**kw)
    reads = []
    read = board.adc.read_u16

    def logged():
        if board.led.v:
            reads.append(board.now_us)
        return read()

    board.adc.read_u16 = logged
    return board, reads


def test_sample_times_are_the_led_on_readings_times() -> None:
    """Defect 4: a sample's time is when its LED-on reading was taken (after the settle
    wait), not the start of the poll."""
    board, reads = _board_logging_on_reads(seed=47, target=_static(0.5), settle_us=40)
    node = Node(board, 5, {"auto_scan": True})
    dec = FrameDecoder()
    t = 0
    checked = 0
    for _ in range(20000):
        d = node.due_in_us()
        t += d if d > 0 else 1
        board.now_us = t
        n_reads = len(reads)
        n_before = node.peak.n
        node.poll(t)
        dec.feed(board.uart.drain())
        if len(reads) == n_reads + 1 and node.peak.n == n_before + 1:
            assert node.peak.tim[n_before] == reads[-1], (node.peak.tim[n_before], reads[-1])
            checked += 1
    assert checked > 1000 and node.state == M.ST_TRACKING


def test_with_a_read_guard_no_read_runs_into_a_due_step() -> None:
    """A board whose reads cost time (Board.rx_guard_us): the node reads the UART only when
    the next step is at least rx_guard_us away, and still answers every request within
    RX_WAIT_US and a step."""
    from firmware.node import RX_WAIT_US
    from protocol.ticks import ticks_diff

    board = SimBoard(seed=48, target=_static(0.4))
    board.rx_guard_us = 250
    node = Node(board, 5, {"auto_scan": True})
    reads = []
    receive = node._receive

    def watched():
        reads.append(-1 if node._due < 0 else ticks_diff(node._due, board.now_us))
        receive()

    node._receive = watched
    dec = FrameDecoder()
    t = 0
    sent_at = None
    waits = []
    seq = 0
    for _ in range(200000):
        d = node.due_in_us()
        t += d if d > 0 else 1
        board.now_us = t
        if sent_at is None and node.state == M.ST_TRACKING and t % 7 == 0:
            seq = (seq + 1) & 0xFF
            board.uart.feed(encode_frame(5, 0, seq, M.GET_BEARING, {}))
            sent_at = t
        node.poll(t)
        for f in dec.feed(board.uart.drain()):
            if f.kind == M.BEARING and f.seq == seq and sent_at is not None:
                waits.append(t - sent_at)
                sent_at = None
        if len(waits) >= 40:
            break
    assert len(waits) >= 40 and node.state == M.ST_TRACKING
    assert all(r < 0 or r >= 250 for r in reads), min(r for r in reads if r >= 0)
    assert max(waits) <= RX_WAIT_US + 1000, max(waits)
    assert max(waits) > 0  # some requests came with a step due sooner: read after it

"""The wire limit: the most bearings per second a half-duplex bus can carry, from bit times.

A UART byte is 10 bit times (start, 8 data, stop) at the bus's baud rate. What must be on
the line per bearing, and what must be quiet (protocol/SPEC.md section 1.1):

    version 1 (GET_BEARING, one node at a time), per bearing:
        request frame  +  reply frame  +  T_guard (host, before its next request)
    version 2 (one POLL, N nodes, R rounds), per POLL:
        POLL frame  +  first_us (>= T_guard: the host's own turnaround)
                    +  R * N slots, each  reply frame + T_guard (the next talker's quiet time)

T_guard = max(2 byte times, 100 µs). The node's T_reply and T_release lie inside these gaps
(a v2 node starts at its slot's start; its DE drops within a byte time, inside T_guard), so the
figures here are upper bounds no schedule can beat with these frames. ``poll_schedule`` turns
the same arithmetic into the POLL's fields (slot_us, first_us, late_us) with the slot sized for
the longest BEARING2 plus the node timing allowance ``margin_s`` (0 in the limit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocol import messages as m
from protocol.frames import encode_frame

__all__ = ["BEARING_BYTES", "BEARING2_MAX_BYTES", "GET_BEARING_BYTES", "PollSchedule",
           "byte_s", "guard_s", "poll_bytes", "poll_schedule", "v1_limit", "v2_limit"]

#: Wire lengths (bytes, with the COBS byte and the 0x00): the SPEC's example GET_BEARING and
#: BEARING, and the longest BEARING2 (section 4.11).
GET_BEARING_BYTES = 10
BEARING_BYTES = 57
BEARING2_MAX_BYTES = 32
GUARD_BYTES = 2
GUARD_MIN_S = 100e-6


def byte_s(baud: int) -> float:
    """Seconds one byte (10 bit times) takes on the line."""
    return 10.0 / baud


def guard_s(baud: int) -> float:
    """T_guard: at least 2 byte times and at least 100 µs."""
    return max(GUARD_BYTES * byte_s(baud), GUARD_MIN_S)


def poll_bytes(addresses: list[int] | tuple[int, ...], slot_us: int, first_us: int,
               late_us: int, rounds: int) -> int:
    """Wire length of the POLL with these fields."""
    payload = [slot_us, first_us, late_us, rounds, *addresses]
    return len(encode_frame(m.ADDR_BROADCAST, m.ADDR_HOST, 0, m.POLL, payload))


@dataclass(frozen=True)
class PollSchedule:
    """One POLL: its fields, its wire length and how long the whole exchange lasts."""

    addresses: tuple[int, ...]
    rounds: int
    slot_us: int
    first_us: int
    late_us: int
    request_bytes: int
    cycle_s: float  # POLL on the line + first_us + every slot (each ends with its guard)

    @property
    def replies(self) -> int:
        return self.rounds * len(self.addresses)

    @property
    def payload(self) -> list[int]:
        return [self.slot_us, self.first_us, self.late_us, self.rounds, *self.addresses]

    def slot_offset_s(self, j: int) -> float:
        """Seconds from the POLL's last byte to slot j's start."""
        return (self.first_us + j * self.slot_us) * 1e-6


def poll_schedule(baud: int, addresses: list[int] | tuple[int, ...], rounds: int = 1,
                  margin_s: float = 0.0,
                  reply_bytes: int = BEARING2_MAX_BYTES, first_s: float = 0.0) -> PollSchedule:
    """The POLL for ``addresses``: slots sized for ``reply_bytes`` + T_guard + ``margin_s``
    (how late a node may start: its timing jitter), rounded up to whole µs."""
    g = guard_s(baud)
    slot_us = math.ceil((reply_bytes * byte_s(baud) + g + margin_s) * 1e6)
    first_us = math.ceil(max(g, first_s) * 1e6)
    late_us = int(margin_s * 1e6)
    addrs = tuple(addresses)
    req = poll_bytes(addrs, slot_us, first_us, late_us, rounds)
    cycle = req * byte_s(baud) + (first_us + rounds * len(addrs) * slot_us) * 1e-6
    return PollSchedule(addrs, rounds, slot_us, first_us, late_us, req, cycle)


def v2_limit(baud: int, nodes: int, rounds: int = 1, reply_bytes: int = BEARING2_MAX_BYTES,
             request_bytes: int | None = None) -> float:
    """Bearings/s over the whole bus with POLL (version 2): R*N replies per POLL cycle, every
    byte's bit times and every guard counted, no timing allowance."""
    if request_bytes is None:
        request_bytes = poll_schedule(baud, list(range(1, nodes + 1)), rounds,
                                      reply_bytes=reply_bytes).request_bytes
    b, g = byte_s(baud), guard_s(baud)
    cycle = request_bytes * b + g + rounds * nodes * (reply_bytes * b + g)
    return rounds * nodes / cycle


def v1_limit(baud: int, request_bytes: int = GET_BEARING_BYTES,
             reply_bytes: int = BEARING_BYTES) -> float:
    """Bearings/s over the whole bus with GET_BEARING (version 1), whatever the node count."""
    b = byte_s(baud)
    return 1.0 / ((request_bytes + reply_bytes) * b + guard_s(baud))

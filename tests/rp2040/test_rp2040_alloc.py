"""The node's steady state allocates nothing on MicroPython's rp2 port itself: the real Board
(PIO step generator, the UART's receive-idle hard IRQ, the ADC) from SCANNING through
TRACKING under ``micropython.heap_lock()``, while a host sends STATUS, HINT and GET_BEARING
and three neighbours' 57-byte frames cross the bus every other 200 ms. Any allocation in the locked
window raises MemoryError there (the instrumented loop of tests/bench/rp2040_bench.py catches
it, unlocks and carries on, so the test can say where). tests/mp/test_fw_alloc.py proves the
same on the WebAssembly port with a replayed board; this is the port the beacons run."""

from __future__ import annotations

from tests.bench.rp2040_bench import poll_costs

SECONDS = 3.0  # emulated: SCANNING, then TRACKING from about a third of the way in


def test_scanning_and_tracking_allocate_nothing_under_heap_lock_on_the_rp2_port():
    res = poll_costs(SECONDS, heap_all=True)  # the free heap sampled all the way
    start, end, error_at = res["lock"]
    assert start >= 0, "the node never reached SCANNING in the instrumented run"
    tracking = sum(n for k, n, *_ in res["poll"] if k >> 1 == 4)  # ST_TRACKING's polls
    assert tracking >= 1000, f"only {tracking} polls in TRACKING under the lock"
    assert error_at < 0, (f"MemoryError {(error_at - start) / 1e6:.3f} emulated s into the "
                          f"locked steady state:\n{res.get('lock_trace', '')}")
    assert end - start >= 1_000_000, f"only {(end - start) / 1e6:.2f} emulated s locked"
    heap = res["heap"]
    assert len(heap) >= 16 and min(heap) == max(heap), heap  # free heap flat all the way
    gen = res["gen"]
    assert gen[0] == "True" and int(gen[6]) == 0  # PIO steps, no FIFO overflow

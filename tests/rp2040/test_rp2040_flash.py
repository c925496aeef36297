"""`make flash` (python -m firmware.flash, real mpremote over a pty bridged to the emulated USB
serial port) on a node that is already running its firmware, twice in a row, then --check;
and the image it leaves, made reproducible, is the cached image's very bytes."""

from __future__ import annotations

from host.loopback.config import LoopbackConfig
from host.loopback.rp2040.engine import Rp2040Engine
from host.loopback.rp2040.flashing import build_firmware, flash_image, reproducible, run_flash_tool
from host.loopback.rp2040.link import boot_nodes


def test_flash_a_running_node_twice_in_a_row(tmp_path):
    """Defect 5 (before the fixes: the watchdog kept running after mpremote's Ctrl-C and reset
    the board 2.0 s later, mid-copy: mpremote failed)."""
    build = build_firmware()
    img = flash_image(3)
    eng = Rp2040Engine(LoopbackConfig(nodes=1, addresses=[3], virtual_time=True),
                       images={3: str(img)}, rotor0=[1560])
    try:
        boot_nodes(eng)  # main.py runs the node, its watchdog started
        eng.advance_to(eng.t + 300_000)
        for attempt in (1, 2):
            rc, out = run_flash_tool(eng, 3, ["--addr", "3", "--build", str(build)],
                                     timeout_s=600)
            assert rc == 0, f"flash attempt {attempt} failed: {out.strip().splitlines()[-2:]}"
            eng.advance_to(eng.t + 500_000)
        rc, out = run_flash_tool(eng, 3, ["--check", "--build", str(build)], timeout_s=300)
        assert rc == 0 and "node address: 3" in out, out
        # session 12: three flashes at other emulated times (other mtimes, another history of
        # writes) give, made reproducible, the image every test boots from, byte for byte
        dump = tmp_path / "after.flash"
        eng.dump_flash(3, str(dump))
        assert dump.read_bytes() != img.read_bytes()  # as flashed: other stamps
        reproducible(dump)
        assert dump.read_bytes() == img.read_bytes()
    finally:
        eng.close()

"""The software loopback: emulated beacon nodes on an emulated RS-485 bus, as a real serial port.

Each node is the real ``firmware.node.Node`` on a ``firmware.simboard.SimBoard`` whose photodiode
sees a robot moving along a path (host.scene grammar) past beacons with heading offsets
(global bearing = stepper angle + heading). All nodes share one half-duplex bus; two talking at
once garble each other and are counted. The host side is a pty (wall-clock mode) or a Python
API (virtual-time mode, for tests and benchmarks). Faults: host.loopback.faults.

API::

    from host.loopback import Loopback, LoopbackConfig, config_from_url, parse_faults

    cfg = LoopbackConfig(nodes=3, beacons=[(-3, -3), (0, 0), (3, -3)], headings_deg=[0, 0, 0],
                         path="circle:0,-2,1.5", speed=0.5, noise=None, faults="", seed=0,
                         virtual_time=False, micropython=False, addresses=[1, 2, 3])
    cfg = config_from_url("sim://?nodes=3&path=circle:0,-2,1.5&seed=1&faults=corrupt=0.01")
    with Loopback(cfg) as lb:        # also ``async with``
        lb.port                      # stable symlink to the pty slave: open it as a serial port
        lb.truth(t=None)             # ground truth (x, y, vx, vy) at host Unix time t (now)
        lb.set_faults("silent=2@1s+3s")
        lb.kill_node(2); lb.restore_node(2); lb.reboot_node(3)
        lb.vanish_port(2.0)          # pty destroyed, recreated under lb.port 2 s later
        lb.stats                     # frames, collisions, out_of_turn, faults by kind, nodes

Wall-clock mode runs the engine in a child process (why: host.loopback.loopback). In virtual
time (``virtual_time=True``) there is no pty and the caller is the host::

    with Loopback(LoopbackConfig(virtual_time=True)) as lb:
        reply = lb.transact(encode_frame(1, 0, 7, PING, {}))   # bytes up to the reply's 0x00
        lb.write(b"..."); lb.advance(0.5); lb.read(); lb.now

``host-loopback`` (host.loopback.cli) serves the same on the command line;
``host.loopback.transport.SimBackend`` is the daemon's ``sim://`` bus (declared as an
``optiloc.transports`` entry point: the daemon never imports this package);
``host.loopback.leakcheck.assert_nothing_left_behind()`` checks a test left nothing running.
"""

from host.loopback.config import DEFAULT_PATH, LoopbackConfig, config_from_url
from host.loopback.faults import parse_faults
from host.loopback.loopback import Loopback, LoopbackError

__all__ = ["Loopback", "LoopbackConfig", "LoopbackError", "config_from_url", "parse_faults",
           "DEFAULT_PATH"]

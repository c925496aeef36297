"""The fleet example: two daemons under different namespaces on one DDS domain, a third
process subscribed to both, each site's poses on its own topic and nowhere else.

Both sites' loopbacks run on their own emulated clocks and their daemons on those clocks
(host.ros2.fleet), so the bearings and poses do not depend on how busy the machine is: a
loaded machine only makes the run take longer. (On the wall-clock loopback a stalled node
process gave a standing robot's poses up to 4 grid units off, with small covariances.)"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("cyclonedds")

G = 0.23  # m, the loopback's grid unit


@pytest.mark.timeout(300)
def test_two_sites_one_domain_a_third_process_sees_both_apart():
    domain = 100 + (os.getpid() * 7 + 3) % 100
    r = subprocess.run([sys.executable, "-m", "host.ros2.fleet", "--poses", "400",
                        "--seconds", "240", "--domain", str(domain)],
                       capture_output=True, text=True, timeout=280)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    a, b = s["site_a"], s["site_b"]
    # the third process saw both sites, each in order, and nothing on the un-namespaced topic
    assert a["poses"] >= 400 and b["poses"] >= 400, s
    assert a["in_order"] and b["in_order"], s
    assert s["stray"] == 0, s
    # site_b's robot stands at (1, -1) grid units: every pose on /site_b is near it ...
    assert 0.95 * G < b["x"][0] and b["x"][1] < 1.05 * G, s
    assert -1.05 * G < b["y"][0] and b["y"][1] < -0.95 * G, s
    # ... and site_a's robot drives a circle of radius 1.5 around (0, -2) at 0.5 grid units/s
    # (0.115 m/s): its topic shows it moving (400 poses at ~80 Hz: over 2 s, more than a grid
    # unit), never faster than 0.5 m/s from one stamp to the next, so no standing site_b pose
    # was interleaved: a leaked pose jumps to (1, -1) and carries the other daemon's clock's
    # stamp (in_order above). A slow watcher may lose samples (keep-last 10), hence speed over
    # the stamps and not the step between samples.
    assert a["x"][1] - a["x"][0] > 0.5 * G, s
    assert a["max_speed"] < 0.5, s

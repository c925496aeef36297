"""Suite-wide fixtures: tests that start ports, threads or processes must leave none behind.

Also: SIGINT handled as Python's default (KeyboardInterrupt) in the test process even when the
suite was started with SIGINT ignored (a shell without job control ignores SIGINT and SIGQUIT
in the jobs it puts in the background, e.g. `make test &` in a script): the ignored
disposition would be inherited by every program a test starts, and the tests that stop a
program with SIGINT (the demo, the DDS echo subscriber, the CLIs) would wait for it in vain.
"""

from __future__ import annotations

import signal

import pytest

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

from host.loopback.leakcheck import assert_nothing_left_behind

# Folders whose tests own live resources (ptys, sockets, threads, child processes).
_LIVE = ("tests/host/daemon/", "tests/host/loopback/", "tests/host/record/", "tests/host/calib/",
         "tests/host/ros2/", "tests/host/live/")


@pytest.fixture(autouse=True)
def nothing_left_behind(request: pytest.FixtureRequest):
    path = str(request.path).replace("\\", "/")
    if not any(part in path for part in _LIVE):
        yield
        return
    with assert_nothing_left_behind():
        yield

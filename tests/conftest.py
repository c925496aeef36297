"""Suite-wide fixtures: tests that start ports, threads or processes must leave none behind."""

from __future__ import annotations

import pytest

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

"""The Foxglove SDK starts one tokio runtime per process (its threads and epoll fds stay until
exit). Start it once before the tests, so the per-test leak check sees only what a test
itself leaves behind."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def foxglove_runtime():
    try:
        import foxglove
    except ImportError:
        yield
        return
    s = foxglove.start_server(port=0, context=foxglove.Context())
    s.stop()
    yield

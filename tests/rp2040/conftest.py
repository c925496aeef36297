"""Emulated-Pico tests: skipped, with one line saying what is missing, where the MicroPython rp2
UF2, the boot ROM, Node.js or rp2040js are not here. An emulated Pico running its node costs
several seconds of a core per emulated second, so on a loaded machine (two pytest workers, a CPU
hog beside them) a test here may take many times its idle duration: each gets a 20-minute
timeout unless it sets its own. The timeout only catches a hang; nothing here measures speed."""

from __future__ import annotations

import pytest

from host.loopback.rp2040.images import missing

LOADED_TIMEOUT_S = 1200


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    why = missing()
    mark = pytest.mark.skip(reason=f"emulated Pico: {why}") if why is not None else None
    for item in items:
        if "tests/rp2040/" not in str(item.path).replace("\\", "/"):
            continue
        if mark is not None:
            item.add_marker(mark)
        elif item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(LOADED_TIMEOUT_S))

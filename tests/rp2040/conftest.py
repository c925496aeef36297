"""Emulated-Pico tests: skipped, with one line saying what is missing, where the MicroPython
rp2 UF2, the boot ROM, Node.js or rp2040js are not here."""

from __future__ import annotations

import pytest

from host.loopback.rp2040.images import missing


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    why = missing()
    if why is None:
        return
    mark = pytest.mark.skip(reason=f"emulated Pico: {why}")
    for item in items:
        if "tests/rp2040/" in str(item.path).replace("\\", "/"):
            item.add_marker(mark)

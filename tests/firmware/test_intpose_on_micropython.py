"""IntPose gives the same integers on MicroPython as on CPython, and its steady state
allocates nothing there (heap_lock on 31-bit small ints, as on the RP2040)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.firmware.intpose_cases import make_case, run
from tests.mp.runner import mp_test_names, run_mp_tests

TEMPLATE = Path(__file__).resolve().parents[1] / "mp" / "intpose_mp.py"
CASES = (("circle", 1), ("tight", 5), ("wide", 2), ("wide", 3), ("garbage", 4))


@pytest.fixture(scope="module")
def mp_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("intpose_mp")
    rows = []
    for kind, seed in CASES:
        case = make_case(kind, seed)
        rows.append((f"{kind}-{seed}", case, run(case)))
    (d / "intpose_vectors.py").write_text("CASES = " + repr(rows) + "\n")
    test = d / "test_intpose_mp.py"
    shutil.copy(TEMPLATE, test)
    return run_mp_tests(test, dirs=("protocol", "firmware"), timeout=300)


@pytest.mark.parametrize("name", mp_test_names(TEMPLATE))
def test_intpose_mp(mp_run, name):
    if mp_run.import_error:
        pytest.fail("module failed on MicroPython:\n" + mp_run.import_error, pytrace=False)
    res = mp_run.results.get(name)
    assert res is not None, mp_run.summary()
    assert res.ok, f"{res.error}\n" + "\n".join(res.output)

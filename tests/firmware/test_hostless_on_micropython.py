"""The hostless master is the same program on MicroPython: a CPython master's transcript (3 s
on the CPython loopback, three SimBoard nodes) replayed on the MicroPython WebAssembly port
gives the same request frames at the same polls and the same POSE lines, character for
character (tests/mp/hostless_mp.py)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.firmware.hostless_harness import transcript
from tests.mp.runner import mp_test_names, run_mp_tests

TEMPLATE = Path(__file__).resolve().parents[1] / "mp" / "hostless_mp.py"


@pytest.fixture(scope="module")
def mp_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("hostless_mp")
    t = transcript(seconds=3.0)
    assert sum('"POSE"' in x for x in t["lines"]) > 50  # the transcript tracks the robot
    (d / "hostless_vectors.py").write_text("T = " + repr(t) + "\n")
    test = d / "test_hostless_mp.py"
    shutil.copy(TEMPLATE, test)
    return run_mp_tests(test, dirs=("protocol", "firmware"), timeout=300)


@pytest.mark.parametrize("name", mp_test_names(TEMPLATE))
def test_hostless_mp(mp_run, name):
    if mp_run.import_error:
        pytest.fail("module failed on MicroPython:\n" + mp_run.import_error, pytrace=False)
    res = mp_run.results.get(name)
    assert res is not None, mp_run.summary()
    assert res.ok, f"{res.error}\n" + "\n".join(res.output)

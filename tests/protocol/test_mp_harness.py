"""The MicroPython harness reports passes, failures, import errors and timeouts faithfully."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from tests.mp.runner import mp_test_names, run_mp_tests


def _write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "test_sample_mp.py"
    p.write_text(textwrap.dedent(body))
    return p


def test_pass_and_fail_are_reported_per_test(tmp_path):
    p = _write(tmp_path, """
        import sys
        def test_a():
            assert sys.implementation.name == "micropython"
        def test_b():
            print("hello from b")
            assert 1 + 1 == 3, "arith"
        def helper():
            raise RuntimeError("not a test")
    """)
    run = run_mp_tests(p, dirs=("protocol",), timeout=30)
    assert run.collected == ["test_a", "test_b"] == mp_test_names(p)
    assert run.results["test_a"].ok
    b = run.results["test_b"]
    assert not b.ok and "AssertionError" in b.error and "arith" in b.error
    assert b.output == ["hello from b"]
    assert run.returncode == 1 and not run.ok
    assert "test_b failed" in run.summary()


def test_failure_inside_heap_lock_leaves_heap_usable(tmp_path):
    p = _write(tmp_path, """
        import micropython
        def test_1_locked():
            micropython.heap_lock()
            x = [1, 2, 3]
        def test_2_after():
            y = bytearray(100)
            assert len(y) == 100
    """)
    run = run_mp_tests(p, dirs=(), timeout=30)
    assert not run.results["test_1_locked"].ok
    assert "MemoryError" in run.results["test_1_locked"].error
    assert run.results["test_2_after"].ok, run.summary()


def test_import_error_is_reported(tmp_path):
    p = _write(tmp_path, """
        import no_such_module_anywhere
        def test_x():
            pass
    """)
    run = run_mp_tests(p, dirs=(), timeout=30)
    assert run.returncode == 2
    assert run.import_error and "no_such_module_anywhere" in run.import_error
    assert not run.ok


def test_only_selects(tmp_path):
    p = _write(tmp_path, """
        def test_a():
            pass
        def test_b():
            raise ValueError
    """)
    run = run_mp_tests(p, dirs=(), timeout=30, only=["test_a"])
    assert list(run.results) == ["test_a"] and run.ok


def test_timeout_kills_and_reports(tmp_path):
    # a test that never ends (sleeping, not spinning: it costs no CPU on a loaded machine);
    # the timeout leaves the WebAssembly port time to start first even under load
    p = _write(tmp_path, """
        import time

        def test_spin():
            while True:
                time.sleep(0.05)
    """)
    run = run_mp_tests(p, dirs=(), timeout=12)
    assert run.timed_out and not run.ok
    assert not run.results["test_spin"].ok


def test_missing_dir_is_an_error(tmp_path):
    p = _write(tmp_path, "def test_a():\n    pass\n")
    with pytest.raises(FileNotFoundError):
        run_mp_tests(p, dirs=("no_such_dir",))

"""`make firmware` (python -m firmware.build): every module compiles with mpy-cross, a source
the MicroPython compiler rejects fails the build with its message, and the compiled .mpy
files run on the real MicroPython port."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from firmware.build import HOST_ONLY, main
from tests.mp.runner import run_mp_tests

REPO = Path(__file__).resolve().parents[2]


def _run_build(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "firmware.build", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120, check=False)


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fw") / "firmware"
    res = _run_build("--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "compiled" in res.stdout
    return out


def test_every_module_is_compiled(built):
    expected = sorted(
        p.relative_to(REPO).with_suffix(".mpy").as_posix()
        for pkg in ("protocol", "firmware") for p in (REPO / pkg).rglob("*.py")
        if "__pycache__" not in p.parts and p.relative_to(REPO).as_posix() not in HOST_ONLY
    )
    got = sorted(p.relative_to(built).as_posix() for p in built.rglob("*.mpy"))
    assert got == expected
    assert "protocol/frames.mpy" in got and "firmware/build.mpy" not in got
    for rel in got:
        head = (built / rel).read_bytes()[:2]
        assert head == b"M\x06", (rel, head)  # .mpy magic, format version 6
    # the viper loops are Cortex-M0+ code (arch 4 = armv6m, mpy sub-version 3: v1.23+);
    # everything else bytecode (no arch: loads on the WebAssembly port too)
    assert (built / "protocol/fastloops.mpy").read_bytes()[2] == 0x13
    assert (built / "protocol/crc16.mpy").read_bytes()[2] == 0
    # the refill's viper batch likewise; its plain twin and the stepper stay bytecode
    assert (built / "firmware/faststep.mpy").read_bytes()[2] == 0x13
    assert (built / "firmware/fastpeak.mpy").read_bytes()[2] == 0x13
    assert (built / "firmware/fastpack.mpy").read_bytes()[2] == 0x13
    for rel in ("firmware/pack.mpy", "firmware/steprun.mpy", "firmware/stepper.mpy",
                "firmware/stepgen.mpy"):
        assert (built / rel).read_bytes()[2] == 0, rel
    # the detector's plain path is native (its bytecode frames took a heap block a call)
    assert (built / "firmware/peakbase.mpy").read_bytes()[2] == 0x13


def test_manifest_matches_the_files(built):
    man = json.loads((built / "manifest.json").read_text())
    assert man["protocol_version"] == 1 and "mpy-cross" in man["mpy_cross"]
    assert man["arch"] == "armv6m"
    assert set(man["files"]) == {p.relative_to(built).as_posix() for p in built.rglob("*.mpy")}
    for rel, digest in man["files"].items():
        assert hashlib.sha256((built / rel).read_bytes()).hexdigest() == digest


def test_native_code_is_armv6m_and_bytecode_is_portable(tmp_path):
    # `make firmware` passes -march=armv6m: a viper function becomes Cortex-M0+ code (header
    # byte 2: arch 4 = armv6m << 2 | mpy sub-version 3); a module without native code keeps
    # arch "none" (byte 0) and loads on any mpy-6 port, the WebAssembly one too
    root = _tree(tmp_path, "import micropython\n\n\n@micropython.viper\n"
                           "def f(a: int) -> int:\n    return a + 1\n")
    out = tmp_path / "out"
    assert main(["--root", str(root), "--out", str(out), "-q"]) == 0
    assert (out / "firmware" / "node.mpy").read_bytes()[:3] == b"M\x06\x13"
    assert (out / "protocol" / "messages.mpy").read_bytes()[:3] == b"M\x06\x00"
    # without -march mpy-cross refuses native code
    res = _run_build("--root", str(root), "--out", str(tmp_path / "o2"), "--march", "none")
    assert res.returncode == 1 and "firmware/node.py" in res.stderr


def test_compiled_protocol_runs_on_micropython(built, tmp_path):
    # the protocol suite for MicroPython, importing only the compiled .mpy modules
    shutil.copy(REPO / "tests" / "mp" / "test_protocol_mp.py", tmp_path)
    (tmp_path / "test_compiled_mp.py").write_text(
        "from test_protocol_mp import *  # noqa: F403\n"
        "import protocol.frames\n\n\n"
        "def test_modules_are_compiled():\n"
        "    assert protocol.frames.__file__.endswith('.mpy'), protocol.frames.__file__\n")
    run = run_mp_tests(tmp_path / "test_compiled_mp.py", dirs=(), libs=(built,), timeout=60)
    assert run.ok, run.summary()
    assert "test_modules_are_compiled" in run.results and len(run.results) > 10


def _tree(tmp_path: Path, body: str) -> Path:
    root = tmp_path / "repo"
    (root / "protocol").mkdir(parents=True)
    (root / "firmware").mkdir()
    (root / "protocol" / "__init__.py").write_text("")
    (root / "protocol" / "messages.py").write_text("PROTOCOL_VERSION = const(1)\n")
    (root / "firmware" / "__init__.py").write_text("")
    (root / "firmware" / "node.py").write_text(body)
    return root


def test_source_rejected_by_micropython_fails_the_build(tmp_path):
    # valid CPython 3.11, but MicroPython has no `match` statement
    root = _tree(tmp_path, "def f(x):\n    match x:\n        case 1:\n            return 2\n")
    compile((root / "firmware" / "node.py").read_text(), "node.py", "exec")  # CPython is fine
    res = _run_build("--root", str(root), "--out", str(tmp_path / "out"))
    assert res.returncode == 1
    assert "firmware/node.py" in res.stderr and "SyntaxError" in res.stderr
    assert not (tmp_path / "out" / "firmware" / "node.mpy").exists()


def test_good_tree_builds_and_stale_outputs_go(tmp_path):
    root = _tree(tmp_path, "X = 1\n")
    out = tmp_path / "out"
    (out / "firmware").mkdir(parents=True)
    (out / "firmware" / "old.mpy").write_bytes(b"stale")
    assert main(["--root", str(root), "--out", str(out), "-q"]) == 0
    assert sorted(p.name for p in (out / "firmware").iterdir()) == ["__init__.mpy", "node.mpy"]


def test_missing_package_is_a_usage_error(tmp_path, capsys):
    rc = main(["--root", str(tmp_path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "no source package" in err

"""firmware.flash: what `make flash` copies, the node_config.py it writes, user errors, and
--check against a stand-in mpremote (no board needed)."""

from __future__ import annotations

import hashlib
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from firmware import flash

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fw") / "firmware"
    res = subprocess.run([sys.executable, "-m", "firmware.build", "--out", str(out)], cwd=REPO,
                         capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    return out


def run_flash(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "firmware.flash", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=60, check=False)


def test_dry_run_copies_the_firmware_but_not_the_simulator(built: Path) -> None:
    res = run_flash("--port", "/dev/ttyACM0", "--addr", "7", "--build", str(built),
                    "--set", "lostk=6", "--set", "auto_scan=True", "--dry-run")
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert "ADDRESS = 7" in out and "SETTINGS = {'lostk': 6, 'auto_scan': True}" in out
    assert "WDT_MS = 2000" in out
    assert "firmware/node.mpy" in out and "protocol/frames.mpy" in out
    assert "simboard.mpy" not in out and "main.mpy" not in out
    assert ":main.py" in out and ":node_config.py" in out and out.rstrip().endswith("reset")


def test_node_config_is_valid_python_with_the_settings() -> None:
    text = flash.node_config_text(12, {"sector_steps": 30}, {"microsteps": 16}, 0)
    ns: dict = {}
    exec(compile(text, "node_config.py", "exec"), ns)
    assert ns["ADDRESS"] == 12 and ns["SETTINGS"] == {"sector_steps": 30}
    assert ns["BOARD"] == {"microsteps": 16} and ns["WDT_MS"] == 0


@pytest.mark.parametrize("args, msg", [
    (["--addr", "0"], "--addr must be"),
    (["--addr", "255"], "--addr must be"),
    (["--addr", "3", "--set", "speeed=5"], "unknown setting"),
    (["--addr", "3", "--set", "lostk=many"], "expected int"),
    (["--addr", "3", "--set", "lostk"], "expected name=value"),
    (["--addr", "3", "--wdt-ms", "20"], "--wdt-ms"),
    (["--addr", "3", "--driver", "l298"], "--driver"),
    (["--addr", "3", "--driver", "a4988", "--microsteps", "32"], "cannot do 32"),
])
def test_user_errors_are_one_line_and_exit_2(built: Path, args: list[str], msg: str) -> None:
    res = run_flash("--port", "/dev/null", "--build", str(built), "--dry-run", *args)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and msg in lines[0] and "Traceback" not in res.stderr


def test_missing_build_is_a_user_error(tmp_path: Path) -> None:
    res = run_flash("--port", "/dev/null", "--addr", "3", "--build", str(tmp_path / "nope"))
    assert res.returncode == 2 and "make firmware" in res.stderr


def _fake_mpremote(tmp_path: Path, board_files: dict[str, bytes], addr: int) -> Path:
    """An executable that answers `mpremote connect P exec SCRIPT` like a flashed board."""
    state = tmp_path / "board.json"
    state.write_text(json.dumps({k: hashlib.sha256(v).hexdigest()
                                 for k, v in board_files.items()}))
    exe = tmp_path / "mpremote"
    exe.write_text(
        f"#!{sys.executable}\n"
        "import ast, json, sys\n"
        f"files = json.load(open({str(state)!r}))\n"
        "script = sys.argv[sys.argv.index('exec') + 1]\n"
        "paths = ast.literal_eval(script.split('for p in ')[1].split(':\\n')[0])\n"
        "out = {p: files.get(p) for p in paths}\n"
        f"print('@@check', repr((out, {addr})))\n")
    exe.chmod(exe.stat().st_mode | stat.S_IEXEC)
    return exe


def test_check_compares_the_board_with_the_manifest(built: Path, tmp_path: Path,
                                                    monkeypatch, capsys) -> None:
    files = flash.flashed_files(built)
    board = {"lib/" + f: (built / f).read_bytes() for f in files}
    board["main.py"] = (REPO / "firmware" / "main.py").read_bytes()
    exe = _fake_mpremote(tmp_path, board, 7)
    monkeypatch.setenv("PATH", f"{tmp_path}{os.pathsep}{os.environ['PATH']}")
    assert flash.main(["--port", "p", "--build", str(built), "--check"]) == 0
    out = capsys.readouterr().out
    assert "node address: 7" in out and "DIFFERS" not in out
    board["lib/firmware/node.mpy"] = b"old"
    del board["lib/protocol/crc16.mpy"]
    _fake_mpremote(tmp_path, board, 7)
    assert exe.exists()
    assert flash.main(["--port", "p", "--build", str(built), "--check"]) == 1
    out = capsys.readouterr().out
    assert "DIFFERS  lib/firmware/node.mpy" in out and "missing  lib/protocol/crc16.mpy" in out


def test_flashing_a_running_node_marks_maintenance_first_and_clears_it_last(tmp_path) -> None:
    """Re-flashing (issue 10, defect 5): /MAINTENANCE is written before any file is copied
    and removed after the last one, then the board resets; main.py starts nothing while the
    marker is there (tests/mp/test_fw_board.py)."""
    cfg = tmp_path / "node_config.py"
    cmd = flash.flash_command("mpremote", "/dev/ttyACM0", tmp_path,
                              ["firmware/node.mpy", "protocol/ticks.mpy"], cfg)
    steps = " ".join(cmd).split(" + ")
    assert "open('MAINTENANCE', 'w')" in steps[0]
    copies = [i for i, s in enumerate(steps) if s.startswith("fs cp")]
    assert copies and copies[0] == 1
    assert "os.remove('MAINTENANCE')" in steps[copies[-1] + 1]
    assert steps[-1] == "reset" and len(steps) == copies[-1] + 3
    assert any("protocol/ticks.mpy" in steps[i] for i in copies)

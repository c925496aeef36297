"""Flash a beacon node with mpremote: the built .mpy files, main.py and its node_config.py.

    python -m firmware.flash --port /dev/ttyACM0 --addr 5 --build build/firmware
    make flash PORT=/dev/ttyACM0 ADDR=5          # the same, after `make firmware`

Copies build/firmware/{protocol,firmware}/*.mpy to the board's /lib (simboard.mpy and the
compiled main.mpy stay behind: the simulator is not flashed, /main.py is copied as source),
firmware/main.py to /main.py and a generated /node_config.py (ADDRESS, SETTINGS, BOARD,
WDT_MS), then resets the board. A running node can be flashed again: mpremote's Ctrl-C stops
its watchdog (firmware/main.py), and /MAINTENANCE, written first and removed last, keeps
main.py from starting the node (and its watchdog) until every file is copied. ``--check``
instead compares the SHA-256 of every file on the board with build/firmware/manifest.json
and prints the node's configured address.
``--hostless 1,2,3`` flashes a hostless bus master instead (firmware/hostless.py: the board
polls those beacon nodes and prints NDJSON poses on its USB serial port): ``--beacons``,
``--headings``, ``--r``, ``--q``, ``--rate`` describe the installation and the estimator
(written to node_config.py as HOSTLESS, in the integers the board uses). ``--baud`` sets the
bus rate of any board (BOARD baud). ``--dry-run`` prints the mpremote command without
running it. A host-side tool (CPython);
user errors are one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NOT_FLASHED = frozenset({"firmware/simboard.mpy", "firmware/main.mpy"})


class UsageError(Exception):
    """A bad argument or a missing prerequisite (exit status 2)."""


def _literal(text: str) -> object:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text  # a bare word is a string


def parse_settings(items: list[str]) -> dict[str, object]:
    """``name=value`` pairs (values are Python literals; bare words are strings)."""
    from firmware.settings import DEFAULTS

    out: dict[str, object] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise UsageError(f"--set {item!r}: expected name=value")
        if name not in DEFAULTS:
            raise UsageError(f"--set {name}: unknown setting (known: {', '.join(DEFAULTS)})")
        v = _literal(value)
        if type(v) is not type(DEFAULTS[name]):
            raise UsageError(f"--set {name}={value}: expected {type(DEFAULTS[name]).__name__}")
        out[name] = v
    return out


def node_config_text(addr: int, settings: dict, board: dict, wdt_ms: int,
                     hostless: dict | None = None, epoch: int | None = None) -> str:
    """The /node_config.py the board's main.py imports (HOSTLESS: a bus master's). Its stamp
    is now, or ``epoch`` (Unix s, UTC), or $SOURCE_DATE_EPOCH (reproducible-builds.org): the
    same stamp, so the same file, each time."""
    env = os.environ.get("SOURCE_DATE_EPOCH", "")
    if epoch is None and env.isdigit():
        epoch = int(env)
    stamp = time.strftime("%Y-%m-%d %H:%M:%S",
                          time.localtime() if epoch is None else time.gmtime(epoch))
    what = "hostless bus master" if hostless is not None else f"beacon node {addr}"
    text = (
        f"# node_config.py for optiloc {what}; written by firmware/flash.py on "
        f"{stamp}\n"
        f"ADDRESS = {addr!r}\n"
        f"SETTINGS = {settings!r}\n"
        f"BOARD = {board!r}\n"
        f"WDT_MS = {wdt_ms!r}\n"
    )
    if hostless is not None:
        text += f"HOSTLESS = {hostless!r}\n"
    return text


def _floats(text: str, what: str, n: int | None = None) -> list[float]:
    try:
        out = [float(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"{what} {text!r}: expected numbers separated by commas") from None
    if n is not None and len(out) != n:
        raise UsageError(f"{what} {text!r}: expected {n} numbers")
    if not all(math.isfinite(v) for v in out):
        raise UsageError(f"{what} {text!r}: numbers must be finite")
    return out


def hostless_settings(nodes: list[int], beacons: list[tuple[float, float]],
                      headings_deg: list[float], r: list[list[float]], q: float = 0.02,
                      v0_std: float = 0.5, rate_hz: int = 50, max_age_s: float = 0.15,
                      norm: str = "inf") -> dict:
    """The HOSTLESS dict of a master's node_config.py: the installation and the estimator in
    the integer formats of firmware/intpose.py (Q16 gu, BAU, Q22), checked by building the
    board's IntPose from it (a bad value is a UsageError)."""
    from firmware.intpose import IntPose

    if len(nodes) < 2 or len(set(nodes)) != len(nodes) or not all(1 <= a <= 254
                                                                     for a in nodes):
        raise UsageError(f"--hostless {nodes}: two or more distinct node addresses 1..254")
    if len(beacons) != len(nodes) or len(headings_deg) != len(nodes):
        raise UsageError(f"one beacon position and heading per node ({len(nodes)} nodes, "
                         f"{len(beacons)} beacons, {len(headings_deg)} headings)")
    if not 1 <= rate_hz <= 1000:
        raise UsageError(f"--rate {rate_hz}: polls per node per second must be 1..1000")
    cfg = {
        "nodes": list(nodes),
        "beacons": [[round(x * 65536), round(y * 65536)] for x, y in beacons],
        "headings": [round(h / 360.0 * (1 << 24)) & ((1 << 24) - 1) for h in headings_deg],
        "r": [round(r[0][0] * (1 << 22)), round(r[0][1] * (1 << 22)),
              round(r[1][1] * (1 << 22))],
        "q": round(q * (1 << 22)),
        "v0var": round(v0_std * v0_std * (1 << 22)),
        "rate_hz": int(rate_hz),
        "max_age_us": round(max_age_s * 1e6),
        "norm": norm,
    }
    try:
        IntPose(cfg["beacons"], cfg["r"], cfg["q"], cfg["v0var"], norm)
    except ValueError as err:
        raise UsageError(f"hostless estimator: {err}") from None
    return cfg


def flashed_files(build: Path) -> list[str]:
    """Paths (relative to build) of the .mpy files that go to the board's /lib."""
    man = build / "manifest.json"
    if not man.exists():
        raise UsageError(f"{build} has no manifest.json: run `make firmware` first")
    try:
        files = json.loads(man.read_text())["files"]
    except (ValueError, KeyError) as err:
        raise UsageError(f"{man}: not a firmware manifest ({err})") from None
    out = sorted(f for f in files if f not in NOT_FLASHED)
    for f in out:
        if not (build / f).exists():
            raise UsageError(f"{build / f} is in the manifest but missing: rebuild")
    if "firmware/node.mpy" not in out or "protocol/frames.mpy" not in out:
        raise UsageError(f"{build} does not hold the firmware (no node.mpy/frames.mpy)")
    return out


MAINTENANCE = "MAINTENANCE"  # firmware/main.py starts nothing while this file exists
BARE = "BARE"  # firmware/main.py builds nothing while this file exists (benchmarks)

# First: mark the board as in maintenance (a reset during the copy then boots into the REPL,
# not into a node whose watchdog fires mid-copy), then make the folders. mpremote's Ctrl-C
# before this has already stopped a running node's watchdog (main.py does, on the RP2040).
_BEGIN = (
    "import os\n"
    f"open({MAINTENANCE!r}, 'w').close()\n"
    "for d in ('lib', 'lib/protocol', 'lib/firmware'):\n"
    "    try:\n"
    "        os.mkdir(d)\n"
    "    except OSError:\n"
    "        pass\n"
)
# Last, after every file is on the board: the node may start again.
_END = (f"import os\nos.remove({MAINTENANCE!r})\n"
        f"try:\n    os.remove({BARE!r})\nexcept OSError:\n    pass\n")


def flash_command(mpremote: str, port: str, build: Path, files: list[str],
                  config_path: Path) -> list[str]:
    """One mpremote invocation (commands chained with '+') that flashes and resets: the
    maintenance marker first, the files, the marker removed, the reset."""
    cmd = [mpremote, "connect", port, "exec", _BEGIN]
    for pkg in ("protocol", "firmware"):
        mine = [str(build / f) for f in files if f.startswith(pkg + "/")]
        if mine:
            cmd += ["+", "fs", "cp", *mine, f":lib/{pkg}/"]
    cmd += ["+", "fs", "cp", str(REPO / "firmware" / "main.py"), ":main.py"]
    cmd += ["+", "fs", "cp", str(config_path), ":node_config.py"]
    cmd += ["+", "exec", _END]
    cmd += ["+", "reset"]
    return cmd


def _check_script(files: list[str]) -> str:
    paths = ["lib/" + f for f in files] + ["main.py"]
    return (
        "import hashlib, binascii\n"
        "out = {}\n"
        f"for p in {paths!r}:\n"
        "    try:\n"
        "        h = hashlib.sha256()\n"
        "        with open(p, 'rb') as f:\n"
        "            while True:\n"
        "                b = f.read(512)\n"
        "                if not b:\n"
        "                    break\n"
        "                h.update(b)\n"
        "        out[p] = binascii.hexlify(h.digest()).decode()\n"
        "    except OSError:\n"
        "        out[p] = None\n"
        "try:\n"
        "    import node_config\n"
        "    addr = node_config.ADDRESS\n"
        "except Exception:\n"
        "    addr = None\n"
        "print('@@check', repr((out, addr)))\n"
    )


def check(mpremote: str, port: str, build: Path, files: list[str]) -> int:
    """Compare the board's files with the manifest; print a report; 0 if all match."""
    import hashlib

    man = json.loads((build / "manifest.json").read_text())["files"]
    res = subprocess.run([mpremote, "connect", port, "exec", _check_script(files)],
                         capture_output=True, text=True, timeout=120, check=False)
    line = next((x for x in res.stdout.splitlines() if x.startswith("@@check ")), None)
    if res.returncode != 0 or line is None:
        raise UsageError(f"mpremote could not read the board on {port}: "
                         f"{(res.stderr or res.stdout).strip().splitlines()[-1:]}")
    got, addr = ast.literal_eval(line[len("@@check "):])
    expected = {"lib/" + f: man[f] for f in files}
    expected["main.py"] = hashlib.sha256((REPO / "firmware" / "main.py").read_bytes()).hexdigest()
    bad = [p for p, h in expected.items() if got.get(p) != h]
    for p in sorted(expected):
        state = "ok" if p not in bad else ("missing" if got.get(p) is None else "DIFFERS")
        print(f"{state:8s} {p}")
    print(f"node address: {addr!r}")
    if bad:
        print(f"{len(bad)} file(s) differ from {build}: run `make flash` again", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m firmware.flash", description=__doc__.split(
        "\n\n")[0])
    p.add_argument("--port", required=True, help="the board's USB serial port (/dev/ttyACM0)")
    p.add_argument("--addr", type=int, help="bus address of this node, 1..254")
    p.add_argument("--build", default="build/firmware", help="output of `make firmware`")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a firmware setting for this node (firmware/settings.py DEFAULTS)")
    p.add_argument("--microsteps", type=int, default=None, help="driver microsteps (8)")
    p.add_argument("--driver", default=None, help="a4988 (default), drv8825, tmc2209, none")
    p.add_argument("--no-home-switch", action="store_true", help="the board has no switch")
    p.add_argument("--wdt-ms", type=int, default=2000, help="watchdog timeout, 0 = off")
    p.add_argument("--baud", type=int, default=None, help="bus baud rate (115200)")
    p.add_argument("--hostless", metavar="ADDRS", default=None,
                   help="flash a hostless bus master for these beacon nodes (e.g. 1,2,3)")
    p.add_argument("--beacons", default="-3,-3;0,0;3,-3",
                   help="hostless: beacon positions X,Y;X,Y;... in grid units (the paper's; "
                        "write --beacons=-3,-3;... when the first is negative)")
    p.add_argument("--headings", default=None,
                   help="hostless: heading offsets in degrees, H1,H2,... (0)")
    p.add_argument("--r", default="2e-5,0,2e-5", metavar="R00,R01,R11",
                   help="hostless: the fixed R_c in grid units² (host-calibrate's R)")
    p.add_argument("--q", type=float, default=0.02, help="hostless: q, grid units²/s³")
    p.add_argument("--rate", type=int, default=50, help="hostless: polls per node per s")
    p.add_argument("--check", action="store_true", help="verify a flashed board, change nothing")
    p.add_argument("--dry-run", action="store_true", help="print the mpremote command only")
    ns = p.parse_args(argv)
    try:
        return _run(ns)
    except UsageError as err:
        print(f"flash: {err}", file=sys.stderr)
        return 2


def _run(ns: argparse.Namespace) -> int:
    build = Path(ns.build)
    if not build.is_absolute():
        build = Path.cwd() / build
    files = flashed_files(build)
    mpremote = shutil.which("mpremote") or str(Path(sys.executable).with_name("mpremote"))
    if not Path(mpremote).exists() and not ns.dry_run:
        raise UsageError("mpremote is not installed (pip install mpremote)")
    if ns.check:
        return check(mpremote, ns.port, build, files)
    hostless = _hostless(ns) if ns.hostless is not None else None
    if hostless is not None and ns.addr is None:
        ns.addr = 0  # the master speaks as the host
    elif ns.addr is None or not 1 <= ns.addr <= 254:
        raise UsageError(f"--addr must be a node address 1..254, got {ns.addr}")
    if ns.wdt_ms and not 100 <= ns.wdt_ms <= 8000:
        raise UsageError("--wdt-ms must be 0 or 100..8000 (the RP2040's limit is 8388)")
    settings = parse_settings(ns.set)
    board: dict[str, object] = {}
    if ns.microsteps is not None:
        if ns.microsteps not in (1, 2, 4, 8, 16, 32, 64):
            raise UsageError("--microsteps must be 1, 2, 4, 8, 16, 32 or 64")
        board["microsteps"] = ns.microsteps
    if ns.driver is not None:
        from firmware.board import MICROSTEP_PINS, microstep_levels

        drv = None if ns.driver == "none" else ns.driver
        if drv is not None:
            if drv not in MICROSTEP_PINS:
                raise UsageError(f"--driver {drv}: known are {', '.join(MICROSTEP_PINS)}, none")
            try:
                microstep_levels(drv, board.get("microsteps", 8))
            except ValueError as err:
                raise UsageError(str(err)) from None
        board["driver"] = drv
    if ns.no_home_switch:
        board["pins"] = {"home": None}
    if ns.baud is not None:
        if not 1200 <= ns.baud <= 4000000:
            raise UsageError(f"--baud {ns.baud}: expected 1200..4000000")
        board["baud"] = ns.baud
    text = node_config_text(ns.addr, settings, board, ns.wdt_ms, hostless)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "node_config.py"
        cfg.write_text(text)
        cmd = flash_command(mpremote, ns.port, build, files, cfg)
        if ns.dry_run:
            print(text, end="")
            print(" ".join(a if " " not in a and "\n" not in a else repr(a) for a in cmd))
            return 0
        print(f"flashing node {ns.addr} on {ns.port}: {len(files)} modules + main.py")
        res = subprocess.run(cmd, check=False)
    if res.returncode != 0:
        raise UsageError(f"mpremote failed (exit {res.returncode}) on {ns.port}")
    if hostless is not None:
        print(f"done: the hostless master resets and polls nodes {hostless['nodes']}; read its "
              f"poses with `mpremote connect {ns.port}` (one NDJSON POSE line each)")
        return 0
    print(f"done: node {ns.addr} resets; its LED flickers (BOOT), blinks at 2.5 Hz (HOMING), "
          "then once every 2 s (IDLE)")
    return 0


def _hostless(ns: argparse.Namespace) -> dict:
    nodes = [int(v) for v in _floats(ns.hostless, "--hostless") if v == int(v)]
    beacons = []
    for part in ns.beacons.split(";"):
        x, y = _floats(part, "--beacons", 2)
        beacons.append((x, y))
    headings = (_floats(ns.headings, "--headings") if ns.headings is not None
                else [0.0] * len(nodes))
    r00, r01, r11 = _floats(ns.r, "--r", 3)
    return hostless_settings(nodes, beacons, headings, [[r00, r01], [r01, r11]], ns.q,
                             rate_hz=ns.rate)


if __name__ == "__main__":
    sys.exit(main())

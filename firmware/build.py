"""Compile the node's code (protocol/ and firmware/) to MicroPython .mpy files with mpy-cross.

    python -m firmware.build --out build/firmware        # what `make firmware` runs

Every .py under the source packages is compiled (host-side tools in firmware/ listed in
HOST_ONLY are skipped: they never go on a board) to <out>/<package>/<module>.mpy, and
<out>/manifest.json records the mpy-cross version, protocol version, target architecture
and a SHA-256 per file.

``-march=armv6m`` (the default; ``--march none`` to leave it out) is passed for every module:
it is what lets a module's ``@micropython.native`` / ``@micropython.viper`` functions be
compiled to Cortex-M0+ machine code (the RP2040). A module without native code gets no
architecture in its header and loads on any port of the same bytecode version (mpy 6, e.g.
the WebAssembly port); a module with native code loads only on an ARMv6-M port whose mpy
sub-version equals the compiler's (firmware/README.md says which MicroPython versions).
If the compiler rejects a file the build stops with the compiler's message and exit 1; a
usage error (missing source, no mpy-cross) is one line on stderr and exit 2. Runs on CPython.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_PACKAGES = ("protocol", "firmware")
# CPython tools that live in firmware/ but are not firmware.
HOST_ONLY = frozenset({"firmware/build.py", "firmware/flash.py"})
# modules of native code only (viper): left out of a --march none build (the board then runs
# the plain-Python loops that stand in for them)
NATIVE_ONLY = frozenset({"protocol/fastloops.py", "firmware/faststep.py",
                         "firmware/fastpeak.py", "firmware/fastpack.py"})
# Plain Python compiled whole to machine code for the architecture (-X emit=native): the
# integer estimator, the hostless master's loop, and the node's per-pass path (the sweep,
# the peak detector, the node's poll, the board). The same source is bytecode elsewhere
# (CPython, the WebAssembly port load the .py; with --march none they stay bytecode). One
# epoch on the emulated Pico: 2722 µs as bytecode, 1707 µs native (intpose_pico_bench); one
# sweep pass 4427 -> 2407 µs (instrumented, firmware/README.md). The stepper and its queue
# are bytecode: the sweep's steps go through viper code now (firmware.faststep), these only
# in homing. The detector's plain per-sample path (firmware.peakbase: the first sweep, an
# overflowing one, a lobe's close) is native: as bytecode its functions' frames (12-18
# words) are larger than the VM keeps on the C stack, so each call took a heap block and
# gave it back, a search of the fragmented heap each time; the priming pass 10.5 -> 6.6 ms,
# 4.3 KB less heap (firmware/README.md, "Why a new name broke the node").
EMIT_NATIVE = frozenset({"firmware/intpose.py", "firmware/hostless.py", "firmware/peak.py",
                         "firmware/peakbase.py",
                         "firmware/sweeps.py", "firmware/node.py", "firmware/board.py",
                         "firmware/wire.py", "firmware/commands.py"})


class BuildError(Exception):
    """The compiler rejected a source file (message: its output)."""


class UsageError(Exception):
    """Bad arguments or a missing tool."""


def find_mpy_cross() -> str:
    """Path of the mpy-cross binary shipped by the `mpy-cross` PyPI package."""
    try:
        import mpy_cross
    except (ImportError, SystemExit) as err:
        raise UsageError("mpy-cross is not installed (pip install mpy-cross)") from err
    mpy_cross.fix_perms()
    return mpy_cross.mpy_cross


def mpy_cross_version(exe: str) -> str:
    out = subprocess.run([exe, "--version"], capture_output=True, text=True, check=False)
    return out.stdout.strip()


def protocol_version(root: Path) -> int | None:
    """PROTOCOL_VERSION as written in root/protocol/messages.py (None if absent)."""
    p = root / "protocol" / "messages.py"
    if not p.exists():
        return None
    m = re.search(r"^PROTOCOL_VERSION\s*=\s*(?:const\()?(\d+)", p.read_text(), re.M)
    return int(m.group(1)) if m else None


def sources(root: Path, packages: tuple[str, ...], arch: str = "armv6m") -> list[Path]:
    """Every .py file to compile, relative to root, sorted."""
    found: list[Path] = []
    for pkg in packages:
        base = root / pkg
        if not base.is_dir():
            raise UsageError(f"no source package {pkg!r} in {root}")
        for p in sorted(base.rglob("*.py")):
            rel = p.relative_to(root)
            if "__pycache__" in rel.parts or rel.as_posix() in HOST_ONLY:
                continue
            if arch == "none" and rel.as_posix() in NATIVE_ONLY:
                continue
            found.append(rel)
    return found


ARCHES = ("armv6m", "armv7m", "armv7emsp", "armv7emdp", "xtensa", "xtensawin", "rv32imc",
          "x64", "x86", "none")
DEFAULT_ARCH = "armv6m"  # the RP2040's Cortex-M0+


def compile_one(exe: str, root: Path, rel: Path, out: Path, opt: int,
                arch: str = DEFAULT_ARCH) -> Path:
    dst = (out / rel).with_suffix(".mpy")
    dst.parent.mkdir(parents=True, exist_ok=True)
    march = [] if arch == "none" else [f"-march={arch}"]
    if march and rel.as_posix() in EMIT_NATIVE:
        march += ["-X", "emit=native"]
    cmd = [exe, f"-O{opt}", *march, "-s", rel.as_posix(), "-o", str(dst), str(root / rel)]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        dst.unlink(missing_ok=True)
        msg = (res.stderr or res.stdout).strip() or f"mpy-cross exited {res.returncode}"
        raise BuildError(f"{rel.as_posix()}: {msg}")
    return dst


def build(out: Path, root: Path = REPO, packages: tuple[str, ...] = DEFAULT_PACKAGES,
          opt: int = 0, jobs: int = 2, arch: str = DEFAULT_ARCH) -> dict:
    """Compile everything; return the manifest (also written to <out>/manifest.json)."""
    exe = find_mpy_cross()
    files = sources(root, packages, arch)
    for pkg in packages:  # drop stale outputs of earlier builds
        for old in (out / pkg).rglob("*.mpy") if (out / pkg).is_dir() else ():
            old.unlink()
    out.mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = [pool.submit(compile_one, exe, root, rel, out, opt, arch) for rel in files]
        errors = []
        built = []
        for f in futures:
            try:
                built.append(f.result())
            except BuildError as err:
                errors.append(str(err))
    if errors:
        raise BuildError("\n".join(errors))
    manifest = {
        "mpy_cross": mpy_cross_version(exe),
        "protocol_version": protocol_version(root),
        "arch": arch,
        "files": {
            p.relative_to(out).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(built)
        },
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m firmware.build", description=__doc__.split(
        "\n\n")[0])
    ap.add_argument("--out", default="build/firmware", help="output directory")
    ap.add_argument("--root", default=str(REPO), help="repository root (default: this one)")
    ap.add_argument("--package", action="append", dest="packages",
                    help="source package to compile (repeatable; default protocol, firmware)")
    ap.add_argument("-O", dest="opt", type=int, default=0, choices=range(4),
                    help="mpy-cross optimisation level (default 0: keep asserts)")
    ap.add_argument("--march", dest="arch", default=DEFAULT_ARCH, choices=ARCHES,
                    help="native code architecture (default armv6m: RP2040; none: no -march)")
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    try:
        manifest = build(Path(args.out), Path(args.root),
                         tuple(args.packages or DEFAULT_PACKAGES), args.opt,
                         arch=args.arch)
    except UsageError as err:
        print(f"firmware.build: {err}", file=sys.stderr)
        return 2
    except BuildError as err:
        print(f"firmware.build: mpy-cross rejected the source:\n{err}", file=sys.stderr)
        return 1
    if not args.quiet:
        print(f"compiled {len(manifest['files'])} modules to {args.out} "
              f"({manifest['mpy_cross']}, -march={args.arch})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Where the emulated Pico's images come from: $OPTILOC_RP2040_DIR (the MicroPython rp2 UF2
and the RP2040 boot ROM), else ../shared/rp2040 next to the repository (or next to the main
checkout of a git worktree) when it exists."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

__all__ = ["UF2", "BOOTROM", "REPO", "image_dir", "missing", "RP2040JS"]

REPO = Path(__file__).resolve().parents[3]
UF2 = "micropython-v1.27.0-RPI_PICO.uf2"
BOOTROM = "rp2040-bootrom-b1.bin"
RP2040JS = REPO / "tests" / "node_modules" / "rp2040js" / "package.json"


def _main_checkout() -> Path:
    """The repository's main checkout (a git worktree's .git file names it), else REPO."""
    dotgit = REPO / ".git"
    if dotgit.is_file():
        text = dotgit.read_text().strip()
        if text.startswith("gitdir:"):
            gitdir = Path(text[len("gitdir:"):].strip())
            if gitdir.parent.name == "worktrees":
                return gitdir.parent.parent.parent
    return REPO


def image_dir() -> Path:
    """The directory that should hold the UF2 and the boot ROM."""
    env = os.environ.get("OPTILOC_RP2040_DIR")
    if env:
        return Path(env)
    for root in (REPO, _main_checkout()):
        d = root.parent / "shared" / "rp2040"
        if d.is_dir():
            return d
    return REPO.parent / "shared" / "rp2040"


def missing() -> str | None:
    """None when an emulated Pico can run here, else one line saying what is missing and how
    to get it."""
    d = image_dir()
    for name in (UF2, BOOTROM):
        if not (d / name).is_file():
            return (f"no {name} in {d} (set OPTILOC_RP2040_DIR; build it with "
                    "build-micropython-uf2.sh from shared/rp2040)")
    if shutil.which("node") is None:
        return "node (Node.js 20) is not on PATH"
    if not RP2040JS.is_file():
        return "rp2040js is not installed (cd tests && npm ci, or make test)"
    return None

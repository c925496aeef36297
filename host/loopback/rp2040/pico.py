"""The Node.js process that holds N emulated Picos (pico.mjs), driven over its stdin/stdout.

One JSON object per line each way, answered in order (the ops are listed at the top of
pico.mjs). ``PicoProcess.call(op, **args)`` sends one and returns its answer; a dead process or
an ``{"error": ...}`` answer raises PicoError with the process's last stderr lines.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from host.loopback.rp2040.images import REPO, image_dir, missing

__all__ = ["PicoError", "PicoProcess", "SCRIPT"]

SCRIPT = Path(__file__).with_name("pico.mjs")


class PicoError(RuntimeError):
    """The emulator process failed or refused a command."""


class PicoProcess:
    """A running pico.mjs; ``call`` is synchronous (the emulation runs inside the call)."""

    def __init__(self, image: Path | None = None) -> None:
        why = missing() if image is None else None
        if why:
            raise PicoError(why)
        node = shutil.which("node")
        self._err = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(
            [node or "node", str(SCRIPT), "--image-dir", str(image or image_dir()),
             "--root", str(REPO)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._err, bufsize=0)
        first = self._read()
        if not first.get("ready"):
            raise PicoError(f"pico.mjs did not start: {first}")

    def _read(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            raise PicoError(f"pico.mjs exited: {self.stderr_tail()}")
        return json.loads(line)

    def stderr_tail(self, n: int = 8) -> str:
        self._err.seek(0)
        lines = self._err.read().decode(errors="replace").strip().splitlines()
        return " | ".join(lines[-n:]) or "(no stderr)"

    def call(self, op: str, **args: Any) -> dict[str, Any]:
        assert self.proc.stdin is not None
        args["op"] = op
        try:
            self.proc.stdin.write((json.dumps(args) + "\n").encode())
        except BrokenPipeError:
            raise PicoError(f"pico.mjs is gone: {self.stderr_tail()}") from None
        out = self._read()
        if "error" in out:
            raise PicoError(f"pico.mjs {op}: {out['error']}")
        return out

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                assert self.proc.stdin is not None
                self.proc.stdin.close()
            except OSError:
                pass
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self._err.close()

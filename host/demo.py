"""``make demo``: host-daemon on the loopback and a ``host-client --watch`` beside it.

    python -m host.demo [--bus sim://] [--method NAME] [--seconds S]

Starts the daemon (a child process, on a free local port and a private unix socket), waits until
it serves, then runs the client in the foreground so live poses scroll within seconds. Ctrl-C
(or ``--seconds``, SIGTERM, SIGHUP) stops both cleanly: the client first, then the daemon with
SIGTERM.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time

from host.daemon.config import METHODS


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_serving(port: int, proc: subprocess.Popen, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            return False
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2) as s:
                s.settimeout(2.0)
                if s.recv(256).startswith(b'{"class":"VERSION"'):
                    return True
        except OSError:
            time.sleep(0.1)
    return False


def _stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _interrupt(signum: int, _frame: object) -> None:
    """The first stop signal stops the demo; the ones after it are ignored, so a second
    Ctrl-C, or `make` and `timeout` each passing one on, cannot cut the children's stop short
    (it used to: a KeyboardInterrupt in the middle of stopping them, with a traceback)."""
    for sig in _STOP_SIGNALS:
        # a Python handler that does nothing, not SIG_IGN: a signal already pending when the
        # handler changes would then be reported as "ignored due to race condition"
        signal.signal(sig, _ignore)
    raise KeyboardInterrupt


def _ignore(signum: int, _frame: object) -> None:
    """A stop signal while the demo is already stopping."""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host.demo",
                                 description="Run host-daemon on the loopback and watch poses.")
    ap.add_argument("--bus", default="sim://", help="bus URL (default sim://)")
    ap.add_argument("--method", choices=METHODS, default=None, help="estimator")
    ap.add_argument("--seconds", type=float, default=None,
                    help="stop after this long (default: until Ctrl-C)")
    ap.add_argument("--json", action="store_true", help="raw JSON lines instead of a table")
    args = ap.parse_args(argv)

    port = _free_port()
    tmp = tempfile.mkdtemp(prefix="optiloc-demo-")
    sock = os.path.join(tmp, "optiloc.sock")
    py = sys.executable
    cmd = [py, "-m", "host.daemon.cli", "--bus", args.bus, "--listen", f"127.0.0.1:{port}",
           "--unix", sock, "--log-level", "warning"]
    if args.method:
        cmd += ["--method", args.method]
    # SIGTERM (`timeout`, a service manager) and SIGHUP (the terminal closed) stop the demo the
    # way Ctrl-C does, so the children it started in their own sessions are stopped too
    for sig in _STOP_SIGNALS:
        signal.signal(sig, _interrupt)
    print(f"demo: host-daemon --bus {args.bus} on 127.0.0.1:{port} and {sock}", flush=True)
    # The children run in their own sessions: Ctrl-C reaches only us, and we stop them in order.
    daemon = subprocess.Popen(cmd, start_new_session=True)
    client: subprocess.Popen | None = None
    rc = 0
    try:
        if not _wait_serving(port, daemon, 30.0):
            code = daemon.poll()
            print(f"demo: the daemon did not start (exit {code})", file=sys.stderr)
            return 1
        print("demo: watching poses (Ctrl-C to stop)\n", flush=True)
        ccmd = [py, "-m", "host.client", "--unix", sock, "--watch"]
        if args.json:
            ccmd.append("--json")
        client = subprocess.Popen(ccmd, start_new_session=True)
        deadline = None if args.seconds is None else time.monotonic() + args.seconds
        while client.poll() is None and daemon.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                break
            time.sleep(0.1)
        if daemon.poll() is not None:
            print(f"demo: the daemon stopped (exit {daemon.returncode})", file=sys.stderr)
            rc = 1
    except KeyboardInterrupt:
        print("\ndemo: stopping", flush=True)
    finally:
        if client is not None:
            _stop(client, signal.SIGINT)
        code = _stop(daemon, signal.SIGTERM)
        if code != 0 and rc == 0:
            print(f"demo: the daemon exited with status {code}", file=sys.stderr)
            rc = 1
        try:
            os.rmdir(tmp)
        except OSError:
            pass
    return rc


if __name__ == "__main__":
    sys.exit(main())

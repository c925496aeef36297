"""The estimator's cost per epoch, this tree's float path beside a git revision's, in one process.

    python -m tests.bench.cost_ab_bench [--rev main] [--epochs 1000] [--layouts ring,...]
                                        [--methods mins-fixed,...]

`host-sim bench`'s cost table times one tree; on this machine, shared with other work, the same
code's figure moves by ±40% within minutes, so two runs of it, one per tree, say little about a
change. Here both float paths (host.estimator.scalar and single: the revision's read with
`git show` into a temporary package, the rest of host.estimator this tree's) run on the same
bearings, epoch by epoch in turn (host.sim.bench.run_cost_bench with makers), so the load
weighs on both alike; and every estimate the two give is compared. Prints the medians (µs of
thread CPU time per epoch), the change, and whether the estimates were equal; asserts nothing.
Only for revisions whose scalar.py and single.py import what this tree's host.estimator has.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from typing import Any

import numpy as np

from host.estimator import make_estimator
from host.estimator.estimators import SCALAR_CLASSES
from host.sim import bench

_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _load_rev(rev: str) -> dict[str, type]:
    """The float path's classes (SCALAR_CLASSES' entries) of `rev`, leaving this tree's in place."""
    tag = "".join(c if c.isalnum() else "_" for c in rev)
    tmp = tempfile.mkdtemp(prefix="cost_ab_")
    names = {}
    for mod in ("scalar", "single"):
        src = subprocess.run(["git", "show", f"{rev}:host/estimator/{mod}.py"], cwd=_ROOT,
                             check=True, capture_output=True, text=True).stdout
        src = src.replace("from host.estimator.scalar import", f"from _ab_scalar_{tag} import")
        path = os.path.join(tmp, f"_ab_{mod}_{tag}.py")
        with open(path, "w") as f:
            f.write(src)
        names[mod] = (f"_ab_{mod}_{tag}", path)
    ours = dict(SCALAR_CLASSES)
    sys.path.insert(0, tmp)
    try:
        for mod in ("scalar", "single"):
            name, path = names[mod]
            spec = importlib.util.spec_from_file_location(name, path)
            assert spec is not None and spec.loader is not None
            m = importlib.util.module_from_spec(spec)
            sys.modules[name] = m
            spec.loader.exec_module(m)  # single registers its classes in SCALAR_CLASSES
        theirs = dict(SCALAR_CLASSES)
    finally:
        SCALAR_CLASSES.update(ours)
        sys.path.remove(tmp)
    return theirs


def _maker(classes: dict[str, type], log: list) -> Callable[..., Any]:
    """make_estimator with `classes` as the float path; the estimates each gives are kept."""
    def make(method: str, beacons: np.ndarray, sigma: float) -> Any:
        ours = dict(SCALAR_CLASSES)
        SCALAR_CLASSES.update(classes)
        try:
            est = make_estimator(method, beacons, sigma, batch=1)
        finally:
            SCALAR_CLASSES.update(ours)
        out: list = []
        log.append(out)
        inner = est.estimate

        def estimate(t: float) -> Any:
            e = inner(t)
            out.append(e)
            return e
        est.estimate = estimate
        return est
    return make


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rev", default="main", help="the git revision to set beside this tree")
    p.add_argument("--epochs", type=int, default=1000)
    p.add_argument("--layouts", default="ring,warehouse,paper")
    p.add_argument("--methods", default="mins-fixed,mins-variable,avg-variable,ekf-angle,"
                                        "ml-static,bearing-filter")
    a = p.parse_args(argv)
    import host.estimator.single  # noqa: F401 - this tree's classes registered

    ours = dict(SCALAR_CLASSES)
    theirs = _load_rev(a.rev)
    print(f"estimator cost per epoch, median µs of thread CPU time, {a.rev} beside this tree "
          f"({a.epochs} epochs, in turn on the same bearings); load average "
          + " ".join(f"{v:.2f}" for v in os.getloadavg()))
    for layout in a.layouts.split(","):
        for method in a.methods.split(","):
            logs: dict[str, list] = {"rev": [], "tree": []}
            rows = bench.run_cost_bench(
                methods=(method,), epochs=a.epochs, layouts=(layout,),
                makers={"rev": _maker(theirs, logs["rev"]),
                        "tree": _maker(ours, logs["tree"])})
            med = {r.path: r.median_us for r in rows}
            same = [e.floats() for e in logs["rev"][0]] == [e.floats() for e in logs["tree"][0]]
            print(f"  {layout:9s} {method:15s} {med['rev']:7.1f} -> {med['tree']:7.1f} µs "
                  f"({med['tree'] / med['rev'] - 1:+4.0%})  estimates "
                  + ("equal" if same else "DIFFER"))
    print("  load average now " + " ".join(f"{v:.2f}" for v in os.getloadavg()))
    return 0


if __name__ == "__main__":
    sys.exit(main())

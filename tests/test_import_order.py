"""Imports follow the data: no module imports from a stage above its own, read from the source.

Every ``import`` and ``from ... import`` in every module of protocol/, firmware/ and host/ (at
the top or inside a function: a late import is still a dependency) is resolved to the module
it names, and each module has a stage from the table below (the longest prefix wins). A module
may import its own stage and the stages below it; siblings in one stage that are marked apart
may not import each other; and no two modules may import each other, directly or round a cycle.
The README's layout table is this one. Last, no host module takes a name with a leading
underscore from another module (the replay drives the bus core through its public methods).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("protocol", "firmware", "host")

#: (stage, module prefixes), lowest first. Data flows up this table.
STAGES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("protocol", ("protocol",)),
    ("firmware", ("firmware",)),
    ("estimator", ("host.errors", "host.scene", "host.estimator", "host")),
    ("daemon: bus", ("host.daemon",)),  # config, clock, sinks, link, buscore, busmaster
    ("daemon: glue", ("host.daemon.fusion", "host.daemon.server", "host.daemon.app")),
    ("record, calib, loopback, sim", ("host.record", "host.calib", "host.loopback",
                                      "host.sim", "host.ros2", "host.live")),
    ("tools", ("host.daemon.cli", "host.calibrate", "host.replay", "host.demo",
               "host.client")),
)
#: Packages in one stage that must not import each other (the emulator is not the study's, the
#: recorder is not the emulator's...).
APART = ("host.record", "host.calib", "host.loopback", "host.sim", "host.ros2", "host.live")


def _stage(module: str) -> int:
    best, best_len = -1, -1
    for k, (_, prefixes) in enumerate(STAGES):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best_len:
                best, best_len = k, len(p)
    return best


def _apart(module: str) -> str | None:
    return next((a for a in APART if module == a or module.startswith(a + ".")), None)


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, name: str) -> set[str]:
    """The project modules ``path`` imports (``from X import y`` counts X.y when that is a
    module of ours, else X)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*up, base] if base else up)
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                       for a in node.names]
        else:
            continue
        out.update(t for t in targets if t.split(".")[0] in PACKAGES)
    out.discard(name)
    return out


FILES = sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))
MODULES = {_module_name(p): p for p in FILES}
GRAPH = {name: _imports(path, name) for name, path in MODULES.items()}


def test_every_module_has_a_stage() -> None:
    assert MODULES, "no modules found"
    assert [m for m in MODULES if _stage(m) < 0] == []


@pytest.mark.parametrize("name", sorted(MODULES))
def test_imports_only_its_stage_and_below(name: str) -> None:
    mine = _stage(name)
    up = sorted(f"{t} ({STAGES[_stage(t)][0]})" for t in GRAPH[name] if _stage(t) > mine)
    assert not up, f"{name} ({STAGES[mine][0]}) imports from a stage above it: {up}"
    side = _apart(name)
    across = sorted(t for t in GRAPH[name] if _stage(t) == mine and _apart(t) not in (None, side))
    assert not across, f"{name} imports a sibling stage kept apart: {across}"


def test_no_import_cycles() -> None:
    seen: dict[str, int] = {}  # 1: on the current path, 2: done
    cycles: list[list[str]] = []

    def visit(n: str, path: list[str]) -> None:
        seen[n] = 1
        for t in sorted(GRAPH.get(n, ())):
            if t not in MODULES:
                continue
            if seen.get(t) == 1:
                cycles.append([*path[path.index(t):], t] if t in path else [n, t])
            elif t not in seen:
                visit(t, [*path, t])
        seen[n] = 2

    for n in sorted(MODULES):
        if n not in seen:
            visit(n, [n])
    # a package's __init__ re-exporting its own modules is not a cycle worth naming
    real = [c for c in cycles if not all(x == c[0] or x.startswith(c[0] + ".") for x in c)
            and not all(c[-1] == x or x.startswith(c[-1] + ".") for x in c)]
    assert not real, f"import cycles: {real}"


def test_the_checker_sees_a_violation() -> None:
    """The table and the resolver catch what they are for (so the tests above can fail)."""
    assert _stage("host.daemon.link") > _stage("host.estimator.kalman")
    assert _stage("host.loopback.world") > _stage("host.daemon.busmaster")
    assert _stage("host.daemon.cli") > _stage("host.record.replay")
    assert _stage("host.daemon.fusion") > _stage("host.daemon.busmaster")  # Bearing: the bus's
    assert "protocol.ticks" in GRAPH["host.daemon.clock"]
    assert _apart("host.loopback.config") != _apart("host.sim.study")


def _private_uses(path: Path, name: str) -> list[str]:
    """Names with a leading underscore this module takes from another module of ours: imported
    (``from x import _y``) or reached through an imported module (``import x as S; S._y``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    aliases: set[str] = set()
    out: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and \
                node.module.split(".")[0] in PACKAGES and node.module != name:
            for a in node.names:
                if a.name.startswith("_") and not a.name.startswith("__"):
                    out.append(f"line {node.lineno}: from {node.module} import {a.name}")
                elif f"{node.module}.{a.name}" in MODULES:
                    aliases.add(a.asname or a.name)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in PACKAGES:
                    aliases.add(a.asname or a.name.split(".")[0])
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and \
                node.value.id in aliases and node.attr.startswith("_") and \
                not node.attr.startswith("__"):
            out.append(f"line {node.lineno}: {node.value.id}.{node.attr}")
    return out


@pytest.mark.parametrize("name", sorted(n for n in MODULES if n.startswith("host.")))
def test_no_private_name_from_another_module(name: str) -> None:
    assert _private_uses(MODULES[name], name) == []

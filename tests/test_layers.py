"""The packages' layering: every import points down, none goes round in a circle, the bottom
stays light, and the maps in the docs name every module and only those."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# Each package and the packages it may import (besides itself).
MAY_IMPORT = {
    "rfqd_rt": set(),
    "drivers": {"rfqd_rt"},
    "replay": {"rfqd_rt"},
    "scheduler": {"rfqd_rt", "drivers", "replay"},
}
# The rooms of scheduler/, bottom first: a module may import its own room and those below.
# "" is the session's own tasks at the top of scheduler/ itself.
SCHEDULER_ROOMS = [
    ["protocol"],
    ["runtime"],
    ["learner", "foxglove"],
    [""],
    ["tools"],
    ["fleet"],
    ["navigation"],
    ["experiment"],
    ["cli"],
]


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[tuple[str, int]]:
    """The absolute modules ``path`` imports, with the line, at any depth of the module
    (``TYPE_CHECKING`` blocks included: a circle through them is still a circle)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {(alias.name, node.lineno) for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add((node.module, node.lineno))
            # ``from scheduler.protocol import topics`` imports a module, not a name
            found |= {(f"{node.module}.{alias.name}", node.lineno) for alias in node.names}
    return found


def _room(module: str) -> int | None:
    """The index of a scheduler module's room in SCHEDULER_ROOMS."""
    parts = module.split(".")
    if parts[0] != "scheduler":
        return None
    is_room = len(parts) > 2 or (len(parts) == 2 and (ROOT / "scheduler" / parts[1]).is_dir())
    sub = parts[1] if is_room else ""
    for index, rooms in enumerate(SCHEDULER_ROOMS):
        if sub in rooms:
            return index
    raise AssertionError(f"{module}: scheduler/{sub} is in no room of SCHEDULER_ROOMS")


def _project_modules() -> set[str]:
    return {_module_name(p) for package in MAY_IMPORT for p in _modules(package)}


@pytest.mark.parametrize("package", sorted(MAY_IMPORT))
def test_no_package_imports_one_above_it(package: str) -> None:
    climbing = [
        f"{path.relative_to(ROOT)}:{line} imports {imported}"
        for path in _modules(package)
        for imported, line in _imports(path)
        if (top := imported.split(".")[0]) in MAY_IMPORT
        and top != package
        and top not in MAY_IMPORT[package]
    ]
    assert climbing == []


def test_no_room_of_the_runtime_imports_one_above_it() -> None:
    known = _project_modules()
    climbing = []
    for path in _modules("scheduler"):
        own = _room(_module_name(path))
        for imported, line in _imports(path):
            if imported not in known or (room := _room(imported)) is None:
                continue
            if own is not None and room > own:
                climbing.append(f"{path.relative_to(ROOT)}:{line} imports {imported}")
    assert climbing == []


def test_no_modules_import_each_other_round_a_circle() -> None:
    known = _project_modules()
    graph = {
        _module_name(path): {name for name, _ in _imports(path) if name in known}
        for package in MAY_IMPORT
        for path in _modules(package)
    }
    # a package's __init__ importing its own modules is not a circle of theirs
    for module, imported in graph.items():
        imported.discard(module)
        if (ROOT / module.replace(".", "/")).is_dir():
            graph[module] = {m for m in imported if not m.startswith(module + ".")}
    circles: list[list[str]] = []
    state: dict[str, int] = {}  # 1 on the path, 2 done

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for target in sorted(graph.get(module, ())):
            if state.get(target) == 1:
                circles.append([*path[path.index(target) :], target])
            elif target not in state:
                visit(target, [*path, target])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert circles == []


def test_importing_the_algorithm_pulls_in_neither_zenoh_nor_pybullet() -> None:
    probe = "import sys, rfqd_rt, rfqd_rt.messages; print(sorted(sys.modules))"
    loaded = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=ROOT
    ).stdout
    modules = set(ast.literal_eval(loaded))
    assert not {"zenoh", "pybullet", "foxglove", "torch"} & modules


def _map_block(path: Path, heading: str) -> str:
    text = path.read_text(encoding="utf-8")
    return text.split(heading, 1)[1].split("```", 2)[1]


def _files_of(package: str) -> set[str]:
    return {
        str(p.relative_to(ROOT))
        for p in _modules(package)
        if p.name not in {"__init__.py", "__main__.py"}
    }


def test_the_architecture_map_names_every_module_and_only_those() -> None:
    """docs/architecture.md's package map: one line per module, indented under its folder."""
    block = _map_block(ROOT / "docs" / "architecture.md", "## Package map")
    listed: set[str] = set()
    folders: list[tuple[int, str]] = []  # (indent, folder) of the lines above
    for line in block.splitlines():
        if not line.strip():
            continue
        indent = len(line) - len(line.lstrip())
        name = line.split()[0]
        folders = [(i, f) for i, f in folders if i < indent]
        if name.endswith("/"):
            folders.append((indent, name.rstrip("/")))
        elif name.endswith(".py") and folders:
            listed.add("/".join([*(f for _, f in folders), name]))
    actual = set().union(*(_files_of(p) for p in MAY_IMPORT))
    assert sorted(actual - listed) == []  # modules the map does not show
    assert sorted(listed - actual) == []  # the map shows modules that are gone


def test_the_readme_map_names_every_package_and_room_and_only_those() -> None:
    block = _map_block(ROOT / "README.md", "## Packages")
    names = {line.split()[0].rstrip("/") for line in block.splitlines() if line.strip()}
    listed = {name for name in names if name.split("/")[0] in MAY_IMPORT}
    actual = set(MAY_IMPORT) | {
        f"{package}/{p.parent.relative_to(ROOT / package)}"
        for package in MAY_IMPORT
        for p in (ROOT / package).rglob("__init__.py")
        if p.parent != ROOT / package
    }
    assert sorted(actual - listed) == []
    assert sorted(listed - actual) == []

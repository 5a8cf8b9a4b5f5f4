"""The packages' layering: every import points down, and the bottom stays light."""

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


def _imported_packages(path: Path) -> set[tuple[str, int]]:
    """The project packages ``path`` imports, with the line, at any depth of the module."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found |= {(name.split(".")[0], node.lineno) for name in names}
    return found


@pytest.mark.parametrize("package", sorted(MAY_IMPORT))
def test_no_package_imports_one_above_it(package: str) -> None:
    climbing = [
        f"{path.relative_to(ROOT)}:{line} imports {imported}"
        for path in sorted((ROOT / package).rglob("*.py"))
        for imported, line in _imported_packages(path)
        if imported in MAY_IMPORT and imported != package and imported not in MAY_IMPORT[package]
    ]
    assert climbing == []


def test_importing_the_algorithm_pulls_in_neither_zenoh_nor_pybullet() -> None:
    probe = "import sys, rfqd_rt, rfqd_rt.messages; print(sorted(sys.modules))"
    loaded = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=ROOT
    ).stdout
    modules = set(ast.literal_eval(loaded))
    assert not {"zenoh", "pybullet", "foxglove", "torch"} & modules


def test_the_readme_map_names_every_module_and_only_those() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = text.split("## Layout", 1)[1].split("```", 2)[1]
    listed: set[str] = set()
    package = None
    for line in block.splitlines():
        if not line.strip():
            continue
        if not line.startswith(" "):
            name = line.split()[0].rstrip("/")
            package = name if name in MAY_IMPORT else None
        elif package is not None and line.split()[0].endswith(".py"):
            listed.add(f"{package}/{line.split()[0]}")
    actual = {
        f"{p}/{path.name}"
        for p in MAY_IMPORT
        for path in (ROOT / p).glob("*.py")
        if path.name != "__init__.py"
    }
    assert sorted(actual - listed) == []  # modules the map does not show
    assert sorted(listed - actual) == []  # the map shows modules that are gone

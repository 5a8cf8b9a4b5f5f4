"""The house: a README that is a front door, docs whose links hold, results and decisions
indexed, the headline table copied from its results file, and modules and functions that
fit in one sitting (or say in one line why not)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from tests.helpers import ROOT

CODE = ("rfqd_rt", "drivers", "replay", "scheduler", "bench")
MODULE_LINES = 400
FUNCTION_LINES = 80
# A module over MODULE_LINES carries this as a comment line of its own; a function over
# FUNCTION_LINES as the first line of its body.
LONG_MODULE = re.compile(r"^# Long module: \S.{9,}$", re.M)
LONG_FUNCTION = re.compile(r"^\s*# Long function: \S.{9,}$")


def _docs() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def test_the_readme_is_a_front_door() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 200
    assert "../shared" not in text  # nothing points outside the repository
    for name in ("make run", "make test", "## Packages", "## Commands", "## Development"):
        assert name in text


def test_every_relative_link_in_the_docs_points_to_a_file() -> None:
    broken = []
    for doc in _docs():
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", doc.read_text(encoding="utf-8")):
            if re.match(r"[a-z]+://", target):
                continue
            if not (doc.parent / target).exists():
                broken.append(f"{doc.relative_to(ROOT)} -> {target}")
    assert broken == []


def test_no_doc_points_outside_the_repository() -> None:
    outside = [str(d.relative_to(ROOT)) for d in _docs() if "../shared" in d.read_text("utf-8")]
    assert outside == []


def test_every_result_and_decision_is_in_its_index() -> None:
    for folder in ("results", "decisions"):
        index = (ROOT / "docs" / folder / "README.md").read_text(encoding="utf-8")
        files = {p.name for p in (ROOT / "docs" / folder).glob("*.md")} - {"README.md"}
        linked = set(re.findall(r"\]\(([^)/]+\.md)\)", index))  # its own folder's
        assert sorted(files - linked) == [], folder
        assert sorted(linked - files) == [], folder


def test_every_result_is_dated_and_names_its_command_commit_and_host() -> None:
    missing = []
    for path in sorted((ROOT / "docs" / "results").glob("*.md")):
        if path.name == "README.md":
            continue
        text = path.read_text(encoding="utf-8")
        if not re.match(r"\d{4}-\d\d-\d\d-", path.name):
            missing.append(f"{path.name}: no date")
        for field in ("command", "commit", "host"):
            if not re.search(rf"^\| {field} \|", text, re.M):
                missing.append(f"{path.name}: no {field}")
    assert missing == []


def _table_after(text: str, marker: str) -> list[str]:
    rest = text.split(marker, 1)[1].splitlines()
    start = next(i for i, line in enumerate(rest) if line.startswith("|"))
    table = []
    for line in rest[start:]:
        if not line.startswith("|"):
            break
        table.append(line)
    return table


def test_the_readme_headline_is_the_table_of_its_results_file() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    source = re.search(r"<!-- headline: (docs/results/\S+\.md) -->", readme)
    assert source is not None
    record = (ROOT / source.group(1)).read_text(encoding="utf-8")
    assert _table_after(readme, source.group(0)) == _table_after(record, "## Headline")


def _long_functions(tree: ast.Module, lines: list[str]) -> list[tuple[str, int, int]]:
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        length = node.end_lineno - node.lineno + 1  # type: ignore[operator]
        # the reason stands before the first statement after the docstring, if any
        first = node.body[0]
        if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
            first = node.body[1] if len(node.body) > 1 else first
        head = lines[node.lineno - 1 : first.lineno - 1]
        if length > FUNCTION_LINES and not any(LONG_FUNCTION.match(line) for line in head):
            found.append((node.name, node.lineno, length))
    return found


def test_modules_and_functions_fit_in_one_sitting_or_say_why_not() -> None:
    offenders = []
    for package in CODE:
        for path in sorted((ROOT / package).rglob("*.py")):
            text = path.read_text(encoding="utf-8")
            lines = text.splitlines()
            where = path.relative_to(ROOT)
            if len(lines) > MODULE_LINES and not LONG_MODULE.search(text):
                offenders.append(f"{where}: {len(lines)} lines")
            for name, line, length in _long_functions(ast.parse(text), lines):
                offenders.append(f"{where}:{line} {name}: {length} lines")
    assert offenders == []

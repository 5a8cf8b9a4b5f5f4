"""Every bench script imports and parses its arguments (a smoke test: ``--help``)."""

from __future__ import annotations

import importlib
import sys

import pytest

from tests.helpers import ROOT

SCRIPTS = sorted(
    f"bench.{path.parent.name}.{path.stem}"
    for path in (ROOT / "bench").glob("*/*.py")
    if path.name != "__init__.py"
)


def test_every_kind_of_script_has_its_folder() -> None:
    assert {name.split(".")[1] for name in SCRIPTS} == {
        "perf", "diagnostics", "reliability", "harnesses"
    }  # fmt: skip
    assert {p.name for p in (ROOT / "bench").glob("*.py")} == {"__init__.py", "common.py"}


@pytest.mark.parametrize("name", SCRIPTS)
def test_the_script_imports_and_answers_help(
    name: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    module = importlib.import_module(name)
    assert callable(module.main)
    monkeypatch.setattr(sys, "argv", [name, "--help"])
    with pytest.raises(SystemExit) as done:
        module.main()
    assert done.value.code == 0
    assert "usage:" in capsys.readouterr().out

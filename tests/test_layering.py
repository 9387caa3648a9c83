"""The layering of the packages, checked by import-linter.

Imports flow one way, ``cli -> calib, survey -> ceilnav``: calib and survey never import each
other, and ceilnav imports neither tool nor the command lines. The contract is the
``[tool.importlinter]`` table of ``pyproject.toml`` (a ``layers`` contract: a module may import
only from the layers below its own; ``calib | survey`` are one layer of independent siblings).
import-linter reads every ``import`` statement, those inside functions too, so a lazy import does
not get round it. Run it by hand with ``uv run lint-imports``.

To show that the check can fail, the same contract is run on copies of the four packages into
which one forbidden import has been written.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cli", "calib", "survey", "ceilnav")
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def run_lint_imports(cwd: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` on the packages found in ``cwd`` (it puts cwd first on sys.path)."""
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache", "--no-logo"],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_contract_is_the_stated_layering():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    assert sorted(config["root_packages"]) == sorted(PACKAGES)
    (contract,) = config["contracts"]
    assert contract["type"] == "layers"
    assert contract["layers"] == ["cli", "calib | survey", "ceilnav"]


def test_the_packages_keep_the_layering():
    result = run_lint_imports(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "1 kept, 0 broken" in result.stdout


def _copy_packages(dest: Path) -> None:
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")
    for name in PACKAGES:
        shutil.copytree(
            ROOT / name, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc")
        )


FORBIDDEN = [  # (module file, what it must not import)
    ("ceilnav/errors.py", "survey"),  # the core imports a tool
    ("ceilnav/model/camera.py", "cli.common"),  # the core imports a command line
    ("calib/check.py", "survey.solve"),  # one tool imports the other
    ("survey/solve/__init__.py", "calib"),  # and the other way
    ("survey/__init__.py", "cli"),  # a tool imports the command lines
]


def test_forbidden_imports_break_the_contract(tmp_path):
    _copy_packages(tmp_path)
    for importer, imported in FORBIDDEN:
        module = tmp_path / importer
        # inside a function, where a check of module-level imports would not see it
        probe = f"\n\ndef _layering_probe():\n    import {imported}\n"
        module.write_text(module.read_text() + probe)
    result = run_lint_imports(tmp_path)
    assert result.returncode != 0, result.stdout
    assert "0 kept, 1 broken" in result.stdout
    for importer, imported in FORBIDDEN:
        importer_module = importer.removesuffix(".py").removesuffix("/__init__").replace("/", ".")
        assert f"{importer_module} -> {imported}" in result.stdout, (importer, result.stdout)

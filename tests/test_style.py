"""The code style CI holds: ruff with the rules of pyproject.toml's [tool.ruff.lint] over the whole project, and
mypy with its [tool.mypy]."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_finds_nothing():
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    assert ruff, "ruff is not installed: it comes with the test extra (pip install -e '.[test]')"
    proc = subprocess.run([ruff, "check", "--no-cache", "--output-format", "concise", "avsim", "train", "tests",
                           "bench", "tools"], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_mypy_finds_nothing():
    """mypy over avsim/ and train/ with pyproject.toml's [tool.mypy]: every module checks."""
    mypy = shutil.which("mypy", path=str(Path(sys.executable).parent)) or shutil.which("mypy")
    assert mypy, "mypy is not installed: it comes with the test extra (pip install -e '.[test]')"
    proc = subprocess.run([mypy, "--no-incremental", "--no-error-summary"], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_every_package_folder_is_installed():
    """pyproject.toml lists the packages a wheel holds: every folder of avsim/ (and train/) with an
    __init__.py must be there, or an installed avsim lacks it."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "avsim").rglob("__init__.py")}
    found |= {"avsim." + ".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "train").rglob("__init__.py")}
    assert found <= listed, sorted(found - listed)

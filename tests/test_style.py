"""The code base stays `ruff check`, `ruff format` and `mypy` clean."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _ruff() -> list[str]:
    exe = shutil.which("ruff")
    if exe is None:
        pytest.skip("ruff is not installed (pip install -e '.[dev]')")
    return [exe]


@pytest.mark.parametrize(
    "args", [["check", "."], ["format", "--check", "."]], ids=["check", "format"]
)
def test_ruff(args):
    res = subprocess.run(_ruff() + args, cwd=ROOT, capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stdout + res.stderr


def test_walkers_and_torchpilco_do_not_import_each_other():
    code = (
        "import sys, walkers, walkers.biped; "
        "assert not any(m.startswith('torchpilco') for m in sys.modules), 'walkers imports torchpilco'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
    code = (
        "import sys, torchpilco, torchpilco.pilco, torchpilco.plotting, torchpilco.cli; "
        "assert not any(m.startswith('walkers') for m in sys.modules), 'torchpilco imports walkers'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_mypy():
    """mypy, the project's one type checker, is clean on both packages (pyproject [tool.mypy])."""
    exe = shutil.which("mypy")
    if exe is None:
        pytest.skip("mypy is not installed (pip install -e '.[dev]')")
    res = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stdout + res.stderr

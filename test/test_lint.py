"""The code base stays ruff clean and type-checks with mypy (configuration in
pyproject.toml)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest


def test_ruff_is_clean():
    ruff = shutil.which("ruff", path=os.path.dirname(sys.executable))
    assert ruff, "ruff is part of the README's set-up"
    res = subprocess.run([ruff, "check", "src", "test"], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr


@pytest.mark.slow
def test_mypy_is_clean_over_every_package():
    """``make lint``'s type check: every package under src/ (pyproject.toml's settings)."""
    mypy = shutil.which("mypy", path=os.path.dirname(sys.executable))
    assert mypy, "mypy is part of the README's set-up"
    packages = sorted(str(p) for p in Path("src").glob("vtube_*/vtube_*") if p.is_dir()
                      and not p.name.endswith(".egg-info"))
    assert len(packages) == 8, packages
    res = subprocess.run([mypy, *packages], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr

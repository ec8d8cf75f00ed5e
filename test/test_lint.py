"""The code base stays ruff clean (configuration in pyproject.toml)."""

import os
import shutil
import subprocess
import sys


def test_ruff_is_clean():
    ruff = shutil.which("ruff", path=os.path.dirname(sys.executable))
    assert ruff, "ruff is part of the README's set-up"
    res = subprocess.run([ruff, "check", "src", "test"], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr

"""The project's own lint and type checks, as configured in pyproject.toml."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ego_sim.paths import REPO_ROOT

CHECKS = {
    "ruff check": [sys.executable, "-m", "ruff", "check", "--quiet", "ego_sim", "tests", "bench"],
    "ruff format": [sys.executable, "-m", "ruff", "format", "--check", "--quiet", "ego_sim", "tests", "bench"],
    "mypy": [sys.executable, "-m", "mypy"],
}


@pytest.mark.parametrize("name", CHECKS)
def test_clean(name: str, tmp_path: Path) -> None:
    if shutil.which("ruff") is None and name.startswith("ruff"):
        pytest.skip("ruff is not installed (pip install -e '.[test]')")
    cmd = CHECKS[name] + (["--cache-dir", str(tmp_path / "mypy")] if name == "mypy" else [])
    proc = subprocess.run(cmd, cwd=REPO_ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr

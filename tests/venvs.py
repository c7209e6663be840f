"""Virtual environments of their own for the libraries whose pins clash with the main install
(RLlib's gymnasium, AgileRL's pettingzoo): built once under ``runs/`` and reused while they
import, or a Python named by an environment variable."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def run(cmd: list[str], timeout: float, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)


def works(python: Path, probe: str) -> bool:
    """Whether ``python`` runs ``probe`` (an import line) from the repository root."""
    try:
        return python.exists() and run([str(python), "-c", probe], 120, cwd=REPO).returncode == 0
    except subprocess.TimeoutExpired:
        return False


def venv_python(venv: Path, install: list[str], probe: str, env_var: str) -> Path:
    """A Python that runs ``probe``: ``$env_var`` if set (it must work), else ``venv``'s, built
    with ``pip install *install`` when it does not work yet; skips the test when the build
    fails or times out (the pip error in the reason)."""
    given = os.environ.get(env_var)
    if given:
        if not works(Path(given), probe):
            pytest.fail(f"{env_var}={given} cannot run {probe!r}")
        return Path(given)
    python = venv / "bin" / "python"
    if works(python, probe):
        return python
    steps = [
        [sys.executable, "-m", "venv", "--clear", str(venv)],
        [str(python), "-m", "pip", "install", "-q", *install],
    ]
    for cmd in steps:
        try:
            res = run(cmd, 1800, cwd=REPO)
        except subprocess.TimeoutExpired:
            pytest.skip(f"building {venv} timed out: {' '.join(cmd)}")
        if res.returncode != 0:
            pytest.skip(f"cannot build {venv} ({' '.join(cmd)}): {res.stderr[-2000:]}")
    if not works(python, probe):
        pytest.skip(f"{venv} was built but cannot run {probe!r}")
    return python

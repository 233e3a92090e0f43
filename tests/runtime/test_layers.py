"""``make lint``'s import contracts (pyproject.toml ``[tool.importlinter]``) hold, and each kind of
violation — a lower layer importing a higher one inside a function, control_core importing the
service, an import cycle between siblings — makes ``lint-imports`` fail naming the contract."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LINT = Path(sys.executable).with_name("lint-imports")


def _lint(tree: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    return subprocess.run([str(LINT), "--no-cache", "--no-logo", str(tree / "pyproject.toml")], cwd=tree, env=env,
                          capture_output=True, text=True, timeout=120)


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    shutil.copytree(ROOT / "control_core", tmp_path / "control_core", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return tmp_path


def test_the_contracts_hold_on_this_tree(tree: Path) -> None:
    p = _lint(tree)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "4 kept, 0 broken" in p.stdout


@pytest.mark.parametrize(("module", "code", "contract"), [
    ("estimation/velocity.py", "\ndef _late() -> None:\n    from control_core.runtime import tick  # noqa\n",
     "control_core is layered"),
    ("params.py", "\ndef _late() -> None:\n    import backend.app  # noqa\n", "never imports the service"),
    ("plant/base.py", "\ndef _late() -> None:\n    from control_core.plant import model  # noqa\n",
     "No import cycle"),
])
def test_a_violation_fails_the_lint(tree: Path, module: str, code: str, contract: str) -> None:
    path = tree / "control_core" / module
    path.write_text(path.read_text() + code)
    p = _lint(tree)
    assert p.returncode != 0
    broken = [line for line in p.stdout.splitlines() if line.endswith("BROKEN")]
    assert any(contract in line for line in broken) or contract in p.stdout.split("Broken contracts")[-1], p.stdout

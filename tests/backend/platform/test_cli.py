"""The ``r2r`` command line's dispatch (backend/cli.py): one command's parser imports that command's module only."""

from __future__ import annotations

import subprocess
import sys

from backend.cli import COMMANDS


def python(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)


def test_a_command_imports_its_own_module_only() -> None:
    """``r2r serve`` does not pay for scikit-learn (``r2r train``) at every start; ``r2r train`` does load it."""
    probe = ("import sys; from backend.cli import build_parser; build_parser({!r}); "
             "print(sorted(m for m in sys.modules if m.startswith(('backend.commands.', 'sklearn'))))")
    serve = python(probe.format("serve"))
    assert serve.returncode == 0, serve.stderr
    assert "backend.commands.serve" in serve.stdout and "sklearn" not in serve.stdout, serve.stdout
    assert "backend.commands.train" not in serve.stdout, serve.stdout
    train = python(probe.format("train"))
    assert train.returncode == 0 and "'sklearn'" in train.stdout, train.stdout + train.stderr


def test_help_lists_every_command_and_an_unknown_one_names_the_choices() -> None:
    out = subprocess.run([sys.executable, "-m", "backend.cli", "--help"], capture_output=True, text=True,
                         timeout=120, check=False)
    assert out.returncode == 0 and all(name in out.stdout for name in COMMANDS), out.stdout
    bad = subprocess.run([sys.executable, "-m", "backend.cli", "no-such-command"], capture_output=True, text=True,
                         timeout=120, check=False)
    assert bad.returncode == 2 and "invalid choice: 'no-such-command'" in bad.stderr, bad.stderr
    assert all(repr(name) in bad.stderr for name in COMMANDS), bad.stderr

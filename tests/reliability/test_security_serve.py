"""``r2r serve`` outside development refuses a default or missing secret before it starts anything."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
from worker_helpers import r2r_command


@pytest.mark.parametrize("secret", [None, "changeme", "short-random-value"])
def test_serve_in_production_refuses_a_default_secret_and_does_not_echo_it(tmp_path: Path, secret: str | None) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("R2R_")}
    env.update(R2R_ENV="production", R2R_DATA_DIR=str(tmp_path / "data"), R2R_OPCUA_ENABLED="false")
    if secret is not None:
        env["R2R_SECRET_KEY"] = secret
    out = subprocess.run([*r2r_command(), "serve", "--port", "0"], env=env, capture_output=True, text=True,
                         timeout=60, check=False)
    assert out.returncode != 0 and "R2R_SECRET_KEY" in out.stderr and "Traceback" not in out.stderr, out.stderr
    assert secret is None or secret not in out.stderr + out.stdout
    assert not (tmp_path / "data" / "r2r.db").exists(), "nothing created"

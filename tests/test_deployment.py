"""docker-compose.yml, the Dockerfile and the README's "Deployment" section say the same thing.

(``make test`` also runs ``docker-compose config`` on the file; this checks what the README tells a
reader against what the files do.)
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]


def compose() -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    return data


def deployment_section() -> str:
    text = (REPO / "README.md").read_text()
    match = re.search(r"^## Deployment\n(.*?)(?=^## )", text, re.S | re.M)
    assert match, "README.md has a Deployment section"
    return match.group(1)


def test_the_readme_names_every_service_profile_volume_and_variable_of_the_compose_file() -> None:
    readme, spec = deployment_section(), compose()
    for name, service in spec["services"].items():
        assert f"`{name}`" in readme, f"service {name}"
        for profile in service.get("profiles", []):
            assert f"`{profile}`" in readme, f"profile {profile}"
    for volume in spec["volumes"]:
        assert f"`{volume}`" in readme, f"volume {volume}"
    variables = set(re.findall(r"\$\{(\w+)", (REPO / "docker-compose.yml").read_text()))
    for service in spec["services"].values():
        env = service.get("environment", [])
        if isinstance(env, list):  # pass-through entries (``- NAME``)
            variables |= {e for e in env if "=" not in e}
    variables -= {"R2R_ENV"}
    assert variables and all(f"`{v}`" in readme for v in variables), sorted(v for v in variables
                                                                             if f"`{v}`" not in readme)
    r2r = spec["services"]["r2r"]
    assert r2r["cap_add"] == ["SYS_NICE"] and "SYS_NICE" in readme
    assert r2r["ulimits"]["rtprio"] == 99 and "rtprio: 99" in readme
    assert "/api/v1/health" in " ".join(r2r["healthcheck"]["test"]) and "/api/v1/health" in readme
    assert r2r["ports"] == ["${R2R_PORT:-8000}:8000"] and "default 8000" in readme
    assert "R2R_ENV=production" in r2r["environment"] and "R2R_ENV=production" in readme


def test_the_image_is_slim_non_root_with_the_data_dir_as_a_volume() -> None:
    docker, readme, spec = (REPO / "Dockerfile").read_text(), deployment_section(), compose()
    base = re.search(r"^FROM (\S+)", docker, re.M)
    assert base and base.group(1).endswith("-slim") and f"`{base.group(1)}`" in readme
    user = re.findall(r"^USER (\S+)", docker, re.M)
    assert user and user[-1] not in ("root", "0") and f"`{user[-1]}`" in readme
    (data_dir,) = re.findall(r'^VOLUME \["([^"]+)"\]', docker, re.M)
    assert f"R2R_DATA_DIR={data_dir}" in docker and f"`{data_dir}`" in readme
    assert f"r2r-data:{data_dir}" in spec["services"]["r2r"]["volumes"]
    assert "HEALTHCHECK" in docker and "/api/v1/health" in docker
    assert (REPO / ".dockerignore").read_text().count(".venv") == 1


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose not installed (make test does)")
def test_docker_compose_config_accepts_the_file_and_requires_the_secret() -> None:
    env = {"PATH": "/usr/bin:/bin", "R2R_SECRET_KEY": "x" * 32, "POSTGRES_PASSWORD": "pw"}
    ok = subprocess.run(["docker-compose", "-f", "docker-compose.yml", "--profile", "postgres", "config"], cwd=REPO,
                        env=env, capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr
    resolved = yaml.safe_load(ok.stdout)
    assert set(resolved["services"]) == {"r2r", "postgres"}
    missing = subprocess.run(["docker-compose", "-f", "docker-compose.yml", "config", "-q"], cwd=REPO,
                             env={"PATH": "/usr/bin:/bin"}, capture_output=True, text=True, timeout=60)
    assert missing.returncode != 0 and "R2R_SECRET_KEY" in missing.stderr

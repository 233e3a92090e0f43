"""First start: the admin account, printed once and kept in a 0600 file when no password is given."""

from __future__ import annotations

import re
import stat
from pathlib import Path

import pytest
from service_helpers import asgi_client, cheap_passwords

from backend.app import create_app
from backend.services.bootstrap import ADMIN_PASSWORD_FILE
from backend.services.line import NoWorkerLineService
from backend.settings import Settings

pytestmark = pytest.mark.anyio


async def test_random_admin_password_printed_once_and_kept_0600(data_dir: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    settings = Settings(data_dir=data_dir)
    app = create_app(settings, line=NoWorkerLineService(), passwords=cheap_passwords())
    async with app.router.lifespan_context(app):
        printed = capsys.readouterr().err
        match = re.search(r"created user 'admin' with password: (\S+)", printed)
        assert match, printed
        password = match.group(1)
        path = data_dir / ADMIN_PASSWORD_FILE
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert path.read_text() == f"username: admin\npassword: {password}\n"
        assert len(password) >= 16
        async with asgi_client(app) as c:
            r = await c.post("/api/v1/auth/token", data={"username": "admin", "password": password})
            assert r.status_code == 200
    again = create_app(settings, line=NoWorkerLineService(), passwords=cheap_passwords())
    async with again.router.lifespan_context(again):
        assert "password" not in capsys.readouterr().err  # users exist: nothing created, nothing printed


async def test_admin_password_from_environment(data_dir: Path, monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("R2R_ADMIN_PASSWORD", "from-the-env-1")
    app = create_app(Settings(data_dir=data_dir), line=NoWorkerLineService(), passwords=cheap_passwords())
    async with app.router.lifespan_context(app), asgi_client(app) as c:
        r = await c.post("/api/v1/auth/token", data={"username": "admin", "password": "from-the-env-1"})
        assert r.status_code == 200
    assert not (data_dir / ADMIN_PASSWORD_FILE).exists()
    assert "from-the-env-1" not in capsys.readouterr().err

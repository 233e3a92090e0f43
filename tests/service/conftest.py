"""Fixtures for the service tests: a real SQLite file per test, the app driven over ASGI by httpx.

The app runs its real lifespan (migrations, seeding, admin bootstrap). Passwords use argon2's
cheapest parameters so a test is not dominated by 0.3 s hashes; everything else is the production
code path.

With ``R2R_TEST_DB=postgres`` (``make test-postgres``) every database of these tests — the ASGI
apps', the recorder's, each real ``r2r serve``'s — is a fresh database on a real PostgreSQL server
that this conftest starts once for the session (``tests/pg_server.py``) and removes at the end.
"""

from __future__ import annotations

import os
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import httpx
import pg_server
import pytest
import worker_helpers
from fastapi import FastAPI
from service_helpers import ADMIN_PASSWORD, USER_PASSWORD, asgi_client, bearer, cheap_passwords, ctx_of

from backend.app import create_app
from backend.context import AppContext
from backend.roles import Role
from backend.services import users
from backend.services.line import NoWorkerLineService
from backend.settings import Settings


@pytest.fixture(autouse=True)
def _no_r2r_env(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """The developer's own R2R_* variables must not leak into the tests; an app built in a test has no
    OPC UA server unless the test asks for one (``opcua_enabled=True``)."""
    for key in [k for k in os.environ if k.startswith("R2R_")]:
        monkeypatch.delenv(key)
    monkeypatch.setenv("R2R_OPCUA_ENABLED", "false")
    yield


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


@pytest.fixture(scope="session", autouse=True)
def postgres() -> Iterator[pg_server.PostgresServer | None]:
    """The session's PostgreSQL server when ``R2R_TEST_DB=postgres``, else None (SQLite files)."""
    if not pg_server.wanted():
        yield None
        return
    server = pg_server.PostgresServer()
    worker_helpers.DB_URL_FACTORY = server.new_database
    try:
        yield server
    finally:
        worker_helpers.DB_URL_FACTORY = None
        server.stop()


@pytest.fixture
def db_url(tmp_path: Path, postgres: pg_server.PostgresServer | None) -> str:
    """A fresh database for one test: a SQLite file, or a new PostgreSQL database."""
    return postgres.new_database() if postgres is not None else f"sqlite:///{tmp_path / 'test.db'}"


@pytest.fixture
def data_dir(tmp_path: Path) -> Path:
    return tmp_path / "data"


@pytest.fixture
def settings(data_dir: Path, postgres: pg_server.PostgresServer | None) -> Settings:
    if postgres is not None:
        return Settings(data_dir=data_dir, admin_password=ADMIN_PASSWORD, db_url=postgres.new_database())
    return Settings(data_dir=data_dir, admin_password=ADMIN_PASSWORD)


@pytest.fixture
async def app(settings: Settings) -> AsyncIterator[FastAPI]:
    app = create_app(settings, line=NoWorkerLineService(), passwords=cheap_passwords())
    async with app.router.lifespan_context(app):
        yield app


@pytest.fixture
def ctx(app: FastAPI) -> AppContext:
    return ctx_of(app)


@pytest.fixture
async def client(app: FastAPI) -> AsyncIterator[httpx.AsyncClient]:
    async with asgi_client(app) as c:
        yield c


@pytest.fixture
def headers(ctx: AppContext) -> dict[Role, dict[str, str]]:
    """Bearer headers for one user of each role (``admin`` is the bootstrapped one)."""
    out = {}
    with ctx.sessions() as session:
        for role in Role:
            name = "admin" if role is Role.ADMIN else f"{role.value}1"
            user = next((u for u in users.list_users(session) if u.username == name), None)
            if user is None:
                user = users.create_user(session, ctx.passwords, name, USER_PASSWORD, role)
            out[role] = bearer(ctx.auth.access_token(user))
    return out

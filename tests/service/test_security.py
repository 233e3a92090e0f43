"""The security review's checks that need no worker (docs/SECURITY.md): security headers and the HMI's
CSP, CORS closed by default and configurable, cookie flags under HTTPS, login limits per user and per
address, API key expiry and rotation."""

from __future__ import annotations

import datetime as dt
from collections.abc import AsyncIterator
from types import SimpleNamespace

import httpx
import pytest
from fastapi import FastAPI
from service_helpers import ADMIN_PASSWORD, asgi_client, cheap_passwords
from sqlalchemy import update

from backend.app import create_app, twin_frame_origins
from backend.context import AppContext
from backend.db.models import ApiKey
from backend.deps import CSRF_COOKIE, SESSION_COOKIE
from backend.roles import Role
from backend.services.line import NoWorkerLineService
from backend.services.ratelimit import SlidingWindowLimiter
from backend.settings import Settings

pytestmark = pytest.mark.anyio


async def test_every_response_carries_the_security_headers_and_the_hmi_a_strict_csp(
        client: httpx.AsyncClient) -> None:
    for path in ("/", "/api/v1/health", "/js/main.js", "/api/v1/nothing-here"):
        r = await client.get(path)
        assert r.headers["x-content-type-options"] == "nosniff", path
        assert r.headers["referrer-policy"] == "no-referrer" and r.headers["x-frame-options"] == "SAMEORIGIN"
        csp = dict(part.strip().split(" ", 1) for part in r.headers["content-security-policy"].split(";"))
        assert csp["script-src"] == "'self'" and "unsafe" not in r.headers["content-security-policy"], path
        assert csp["frame-ancestors"] == "'self'" and csp["object-src"] == "'none'"
    index = (await client.get("/")).text
    assert "<script>" not in index and "<script " in index and "style=" not in index, "no inline script or style"
    assert "strict-transport-security" not in (await client.get("/")).headers


def test_the_csp_frames_the_twin_on_the_host_the_browser_used() -> None:
    ctx = SimpleNamespace(twin=SimpleNamespace(port=8081, url="http://127.0.0.1:8081/"))
    origins = twin_frame_origins(ctx)  # type: ignore[arg-type]
    assert origins("hmi.plant.local:8000") == ["http://hmi.plant.local:8081", "http://127.0.0.1:8081"]
    assert twin_frame_origins(SimpleNamespace(twin=None))("x:1") == []  # type: ignore[arg-type]


@pytest.fixture
async def cors_app(settings: Settings) -> AsyncIterator[FastAPI]:
    s = settings.model_copy(update={"cors_allowed_origins": ["https://mes.plant.local"]})
    app = create_app(s, line=NoWorkerLineService(), passwords=cheap_passwords())
    async with app.router.lifespan_context(app):
        yield app


async def test_cors_is_closed_by_default(client: httpx.AsyncClient) -> None:
    r = await client.options("/api/v1/runs", headers={"Origin": "https://evil.example",
                                                      "Access-Control-Request-Method": "GET"})
    assert "access-control-allow-origin" not in r.headers
    r = await client.get("/api/v1/health", headers={"Origin": "https://evil.example"})
    assert "access-control-allow-origin" not in r.headers


async def test_cors_allows_exactly_the_configured_origins(cors_app: FastAPI) -> None:
    async with asgi_client(cors_app) as c:
        ok = await c.options("/api/v1/runs", headers={"Origin": "https://mes.plant.local",
                                                      "Access-Control-Request-Method": "GET"})
        assert ok.headers["access-control-allow-origin"] == "https://mes.plant.local"
        assert "access-control-allow-credentials" not in ok.headers, "no cookies cross-origin"
        other = await c.get("/api/v1/health", headers={"Origin": "https://evil.example"})
        assert "access-control-allow-origin" not in other.headers


async def test_session_cookies_are_httponly_samesite_and_secure_under_https(app: FastAPI) -> None:
    transport = httpx.ASGITransport(app=app, client=("10.0.0.8", 1))
    for base, secure in (("https://hmi.plant.local", True), ("http://hmi.plant.local", False)):
        async with httpx.AsyncClient(transport=transport, base_url=base) as c:
            r = await c.post("/api/v1/auth/login", data={"username": "admin", "password": ADMIN_PASSWORD})
            assert r.status_code == 200
            cookies = {h.split("=", 1)[0]: h.lower() for h in r.headers.get_list("set-cookie")}
            assert "httponly" in cookies[SESSION_COOKIE] and "samesite=strict" in cookies[SESSION_COOKIE]
            assert "httponly" not in cookies[CSRF_COOKIE], "the CSRF cookie is read by the HMI's script"
            assert all(("; secure" in c) is secure for c in cookies.values()), (base, cookies)
            if secure:
                assert r.headers["strict-transport-security"].startswith("max-age=")


async def test_login_limits_per_user_from_any_address_and_per_address_for_any_user(app: FastAPI,
                                                                                   ctx: AppContext) -> None:
    now = [0.0]
    ctx.login_limiter = SlidingWindowLimiter(5, 60.0, clock=lambda: now[0])
    ctx.settings = ctx.settings.model_copy(update={"login_rate_limit_user": 6, "login_rate_limit_address": 8})
    for i in range(6):  # one user, six addresses: a distributed guess
        async with asgi_client(app, (f"10.1.0.{i}", 1)) as c:
            r = await c.post("/api/v1/auth/token", data={"username": "admin", "password": "wrong"})
            assert r.status_code == 401
    async with asgi_client(app, ("10.1.0.99", 1)) as c:
        r = await c.post("/api/v1/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
        assert r.status_code == 429 and r.json()["detail"].startswith("too many failed logins for 'admin':")
    now[0] += 61.0
    async with asgi_client(app, ("10.2.0.1", 1)) as c:  # one address, many users
        for i in range(8):
            r = await c.post("/api/v1/auth/token", data={"username": f"user{i}", "password": "wrong"})
            assert r.status_code == 401
        r = await c.post("/api/v1/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
        assert r.status_code == 429 and "from this address" in r.json()["detail"]
    async with asgi_client(app, ("10.2.0.2", 1)) as c:
        r = await c.post("/api/v1/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
        assert r.status_code == 200


def _expire(ctx: AppContext, key_id: int) -> None:
    with ctx.sessions() as s:
        s.execute(update(ApiKey).where(ApiKey.id == key_id).values(
            expires_at=dt.datetime.now(dt.UTC) - dt.timedelta(seconds=1)))
        s.commit()


async def test_api_keys_expire_and_rotate_with_a_grace_period(client: httpx.AsyncClient, ctx: AppContext,
                                                              headers: dict[Role, dict[str, str]]) -> None:
    admin = headers[Role.ADMIN]
    r = await client.post("/api/v1/api-keys", json={"name": "mes", "role": "viewer", "expires_in_days": 30},
                          headers=admin)
    assert r.status_code == 201, r.text
    first = r.json()
    assert dt.timedelta(days=29.9) < dt.datetime.fromisoformat(first["expires_at"]).replace(
        tzinfo=dt.UTC) - dt.datetime.now(dt.UTC) <= dt.timedelta(days=30)
    use = {"X-API-Key": first["key"]}
    assert (await client.get("/api/v1/runs", headers=use)).status_code == 200

    r = await client.post(f"/api/v1/api-keys/{first['id']}/rotate", json={"grace_s": 3600}, headers=admin)
    assert r.status_code == 201, r.text
    second = r.json()
    assert second["name"] == "mes" and second["role"] == "viewer" and second["key"] != first["key"]
    assert second["expires_at"] is not None, "the new key keeps the old one's remaining lifetime"
    assert (await client.get("/api/v1/runs", headers={"X-API-Key": second["key"]})).status_code == 200
    assert (await client.get("/api/v1/runs", headers=use)).status_code == 200, "the old one during the grace"
    old = next(k for k in (await client.get("/api/v1/api-keys", headers=admin)).json() if k["id"] == first["id"])
    assert old["replaced_by_id"] == second["id"]
    r = await client.post(f"/api/v1/api-keys/{first['id']}/rotate", json={}, headers=admin)
    assert r.status_code == 409, "a rotated key is not rotated again"
    _expire(ctx, first["id"])
    r = await client.get("/api/v1/runs", headers=use)
    assert r.status_code == 401 and "invalid or revoked API key" in r.json()["detail"]

    r = await client.post(f"/api/v1/api-keys/{second['id']}/rotate", json={}, headers=admin)  # no grace
    third = r.json()
    assert (await client.get("/api/v1/runs", headers={"X-API-Key": second["key"]})).status_code == 401
    assert (await client.get("/api/v1/runs", headers={"X-API-Key": third["key"]})).status_code == 200
    r = await client.post("/api/v1/api-keys", json={"name": "x", "expires_in_days": 0}, headers=admin)
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "expires_in_days"


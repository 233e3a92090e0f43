"""Helpers shared by the service tests (a unique module name: ``conftest`` is taken several times)."""

from __future__ import annotations

import httpx
from argon2 import PasswordHasher
from argon2.profiles import CHEAPEST
from fastapi import FastAPI

from backend.context import AppContext
from backend.services.passwords import Passwords

ADMIN_PASSWORD = "admin-password-1"
USER_PASSWORD = "user-password-1"
CLIENT_ADDR = ("10.0.0.7", 50123)


def cheap_passwords() -> Passwords:
    return Passwords(PasswordHasher.from_parameters(CHEAPEST))


def ctx_of(app: FastAPI) -> AppContext:
    ctx: AppContext = app.state.ctx
    return ctx


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


async def login_token(client: httpx.AsyncClient, username: str, password: str) -> dict[str, str]:
    r = await client.post("/api/v1/auth/token", data={"username": username, "password": password})
    assert r.status_code == 200, r.text
    return bearer(r.json()["access_token"])


def asgi_client(app: FastAPI, client: tuple[str, int] = CLIENT_ADDR) -> httpx.AsyncClient:
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app, client=client), base_url="http://testserver")

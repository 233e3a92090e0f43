"""The OPC UA server of an app with no control worker (real asyncua server and client, real SQLite, the
app's real lifespan): alarm condition events from the event bus, anonymous read-only sessions, the
fresh role check, failed-login limits, and the port settings."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import pytest
from asyncua import ua
from fastapi import FastAPI
from opcua_helpers import Changes, client_certificate, line_node, read, session
from service_helpers import ADMIN_PASSWORD, USER_PASSWORD, cheap_passwords, ctx_of

from backend.app import create_app
from backend.db.models import AuditEntry, User
from backend.roles import Role
from backend.services import users
from backend.services.alarming.records import AlarmFilter, list_alarms
from backend.services.line import NoWorkerLineService
from backend.services.opcua import OpcUaStartError
from backend.settings import Settings

pytestmark = pytest.mark.anyio


def opcua_settings(data_dir: Path, **kw: Any) -> Settings:
    values: dict[str, Any] = {"opcua_enabled": True, "opcua_port": 0, **kw}
    return Settings(data_dir=data_dir, admin_password=ADMIN_PASSWORD, **values)


@asynccontextmanager
async def running(settings: Settings) -> AsyncIterator[FastAPI]:
    app = create_app(settings, line=NoWorkerLineService(), passwords=cheap_passwords())
    async with app.router.lifespan_context(app):
        yield app


def endpoint(app: FastAPI) -> str:
    url: str = app.state.opcua.endpoint
    return url


def add_user(app: FastAPI, name: str, role: Role) -> None:
    ctx = ctx_of(app)
    with ctx.sessions() as s:
        users.create_user(s, ctx.passwords, name, USER_PASSWORD, role)


@pytest.fixture(scope="module")
def anyio_backend() -> str:
    return "asyncio"


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return client_certificate(tmp_path_factory.mktemp("client-pki"))


@pytest.fixture(scope="module")
async def app(tmp_path_factory: pytest.TempPathFactory) -> AsyncIterator[FastAPI]:
    """One app for the module: anonymous sessions and security None allowed, 2 failed logins per minute,
    and an alarm raised before the OPC UA server started."""
    data_dir = tmp_path_factory.mktemp("opcua-app") / "data"
    async with running(opcua_settings(data_dir, opcua_enabled=False)) as before:
        ctx_of(before).alarms.raise_alarm("worker_lost", "Control worker lost (pid 7): line stopped")
    settings = opcua_settings(data_dir, opcua_allow_anonymous=True, opcua_allow_none_security=True,
                              login_rate_limit=2)
    async with running(settings) as started:
        add_user(started, "view1", Role.VIEWER)
        add_user(started, "op1", Role.OPERATOR)
        add_user(started, "op2", Role.OPERATOR)
        yield started


async def test_alarms_are_condition_events_and_condition_refresh_replays_them(
        app: FastAPI, certs: tuple[Path, Path]) -> None:
    ctx = ctx_of(app)
    with ctx.sessions() as s:
        (old,), _ = list_alarms(s, AlarmFilter("active"), limit=10, offset=0)
        old_id = old.id
    async with session(endpoint(app), certs, "view1", USER_PASSWORD) as client:
        assert await read(client, "ActiveAlarms") == 1
        handler = Changes()
        sub = await client.create_subscription(50, handler)
        await sub.subscribe_events(await line_node(client), ua.ObjectIds.AlarmConditionType)
        await client.get_node(ua.ObjectIds.ConditionType).call_method(
            ua.NodeId(ua.ObjectIds.ConditionType_ConditionRefresh),
            ua.Variant(sub.subscription_id, ua.VariantType.UInt32))
        await wait_events(handler, 1)
        replayed = handler.events[0]
        assert (replayed.ConditionName, replayed.Severity, replayed.Retain) == ("worker_lost", 900, True)
        assert replayed.NodeId == ua.NodeId(f"Line.Alarm.{old_id}", 2)

        handler.events.clear()
        record = {"id": 41, "kind": "yarn_break", "message": "Yarn break detected: tension 0.02 N",
                  "priority": "high", "active": True, "acknowledged": False}
        ctx.events.publish("alarm", {**record, "action": "raised"})
        ctx.events.publish("alarm", {**record, "active": False, "acknowledged": True, "action": "acknowledged"})
        await wait_events(handler, 2)
        raised, acked = handler.events
        assert raised.ConditionName == "yarn_break" and raised.Message.Text.startswith("Yarn break detected")
        assert (raised.Severity, raised.Retain, getattr(raised, "ActiveState/Id")) == (700, True, True)
        assert getattr(raised, "AckedState/Id") is False
        assert (acked.Retain, getattr(acked, "ActiveState/Id"), getattr(acked, "AckedState/Id")) == (
            False, False, True)
        assert raised.SourceNode == ua.NodeId("Line", 2)
        assert await read(client, "ActiveAlarms") == 1  # the old one still needs attention
        await sub.delete()


async def wait_events(handler: Changes, n: int, deadline_s: float = 5.0) -> None:
    end = asyncio.get_running_loop().time() + deadline_s
    while len(handler.events) < n:
        assert asyncio.get_running_loop().time() < end, f"{len(handler.events)} of {n} events"
        await asyncio.sleep(0.05)


async def test_anonymous_sessions_only_when_allowed_and_then_read_only(app: FastAPI) -> None:
    health = app.state.opcua.info()
    assert health.anonymous and "None" in health.security_policies
    async with session(endpoint(app), None) as client:  # no user, no security: allowed here
        assert await read(client, "State") == "idle"
        with pytest.raises(ua.uaerrors.BadUserAccessDenied):
            await (await line_node(client)).call_method("2:Start", "paper-fig9")
        assert "anonymous sessions may only read" in await read(client, "LastCommandResult")
    with ctx_of(app).sessions() as s:
        entry = s.query(AuditEntry).filter(AuditEntry.method == "OPCUA", AuditEntry.actor_kind == "anonymous").one()
        assert (entry.actor, entry.actor_kind, entry.result, entry.status_code) == (None, "anonymous", "denied",
                                                                                     403)


async def test_a_user_deactivated_during_the_session_can_no_longer_command(
        app: FastAPI, certs: tuple[Path, Path]) -> None:
    async with session(endpoint(app), certs, "op1", USER_PASSWORD) as client:
        line = await line_node(client)
        with pytest.raises(ua.uaerrors.BadInvalidState):  # allowed, but there is no worker
            await line.call_method("2:Stop")
        assert "control worker not running" in await read(client, "LastCommandResult")
        with ctx_of(app).sessions() as s:
            user = s.query(User).filter(User.username == "op1").one()
            user.active = False
            s.commit()
        with pytest.raises(ua.uaerrors.BadUserAccessDenied):
            await line.call_method("2:Stop")
        assert "user 'op1' is no longer active" in await read(client, "LastCommandResult")


async def test_failed_logins_are_limited(app: FastAPI, certs: tuple[Path, Path]) -> None:
    for _ in range(2):
        with pytest.raises(ua.UaError):
            async with session(endpoint(app), certs, "op2", "wrong-password"):
                pass
    with pytest.raises(ua.UaError):  # the right password, but too many failures just now
        async with session(endpoint(app), certs, "op2", USER_PASSWORD):
            pass


async def test_a_port_in_use_fails_the_start_clearly_or_moves_when_allowed(data_dir: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(OpcUaStartError, match=rf"OPC UA port {port} on 127.0.0.1 is in use.*R2R_OPCUA_PORT_BUSY"):
            async with running(opcua_settings(data_dir, opcua_port=port)):
                pass
        async with running(opcua_settings(data_dir, opcua_port=port, opcua_port_busy="any")) as app:
            info = app.state.opcua.info()
            assert info.running and info.endpoint is not None and f":{port}/" not in info.endpoint


async def test_health_without_opcua(data_dir: Path) -> None:
    async with running(opcua_settings(data_dir, opcua_enabled=False)) as app:
        from service_helpers import asgi_client

        async with asgi_client(app) as c:
            body = (await c.get("/api/v1/health")).json()
    assert body["opcua"] == {"enabled": False, "running": False, "endpoint": None, "security_policies": [],
                             "anonymous": False, "clients": None, "detail": None}


async def test_a_stalled_connection_stalls_neither_the_api_nor_other_clients(
        app: FastAPI, certs: tuple[Path, Path]) -> None:
    """Half a Hello, then silence, on a few sockets: the REST API and a real session carry on."""
    from service_helpers import asgi_client

    port = app.state.opcua.port
    stalled = [socket.create_connection(("127.0.0.1", port)) for _ in range(5)]
    try:
        for s in stalled:
            s.sendall(b"HELF\x1c\x00\x00")  # a truncated Hello header: the server waits for the rest
        async with asgi_client(app) as c:
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            assert (await c.get("/api/v1/health")).status_code == 200
            assert loop.time() - t0 < 2.0
        async with session(endpoint(app), certs, "view1", USER_PASSWORD) as client:
            assert await read(client, "State") == "idle"
            assert app.state.opcua.info().clients >= 6
    finally:
        for s in stalled:
            s.close()

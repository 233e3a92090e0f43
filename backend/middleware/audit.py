"""Audit every state-changing request (anything but GET/HEAD/OPTIONS), whatever its outcome.

The row is written before the last body chunk is passed on, so once a client has the whole response
the audit entry exists. For error responses the ``detail`` of the JSON body is kept (the reason a
command was refused). A failed audit write is logged and counted, and does not fail the request.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable

import anyio.to_thread
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from backend.deps import AUDIT_SCOPE_KEY, SAFE_METHODS
from backend.services import audit
from backend.services.audit import AuditContext

log = logging.getLogger(__name__)
MAX_DETAIL_BYTES = 4096


def _detail(body: bytes) -> str | None:
    try:
        detail = json.loads(body).get("detail")
    except (ValueError, AttributeError):
        return body[:500].decode(errors="replace") or None
    if detail is None:
        return None
    return detail if isinstance(detail, str) else json.dumps(detail, ensure_ascii=False)[:2000]


class AuditMiddleware:
    def __init__(self, app: ASGIApp, sessions: Callable[[], Session],
                 on_failure: Callable[[], None] = lambda: None) -> None:
        self.app, self.sessions, self.on_failure = app, sessions, on_failure

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] in SAFE_METHODS:
            await self.app(scope, receive, send)
            return
        ctx = AuditContext()
        scope[AUDIT_SCOPE_KEY] = ctx
        status_code, body, written = 500, bytearray(), False

        async def write() -> None:
            nonlocal written
            if not written:
                written = True
                await anyio.to_thread.run_sync(self._write, scope, ctx, status_code,
                                               _detail(bytes(body)) if status_code >= 400 else None)

        async def audited_send(message: Message) -> None:
            nonlocal status_code
            if message["type"] == "http.response.start":
                status_code = message["status"]
            elif message["type"] == "http.response.body":
                if status_code >= 400 and len(body) < MAX_DETAIL_BYTES:
                    body.extend(message.get("body", b"")[: MAX_DETAIL_BYTES - len(body)])
                if not message.get("more_body", False):
                    await write()
            await send(message)

        try:
            await self.app(scope, receive, audited_send)
        except Exception:
            status_code = 500
            await write()
            raise
        await write()

    def _write(self, scope: Scope, ctx: AuditContext, status_code: int, detail: str | None) -> None:
        client = scope.get("client")
        try:
            with self.sessions() as session:
                audit.record(session, ctx, method=scope["method"], path=scope["path"],
                             client=client[0] if client else None, status=status_code, detail=detail)
        except SQLAlchemyError:
            log.exception("could not write the audit entry for %s %s", scope["method"], scope["path"])
            self.on_failure()

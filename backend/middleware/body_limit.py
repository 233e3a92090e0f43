"""Request-body size limit, before any parsing (ASGI middleware).

``Content-Length`` is checked first: a declared size over the limit is a 413 at once, the body is never
read. A body without it (chunked) is counted as it arrives; the read that crosses the limit raises an
``HTTPException(413)``, which the app's error handler turns into the usual ``Problem`` body, so nothing is
parsed or stored. The limit is ``R2R_MAX_BODY_BYTES``; a route may declare its own with
``openapi_extra={"x-max-body-bytes": n}`` (``backend.api.contract.body_limits``).
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence

from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

BODY_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})


def too_large(size: int | str, limit: int) -> str:
    return f"the request body is {size} bytes; the limit is {limit} bytes (R2R_MAX_BODY_BYTES)"


class BodyLimitMiddleware:
    def __init__(self, app: ASGIApp, *, limit_bytes: int,
                 route_limits: Callable[[], Sequence[tuple[re.Pattern[str], int]]] = list) -> None:
        self.app = app
        self.limit_bytes = limit_bytes
        self.route_limits = route_limits

    def limit_for(self, path: str) -> int:
        for pattern, limit in self.route_limits():
            if pattern.match(path):
                return limit
        return self.limit_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in BODY_METHODS:
            await self.app(scope, receive, send)
            return
        limit = self.limit_for(scope["path"])
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None:
            size = declared.decode("latin-1").strip()
            if not size.isdigit() or int(size) > limit:
                await _reject(send, too_large(size if size.isdigit() else repr(size), limit))
                return
        received = 0

        async def counting_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise HTTPException(413, too_large(f"more than {limit}", limit))
            return message

        await self.app(scope, counting_receive, send)


async def _reject(send: Send, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": 413,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})

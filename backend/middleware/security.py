"""Security headers on every HTTP response (pure ASGI): the HMI's Content-Security-Policy (no inline
script, no inline style, nothing from another origin but the 3D twin's frame), ``frame-ancestors
'self'`` (no other site can frame the HMI: clickjacking), ``X-Content-Type-Options: nosniff``,
``Referrer-Policy: no-referrer``, and ``Strict-Transport-Security`` when the request came over HTTPS.

The twin is viser's own page on another port of this host (``GET /api/v1/health`` → ``twin.url``);
``frame_origins(host)`` gives the origins the HMI may frame for a browser that reached us as ``host``.
FastAPI's ``/docs`` page needs inline script and a CDN, so it keeps FastAPI's page and gets no CSP
(it is a developer's page: on a plant network without internet it does not load anyway).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from starlette.types import ASGIApp, Message, Receive, Scope, Send

NO_CSP_PATHS = ("/docs", "/docs/oauth2-redirect")
CSP_BASE = ("default-src 'self'", "script-src 'self'", "style-src 'self'", "img-src 'self' data:",
            "connect-src 'self'", "font-src 'self'", "object-src 'none'", "base-uri 'self'", "form-action 'self'",
            "frame-ancestors 'self'")


def content_security_policy(frame_origins: Iterable[str]) -> str:
    frames = " ".join(["'self'", *sorted(set(frame_origins))])
    return "; ".join((*CSP_BASE, f"frame-src {frames}"))


class SecurityHeadersMiddleware:
    def __init__(self, app: ASGIApp, *, frame_origins: Callable[[str], Iterable[str]]) -> None:
        self.app, self.frame_origins = app, frame_origins

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        host = next((v.decode("latin-1") for k, v in scope["headers"] if k == b"host"), "")
        extra = [(b"x-content-type-options", b"nosniff"), (b"referrer-policy", b"no-referrer"),
                 (b"x-frame-options", b"SAMEORIGIN")]
        if scope["path"] not in NO_CSP_PATHS:
            extra.append((b"content-security-policy", content_security_policy(self.frame_origins(host)).encode()))
        if scope.get("scheme") == "https":
            extra.append((b"strict-transport-security", b"max-age=31536000"))

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                present = {k.lower() for k, _ in message.get("headers", [])}
                message["headers"] = [*message.get("headers", []), *(h for h in extra if h[0] not in present)]
            await send(message)

        await self.app(scope, receive, with_headers)

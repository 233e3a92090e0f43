"""``/api/v1/auth``: bearer tokens, browser sessions (cookie + CSRF), who am I."""

from __future__ import annotations

import math
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status
from fastapi.security import OAuth2PasswordRequestForm

from backend.api import API_PREFIX
from backend.db.models import User
from backend.deps import (
    CSRF_COOKIE,
    PUBLIC,
    SESSION_COOKIE,
    AuditDep,
    AuthDep,
    Ctx,
    SessionDep,
    Viewer,
)
from backend.roles import Role
from backend.schemas.auth import Me, SessionInfo, Token

router = APIRouter(prefix=f"{API_PREFIX}/auth", tags=["auth"])
LoginForm = Annotated[OAuth2PasswordRequestForm, Depends()]
LOGIN_RESPONSES: dict[int | str, dict[str, object]] = {
    401: {"description": "incorrect username or password (or the user is disabled)"},
    429: {"description": "too many failed logins for this user, or from this address: wait Retry-After seconds"}}


def _client(request: Request) -> str:
    return request.client.host if request.client else "unknown"


def _login(request: Request, form: OAuth2PasswordRequestForm, ctx: Ctx, session: SessionDep,
           audit: AuditDep) -> User:
    """Check a password under the per-(username, client) limit of failed attempts."""
    audit.actor, audit.action = form.username[:80], "login"
    settings, limiter, client = ctx.settings, ctx.login_limiter, _client(request)
    key = f"{form.username}|{client}"
    # three windows: this user from this address, this user from anywhere (a distributed guess at one
    # account), this address for anyone (one host guessing many accounts)
    windows = ((key, settings.login_rate_limit, f"for {form.username!r} from this address"),
               (f"user:{form.username}", settings.login_rate_limit_user, f"for {form.username!r}"),
               (f"address:{client}", settings.login_rate_limit_address, "from this address"))
    for k, limit, whose in windows:
        retry = limiter.retry_after_s(k, limit)
        if retry is not None:
            raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS,
                                f"too many failed logins {whose}: try again in {math.ceil(retry)} s",
                                headers={"Retry-After": str(max(1, math.ceil(retry)))})
    user = ctx.auth.check_password(session, form.username, form.password)
    if user is None:
        for k, _, _ in windows:
            limiter.hit(k)
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "incorrect username or password",
                            headers={"WWW-Authenticate": "Bearer"})
    limiter.reset(key)  # the address window is not reset by a success: one good account must not
    limiter.reset(f"user:{form.username}")  # wash out a host's guesses at the others
    audit.actor_kind, audit.role = "user", user.role
    return user


LOGIN_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"description": "wrong username or password, or a disabled user"},
    429: {"description": "too many failed logins for this username and client address: wait Retry-After seconds"}}


@router.post("/token", dependencies=[PUBLIC], summary="Password → bearer token (OAuth2 password flow)",
             responses=LOGIN_ERRORS)
def create_token(request: Request, form: LoginForm, ctx: Ctx, session: SessionDep, audit: AuditDep) -> Token:
    user = _login(request, form, ctx, session, audit)
    return Token(access_token=ctx.auth.access_token(user), expires_in_s=ctx.settings.token_ttl_s)


@router.post("/login", dependencies=[PUBLIC], summary="Password → browser session cookie + CSRF token",
             responses=LOGIN_ERRORS)
def login(request: Request, response: Response, form: LoginForm, ctx: Ctx, session: SessionDep,
          audit: AuditDep) -> SessionInfo:
    user = _login(request, form, ctx, session, audit)
    new = ctx.auth.new_session(user)
    secure = ctx.settings.cookie_secure or request.url.scheme == "https"  # behind TLS (X-Forwarded-Proto too)
    response.set_cookie(SESSION_COOKIE, new.token, max_age=new.expires_in_s, httponly=True,
                        samesite="strict", secure=secure, path="/")
    response.set_cookie(CSRF_COOKIE, new.csrf, max_age=new.expires_in_s, httponly=False,
                        samesite="strict", secure=secure, path="/")
    return SessionInfo(username=user.username, role=Role(user.role), csrf_token=new.csrf,
                       expires_in_s=new.expires_in_s)


@router.post("/logout", dependencies=[PUBLIC], status_code=status.HTTP_204_NO_CONTENT,
             summary="End the browser session (clears both cookies)")
def logout(request: Request, auth: AuthDep, session: SessionDep, audit: AuditDep) -> Response:
    cookie = request.cookies.get(SESSION_COOKIE)
    who = auth.from_token(session, cookie, "session") if cookie else None
    audit.action = "logout"
    if who is not None:
        audit.actor, audit.actor_kind, audit.role = who.name, who.kind, who.role.value
    response = Response(status_code=status.HTTP_204_NO_CONTENT)
    response.delete_cookie(SESSION_COOKIE, path="/", httponly=True, samesite="strict")
    response.delete_cookie(CSRF_COOKIE, path="/", samesite="strict")
    return response


@router.get("/me", summary="The caller's identity and role")
def get_me(principal: Viewer) -> Me:
    return Me(kind=principal.kind, id=principal.id, name=principal.name, role=principal.role,
              via=principal.via)

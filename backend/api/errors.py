"""Errors → HTTP, in one place: ``{"detail": ...}`` bodies with stable wording.

422 bodies list every bad field, named as the client wrote it (``profile[0].tension_n``), with
the limit it broke::

    {"detail": [{"field": "profile[0].tension_n", "message": "profile[0].tension_n = 60.0: Input should
      be less than or equal to 50", "limit": {"le": 50.0}, "loc": ["body", "profile", 0, "tension_n"],
      "msg": "...", "type": "less_than_equal"}]}

(``loc``/``msg``/``type`` keep FastAPI's documented shape for generic clients.)
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable, Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request, status
from fastapi.encoders import jsonable_encoder
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from backend.db.models import ImmutableRowError
from backend.errors import ConflictError, FieldError, NotFoundError
from control_core.errors import InterlockError

log = logging.getLogger(__name__)

_LOCATIONS = frozenset({"body", "query", "path", "header", "cookie"})
_LIMIT_KEYS = frozenset({"gt", "ge", "lt", "le", "min_length", "max_length", "pattern", "expected",
                         "multiple_of", "max_digits", "decimal_places"})


def field_name(loc: Sequence[str | int]) -> str:
    """``("body", "profile", 0, "tension_n")`` → ``profile[0].tension_n``."""
    parts = list(loc)
    where = str(parts.pop(0)) if parts and parts[0] in _LOCATIONS else "body"
    name = ""
    for part in parts:
        name += f"[{part}]" if isinstance(part, int) else (f".{part}" if name else str(part))
    return name or where


def field_error(loc: Sequence[str | int], msg: str, err_type: str, value: Any = None,
                ctx: Mapping[str, Any] | None = None) -> dict[str, Any]:
    field = field_name(loc)
    msg = msg.removeprefix("Value error, ")
    shown = "" if isinstance(value, dict | list) or value is None else f" = {value!r}"
    limit = {k: v for k, v in (ctx or {}).items() if k in _LIMIT_KEYS}
    item: dict[str, Any] = {"field": field, "message": f"{field}{shown}: {msg}", "loc": list(loc),
                            "msg": msg, "type": err_type}
    if limit:
        item["limit"] = jsonable_encoder(limit)
    return item


async def _validation(request: Request, exc: Exception) -> JSONResponse:
    errors = exc.errors() if isinstance(exc, RequestValidationError) else []
    detail = [field_error(e["loc"], e["msg"], e["type"], e.get("input"), e.get("ctx")) for e in errors]
    return JSONResponse({"detail": detail}, status.HTTP_422_UNPROCESSABLE_CONTENT)


async def _field(request: Request, exc: Exception) -> JSONResponse:
    field, message, value = (exc.field, exc.message, exc.value) if isinstance(exc, FieldError) \
        else ("body", str(exc), None)
    item = field_error(("body", *field.split(".")), message, "value_error", value)
    return JSONResponse({"detail": [item]}, status.HTTP_422_UNPROCESSABLE_CONTENT)


BODY_PARSE_ERROR = "There was an error parsing the body"
"""FastAPI's 400 for a body it cannot decode at all (not UTF-8, or a form it cannot parse)."""


async def _http(request: Request, exc: Exception) -> Any:
    """FastAPI's own handler, except that an undecodable body is invalid input like any other: 422
    naming the body (found by schemathesis: bytes that are not UTF-8 under ``application/json``)."""
    if isinstance(exc, StarletteHTTPException) and exc.status_code == 400 and exc.detail == BODY_PARSE_ERROR:
        item = field_error(("body",), "the request body could not be decoded: send UTF-8 JSON (or the form "
                           "the operation documents)", "body_undecodable")
        return JSONResponse({"detail": [item]}, status.HTTP_422_UNPROCESSABLE_CONTENT)
    assert isinstance(exc, StarletteHTTPException)
    return await http_exception_handler(request, exc)


Handler = Callable[[Request, Exception], Awaitable[JSONResponse]]


def _plain(code: int) -> Handler:
    async def handler(request: Request, exc: Exception) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, code)

    return handler


async def _internal(request: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
    return JSONResponse({"detail": "internal error: see the service log"}, 500)


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _validation)
    app.add_exception_handler(StarletteHTTPException, _http)
    app.add_exception_handler(FieldError, _field)
    app.add_exception_handler(NotFoundError, _plain(status.HTTP_404_NOT_FOUND))
    app.add_exception_handler(ConflictError, _plain(status.HTTP_409_CONFLICT))
    app.add_exception_handler(InterlockError, _plain(status.HTTP_409_CONFLICT))
    app.add_exception_handler(ImmutableRowError, _plain(status.HTTP_409_CONFLICT))
    app.add_exception_handler(Exception, _internal)

"""Every router of the service, and the routes as FastAPI resolves them."""

from __future__ import annotations

from collections.abc import Iterator

from fastapi import FastAPI
from fastapi.routing import APIRoute

from backend.api import (
    alarms,
    api_keys,
    audit,
    auth,
    health,
    history,
    jobs,
    line,
    machine,
    metrics,
    models,
    production,
    recipes,
    runs,
    stream,
    users,
)

MODULES = (health, auth, users, api_keys, recipes, line, runs, production, history, alarms, audit, models, jobs,
           machine, metrics, stream)


def include_routers(app: FastAPI) -> None:
    for module in MODULES:
        app.include_router(module.router)


def api_routes(app: FastAPI) -> Iterator[APIRoute]:
    """Every ``APIRoute`` of ``app``, through included routers (each has its full path)."""
    try:
        from fastapi.routing import iter_route_contexts  # FastAPI ≥ 0.13x keeps included routers nested
    except ImportError:  # older FastAPI copies routes into app.routes
        yield from (r for r in app.routes if isinstance(r, APIRoute))
        return
    for context in iter_route_contexts(app.routes):
        if isinstance(context.original_route, APIRoute):
            yield context.original_route

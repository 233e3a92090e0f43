"""All ``/api/v1`` routers (``/metrics`` sits at the root, where Prometheus looks)."""

from __future__ import annotations

from fastapi import APIRouter

from backend.api import alarms, api_keys, audit, auth, health, jobs, line, models, recipes, runs, users

API_PREFIX = "/api/v1"


def api_router() -> APIRouter:
    router = APIRouter(prefix=API_PREFIX)
    for module in (health, auth, users, api_keys, recipes, line, runs, alarms, audit, models, jobs):
        router.include_router(module.router)
    return router

"""``/metrics`` (no auth): Prometheus text exposition."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse

from backend.deps import PUBLIC, Ctx

router = APIRouter(tags=["metrics"])
CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


@router.get("/metrics", dependencies=[PUBLIC], response_class=PlainTextResponse,
            summary="Prometheus metrics (text format 0.0.4)")
def get_metrics(ctx: Ctx) -> PlainTextResponse:
    return PlainTextResponse(ctx.registry.render(), media_type=CONTENT_TYPE)

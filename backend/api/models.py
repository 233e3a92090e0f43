"""``/api/v1/models``: fault-monitor (GPR) model versions; the training job fills the table."""

from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import select

from backend.api import API_PREFIX
from backend.db.models import Model
from backend.deps import SessionDep, Viewer
from backend.schemas.catalog import ModelPublic

router = APIRouter(prefix=f"{API_PREFIX}/models", tags=["models"])


@router.get("", summary="Fault-monitor model versions")
def list_models(_: Viewer, session: SessionDep) -> list[ModelPublic]:
    return [ModelPublic.model_validate(m) for m in session.scalars(select(Model).order_by(Model.id))]

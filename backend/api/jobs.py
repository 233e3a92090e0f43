"""``/api/v1/jobs``: background jobs (retraining, identification); the job runner fills the table."""

from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import select

from backend.api import API_PREFIX
from backend.db.models import Job
from backend.deps import SessionDep, Viewer
from backend.schemas.catalog import JobPublic

router = APIRouter(prefix=f"{API_PREFIX}/jobs", tags=["jobs"])


@router.get("", summary="Background jobs, newest first")
def list_jobs(_: Viewer, session: SessionDep) -> list[JobPublic]:
    return [JobPublic.model_validate(j) for j in session.scalars(select(Job).order_by(Job.id.desc()))]

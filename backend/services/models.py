"""The model registry: registered GPR monitor versions, which one is active, and how they compare.

A model is registered from a file the service placed in the models dir (``model_files``): the shipped
models at start-up (``register_shipped``), a training job's candidate, or an upload. Its stage moves
only through :func:`activate` (module ``backend.db.models.Model``): the chosen model becomes ``active``,
the one it replaces ``previous`` (so activating that one again is the one-click rollback), and an
older ``previous`` ``archived``. Nothing is deleted.

Which model monitors a run: the recipe's ``monitor.model`` (a model id, or a name = its newest
version) or else the active model (:func:`select_for_recipe`); its file is verified before the worker
is asked to load it (:func:`verified_path`).

Comparisons are measured, never inferred from two unrelated numbers: :func:`comparison` puts two
models side by side only from evaluations with the same ``eval_key`` (the same held-out rows and the
same simulated fault suite; ``backend.services.jobs.evaluation``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from backend.db.base import utcnow
from backend.db.models import Model, ModelEvaluation
from backend.errors import ConflictError, NotFoundError
from backend.services import model_files
from backend.services.jobs.evaluation import side_by_side
from control_core.errors import ArtifactError
from control_core.recipe import Recipe

SHIPPED_ACTIVE_PRESET = "rich"


def list_models(session: Session, *, stage: str | None = None, limit: int = 100,
                offset: int = 0) -> tuple[list[Model], int]:
    q = select(Model)
    if stage is not None:
        q = q.where(Model.stage == stage)
    total = session.scalar(select(func.count()).select_from(q.subquery())) or 0
    return list(session.scalars(q.order_by(Model.id.desc()).limit(limit).offset(offset))), total


def get_model(session: Session, model_id: int) -> Model:
    model = session.get(Model, model_id)
    if model is None:
        raise NotFoundError(f"no model with id {model_id}")
    return model


def active_model(session: Session) -> Model | None:
    return session.scalar(select(Model).where(Model.stage == "active").order_by(Model.id.desc()).limit(1))


def resolve(session: Session, ref: str) -> Model:
    """A model by id (``"12"``) or by name (its newest version); NotFoundError naming ``ref``."""
    ref = ref.strip()
    if ref.isdigit():
        model = session.get(Model, int(ref))
    else:
        model = session.scalar(select(Model).where(Model.name == ref).order_by(Model.version.desc()).limit(1))
    if model is None:
        raise NotFoundError(f"no registered model {ref!r} (give a model id or a model name)")
    return model


def select_for_recipe(session: Session, monitor_model: str | None) -> Model | None:
    """The model for a run of a recipe whose ``monitor.model`` is ``monitor_model`` (module docstring)."""
    if monitor_model:
        try:
            return resolve(session, monitor_model)
        except NotFoundError as exc:
            raise ConflictError(f"the recipe's monitor.model = {monitor_model!r} names no registered model") from exc
    return active_model(session)


def verified_path(model: Model, models_dir: Path) -> Path:
    """The model's file, checked (``model_files.verify``); ConflictError naming the model and the problem."""
    try:
        path, _ = model_files.verify(models_dir, model.artifact_path, model.sha256)
    except ArtifactError as exc:
        raise ConflictError(f"model {model.id} ({model.name} v{model.version}) cannot be used: {exc}") from exc
    return path


def next_version(session: Session, name: str) -> int:
    return int(session.scalar(select(func.max(Model.version)).where(Model.name == name)) or 0) + 1


def register(session: Session, *, name: str, file_name: str, sha256: str, preset: str, source: str,
             provenance: dict[str, Any], metrics: dict[str, Any] | None, created_by: str | None,
             job_id: int | None = None, stage: str = "candidate") -> Model:
    """A new model row (the next version of ``name``), committed."""
    model = Model(name=name, version=next_version(session, name), kind="gpr", active=stage == "active",
                  artifact_path=file_name, sha256=sha256, preset=preset, source=source, provenance=provenance,
                  metrics=metrics, created_by=created_by, job_id=job_id, stage=stage,
                  activated_at=utcnow() if stage == "active" else None)
    session.add(model)
    session.commit()
    return model


def activate(session: Session, model: Model) -> Model | None:
    """Make ``model`` the active one (module docstring); returns the model it replaced (None if none)."""
    current = active_model(session)
    if current is not None and current.id == model.id:
        return None
    for older in session.scalars(select(Model).where(Model.stage == "previous", Model.id != model.id)):
        older.stage = "archived"
    if current is not None:
        current.stage, current.active = "previous", False
    model.stage, model.active, model.activated_at = "active", True, utcnow()
    session.commit()
    return current


def register_shipped(session: Session, models_dir: Path) -> list[Model]:
    """Register every shipped model file not registered yet (by its sha256); the shipped ``rich`` one
    becomes active when no model is. Returns the new rows."""
    from control_core.monitor.store import PRESET_FILES, shipped_model_path

    added: list[Model] = []
    for preset, file_name in PRESET_FILES.items():
        src = shipped_model_path(preset)
        if src is None:
            continue
        digest = model_files.sha256_file(src)
        if session.scalar(select(Model.id).where(Model.sha256 == digest)) is not None:
            continue
        art = model_files.load_checked(src)
        name, _ = model_files.adopt_file(src, models_dir, "shipped")
        stage = "active" if preset == SHIPPED_ACTIVE_PRESET and active_model(session) is None else "candidate"
        added.append(register(
            session, name=f"monitor-{preset}", file_name=name, sha256=digest, preset=art.features.preset,
            source="shipped", stage=stage, created_by="system",
            provenance={"source": f"shipped with the software (control_core/models/{file_name})",
                        "dataset_hash": art.dataset_hash, "trained_at": art.created_at,
                        "training_time_s": round(art.training_time_s, 2),
                        "holdout_sessions": art.config.get("holdout_sessions"),
                        "how": "make models (r2r train --preset P on the 30 × 30 s simulated healthy dataset)"},
            metrics={"models": art.metrics()}))
    return added


def record_evaluation(session: Session, *, model_id: int, key: str, result: dict[str, Any], holdout_file: str | None,
                      job_id: int | None) -> None:
    """Store (or replace) the evaluation of ``model_id`` on the set ``key``; the caller commits."""
    row = session.scalar(select(ModelEvaluation).where(ModelEvaluation.model_id == model_id,
                                                       ModelEvaluation.eval_key == key))
    if row is None:
        session.add(ModelEvaluation(model_id=model_id, eval_key=key, result=result, holdout_path=holdout_file,
                                    job_id=job_id))
    else:
        row.result, row.holdout_path, row.job_id, row.created_at = result, holdout_file, job_id, utcnow()


def latest_holdout(session: Session, model_ids: tuple[int, ...]) -> ModelEvaluation | None:
    """The newest evaluation of one of ``model_ids`` that kept its held-out data (for a comparison job)."""
    return session.scalar(select(ModelEvaluation).where(ModelEvaluation.model_id.in_(model_ids),
                                                        ModelEvaluation.holdout_path.is_not(None))
                          .order_by(ModelEvaluation.id.desc()).limit(1))


def summary(model: Model) -> dict[str, Any]:
    """A short JSON description (events, comparisons)."""
    return {"id": model.id, "name": model.name, "version": model.version, "stage": model.stage,
            "preset": model.preset, "source": model.source, "sha256": model.sha256}


def comparison(session: Session, model: Model, other: Model) -> dict[str, Any]:
    """``model`` beside ``other`` on their newest common evaluation set (module docstring)."""
    mine = {e.eval_key: e for e in session.scalars(select(ModelEvaluation).where(ModelEvaluation.model_id == model.id))}
    theirs = {e.eval_key: e for e in session.scalars(select(ModelEvaluation)
                                                     .where(ModelEvaluation.model_id == other.id))}
    common = sorted(set(mine) & set(theirs), key=lambda k: max(mine[k].id, theirs[k].id))
    if not common:
        raise ConflictError(
            f"models {model.id} and {other.id} have not been measured on the same held-out data yet: start a "
            f'comparison with POST /api/v1/jobs {{"kind": "compare", "model": {model.id}, "other": {other.id}}}')
    key = common[-1]
    a, b = mine[key].result, theirs[key].result
    held = a["held_out"]
    return {"model": summary(model), "other": summary(other), "eval_key": key,
            "evaluated_at": max(mine[key].created_at, theirs[key].created_at).isoformat(),
            "held_out": {k: held.get(k) for k in ("rows", "sessions", "seconds", "run_ids", "z", "consecutive")},
            "suite": a.get("suite"), "side_by_side": side_by_side(a, b),
            "model_evaluation": a, "other_evaluation": b}


def selector(sessions: sessionmaker[Session], models_dir: Path) -> Callable[[Recipe | None], tuple[int, Path] | None]:
    """``(recipe) -> (model id, verified file)`` of the model a run of ``recipe`` gets (None: no model is
    registered); ConflictError if the recipe names no registered model or the file is unusable."""
    def select_model(recipe: Recipe | None) -> tuple[int, Path] | None:
        with sessions() as session:
            model = select_for_recipe(session, recipe.monitor.model if recipe is not None else None)
            return None if model is None else (model.id, verified_path(model, models_dir))

    return select_model

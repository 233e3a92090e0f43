"""``/api/v1/recipes``: master recipes and their versions (DESIGN.md §3.4).

Bodies are ``control_core.recipe.Recipe``; a GET body can be POSTed back under a new name (the
server-managed fields are ignored on input). A PUT stores a new version. Built-ins are read-only.
"""

from __future__ import annotations

from fastapi import APIRouter, Response, status

from backend.api import API_PREFIX
from backend.deps import AuditDep, Engineer, SessionDep, Viewer
from backend.schemas.common import IdPath
from backend.schemas.recipes import RecipeIn, RecipePublic, VersionSummary
from backend.services import recipes

router = APIRouter(prefix=f"{API_PREFIX}/recipes", tags=["recipes"])


@router.get("")
def list_recipes(_: Viewer, session: SessionDep) -> list[RecipePublic]:
    """The latest version of every recipe."""
    return [RecipePublic.of(s) for s in recipes.list_latest(session)]


@router.post("", status_code=status.HTTP_201_CREATED,
             responses={409: {"description": "a recipe of that name exists"}})
def create_recipe(body: RecipeIn, who: Engineer, session: SessionDep, audit: AuditDep,
                  response: Response) -> RecipePublic:
    stored = recipes.create(session, body.to_recipe(), who.name)
    audit.changed("recipe.create", None, {"name": stored.row.name, "version": stored.version.version})
    response.headers["Location"] = f"/api/v1/recipes/{stored.row.name}"
    return RecipePublic.of(stored)


@router.get("/{name}", responses={404: {"description": "no such recipe"}})
def get_recipe(name: str, _: Viewer, session: SessionDep) -> RecipePublic:
    """The latest version."""
    return RecipePublic.of(recipes.get_latest(session, name))


@router.put("/{name}", responses={404: {"description": "no such recipe"},
                                  409: {"description": "built-in recipe (read-only)"}})
def update_recipe(name: str, body: RecipeIn, who: Engineer, session: SessionDep,
                  audit: AuditDep) -> RecipePublic:
    """Store the body as the next version (earlier versions are kept unchanged)."""
    stored = recipes.new_version(session, name, body.to_recipe(), who.name)
    audit.changed("recipe.new_version", {"name": name, "version": stored.version.version - 1},
                  {"name": name, "version": stored.version.version})
    return RecipePublic.of(stored)


@router.get("/{name}/versions")
def list_recipe_versions(name: str, _: Viewer, session: SessionDep) -> list[VersionSummary]:
    return [VersionSummary.model_validate(v) for v in recipes.list_versions(session, name)]


@router.get("/{name}/versions/{version}")
def get_recipe_version(name: str, version: IdPath, _: Viewer, session: SessionDep) -> RecipePublic:
    return RecipePublic.of(recipes.get_version(session, name, version))

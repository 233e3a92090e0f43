"""``/api/v1/production``: what the line produced over a time window, in total and per production order."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Final

from fastapi import APIRouter, Query
from fastapi.exceptions import RequestValidationError

from backend.api import API_PREFIX
from backend.db.base import utcnow
from backend.deps import Ctx, SessionDep, Viewer
from backend.schemas.production import OrderTotal, ProductionTotals
from backend.services import production, runs

router = APIRouter(prefix=f"{API_PREFIX}/production", tags=["runs"])
MAX_WINDOW: Final = dt.timedelta(days=366)
MAX_RUNS: Final = 10_000


def _utc(t: dt.datetime) -> dt.datetime:
    return t.replace(tzinfo=dt.UTC) if t.tzinfo is None else t.astimezone(dt.UTC)


@router.get("", summary="Wound length and yarn mass of the runs started in [from, to), in total and per order")
def get_production(_: Viewer, ctx: Ctx, session: SessionDep,
                   from_: Annotated[dt.datetime | None, Query(alias="from", description="runs started at or after "
                                                              "(UTC if no zone; default: 24 h before `to`)")] = None,
                   to: Annotated[dt.datetime | None, Query(description="runs started before (default: now)")] = None,
                   ) -> ProductionTotals:
    """Each run's production as on its record (GET /runs/{id}); runs still running count with what they have
    wound so far. At most 10 000 runs and 366 days per answer."""
    end = _utc(to) if to is not None else utcnow()
    start = _utc(from_) if from_ is not None else end - dt.timedelta(hours=24)
    problem = ("to", f"must be after from = {start.isoformat()}") if end <= start else \
        ("from", f"the window may be at most {MAX_WINDOW.days} days") if end - start > MAX_WINDOW else None
    if problem is not None:
        raise RequestValidationError([{"loc": ("query", problem[0]), "msg": problem[1], "type": "value_error",
                                       "input": (to if problem[0] == "to" else from_)}])
    rows, total = runs.list_runs(session, limit=MAX_RUNS, line_id=ctx.settings.line_id,
                                 where=runs.RunFilter(started_from=start, started_to=end), after_id=0)
    if total > MAX_RUNS:
        raise RequestValidationError([{"loc": ("query", "from"), "msg": f"{total} runs in the window; at most "
                                       f"{MAX_RUNS}: ask for a shorter one", "type": "value_error", "input": from_}])
    orders: dict[tuple[str | None, str | None], OrderTotal] = {}
    length = mass = 0.0
    for run in rows:
        made = production.of_run(session, run)["production"]
        length, mass = length + made["length_m"], mass + made["mass_g"]
        key = (run.order_id, run.lot_id)
        o = orders.setdefault(key, OrderTotal(order_id=run.order_id, lot_id=run.lot_id, runs=0, length_m=0.0,
                                              mass_g=0.0))
        o.runs, o.length_m, o.mass_g = o.runs + 1, round(o.length_m + made["length_m"], 4), \
            round(o.mass_g + made["mass_g"], 4)
    return ProductionTotals(from_=start, to=end, runs=len(rows), length_m=round(length, 4), mass_g=round(mass, 4),
                            orders=list(orders.values()))

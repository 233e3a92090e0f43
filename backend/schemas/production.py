from __future__ import annotations

import datetime as dt

from pydantic import BaseModel, ConfigDict, Field


class OrderTotal(BaseModel):
    order_id: str | None = Field(description="the production order (None: runs started without one)")
    lot_id: str | None
    runs: int
    length_m: float = Field(description="wound length [m]")
    mass_g: float = Field(description="yarn mass [g]")


class ProductionTotals(BaseModel):
    """``GET /production``: the runs started in [from, to)."""

    model_config = ConfigDict(populate_by_name=True)

    from_: dt.datetime = Field(alias="from", description="window start (UTC)")
    to: dt.datetime = Field(description="window end, excluded (UTC)")
    runs: int = Field(description="runs started in the window")
    length_m: float = Field(description="their wound length [m]")
    mass_g: float = Field(description="their yarn mass [g]")
    orders: list[OrderTotal] = Field(description="per (order, lot), in the order of their first run")

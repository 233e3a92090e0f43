"""The SQLite engine (backend/db/session.py): a connection stuck read-only is replaced, not kept."""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import event, exc, text

from backend.db.session import make_engine


def test_a_connection_opened_while_the_file_could_not_be_written_is_replaced_after_the_write_it_refused(
        tmp_path: Path) -> None:
    """SQLite opens a file it cannot write read-only and keeps that connection read-only after the file is
    writable again (seen after ``chattr -i``): without the replacement every later write on that pooled
    connection failed, minutes after the disk came back."""
    path = tmp_path / "r2r.db"
    engine = make_engine(f"sqlite:///{path}")
    with engine.begin() as conn:
        conn.execute(text("CREATE TABLE t (x INTEGER)"))
    engine.dispose()
    opened: list[str] = []

    @event.listens_for(engine, "do_connect")
    def first_one_read_only(dialect: Any, record: Any, cargs: Any, cparams: dict[str, Any]) -> Any:
        mode = "ro" if not opened else "rw"  # as SQLite opens the file while it is immutable, then after
        opened.append(mode)
        return sqlite3.connect(f"file:{path}?mode={mode}", uri=True, check_same_thread=False)

    with pytest.raises(exc.OperationalError, match="readonly database") as refused, engine.begin() as conn:
        conn.execute(text("INSERT INTO t VALUES (1)"))
    assert refused.value.connection_invalidated
    with engine.begin() as conn:  # the file is writable: the next connection is a fresh one
        conn.execute(text("INSERT INTO t VALUES (2)"))
        assert conn.execute(text("SELECT x FROM t")).scalars().all() == [2]
    assert opened == ["ro", "rw"]
    engine.dispose()

"""Engine and session factory built from the settings (never at import time).

SQLite gets WAL journaling (readers never block the writer), ``foreign_keys=ON`` (off by default in
SQLite) and a busy timeout so a concurrent writer waits instead of failing with "database is locked".

A SQLite connection opened while its file could not be written (read-only, immutable) stays read-only
after the file is writable again, and one that met an I/O error may not recover either: such an error
makes SQLAlchemy drop the pool's connections (``_sqlite_stale_connection``), so that the next request
opens fresh ones instead of failing on a stuck connection long after the disk came back.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import ExceptionContext, make_url
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import ConnectionPoolEntry

SQLITE_BUSY_TIMEOUT_MS = 5000
SQLITE_STALE_ERRORS = ("SQLITE_READONLY", "SQLITE_IOERR")
"""SQLite result codes (and their extended codes, ``SQLITE_IOERR_WRITE`` …) after which a connection is replaced."""


def _sqlite_pragmas(dbapi_conn: Any, record: ConnectionPoolEntry) -> None:
    # SQLAlchemy's recipe switches the driver to autocommit so PRAGMAs run outside a transaction;
    # ``sqlite3.Connection.autocommit`` exists only on Python ≥ 3.12. On 3.11 the legacy driver
    # mode never opens a transaction for PRAGMA statements, so nothing needs switching.
    has_autocommit = hasattr(dbapi_conn, "autocommit")
    if has_autocommit:
        previous = dbapi_conn.autocommit
        dbapi_conn.autocommit = True
    cur = dbapi_conn.cursor()
    try:
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
        if not _is_memory(dbapi_conn):
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")  # durable in WAL mode except on power loss
    finally:
        cur.close()
        if has_autocommit:
            dbapi_conn.autocommit = previous


def _sqlite_stale_connection(context: ExceptionContext) -> None:
    """Treat :data:`SQLITE_STALE_ERRORS` as a lost connection: SQLAlchemy invalidates the pool (the error is
    still raised to the caller)."""
    name = getattr(context.original_exception, "sqlite_errorname", "") or ""
    if name.startswith(SQLITE_STALE_ERRORS):
        context.is_disconnect = True


def _is_memory(dbapi_conn: Any) -> bool:
    rows = dbapi_conn.execute("PRAGMA database_list").fetchall()
    return any(r[1] == "main" and not r[2] for r in rows)


def url_kind(url: str) -> str:
    """The backend name of a SQLAlchemy URL (``sqlite``, ``postgresql``, ...)."""
    return make_url(url).get_backend_name()


def make_engine(url: str) -> Engine:
    """An engine for ``url``; SQLite URLs get the pragmas above and cross-thread connections."""
    if url_kind(url) != "sqlite":
        return create_engine(url, pool_pre_ping=True)
    engine = create_engine(url, connect_args={"check_same_thread": False,
                                              "timeout": SQLITE_BUSY_TIMEOUT_MS / 1000})
    event.listen(engine, "connect", _sqlite_pragmas)
    event.listen(engine, "handle_error", _sqlite_stale_connection)
    return engine


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)

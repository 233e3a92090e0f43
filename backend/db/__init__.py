"""Persistence: typed SQLAlchemy models, engine/session factory, Alembic migration runner."""

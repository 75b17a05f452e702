"""Relational storage: SQLAlchemy 2 models, engine/session factory, Alembic migrations (migrations/)."""

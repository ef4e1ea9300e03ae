"""Alembic environment: the URL comes from the caller (``atcbias.db.migrate``) or the settings."""

from __future__ import annotations

from alembic import context
from sqlalchemy import text

from atcbias.db.engine import get_engine, normalize_url
from atcbias.db.models import Base

config = context.config
target_metadata = Base.metadata

MIGRATION_LOCK = 7_341_905_215
"""PostgreSQL advisory lock id that serialises concurrent upgrades (API replicas, migrate service)."""


def _url() -> str:
    url = config.attributes.get("database_url")
    if not url:
        from atcbias.settings import Settings

        settings = Settings()
        settings.ensure_dirs()
        url = settings.effective_database_url
    return normalize_url(url)


def run_migrations_offline() -> None:
    context.configure(url=_url(), target_metadata=target_metadata, literal_binds=True, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    engine = get_engine(_url())
    with engine.connect() as connection:
        if connection.dialect.name == "postgresql":
            connection.execute(text("SELECT pg_advisory_lock(:k)"), {"k": MIGRATION_LOCK})
            connection.commit()
        try:
            context.configure(
                connection=connection, target_metadata=target_metadata, render_as_batch=True, compare_type=True
            )
            with context.begin_transaction():
                context.run_migrations()
            connection.commit()
        finally:
            if connection.dialect.name == "postgresql":
                connection.execute(text("SELECT pg_advisory_unlock(:k)"), {"k": MIGRATION_LOCK})
                connection.commit()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()

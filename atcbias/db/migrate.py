"""Apply the Alembic migrations of ``migrations/`` (``atcbias db upgrade`` and service start)."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config

import migrations
from atcbias.db.engine import normalize_url

SCRIPT_LOCATION = Path(migrations.__file__).resolve().parent
"""The ``migrations`` package (installed with the product, so a wheel install migrates as a checkout does)."""


def alembic_config(database_url: str) -> Config:
    """Alembic's configuration for ``database_url`` (no ``alembic.ini`` needed: that file only serves the
    ``alembic`` command run by hand in a checkout)."""
    cfg = Config()
    cfg.set_main_option("script_location", str(SCRIPT_LOCATION))
    cfg.set_main_option("path_separator", "os")
    cfg.attributes["database_url"] = normalize_url(database_url)
    return cfg


def upgrade(database_url: str, revision: str = "head") -> None:
    """Bring the database at ``database_url`` to ``revision`` (idempotent; concurrent callers on PostgreSQL
    are serialised by an advisory lock taken in ``migrations/env.py``)."""
    command.upgrade(alembic_config(database_url), revision)


def downgrade(database_url: str, revision: str) -> None:
    command.downgrade(alembic_config(database_url), revision)


def current_revision(database_url: str) -> str | None:
    from alembic.runtime.migration import MigrationContext

    from atcbias.db.engine import get_engine

    with get_engine(database_url).connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()

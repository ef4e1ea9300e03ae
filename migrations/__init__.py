"""Alembic migrations of the service database (applied by ``atcbias db upgrade`` / :mod:`atcbias.db.migrate`).

A package so that the migrations are installed with the product (a wheel install has no repository tree)."""

"""The FastAPI application (``uvicorn api.app:create_app --factory`` / ``atcbias api``)."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from starlette.concurrency import run_in_threadpool

from api.errors import install_error_handler
from api.guards import install_guards
from api.queue import make_client
from api.routes import health, jobs, recordings, results
from atcbias.db.engine import session_factory
from atcbias.settings import Settings, get_settings
from atcbias.storage import open_storage

log = logging.getLogger("atcbias.api")

DESCRIPTION = """Estimation and correction of ATC surveillance sensor biases.

Upload a recording (`POST /recordings`), start a job (`POST /jobs`), follow it (`GET /jobs/{id}`) and read the
bias tables (`GET /jobs/{id}/report`, `/sensors`, `/targets`, `/cells`, `/corrected/{table}`).
Every request except `/healthz` needs `Authorization: Bearer <api key>` (`atcbias keys create NAME`).
Errors: `{"error": {"code", "message", "details"}}`."""


def create_app(settings: Settings | None = None) -> FastAPI:
    """The API for ``settings`` (default: from the environment). Applies the migrations at start-up when
    ``ATCBIAS_AUTO_MIGRATE`` is on."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings.ensure_dirs()
        if settings.auto_migrate:
            from atcbias.db.migrate import upgrade

            await run_in_threadpool(upgrade, settings.effective_database_url)
        if settings.effective_broker_url.startswith("sqla+"):
            from atcbias.db.broker import ensure_broker_tables

            await run_in_threadpool(ensure_broker_tables, settings.effective_broker_url)
        yield

    app = FastAPI(title="atc-bias-estimator", version="0.1.0", description=DESCRIPTION, lifespan=lifespan)
    app.state.settings = settings
    app.state.sessions = session_factory(settings.effective_database_url)
    app.state.storage = open_storage(settings)
    app.state.celery = make_client(settings)
    install_error_handler(app)
    install_guards(app)
    for module in (recordings, jobs, results, health):
        app.include_router(module.router)
    return app

"""The FastAPI application (``uvicorn api.app:create_app --factory`` / ``atcbias api``).

Besides the routes of :mod:`api.routes`: the OpenAPI document of :mod:`api.openapi`, Swagger UI (``/docs``)
and ReDoc (``/redoc``) served with their assets from this process (no CDN: they work on an air-gapped
network), Prometheus metrics (``/metrics``, :mod:`api.metrics`), the access log, gzip for large responses
and, when ``ATCBIAS_CORS_ORIGINS`` is set, CORS for those origins.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.middleware.cors import CORSMiddleware
from fastapi.middleware.gzip import GZipMiddleware
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool

from api.errors import ApiError, install_error_handler
from api.guards import install_guards
from api.logs import configure_logging
from api.metrics import Metrics, RequestObserver, render
from api.openapi import build_openapi
from api.queue import make_client
from api.routes import health, history, jobs, recordings, results
from api.upload_check import ParseSlots
from atcbias.db.engine import session_factory
from atcbias.enums import ErrorCode
from atcbias.settings import Settings, get_settings
from atcbias.storage import open_storage

log = logging.getLogger("atcbias.api")

VERSION = "0.1.0"
ASSETS_URL = "/static/docs"
"""Where the Swagger UI and ReDoc files are served (from the ``fastapi-offline`` package)."""
EXPOSED_HEADERS = ["Location", "X-Total-Count", "Link", "Retry-After", "Content-Disposition"]

DESCRIPTION = """Estimation and correction of ATC surveillance sensor biases.

Upload a recording (`POST /recordings`), start a job (`POST /jobs`), follow it (`GET /jobs/{id}`) and read the
bias tables (`GET /jobs/{id}/report`, `/sensors`, `/targets`, `/cells`, `/corrected/{table}`); a sensor's biases
across recordings, with change alerts: `GET /sensors/{sensor}/history` (and `history.html`).
Every request except `/healthz` and `/metrics` needs `Authorization: Bearer <api key>`
(`atcbias keys create NAME`; *Authorize* above). Errors: `{"error": {"code", "message", "details"}}`.
The meaning of every field, the formats and the error codes: the project's `docs/` folder."""


def docs_assets() -> Path | None:
    """The folder of Swagger UI's and ReDoc's files, or None when ``fastapi-offline`` is not installed."""
    try:
        import fastapi_offline
    except ImportError:
        return None
    folder = Path(fastapi_offline.__file__).parent / "static"
    return folder if (folder / "swagger-ui-bundle.js").is_file() else None


def _missing(package: str, what: str) -> ApiError:
    return ApiError(
        ErrorCode.service_unavailable,
        f"{what} needs the Python package {package!r} (part of the "
        "[service] extra); install it, e.g. pip install 'atc-bias-estimator[service]'",
        {"package": package},
    )


def _add_docs(app: FastAPI) -> None:
    assets = docs_assets()
    if assets is not None:
        app.mount(ASSETS_URL, StaticFiles(directory=assets), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def swagger_ui(request: Request) -> HTMLResponse:
        if assets is None:
            raise _missing("fastapi-offline", "/docs")
        root = request.scope.get("root_path", "")
        return get_swagger_ui_html(
            openapi_url=f"{root}/openapi.json",
            title=f"{app.title} — API",
            swagger_js_url=f"{root}{ASSETS_URL}/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{ASSETS_URL}/swagger-ui.css",
            swagger_favicon_url=f"{root}{ASSETS_URL}/favicon.png",
            swagger_ui_parameters={"persistAuthorization": True},
        )

    @app.get("/redoc", include_in_schema=False)
    async def redoc(request: Request) -> HTMLResponse:
        if assets is None:
            raise _missing("fastapi-offline", "/redoc")
        root = request.scope.get("root_path", "")
        return get_redoc_html(
            openapi_url=f"{root}/openapi.json",
            title=f"{app.title} — API",
            redoc_js_url=f"{root}{ASSETS_URL}/redoc.standalone.js",
            redoc_favicon_url=f"{root}{ASSETS_URL}/favicon.png",
            with_google_fonts=False,
        )


def _add_metrics(app: FastAPI, metrics: Metrics) -> None:
    @app.get(
        "/metrics",
        tags=["health"],
        summary="Prometheus metrics (no API key)",
        response_class=Response,
        responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text exposition format"}},
    )
    async def get_metrics() -> Response:
        try:
            body, content_type = await run_in_threadpool(render, metrics)
        except ImportError:
            raise _missing("prometheus_client", "/metrics") from None
        return Response(body, media_type=content_type)


def create_app(settings: Settings | None = None) -> FastAPI:
    """The API for ``settings`` (default: from the environment). Applies the migrations at start-up when
    ``ATCBIAS_AUTO_MIGRATE`` is on."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if settings.log_format == "json" or not logging.getLogger().handlers:
            configure_logging(settings.log_level, settings.log_format)
        settings.ensure_dirs()
        if settings.auto_migrate:
            from atcbias.db.migrate import upgrade

            await run_in_threadpool(upgrade, settings.effective_database_url)
        if settings.effective_broker_url.startswith("sqla+"):
            from atcbias.db.broker import ensure_broker_tables

            await run_in_threadpool(ensure_broker_tables, settings.effective_broker_url)
        yield

    app = FastAPI(
        title="atc-bias-estimator",
        version=VERSION,
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.sessions = session_factory(settings.effective_database_url)
    app.state.storage = open_storage(settings)
    app.state.celery = make_client(settings)
    app.state.metrics = metrics = Metrics(app.state.sessions)
    app.state.parse_slots = metrics.parse_slots = ParseSlots(settings.max_concurrent_parses)
    install_error_handler(app)
    install_guards(app)
    for module in (recordings, jobs, results, history, health):
        app.include_router(module.router)
    if settings.metrics_enabled:
        _add_metrics(app, metrics)
    _add_docs(app)

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = build_openapi(app)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    app.add_middleware(GZipMiddleware, minimum_size=settings.gzip_min_bytes)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["*"],
            allow_headers=["Authorization", "Content-Type"],
            expose_headers=EXPOSED_HEADERS,
        )
    app.add_middleware(RequestObserver, metrics=metrics, access_log=settings.access_log)
    return app

"""The API's thin Celery client (it sends tasks by NAME: the API never imports the worker code) and the
reachability checks of the broker and the result backend for ``/healthz``."""

from __future__ import annotations

from functools import lru_cache

from celery import Celery
from sqlalchemy import Engine, create_engine, text

from atcbias.db.engine import normalize_url
from atcbias.settings import TASK_ADVANCE_JOB, Settings

TIMEOUT_S = 3.0


def make_client(settings: Settings) -> Celery:
    app = Celery("atcbias-api", set_as_current=False)
    app.conf.update(settings.celery_config())
    return app


def enqueue_job(client: Celery, *, job_id: str, token: int) -> None:
    """Ask the workers to start job ``job_id`` (``token``: its dispatch count)."""
    client.send_task(
        TASK_ADVANCE_JOB,
        args=[job_id, token],
        ignore_result=True,
        retry=True,
        retry_policy={"max_retries": 2, "interval_start": 0.2, "interval_step": 0.5},
    )


@lru_cache(maxsize=8)
def _plain_engine(url: str) -> Engine:
    """An engine for probing a database that belongs to Celery/kombu (no service-specific settings on it)."""
    return create_engine(normalize_url(url), pool_pre_ping=True)


def check_url(url: str) -> None:
    """Raise if the broker / result backend at ``url`` cannot be reached (Redis: PING; SQL transports and
    the database backend: ``SELECT 1``; anything else: a kombu connection)."""
    if url.startswith(("redis://", "rediss://")):
        import redis

        client = redis.Redis.from_url(url, socket_connect_timeout=TIMEOUT_S, socket_timeout=TIMEOUT_S)
        try:
            client.ping()
        finally:
            client.close()
        return
    for prefix in ("sqla+", "db+"):
        if url.startswith(prefix):
            with _plain_engine(url[len(prefix) :]).connect() as conn:
                conn.execute(text("SELECT 1"))
            return
    from kombu import Connection

    with Connection(url, connect_timeout=TIMEOUT_S) as conn:
        conn.ensure_connection(max_retries=1, timeout=TIMEOUT_S)

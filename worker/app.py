"""The worker's Celery app (``celery -A worker.app worker`` / ``atcbias worker``).

Configured from :class:`atcbias.settings.Settings` (same broker and result backend as the API's client app):
late acknowledgement, one message prefetched per process, messages of a process that died are rejected
back to the queue. The main process of every worker also runs the sweep (:mod:`worker.sweeper`) that
dispatches lost jobs again.
"""

from __future__ import annotations

import logging

from celery import Celery, signals

from atcbias.settings import get_settings

log = logging.getLogger("atcbias.worker")


def make_app() -> Celery:
    settings = get_settings()
    settings.ensure_dirs()
    app = Celery("atcbias-worker")
    app.conf.update(settings.celery_config())
    app.conf.update(
        include=["worker.tasks"], worker_concurrency=settings.worker_concurrency, worker_pool=settings.worker_pool
    )
    return app


app = make_app()


@signals.worker_ready.connect
def _start_sweeper(sender: object = None, **_kwargs: object) -> None:
    from worker.sweeper import start_sweeper

    start_sweeper(app)


@signals.worker_shutting_down.connect
def _stop_sweeper(**_kwargs: object) -> None:
    from worker.sweeper import stop_sweeper

    stop_sweeper()

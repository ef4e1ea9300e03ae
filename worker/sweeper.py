"""Recovery of lost jobs: a thread in every worker's main process looks for queued/running jobs whose
heartbeat is older than ``ATCBIAS_STALE_AFTER_S`` (no worker has touched them: the worker running them was
killed, or their messages were lost with it) and sends each a resume message. Resuming is idempotent: the
stored state and parts are reused and only what is missing is computed again.

While messages wait in the task queue, a job may simply be waiting its turn (more work than workers): then
only a job silent for ``BUSY_QUEUE_FACTOR`` times as long is taken as lost, so that a long queue is not
flooded with duplicate dispatches (they would be harmless no-ops, but each costs a message).

The same thread expires old task results of a database result backend once an hour (Redis expires them by
itself; Celery's own cleanup task would need ``celery beat``)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from datetime import timedelta

from celery import Celery

from atcbias.db import access
from atcbias.settings import TASK_ADVANCE_JOB
from worker.runtime import Runtime, get_runtime

log = logging.getLogger("atcbias.worker")

CLEANUP_INTERVAL_S = 3600.0
BUSY_QUEUE_FACTOR = 10.0
_STOP = threading.Event()
_THREAD: threading.Thread | None = None


def sweep_once(rt: Runtime, send: Callable[[str, int], None], queued_messages: int = 0) -> list[str]:
    """Claim the lost jobs (one transaction) and ``send(job_id, token)`` a resume message for each;
    ``queued_messages``: messages waiting in the task queue now."""
    stale_after = rt.settings.stale_after_s * (BUSY_QUEUE_FACTOR if queued_messages else 1.0)
    with rt.session() as s:
        claimed = access.claim_stale_jobs(s, stale_after=timedelta(seconds=stale_after))
    for job_id, token in claimed:
        log.warning("job %s: no heartbeat for %.0f s, dispatching it again (dispatch %d)", job_id, stale_after, token)
        send(job_id, token)
    return [job_id for job_id, _ in claimed]


def queue_depth(app: Celery, queue: str) -> int:
    """Messages waiting in ``queue`` (0 when the broker has not created it yet)."""
    from kombu.exceptions import ChannelError

    with app.connection_for_read() as conn:
        try:
            return int(conn.default_channel.queue_declare(queue=queue, passive=True).message_count)
        except ChannelError:
            return 0


def _loop(app: Celery) -> None:
    rt = get_runtime()

    def send(job_id: str, token: int) -> None:
        app.send_task(TASK_ADVANCE_JOB, args=[job_id, token], ignore_result=True)

    database_backend = rt.settings.effective_result_backend.startswith("db+")
    next_cleanup = time.monotonic()
    while not _STOP.is_set():
        try:
            sweep_once(rt, send, queue_depth(app, rt.settings.queue))
        except Exception:  # database or broker briefly away: the next round tries again
            log.exception("sweep for lost jobs failed")
        if database_backend and time.monotonic() >= next_cleanup:
            next_cleanup = time.monotonic() + CLEANUP_INTERVAL_S
            try:
                app.backend.cleanup()
            except Exception:
                log.exception("expiring old task results failed")
        _STOP.wait(rt.settings.sweep_interval_s)


def start_sweeper(app: Celery) -> None:
    global _THREAD
    if _THREAD is not None and _THREAD.is_alive():
        return
    _STOP.clear()
    _THREAD = threading.Thread(target=_loop, args=(app,), name="atcbias-sweeper", daemon=True)
    _THREAD.start()


def stop_sweeper() -> None:
    _STOP.set()

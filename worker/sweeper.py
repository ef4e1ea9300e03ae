"""Recovery of lost jobs: a thread in every worker's main process, every ``ATCBIAS_SWEEP_INTERVAL_S``.

- **A pool process of this worker died** (``kill -9``, the OOM killer): the jobs it last stamped
  (``jobs.worker = <host>:<pid>``) are dispatched again at once, without waiting for their heartbeat to
  go stale.
- A job whose worker process died ``ATCBIAS_MAX_WORKER_LOSSES`` times fails (``worker_lost``): a recording
  that drives every worker out of memory is not handed from one victim to the next for ever.
- **Silent jobs**: queued/running jobs whose heartbeat is older than ``ATCBIAS_STALE_AFTER_S`` (no worker
  touched them: the worker running them was killed, or their messages were lost with it) get a resume
  message. While messages wait in the task queue *and some worker is working* (a job was stamped within
  ``ATCBIAS_STALE_AFTER_S``), a job may simply be waiting its turn: then only one silent for
  ``BUSY_QUEUE_FACTOR`` times as long is taken as lost, so that a long queue is not flooded with duplicate
  dispatches. When nobody works at all, waiting messages are no excuse: the bound is ``stale_after_s``.

Resuming is idempotent: the stored state and parts are reused and only what is missing is computed again.

The same thread stamps the worker's sign of life (``worker_beats``, removed at a clean shutdown), by which
``/healthz`` tells a dead or frozen worker from an idle one, and removes old scratch folders
(``<data_dir>/tmp``, left by a worker killed while writing the corrected tables) and expires old task results of
a database result backend once an hour (Redis expires them by itself; Celery's own cleanup task would need
``celery beat``)."""

from __future__ import annotations

import logging
import os
import shutil
import threading
import time
from collections.abc import Callable, Iterable
from datetime import timedelta
from pathlib import Path

from celery import Celery

from atcbias.db import access
from atcbias.procs import children, worker_name
from atcbias.settings import TASK_ADVANCE_JOB
from worker.runtime import Runtime, get_runtime

log = logging.getLogger("atcbias.worker")

CLEANUP_INTERVAL_S = 3600.0
FORGET_WORKERS_AFTER = timedelta(days=7)
"""Signs of life older than this (workers killed long ago) are removed in the hourly clean-up."""
BUSY_QUEUE_FACTOR = 10.0
_STOP = threading.Event()
_THREAD: threading.Thread | None = None


def stale_limit(rt: Runtime, queued_messages: int, last_heartbeat_s: float | None) -> float:
    """Seconds of silence after which an active job is taken as lost (module docstring)."""
    working = last_heartbeat_s is not None and last_heartbeat_s < rt.settings.stale_after_s
    return rt.settings.stale_after_s * (BUSY_QUEUE_FACTOR if queued_messages and working else 1.0)


def sweep_once(rt: Runtime, send: Callable[[str, int], None], queued_messages: int = 0) -> list[str]:
    """Claim the lost jobs (one transaction) and ``send(job_id, token)`` a resume message for each;
    ``queued_messages``: messages waiting in the task queue now."""
    with rt.session() as s:
        stale_after = stale_limit(rt, queued_messages, access.work_health(s).last_heartbeat_s)
        claimed = access.claim_stale_jobs(s, stale_after=timedelta(seconds=stale_after))
    for job_id, token in claimed:
        log.warning("job %s: no heartbeat for %.0f s, dispatching it again (dispatch %d)", job_id, stale_after, token)
        send(job_id, token)
    return [job_id for job_id, _ in claimed]


def redispatch_jobs_of(rt: Runtime, send: Callable[[str, int], None], dead_workers: Iterable[str]) -> list[str]:
    """Dispatch again, now, the active jobs last stamped by processes known to be dead; a job that has lost
    ``ATCBIAS_MAX_WORKER_LOSSES`` workers fails (``worker_lost``) instead."""
    names = sorted(set(dead_workers))
    with rt.session() as s:
        claimed = access.claim_jobs_of_dead_workers(s, workers=names, max_losses=rt.settings.max_worker_losses)
    for job_id, token in claimed:
        log.warning(
            "job %s: its worker process died (%s), dispatching it again (dispatch %d)", job_id, ", ".join(names), token
        )
        send(job_id, token)
    return [job_id for job_id, _ in claimed]


class PoolWatch:
    """The pool processes of this worker between two looks; :meth:`gone` names those that died since."""

    def __init__(self, pid: int | None = None) -> None:
        self.pid = os.getpid() if pid is None else pid
        self.seen = children(self.pid)

    def gone(self) -> list[str]:
        now = children(self.pid)
        dead, self.seen = self.seen - now, now
        return [worker_name(p) for p in sorted(dead)]


def remove_old_scratch(root: Path, max_age_s: float) -> int:
    """Remove entries of ``root`` untouched for ``max_age_s`` (scratch of a worker killed mid-write)."""
    if not root.is_dir():
        return 0
    removed = 0
    for entry in root.iterdir():
        try:
            if time.time() - entry.stat().st_mtime <= max_age_s:
                continue
            if entry.is_dir():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)
            removed += 1
        except FileNotFoundError:
            continue
    return removed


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
    pool = PoolWatch()
    me = worker_name()
    while not _STOP.is_set():
        try:
            with rt.session() as s:
                access.beat_worker(s, name=me)
        except Exception:
            log.exception("stamping this worker's sign of life failed")
        try:
            dead = pool.gone()
            if dead:
                log.error("pool process(es) %s of this worker died", ", ".join(dead))
                redispatch_jobs_of(rt, send, dead)
            sweep_once(rt, send, queue_depth(app, rt.settings.queue))
        except Exception:  # database or broker briefly away: the next round tries again
            log.exception("sweep for lost jobs failed")
        if time.monotonic() >= next_cleanup:
            next_cleanup = time.monotonic() + CLEANUP_INTERVAL_S
            try:
                remove_old_scratch(rt.settings.data_path / "tmp", rt.settings.staging_max_age_s)
                with rt.session() as s:
                    access.prune_worker_beats(s, older_than=FORGET_WORKERS_AFTER)
                if database_backend:
                    app.backend.cleanup()
            except Exception:
                log.exception("expiring old task results / scratch folders failed")
        _STOP.wait(rt.settings.sweep_interval_s)
    try:  # a clean shutdown: a stopped worker is not a dead one
        with rt.session() as s:
            access.forget_worker(s, name=me)
    except Exception:
        log.exception("removing this worker's sign of life failed")


def start_sweeper(app: Celery) -> None:
    global _THREAD
    if _THREAD is not None and _THREAD.is_alive():
        return
    _STOP.clear()
    _THREAD = threading.Thread(target=_loop, args=(app,), name="atcbias-sweeper", daemon=True)
    _THREAD.start()


def stop_sweeper(timeout_s: float = 5.0) -> None:
    """End the sweeper thread and wait (at most ``timeout_s``) for it to remove the worker's sign of life."""
    _STOP.set()
    if _THREAD is not None and _THREAD is not threading.current_thread():
        _THREAD.join(timeout_s)

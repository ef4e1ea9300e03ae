"""Celery tasks: thin wrappers around :mod:`worker.jobs`.

Per iteration a chord: a group of ``atcbias.track_pass`` tasks (one per track chunk, spread over all workers)
whose callback ``atcbias.fuse`` stores the next state and dispatches the next iteration or ``atcbias.finish``.
A recording of several association windows is prepared the same way first: per association round a chord of
``atcbias.associate_window`` tasks whose callback ``atcbias.prepare_round`` runs the round's serial step
(:mod:`worker.preparation`). The conclusion, after the last fuse, is a chord too: ``atcbias.conclude_part`` tasks
(the report, each corrected table: :mod:`worker.conclusion`) whose callback ``atcbias.finish`` stores the results.

Failures: transient ones (database, broker, storage connection) are retried with exponential backoff
(``ATCBIAS_TASK_MAX_RETRIES``, ``ATCBIAS_TASK_RETRY_BACKOFF_S``); anything else, or a transient failure after
the last retry, fails the job with ``error = {code, message}``. Every step is idempotent, so a message
delivered twice (late acknowledgement, redelivery after a lost worker) changes nothing.

Each task logs (level info) its seconds and the peak resident memory of its process so far, saying when the
task raised it: the steps that set a worker's memory can be read from its log (``ATCBIAS_LOG_LEVEL=info``).
"""

from __future__ import annotations

import errno
import logging
import os
import resource
import time
from collections.abc import Callable
from typing import Any

import kombu.exceptions
import sqlalchemy.exc
from celery import Task, chord

from atcbias.enums import ErrorCode
from atcbias.procs import vm_kib
from atcbias.settings import TASK_ADVANCE_JOB
from atcbias.storage import StorageError
from worker import conclusion, jobs, preparation
from worker.app import app
from worker.runtime import get_runtime

log = logging.getLogger("atcbias.worker")

CHORD_UNLOCK_MAX_RETRIES = 6 * 3600
"""Result backends without native chords poll the chord once a second: give up after about six hours."""


def _transient_errors() -> tuple[type[BaseException], ...]:
    errors: list[type[BaseException]] = [
        sqlalchemy.exc.OperationalError,
        sqlalchemy.exc.InterfaceError,
        kombu.exceptions.OperationalError,
        ConnectionError,
        TimeoutError,
    ]
    try:
        import botocore.exceptions

        errors += [botocore.exceptions.ConnectionError, botocore.exceptions.HTTPClientError]
    except ImportError:  # boto3 is the optional [s3] extra: no S3 storage, no S3 errors
        pass
    return tuple(errors)


TRANSIENT = _transient_errors()


def error_code(exc: BaseException) -> ErrorCode:
    """The job error code for a permanent failure."""
    from recording import RecordingError

    if isinstance(exc, RecordingError):
        return ErrorCode.invalid_recording
    if isinstance(exc, StorageError) or isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return ErrorCode.storage_error
    if isinstance(exc, (ValueError, ArithmeticError)):
        return ErrorCode.estimation_failed
    return ErrorCode.internal_error


def failure_message(exc: BaseException) -> str:
    """The job error message for a permanent failure."""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"the storage is full ({exc.strerror or exc}); free space and start the job again"
    return f"{type(exc).__name__}: {exc}"


def peak_rss_gb() -> float:
    """Peak resident memory of this process so far, GB: its ``VmHWM`` (:func:`atcbias.procs.vm_kib`, the
    high-water mark of its own memory: after ``exec`` it starts afresh, where ``ru_maxrss`` carries the size of
    the process that started it), else ``ru_maxrss`` (kB; no ``/proc``)."""
    return (vm_kib(os.getpid(), "VmHWM") or resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) / 1e6


def resident_gb() -> float:
    """Resident memory of this process now, GB (its ``VmRSS``; 0 where there is no ``/proc``)."""
    return vm_kib(os.getpid(), "VmRSS") / 1e6


def _run(task: Any, job_id: str, step: Callable[[], Any]) -> Any:
    """Run one step; retry transient failures with backoff, record permanent ones in the job. Logs the step's
    seconds and the process's peak resident memory (module docstring)."""
    rt = get_runtime()
    t0, before, start = time.perf_counter(), peak_rss_gb(), resident_gb()
    try:
        result = step()
        after = peak_rss_gb()
        log.info(
            "job %s: %s%s in %.1f s; process peak memory %.2f GB%s",
            job_id,
            task.name,
            "".join(f" {a}" for a in task.request.args[1:]) if task.request.args else "",
            time.perf_counter() - t0,
            after,
            f" (raised from {before:.2f} GB; {start:.2f} GB resident at the start)" if after >= before + 0.01 else "",
        )
        return result
    except TRANSIENT as exc:
        retries = task.request.retries
        if retries < rt.settings.task_max_retries:
            countdown = min(rt.settings.task_retry_backoff_s * 2**retries, 300.0)
            log.warning(
                "job %s: %s failed transiently (%r); retry %d in %.1f s", job_id, task.name, exc, retries + 1, countdown
            )
            raise task.retry(exc=exc, countdown=countdown, max_retries=rt.settings.task_max_retries) from exc
        log.exception("job %s: %s failed after %d retries", job_id, task.name, retries)
        jobs.fail(
            rt, job_id, code=ErrorCode.worker_error, message=f"{task.name} failed after {retries} retries: {exc!r}"
        )
    except LookupError as exc:
        log.warning("job %s: %s skipped: %s", job_id, task.name, exc)  # job or recording deleted meanwhile
    except Exception as exc:
        log.exception("job %s: %s failed", job_id, task.name)
        jobs.fail(rt, job_id, code=error_code(exc), message=failure_message(exc))
    return None


def dispatch(nxt: jobs.Next | None) -> None:
    """Send the tasks of the next step."""
    if nxt is None:
        return
    if nxt.kind == "associate":
        windows = [associate_window.si(nxt.job_id, nxt.round, k) for k in nxt.chunks]
        chord(windows, prepare_round.si(nxt.job_id, nxt.round)).apply_async(max_retries=CHORD_UNLOCK_MAX_RETRIES)
    elif nxt.kind == "prepare":
        prepare_round.delay(nxt.job_id, nxt.round)
    elif nxt.kind == "iterate":
        header = [track_pass.si(nxt.job_id, nxt.iteration, k) for k in nxt.chunks]
        chord(header, fuse.si(nxt.job_id, nxt.iteration)).apply_async(max_retries=CHORD_UNLOCK_MAX_RETRIES)
    elif nxt.kind == "fuse":
        fuse.delay(nxt.job_id, nxt.iteration)
    elif nxt.kind == "conclude":
        parts = [conclude_part.si(nxt.job_id, nxt.iteration, k) for k in nxt.chunks]
        chord(parts, finish.si(nxt.job_id, nxt.iteration)).apply_async(max_retries=CHORD_UNLOCK_MAX_RETRIES)
    else:
        finish.delay(nxt.job_id, nxt.iteration)


@app.task(name=TASK_ADVANCE_JOB, bind=True, ignore_result=True)
def advance_job(self: Task, job_id: str, token: int | None = None) -> None:
    """Start a queued job / resume a lost one (sent by the API and by the sweep)."""
    dispatch(_run(self, job_id, lambda: jobs.advance(get_runtime(), job_id, token)))


@app.task(name="atcbias.associate_window", bind=True)
def associate_window(self: Task, job_id: str, round_: int, window: int) -> bool:
    """One association window of one preparation round."""
    return bool(_run(self, job_id, lambda: preparation.associate_window(get_runtime(), job_id, round_, window)))


@app.task(name="atcbias.prepare_round", bind=True, ignore_result=True)
def prepare_round(self: Task, job_id: str, round_: int) -> None:
    """The serial step of a preparation round, then its next round or the first pass."""
    dispatch(_run(self, job_id, lambda: preparation.prepare_round(get_runtime(), job_id, round_)))


@app.task(name="atcbias.track_pass", bind=True)
def track_pass(self: Task, job_id: str, iteration: int, chunk: int) -> bool:
    """One track chunk of one iteration."""
    return bool(_run(self, job_id, lambda: jobs.run_chunk(get_runtime(), job_id, iteration, chunk)))


@app.task(name="atcbias.fuse", bind=True, ignore_result=True)
def fuse(self: Task, job_id: str, iteration: int) -> None:
    """Fuse an iteration's parts, then dispatch the next iteration or the finish."""
    dispatch(_run(self, job_id, lambda: jobs.fuse_iteration(get_runtime(), job_id, iteration)))


@app.task(name="atcbias.conclude_part", bind=True)
def conclude_part(self: Task, job_id: str, iteration: int, part: int) -> bool:
    """One part of a job's conclusion: its report, or one corrected table."""
    return bool(_run(self, job_id, lambda: conclusion.conclude_part(get_runtime(), job_id, iteration, part)))


@app.task(name="atcbias.finish", bind=True, ignore_result=True)
def finish(self: Task, job_id: str, iteration: int) -> bool:
    """Report, corrected tables, results; the job succeeds."""
    return bool(_run(self, job_id, lambda: jobs.finish(get_runtime(), job_id, iteration)))

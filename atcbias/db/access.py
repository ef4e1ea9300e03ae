"""Data-access functions (keyword-only arguments). Each runs inside the caller's session/transaction;
the caller commits. Functions named ``lock_*`` take the row lock (``SELECT ... FOR UPDATE``; on SQLite the
immediate transaction already holds the database write lock)."""

from __future__ import annotations

import hashlib
import hmac
import secrets
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any, TypeVar, cast

from sqlalchemy import ColumnElement, CursorResult, Select, case, delete, func, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session
from sqlalchemy.sql.dml import Insert

from atcbias.db.models import (
    STATE_CHUNK,
    ApiKey,
    Job,
    JobArtifact,
    JobReport,
    RecordingRow,
    WorkerBeat,
    is_id,
    new_id,
    utcnow,
)
from atcbias.enums import ACTIVE, TRANSITIONS, ErrorCode, JobStatus

KEY_PREFIX = "atc"
Row = TypeVar("Row", RecordingRow, Job)


class InvalidTransition(Exception):
    """A job state change that the state machine does not allow."""

    def __init__(self, job_id: str, current: JobStatus, wanted: JobStatus) -> None:
        super().__init__(f"job {job_id}: cannot go from {current} to {wanted}")
        self.job_id, self.current, self.wanted = job_id, current, wanted


def _page(
    session: Session, stmt: Select[Row], *conds: ColumnElement[bool], limit: int, offset: int
) -> tuple[Sequence[Row], int]:
    """Rows ``offset .. offset + limit - 1`` of ``stmt`` filtered by ``conds`` (ordered by the caller), and the
    total count of the filtered rows."""
    stmt = stmt.where(*conds)
    total = session.scalar(select(func.count()).select_from(stmt.order_by(None).subquery())) or 0
    return session.scalars(stmt.limit(limit).offset(offset)).all(), int(total)


# --------------------------------------------------------------------------------------------------
# API keys
# --------------------------------------------------------------------------------------------------


def _hash_secret(secret: str) -> str:
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


def create_api_key(session: Session, *, name: str) -> tuple[ApiKey, str]:
    """A new key named ``name``; returns the row and the key text ``atc_<id>_<secret>`` (shown once:
    only the SHA-256 of the 256-bit random secret is stored)."""
    name = name.strip()
    if not name:
        raise ValueError("an API key needs a non-empty name")
    secret = secrets.token_urlsafe(32)
    row = ApiKey(id=new_id(), name=name, secret_hash=_hash_secret(secret), created_at=utcnow())
    session.add(row)
    session.flush()
    return row, f"{KEY_PREFIX}_{row.id}_{secret}"


def authenticate_api_key(session: Session, *, token: str) -> ApiKey | None:
    """The key row that ``token`` belongs to, or None (unknown id or wrong secret; constant-time compare).
    A revoked key is returned as is: the caller decides (403)."""
    parts = token.strip().split("_", 2)
    if len(parts) != 3 or parts[0] != KEY_PREFIX or not is_id(parts[1]):
        return None
    row = session.get(ApiKey, parts[1])
    expected = row.secret_hash if row is not None else _hash_secret("")
    ok = hmac.compare_digest(expected, _hash_secret(parts[2]))
    return row if (row is not None and ok) else None


def list_api_keys(session: Session) -> Sequence[ApiKey]:
    return session.scalars(select(ApiKey).order_by(ApiKey.created_at)).all()


def revoke_api_key(session: Session, *, key_id: str) -> ApiKey | None:
    row = session.get(ApiKey, key_id)
    if row is not None and row.revoked_at is None:
        row.revoked_at = utcnow()
    return row


# --------------------------------------------------------------------------------------------------
# Recordings
# --------------------------------------------------------------------------------------------------


def create_recording(
    session: Session,
    *,
    recording_id: str,
    api_key_id: str,
    storage_prefix: str,
    sensors_key: str,
    file_keys: list[dict[str, Any]],
    sensors: list[str],
    tables: dict[str, int],
    total_bytes: int,
    ingest: dict[str, Any] | None = None,
) -> RecordingRow:
    row = RecordingRow(
        id=recording_id,
        api_key_id=api_key_id,
        created_at=utcnow(),
        storage_prefix=storage_prefix,
        sensors_key=sensors_key,
        file_keys=file_keys,
        sensors=list(sensors),
        tables=dict(tables),
        total_bytes=int(total_bytes),
        ingest=ingest,
    )
    session.add(row)
    session.flush()
    return row


def get_recording(session: Session, *, recording_id: str, api_key_id: str | None) -> RecordingRow | None:
    """The recording, or None when it does not exist or belongs to another key (``api_key_id=None``: any)."""
    stmt = select(RecordingRow).where(RecordingRow.id == recording_id)
    if api_key_id is not None:
        stmt = stmt.where(RecordingRow.api_key_id == api_key_id)
    return session.scalars(stmt).one_or_none()


def list_recordings(
    session: Session, *, api_key_id: str, limit: int, offset: int
) -> tuple[Sequence[RecordingRow], int]:
    """One page of the key's recordings, newest first, and the total count."""
    newest_first = select(RecordingRow).order_by(RecordingRow.created_at.desc(), RecordingRow.id.desc())
    return _page(session, newest_first, RecordingRow.api_key_id == api_key_id, limit=limit, offset=offset)


def delete_recording(session: Session, *, recording_id: str, api_key_id: str) -> list[str] | None:
    """Delete the recording with its jobs, artifacts and results (database cascade); returns the ids of the
    deleted jobs (their stored files are the caller's to remove), or None when not found."""
    row = get_recording(session, recording_id=recording_id, api_key_id=api_key_id)
    if row is None:
        return None
    job_ids = list(session.scalars(select(Job.id).where(Job.recording_id == recording_id)))
    session.execute(delete(RecordingRow).where(RecordingRow.id == recording_id))
    session.expunge(row)
    return job_ids


# --------------------------------------------------------------------------------------------------
# Jobs
# --------------------------------------------------------------------------------------------------


def create_job(session: Session, *, api_key_id: str, recording_id: str, options: dict[str, Any], chunks: int) -> Job:
    now = utcnow()
    job = Job(
        id=new_id(),
        api_key_id=api_key_id,
        recording_id=recording_id,
        status=JobStatus.queued,
        options=dict(options),
        chunks=int(chunks),
        iteration=0,
        progress=0.0,
        created_at=now,
        heartbeat_at=now,
        dispatches=1,
    )
    session.add(job)
    session.flush()
    return job


def get_job(session: Session, *, job_id: str, api_key_id: str | None) -> Job | None:
    stmt = select(Job).where(Job.id == job_id)
    if api_key_id is not None:
        stmt = stmt.where(Job.api_key_id == api_key_id)
    return session.scalars(stmt).one_or_none()


def lock_job(session: Session, *, job_id: str, api_key_id: str | None = None) -> Job | None:
    """The job row, locked for the rest of the transaction (``SELECT ... FOR UPDATE``)."""
    stmt = select(Job).where(Job.id == job_id).with_for_update().execution_options(populate_existing=True)
    if api_key_id is not None:
        stmt = stmt.where(Job.api_key_id == api_key_id)
    return session.scalars(stmt).one_or_none()


def list_jobs(
    session: Session,
    *,
    api_key_id: str,
    limit: int,
    offset: int,
    recording_id: str | None = None,
    status: JobStatus | None = None,
) -> tuple[Sequence[Job], int]:
    """One page of the key's jobs, newest first, and the total count."""
    conds = [Job.api_key_id == api_key_id]
    if recording_id is not None:
        conds.append(Job.recording_id == recording_id)
    if status is not None:
        conds.append(Job.status == status)
    newest_first = select(Job).order_by(Job.created_at.desc(), Job.id.desc())
    return _page(session, newest_first, *conds, limit=limit, offset=offset)


def count_active_jobs(session: Session, *, api_key_id: str) -> int:
    return int(
        session.scalar(
            select(func.count()).select_from(Job).where(Job.api_key_id == api_key_id, Job.status.in_(ACTIVE))
        )
        or 0
    )


def transition_job(job: Job, *, to: JobStatus, **changes: Any) -> None:
    """Move a (locked) job to ``to`` if the state machine allows it, applying ``changes``; stamps
    ``started_at`` / ``finished_at``. Raises :class:`InvalidTransition` otherwise."""
    if to not in TRANSITIONS[job.status]:
        raise InvalidTransition(job.id, job.status, to)
    now = utcnow()
    job.status = to
    if to is JobStatus.running and job.started_at is None:
        job.started_at = now
    if to.terminal:
        job.finished_at = now
    job.heartbeat_at = now
    for name, value in changes.items():
        setattr(job, name, value)


def cancel_job(session: Session, *, job_id: str, api_key_id: str) -> Job | None:
    """Cancel a queued or running job (idempotent: a finished job is returned unchanged). None: not found."""
    job = lock_job(session, job_id=job_id, api_key_id=api_key_id)
    if job is None:
        return None
    if not job.status.terminal:
        transition_job(job, to=JobStatus.cancelled)
        clear_artifact_data(session, job_id=job_id)
    return job


def fail_job(session: Session, *, job_id: str, code: ErrorCode, message: str) -> Job | None:
    """Mark a queued/running job failed with ``error = {code, message}``; a finished job stays as it is."""
    job = lock_job(session, job_id=job_id)
    if job is None or job.status.terminal:
        return job
    transition_job(job, to=JobStatus.failed, error={"code": ErrorCode(code).value, "message": message[:4000]})
    clear_artifact_data(session, job_id=job_id)
    return job


def touch_job(
    session: Session,
    *,
    job_id: str,
    worker: str,
    stage: str | None = None,
    progress: float | None = None,
    step: str | None = None,
) -> bool:
    """Stamp the heartbeat of an active job (and its stage, step and progress; progress never goes backwards;
    a new stage without a step clears the step). Returns False when the job is no longer active (cancelled,
    failed, gone)."""
    values: dict[str, Any] = {"heartbeat_at": utcnow(), "worker": worker}
    if stage is not None:
        values["stage"] = stage
    if stage is not None or step is not None:
        values["step"] = step[:200] if step else None
    if progress is not None:
        p = min(max(float(progress), 0.0), 1.0)
        larger = func.max if _dialect(session) == "sqlite" else func.greatest  # SQLite's two-argument max
        values["progress"] = larger(Job.progress, p)
    stmt = update(Job).where(Job.id == job_id, Job.status.in_(ACTIVE)).values(**values)
    return bool(cast(CursorResult[Any], session.execute(stmt)).rowcount)


def claim_stale_jobs(session: Session, *, stale_after: timedelta, limit: int = 20) -> list[tuple[str, int]]:
    """Active jobs silent for ``stale_after`` (no heartbeat, and not dispatched again within it: their worker died
    or their messages were lost): stamps ``dispatched_at`` (so that other sweepers leave them alone for as long),
    counts the dispatch and returns ``[(job_id, dispatches)]``: the caller sends each a resume message carrying
    that count after commit. The heartbeat is left alone: it says when someone last *worked* on the job."""
    cutoff = utcnow() - stale_after
    stmt = (
        select(Job)
        .where(
            Job.status.in_(ACTIVE),
            Job.heartbeat_at < cutoff,
            (Job.dispatched_at.is_(None)) | (Job.dispatched_at < cutoff),
        )
        .order_by(Job.heartbeat_at)
        .limit(limit)
        .with_for_update(skip_locked=True)
    )
    out = []
    for job in session.scalars(stmt):
        job.dispatched_at = utcnow()
        job.dispatches += 1
        out.append((job.id, job.dispatches))
    return out


@dataclass(frozen=True)
class WorkHealth:
    """What the job rows say about the workers (``/healthz``, the embedded supervisor)."""

    active: int
    """Queued + running jobs."""
    oldest_queued_s: float | None
    """Age of the oldest queued job (None: none queued)."""
    last_heartbeat_s: float | None
    """Seconds since any worker last worked on (stamped) an active job (None: no active job)."""
    last_worker_beat_s: float | None = None
    """Seconds since the freshest sign of life of any registered worker (None: no worker registered)."""
    workers_alive: int = 0
    """Registered workers whose sign of life is younger than ``alive_within_s``."""


def work_health(session: Session, *, alive_within_s: float = 60.0) -> WorkHealth:
    """Counts and ages of the active jobs (one query) and of the workers' signs of life (one more)."""
    row = session.execute(
        select(
            func.count(), func.min(case((Job.status == JobStatus.queued, Job.created_at))), func.max(Job.heartbeat_at)
        ).where(Job.status.in_(ACTIVE))
    ).one()
    now = utcnow()

    def age(value: Any) -> float | None:
        if value is None:
            return None
        if isinstance(value, str):  # SQLite returns aggregates of timestamps as text
            value = datetime.fromisoformat(value)
        if value.tzinfo is None:
            value = value.replace(tzinfo=UTC)
        return max((now - value).total_seconds(), 0.0)

    cutoff = now - timedelta(seconds=alive_within_s)
    beat, alive = session.execute(
        select(func.max(WorkerBeat.seen_at), func.count().filter(WorkerBeat.seen_at > cutoff))
    ).one()
    return WorkHealth(
        active=int(row[0] or 0),
        oldest_queued_s=age(row[1]),
        last_heartbeat_s=age(row[2]),
        last_worker_beat_s=age(beat),
        workers_alive=int(alive or 0),
    )


def claim_jobs_of_dead_workers(
    session: Session, *, workers: Sequence[str], max_losses: int | None = None
) -> list[tuple[str, int]]:
    """Like :func:`claim_stale_jobs` for the active jobs last stamped by one of ``workers``, processes known to
    be dead: each job counts one more worker loss (once per death: the dead stamp is cleared in the same
    transaction, so another look at the same death finds nothing to claim), and a job that has now lost
    ``max_losses`` workers is failed (``worker_lost``) instead of being dispatched to kill the next one (a
    recording that drives every worker out of memory)."""
    if not workers:
        return []
    stmt = (
        select(Job)
        .where(Job.worker.in_(list(workers)), Job.status.in_(ACTIVE))
        .order_by(Job.heartbeat_at)
        .with_for_update(skip_locked=True)
    )
    out = []
    for job in session.scalars(stmt):
        job.worker_losses += 1
        job.worker = None  # nobody works on it now
        if max_losses is not None and job.worker_losses >= max_losses:
            fail_job(
                session,
                job_id=job.id,
                code=ErrorCode.worker_lost,
                message=f"the worker process running this job died {job.worker_losses} times (killed, or out of "
                "memory: see the worker's log and the host's memory); the job was not dispatched again",
            )
            continue
        job.dispatched_at = utcnow()
        job.dispatches += 1
        out.append((job.id, job.dispatches))
    return out


def active_job_workers(session: Session) -> list[str]:
    """Distinct ``worker`` names stamped on active jobs (the processes that last worked on them)."""
    return list(session.scalars(select(Job.worker).where(Job.status.in_(ACTIVE), Job.worker.is_not(None)).distinct()))


# --------------------------------------------------------------------------------------------------
# Worker liveness
# --------------------------------------------------------------------------------------------------


def beat_worker(session: Session, *, name: str) -> None:
    """Stamp the sign of life of worker ``name`` (``<host>:<pid>``), registering it on first call."""
    row = session.get(WorkerBeat, name)
    if row is None:
        session.add(WorkerBeat(name=name))
    else:
        row.seen_at = utcnow()


def forget_worker(session: Session, *, name: str) -> None:
    """A worker that stops cleanly removes its sign of life (a stopped worker is not a dead one)."""
    session.execute(delete(WorkerBeat).where(WorkerBeat.name == name))


def prune_worker_beats(session: Session, *, older_than: timedelta) -> int:
    """Forget workers silent for ``older_than`` (killed long ago); returns how many."""
    result = session.execute(delete(WorkerBeat).where(WorkerBeat.seen_at < utcnow() - older_than))
    return int(cast(CursorResult[Any], result).rowcount or 0)


# --------------------------------------------------------------------------------------------------
# Quotas
# --------------------------------------------------------------------------------------------------


def key_usage(session: Session, *, api_key_id: str) -> tuple[int, int]:
    """``(recordings, stored upload bytes)`` of a key."""
    row = session.execute(
        select(func.count(), func.coalesce(func.sum(RecordingRow.total_bytes), 0)).where(
            RecordingRow.api_key_id == api_key_id
        )
    ).one()
    return int(row[0] or 0), int(row[1] or 0)


# --------------------------------------------------------------------------------------------------
# Job artifacts (intermediate estimator state and track-pass parts)
# --------------------------------------------------------------------------------------------------


def _dialect(session: Session) -> str:
    return session.get_bind().dialect.name


def _blob_for_job(session: Session, *, job_id: str, data: bytes) -> bytes | None:
    """``data``, or None when the job has finished (cancelled, failed or succeeded while the part was being
    computed): its artifacts' blobs were dropped then and must stay dropped. Locks the job row, as
    :func:`cancel_job` does, so a cancel and a write cannot interleave (``BEGIN IMMEDIATE`` on SQLite)."""
    job = lock_job(session, job_id=job_id)
    return None if job is not None and job.status.terminal else data


def replace_artifact(session: Session, *, job_id: str, iteration: int, chunk: int, data: bytes) -> None:
    """Overwrite the blob of a stored artifact (one written in a format this version cannot read, recomputed)."""
    session.execute(
        update(JobArtifact)
        .where(JobArtifact.job_id == job_id, JobArtifact.iteration == iteration, JobArtifact.chunk == chunk)
        .values(data=_blob_for_job(session, job_id=job_id, data=data), nbytes=len(data))
    )


def put_artifact(
    session: Session, *, job_id: str, iteration: int, chunk: int, data: bytes, worker: str, seconds: float = 0.0
) -> bool:
    """Store an artifact once: a second write of the same ``(job, iteration, chunk)`` is ignored (the
    estimator is deterministic, so both writers computed the same bytes). Returns True if this call wrote it.
    The row of a part that finishes after its job did keeps no blob (:func:`_blob_for_job`)."""
    values = dict(
        job_id=job_id,
        iteration=int(iteration),
        chunk=int(chunk),
        data=_blob_for_job(session, job_id=job_id, data=data),
        nbytes=len(data),
        worker=worker,
        seconds=float(seconds),
        created_at=utcnow(),
    )
    dialect = _dialect(session)
    stmt: Insert
    if dialect == "postgresql":
        stmt = postgresql.insert(JobArtifact).values(**values).on_conflict_do_nothing()
    elif dialect == "sqlite":
        stmt = sqlite.insert(JobArtifact).values(**values).on_conflict_do_nothing()
    else:  # pragma: no cover - other databases are not supported
        raise NotImplementedError(dialect)
    # RETURNING yields the row only if it was inserted (rowcount is not reliable for ON CONFLICT DO NOTHING)
    return session.execute(stmt.returning(JobArtifact.chunk)).first() is not None


def get_artifact(session: Session, *, job_id: str, iteration: int, chunk: int) -> bytes | None:
    return session.scalar(
        select(JobArtifact.data).where(
            JobArtifact.job_id == job_id, JobArtifact.iteration == iteration, JobArtifact.chunk == chunk
        )
    )


def artifact_chunks(session: Session, *, job_id: str, iteration: int) -> set[int]:
    """Chunks of ``iteration`` whose parts are stored."""
    return set(
        session.scalars(
            select(JobArtifact.chunk).where(
                JobArtifact.job_id == job_id,
                JobArtifact.iteration == iteration,
                JobArtifact.chunk != STATE_CHUNK,
                JobArtifact.data.is_not(None),
            )
        )
    )


def get_parts(session: Session, *, job_id: str, iteration: int) -> dict[int, bytes]:
    rows = session.execute(
        select(JobArtifact.chunk, JobArtifact.data).where(
            JobArtifact.job_id == job_id,
            JobArtifact.iteration == iteration,
            JobArtifact.chunk != STATE_CHUNK,
            JobArtifact.data.is_not(None),
        )
    )
    return {int(c): d for c, d in rows if d is not None}


def list_artifacts(session: Session, *, job_id: str) -> Sequence[JobArtifact]:
    """Every artifact row of a job (with its blob deferred by the caller's use), by iteration and chunk."""
    return session.scalars(
        select(JobArtifact).where(JobArtifact.job_id == job_id).order_by(JobArtifact.iteration, JobArtifact.chunk)
    ).all()


def clear_artifact_data(session: Session, *, job_id: str) -> None:
    """Drop the blobs of a finished job's artifacts (the rows stay as the record of who computed what)."""
    session.execute(update(JobArtifact).where(JobArtifact.job_id == job_id).values(data=None))


# --------------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------------


def store_report(session: Session, *, job_id: str, report: dict[str, Any]) -> None:
    """Write the report JSON of a job. Call inside the transaction that holds the job lock and moves the job
    to succeeded (the primary key makes a second write fail loudly)."""
    session.add(JobReport(job_id=job_id, report=report, created_at=utcnow()))
    session.flush()


def get_report(session: Session, *, job_id: str) -> dict[str, Any] | None:
    return session.scalar(select(JobReport.report).where(JobReport.job_id == job_id))


@dataclass(frozen=True)
class FinishedReport:
    """The parts of a succeeded job's report that the bias history needs (:mod:`atcbias.history`)."""

    job_id: str
    recording_id: str
    finished_at: datetime | None
    recording: dict[str, Any] | None
    sensors: list[dict[str, Any]]
    units: dict[str, str] | None


def finished_reports(session: Session, *, api_key_id: str, exclude_job_id: str | None = None) -> list[FinishedReport]:
    """The recording, sensors and units blocks of every succeeded job of the key (not its targets, cells or
    diagnostics: only those blocks are read from the stored JSON), oldest finished first."""
    stmt = (
        select(
            Job.id,
            Job.recording_id,
            Job.finished_at,
            JobReport.report["recording"],
            JobReport.report["sensors"],
            JobReport.report["units"],
        )
        .join(JobReport, JobReport.job_id == Job.id)
        .where(Job.api_key_id == api_key_id, Job.status == JobStatus.succeeded)
        .order_by(Job.finished_at, Job.id)
    )
    if exclude_job_id is not None:
        stmt = stmt.where(Job.id != exclude_job_id)
    return [
        FinishedReport(
            job_id=r[0],
            recording_id=r[1],
            finished_at=r[2],
            recording=r[3] if isinstance(r[3], dict) else None,
            sensors=list(r[4]) if isinstance(r[4], list) else [],
            units=r[5] if isinstance(r[5], dict) else None,
        )
        for r in session.execute(stmt)
    ]

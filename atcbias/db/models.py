"""Database models (SQLAlchemy 2, typed ``Mapped[...]``): API keys, recordings, jobs, job artifacts, reports.

A succeeded job's results are its report JSON (``job_reports.report``, the contract's shape); the API serves
the report and its sensor/target/cell rows from it. On PostgreSQL it can be queried with plain SQL, e.g.::

    SELECT s->>'sensor', s->>'channel', s->'range_bias_m'->>'estimate'
      FROM job_reports, json_array_elements(report->'sensors') AS s WHERE job_id = :job;

The same schema is created on PostgreSQL (production) and SQLite (embedded default) by the Alembic
migrations in ``migrations/``.
"""

from __future__ import annotations

import re
import uuid
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import JSON, BigInteger, DateTime, Float, ForeignKey, Index, Integer, LargeBinary, MetaData, String
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.types import TypeDecorator

from atcbias.enums import JobStatus

NAMING = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    return datetime.now(UTC)


def new_id() -> str:
    """A random 32-hex-digit identifier (UUID4)."""
    return uuid.uuid4().hex


ID_PATTERN = r"^[0-9a-f]{32}$"
"""Every id the service makes (:func:`new_id`): 32 lower-case hex digits."""
_ID = re.compile(ID_PATTERN)


def is_id(value: object) -> bool:
    """True if ``value`` has the form of an id the service makes. Anything else names no row and is answered
    without asking the database (which may refuse such text outright: PostgreSQL takes no NUL octet)."""
    return isinstance(value, str) and _ID.match(value) is not None


class UTCDateTime(TypeDecorator[datetime]):
    """Timezone-aware UTC timestamps on every backend (SQLite stores them naive)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given; use timezone-aware UTC")
        return value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=UTC)
        return value.astimezone(UTC)


class JobStatusType(TypeDecorator[JobStatus]):
    """:class:`~atcbias.enums.JobStatus` stored as its value in a ``VARCHAR(16)`` (no database enum type, so
    that a new state needs no type migration)."""

    impl = String(16)
    cache_ok = True

    def process_bind_param(self, value: JobStatus | str | None, dialect: Any) -> str | None:
        return None if value is None else JobStatus(value).value

    def process_result_value(self, value: str | None, dialect: Any) -> JobStatus | None:
        return None if value is None else JobStatus(value)


STATE_CHUNK = -1
"""``job_artifacts.chunk`` of the estimator state after an iteration (chunks >= 0 are track-pass parts)."""


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON, datetime: UTCDateTime, JobStatus: JobStatusType}


class ApiKey(Base):
    """An API key. Only the SHA-256 of its secret part is stored."""

    __tablename__ = "api_keys"

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    name: Mapped[str] = mapped_column(String(200))
    secret_hash: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(default=None)


class RecordingRow(Base):
    """An uploaded recording: metadata, table counts, sensors and where its files are in storage."""

    __tablename__ = "recordings"

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    api_key_id: Mapped[str] = mapped_column(ForeignKey("api_keys.id", ondelete="CASCADE"), index=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    storage_prefix: Mapped[str] = mapped_column(String(300))
    """Storage key prefix; ``<prefix>/sensors.json`` and ``<prefix>/files/<name>``."""
    sensors_key: Mapped[str] = mapped_column(String(400))
    file_keys: Mapped[list[Any]] = mapped_column()
    """``[{"name": original file name, "key": storage key, "bytes": size}, ...]``."""
    sensors: Mapped[list[Any]] = mapped_column()
    """Sensor ids of ``sensors.json`` in file order."""
    tables: Mapped[dict[str, Any]] = mapped_column()
    """Rows per measurement table, ``{"radar": n, "adsb": n, "wam": n}`` (tables present only)."""
    total_bytes: Mapped[int] = mapped_column(BigInteger)
    ingest: Mapped[dict[str, Any] | None] = mapped_column(default=None)
    """The parser's ingest summary of the upload: per file ``{file, format, records_read, rows_kept, skipped}``
    and ``warnings`` (sensors without data, SAC/SIC without a sensor, ...); None for older recordings."""


class Job(Base):
    """One estimation run over a recording (state machine :data:`atcbias.enums.TRANSITIONS`)."""

    __tablename__ = "jobs"
    __table_args__ = (Index("ix_jobs_status_heartbeat_at", "status", "heartbeat_at"),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    recording_id: Mapped[str] = mapped_column(ForeignKey("recordings.id", ondelete="CASCADE"), index=True)
    api_key_id: Mapped[str] = mapped_column(ForeignKey("api_keys.id", ondelete="CASCADE"), index=True)
    status: Mapped[JobStatus] = mapped_column(default=JobStatus.queued)
    stage: Mapped[str | None] = mapped_column(String(100), default=None)
    step: Mapped[str | None] = mapped_column(String(200), default=None)
    """What the stage is doing now (``association: local_tracks``, ``radar pass 2 of 3``); None between steps."""
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    error: Mapped[dict[str, Any] | None] = mapped_column(default=None)
    """``{"code", "message"}`` of a failed job."""
    options: Mapped[dict[str, Any]] = mapped_column()
    """Validated :class:`estimator.EstimationOptions` as a dict."""
    chunks: Mapped[int] = mapped_column(Integer)
    """Track chunks per iteration, fixed when the job is created."""
    iteration: Mapped[int] = mapped_column(Integer, default=0)
    """Iterations fused so far; the state of iteration ``i`` is artifact ``(job, i, -1)``."""
    dispatches: Mapped[int] = mapped_column(Integer, default=0)
    """How often the job was (re-)dispatched to the workers."""
    dispatched_at: Mapped[datetime | None] = mapped_column(default=None)
    """When the job was last dispatched again as lost. Kept apart from ``heartbeat_at``, which only work on the
    job stamps: a worker that jams while its jobs are dispatched again and again stays visibly silent."""
    worker_losses: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    """How often a process working on the job was seen to die (``kill -9``, the OOM killer); at
    ``ATCBIAS_MAX_WORKER_LOSSES`` the job fails (``worker_lost``) instead of killing the next one."""
    worker: Mapped[str | None] = mapped_column(String(200), default=None)
    """Last worker that stamped the heartbeat."""
    created_at: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    started_at: Mapped[datetime | None] = mapped_column(default=None)
    finished_at: Mapped[datetime | None] = mapped_column(default=None)
    heartbeat_at: Mapped[datetime] = mapped_column(default=utcnow)
    result_keys: Mapped[dict[str, Any] | None] = mapped_column(default=None)
    """Storage keys of the corrected tables: ``{"corrected": {table: key}}``."""


class JobArtifact(Base):
    """Intermediate estimator data of a job: the state after iteration ``iteration`` (``chunk = -1``) or the
    track-pass part of chunk ``chunk`` within iteration ``iteration``. Written once (insert-or-ignore); the
    blob is cleared when the job ends, the row stays as a record of which worker did what."""

    __tablename__ = "job_artifacts"

    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True)
    iteration: Mapped[int] = mapped_column(Integer, primary_key=True)
    chunk: Mapped[int] = mapped_column(Integer, primary_key=True)
    data: Mapped[bytes | None] = mapped_column(LargeBinary, default=None)
    nbytes: Mapped[int] = mapped_column(BigInteger, default=0)
    worker: Mapped[str] = mapped_column(String(200))
    seconds: Mapped[float] = mapped_column(Float, default=0.0)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class JobReport(Base):
    """The full report JSON of a succeeded job (``EstimationReport.to_json()``)."""

    __tablename__ = "job_reports"

    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True)
    report: Mapped[dict[str, Any]] = mapped_column()
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class WorkerBeat(Base):
    """A worker process's sign of life, stamped by its sweeper every ``ATCBIAS_SWEEP_INTERVAL_S`` and removed at
    a clean shutdown: ``/healthz`` tells a dead or frozen worker from an idle one by it."""

    __tablename__ = "worker_beats"

    name: Mapped[str] = mapped_column(String(200), primary_key=True)
    """``<host>:<pid>`` of the worker's main process."""
    started_at: Mapped[datetime] = mapped_column(default=utcnow)
    seen_at: Mapped[datetime] = mapped_column(default=utcnow)

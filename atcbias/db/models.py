"""Database models (SQLAlchemy 2, typed ``Mapped[...]``): API keys, recordings, jobs, job artifacts, results.

The result tables hold ONE ROW PER TERM so that dashboards can query them with plain SQL, e.g.::

    SELECT sensor, channel, estimate, sigma FROM sensor_results
     WHERE job_id = :job AND term = 'range_bias_m';

The same schema is created on PostgreSQL (production) and SQLite (embedded default) by the Alembic
migrations in ``migrations/``.
"""

from __future__ import annotations

import enum
import uuid
from datetime import datetime, timezone
from typing import Any

from sqlalchemy import (JSON, BigInteger, Boolean, DateTime, Float, ForeignKey, Index, Integer, LargeBinary,
                        MetaData, String, TypeDecorator, UniqueConstraint)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

NAMING = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


def new_id() -> str:
    """A random 32-hex-digit identifier (UUID4)."""
    return uuid.uuid4().hex


class UTCDateTime(TypeDecorator[datetime]):
    """Timezone-aware UTC timestamps on every backend (SQLite stores them naive)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given; use timezone-aware UTC")
        return value.astimezone(timezone.utc)

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=timezone.utc)
        return value.astimezone(timezone.utc)


class JobStatus(str, enum.Enum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"

    @property
    def terminal(self) -> bool:
        return self in (JobStatus.succeeded, JobStatus.failed, JobStatus.cancelled)


TRANSITIONS: dict[JobStatus, frozenset[JobStatus]] = {
    JobStatus.queued: frozenset({JobStatus.running, JobStatus.failed, JobStatus.cancelled}),
    JobStatus.running: frozenset({JobStatus.succeeded, JobStatus.failed, JobStatus.cancelled}),
    JobStatus.succeeded: frozenset(),
    JobStatus.failed: frozenset(),
    JobStatus.cancelled: frozenset(),
}
"""The job state machine: queued -> running -> succeeded | failed | cancelled (and queued -> failed|cancelled)."""

STATE_CHUNK = -1
"""``job_artifacts.chunk`` of the estimator state after an iteration (chunks >= 0 are track-pass parts)."""


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON, datetime: UTCDateTime}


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
    radar_rows: Mapped[int] = mapped_column(BigInteger, default=0)
    adsb_rows: Mapped[int] = mapped_column(BigInteger, default=0)
    wam_rows: Mapped[int] = mapped_column(BigInteger, default=0)
    total_bytes: Mapped[int] = mapped_column(BigInteger)


class Job(Base):
    """One estimation run over a recording (state machine :data:`TRANSITIONS`)."""

    __tablename__ = "jobs"
    __table_args__ = (Index("ix_jobs_status_heartbeat_at", "status", "heartbeat_at"),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    recording_id: Mapped[str] = mapped_column(ForeignKey("recordings.id", ondelete="CASCADE"), index=True)
    api_key_id: Mapped[str] = mapped_column(ForeignKey("api_keys.id", ondelete="CASCADE"), index=True)
    status: Mapped[str] = mapped_column(String(16), default=JobStatus.queued.value)
    stage: Mapped[str | None] = mapped_column(String(100), default=None)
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
    worker: Mapped[str | None] = mapped_column(String(200), default=None)
    """Last worker that stamped the heartbeat."""
    created_at: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    started_at: Mapped[datetime | None] = mapped_column(default=None)
    finished_at: Mapped[datetime | None] = mapped_column(default=None)
    heartbeat_at: Mapped[datetime] = mapped_column(default=utcnow)
    result_keys: Mapped[dict[str, Any] | None] = mapped_column(default=None)
    """Storage keys of the results: ``{"report": key, "corrected": {table: key}}``."""

    @property
    def job_status(self) -> JobStatus:
        return JobStatus(self.status)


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


class _TermColumns:
    """Columns shared by the three result tables (one row per estimated term)."""

    term: Mapped[str] = mapped_column(String(64))
    estimate: Mapped[float | None] = mapped_column(Float)
    sigma: Mapped[float | None] = mapped_column(Float)
    ci_low: Mapped[float | None] = mapped_column(Float)
    ci_high: Mapped[float | None] = mapped_column(Float)
    crlb_sigma: Mapped[float | None] = mapped_column(Float, default=None)
    observable: Mapped[bool] = mapped_column(Boolean, default=True)


class SensorResult(_TermColumns, Base):
    """One bias term of one virtual sensor (radar channel, ADS-B, WAM)."""

    __tablename__ = "sensor_results"
    __table_args__ = (UniqueConstraint("job_id", "sensor", "channel", "term"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    sensor: Mapped[str] = mapped_column(String(100))
    channel: Mapped[str] = mapped_column(String(16))
    plots: Mapped[int] = mapped_column(BigInteger)
    targets: Mapped[int] = mapped_column(Integer)
    noise_range_m: Mapped[float | None] = mapped_column(Float, default=None)
    noise_azimuth_deg: Mapped[float | None] = mapped_column(Float, default=None)


class TargetResult(_TermColumns, Base):
    """One bias term of one aircraft (transponder delay per reply mode, ADS-B time bias)."""

    __tablename__ = "target_results"
    __table_args__ = (UniqueConstraint("job_id", "target", "term"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    target: Mapped[str] = mapped_column(String(100))
    address: Mapped[str | None] = mapped_column(String(6), default=None)
    mode3a: Mapped[str | None] = mapped_column(String(4), default=None)
    plots: Mapped[int | None] = mapped_column(BigInteger, default=None)


class CellResult(_TermColumns, Base):
    """One bias term (``x_bias_m``/``y_bias_m``) of one WAM cell."""

    __tablename__ = "cell_results"
    __table_args__ = (UniqueConstraint("job_id", "sensor", "cell_x", "cell_y", "term"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    sensor: Mapped[str] = mapped_column(String(100))
    cell_x: Mapped[int] = mapped_column(Integer)
    cell_y: Mapped[int] = mapped_column(Integer)
    center_lat_deg: Mapped[float] = mapped_column(Float)
    center_lon_deg: Mapped[float] = mapped_column(Float)
    plots: Mapped[int] = mapped_column(BigInteger)

"""Service settings: one :class:`Settings` read from ``ATCBIAS_*`` environment variables.

The defaults are the embedded service: everything under ``ATCBIAS_DATA_DIR`` (``./data``), a SQLite
database, Celery's SQLAlchemy broker transport on a SQLite file and Celery's database result backend on
another SQLite file, so that ``atcbias serve`` needs no server installed by hand. Production sets
``ATCBIAS_DATABASE_URL=postgresql+psycopg://...``, ``ATCBIAS_BROKER_URL=redis://...``,
``ATCBIAS_RESULT_BACKEND=redis://...`` and possibly ``ATCBIAS_STORAGE_URL=s3://bucket/prefix``: the code paths
are the same, only the URLs differ.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

TASK_ADVANCE_JOB = "atcbias.advance_job"
"""Task that starts a queued job or resumes a lost one (the only task the API sends, by name)."""


class Settings(BaseSettings):
    """All service settings (environment prefix ``ATCBIAS_``)."""

    model_config = SettingsConfigDict(env_prefix="ATCBIAS_", extra="ignore")

    data_dir: Path = Path("data")
    """Root of every file of the embedded service (SQLite files, local storage)."""
    database_url: str | None = None
    """SQLAlchemy URL of the service database; default ``sqlite:///<data_dir>/atcbias.sqlite``."""
    broker_url: str | None = None
    """Celery broker; default ``sqla+sqlite:///<data_dir>/broker.sqlite`` (no server needed)."""
    result_backend: str | None = None
    """Celery result backend (chords need one); default ``db+sqlite:///<data_dir>/celery-results.sqlite``."""
    storage_url: str | None = None
    """Where uploads and results live: a local directory (default ``<data_dir>/storage``) or ``s3://bucket/prefix``."""
    s3_endpoint_url: str | None = None
    """Endpoint of an S3-compatible store (MinIO, Ceph, ...); empty for AWS."""
    s3_region: str | None = None
    s3_access_key_id: str | None = None
    s3_secret_access_key: str | None = None

    max_upload_bytes: int = Field(default=2 * 1024**3, gt=0)
    """Largest accepted upload (all parts together); beyond it the API answers 413."""
    upload_chunk_bytes: int = Field(default=1024 * 1024, gt=0)
    """Size of the pieces in which uploads are written to storage."""
    queue: str = Field(default="atcbias", min_length=1, max_length=100)
    """The Celery queue of every service task (API and workers of one deployment must agree)."""
    chunks: int = Field(default=4, ge=1, le=256)
    """Number of track chunks per iteration (each one Celery task, run in parallel by the workers)."""
    max_active_jobs_per_key: int = Field(default=20, ge=1)
    """Queued + running jobs one API key may have; beyond it job creation answers 429."""
    task_max_retries: int = Field(default=5, ge=0)
    """Retries of a task after a transient failure (database, broker, storage), with exponential backoff."""
    task_retry_backoff_s: float = Field(default=2.0, gt=0)
    heartbeat_interval_s: float = Field(default=5.0, gt=0)
    """How often a worker busy with a job stamps the job row."""
    stale_after_s: float = Field(default=60.0, gt=0)
    """A queued/running job whose heartbeat is older than this is taken as lost and dispatched again."""
    sweep_interval_s: float = Field(default=15.0, gt=0)
    """How often each worker looks for lost jobs and stamps its sign of life (``/healthz``)."""
    max_worker_losses: int = Field(default=3, ge=1)
    """A job whose worker process was seen to die this many times (``kill -9``, the OOM killer) fails with
    ``worker_lost`` instead of being dispatched to the next one."""
    broker_visibility_timeout_s: int = Field(default=3600, gt=0)
    """Redis broker: an unacknowledged message is delivered again after this long."""
    worker_concurrency: int = Field(default=1, ge=1)
    """Processes of one worker (the estimator is CPU-bound: scale with more workers or this)."""
    worker_pool: str = "prefork"
    parallel_step_threads: int = Field(default=1, ge=0)
    """Threads of the linear-algebra libraries (BLAS, LAPACK) in a step that runs beside others on the
    workers (a track chunk, an association window, a conclusion part), so that workers side by side on one
    host do not oversubscribe it; 0 leaves the libraries' own count (every core). The serial steps (a fuse,
    the preparation's serial rounds, the finish) keep every core."""
    auto_migrate: bool = True
    """Apply database migrations when the API starts."""
    log_level: str = "info"

    # --- hostile input, quotas and recovery (what one upload, one key or one lost process may cost) ---
    max_decompressed_bytes: int = Field(default=8 * 1024**3, gt=0)
    """Largest decompressed size of one measurement file (gzip expanded; Parquet decoded): 413 beyond it."""
    max_rows_per_file: int = Field(default=200_000_000, gt=0)
    """Most rows (CSV lines, Parquet rows, ASTERIX records) of one measurement file: 413 beyond it."""
    max_upload_decompressed_bytes: int = Field(default=16 * 1024**3, gt=0)
    """Largest decompressed size of all measurement files of one upload together."""
    max_upload_rows: int = Field(default=400_000_000, gt=0)
    """Most rows of all measurement files of one upload together."""
    validation_max_memory_bytes: int = Field(default=8 * 1024**3, gt=0)
    """Address-space limit of the process that parses an upload (the API process itself never parses one):
    an upload that needs more is refused with 413 naming the file instead of growing the API. CSV and Parquet
    tables are read, checked and stored ``ingest_chunk_rows`` rows at a time, so their memory is that of a
    chunk whatever the file's length; an ASTERIX file is decoded 8 MiB of data blocks at a time, so its memory
    is that of such a group plus about 2.3 × the file's size (a day's radar file, 69 MB with 3.5 M plots: 0.88 GB
    peak, 2.1 GB when it was decoded whole). The parsers take at most ``max_concurrent_parses`` times this together."""
    ingest_chunk_rows: int = Field(default=250_000, gt=0)
    """Rows of a CSV or Parquet table that the upload parser reads, checks and stores at a time (a row group
    of the stored Parquet tables): the parser's memory grows with it (about 310 octets a row), not with the
    file. Errors name the row in the whole file whatever its value."""
    validation_timeout_s: float = Field(default=3600.0, gt=0)
    """Longest time the parsing of one upload may take."""
    max_concurrent_parses: int = Field(default=2, ge=1)
    """Uploads parsed at once by one API process (each parse is a child process that may take
    ``validation_max_memory_bytes``); later uploads wait for their turn, in order, for at most
    ``parse_queue_timeout_s``."""
    parse_queue_timeout_s: float = Field(default=300.0, ge=0)
    """Longest time a received upload waits for a parse slot (no thread and no memory are held meanwhile, only
    its staged files); beyond it the upload answers 503 ``service_unavailable`` with ``Retry-After``."""
    max_recordings_per_key: int = Field(default=1000, ge=1)
    """Recordings one API key may keep; beyond it an upload answers 429 (delete some first)."""
    max_stored_bytes_per_key: int = Field(default=200 * 1024**3, gt=0)
    """Upload bytes one API key may keep in storage; an upload that would pass it answers 413."""
    staging_max_age_s: float = Field(default=24 * 3600.0, gt=0)
    """Staging folders of uploads (``<data_dir>/staging``) untouched this long are left over from a crash:
    removed when the API starts and every ``staging_sweep_interval_s``."""
    staging_sweep_interval_s: float = Field(default=3600.0, gt=0)
    supervise_interval_s: float = Field(default=1.0, gt=0)
    """``atcbias serve``: how often the worker process and its pool are checked (a dead or jammed worker is
    restarted)."""
    jammed_after_s: float = Field(default=300.0, gt=0)
    """``atcbias serve``: active jobs but no job heartbeat for this long while the worker lives: the worker is
    taken as jammed and restarted."""

    @field_validator("worker_pool")
    @classmethod
    def _pool(cls, v: str) -> str:
        if v not in ("prefork", "solo", "threads"):
            raise ValueError("worker_pool must be prefork, solo or threads")
        return v

    @property
    def data_path(self) -> Path:
        return self.data_dir.expanduser().resolve()

    @property
    def effective_database_url(self) -> str:
        return self.database_url or f"sqlite:///{self.data_path / 'atcbias.sqlite'}"

    @property
    def effective_broker_url(self) -> str:
        return self.broker_url or f"sqla+sqlite:///{self.data_path / 'broker.sqlite'}"

    @property
    def effective_result_backend(self) -> str:
        return self.result_backend or f"db+sqlite:///{self.data_path / 'celery-results.sqlite'}"

    @property
    def effective_storage_url(self) -> str:
        return self.storage_url or str(self.data_path / "storage")

    def celery_config(self) -> dict[str, Any]:
        """Celery configuration shared by the API's client app and the worker app (same broker, backend,
        serialisation, delivery guarantees)."""
        broker = self.effective_broker_url
        backend = self.effective_result_backend
        cfg: dict[str, Any] = {
            "broker_url": broker,
            "result_backend": backend,
            "task_serializer": "json",
            "result_serializer": "json",
            "accept_content": ["json"],
            "task_default_queue": self.queue,
            "task_acks_late": True,
            "task_reject_on_worker_lost": True,
            "worker_prefetch_multiplier": 1,
            "broker_connection_retry_on_startup": True,
            "result_expires": 24 * 3600,
            "result_chord_retry_interval": 1.0,
            "task_ignore_result": False,
            "worker_hijack_root_logger": False,
            "worker_send_task_events": False,
        }
        if broker.startswith("sqla+"):
            # the SQL transport of the embedded service (atcbias.db.broker): same URL minus the prefix
            cfg["broker_url"] = broker[len("sqla+") :]
            cfg["broker_transport"] = "atcbias.db.broker:Transport"
            cfg["broker_transport_options"] = {"connect_args": {"timeout": 60}} if "sqlite" in broker else {}
            cfg["result_chord_retry_interval"] = 0.25
        if broker.startswith(("redis://", "rediss://")):
            cfg["broker_transport_options"] = {"visibility_timeout": self.broker_visibility_timeout_s}
        if backend.startswith(("redis://", "rediss://")):
            cfg["result_backend_transport_options"] = {"visibility_timeout": self.broker_visibility_timeout_s}
        if backend.startswith("db+"):
            cfg["database_short_lived_sessions"] = True
            cfg["database_engine_options"] = {"connect_args": {"timeout": 60}} if "sqlite" in backend else {}
        return cfg

    def ensure_dirs(self) -> None:
        """Create the data directory (the SQLite files and local storage live there)."""
        self.data_path.mkdir(parents=True, exist_ok=True)

    # ----------------------------------------------------------------------------------------------
    # Operations of the HTTP API: logs, CORS, compression, metrics (read by api/app.py, api/logs.py,
    # api/metrics.py)
    # ----------------------------------------------------------------------------------------------

    log_format: Literal["text", "json"] = "text"
    """``text`` (one human-readable line per record) or ``json`` (one JSON object per line: ``time``, ``level``,
    ``logger``, ``message`` and, for the access log, ``method``, ``path``, ``status``, ``duration_ms``, ...)."""
    access_log: bool = True
    """Log one line per HTTP request (logger ``atcbias.access``: method, path, status, duration, bytes)."""
    cors_origins: Annotated[list[str], NoDecode] = Field(default_factory=list)
    """Origins allowed to call the API from a browser (CORS), comma-separated or a JSON list, e.g.
    ``https://dashboard.example.org,https://ops.example.org``; ``*`` allows any; empty (default): none."""
    gzip_min_bytes: int = Field(default=4096, ge=1)
    """Responses at least this large are gzip-compressed for clients that send ``Accept-Encoding: gzip``."""
    metrics_enabled: bool = True
    """Serve Prometheus metrics at ``/metrics`` (no API key: expose it only on the operations network)."""

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _origins(cls, v: Any) -> Any:
        if isinstance(v, str):
            text = v.strip()
            if text.startswith("["):
                import json

                return json.loads(text)
            return [o.strip() for o in text.split(",") if o.strip()]
        return v


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings (read once from the environment)."""
    return Settings()

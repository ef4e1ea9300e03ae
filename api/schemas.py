"""Response and request bodies of the API (shapes of ``shared/contract/api.md``)."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from atcbias.db.models import Job, RecordingRow
from atcbias.enums import ErrorCode, JobStatus


class StoredFile(BaseModel):
    name: str
    bytes: int


class RecordingOut(BaseModel):
    id: str
    tables: dict[str, int] = Field(description="rows per measurement table present")
    sensors: list[str]
    created_at: datetime
    files: list[StoredFile] = Field(default_factory=list, description="the uploaded measurement files")
    bytes: int = Field(description="size of the upload (all files)")

    @classmethod
    def of(cls, row: RecordingRow) -> RecordingOut:
        return cls(id=row.id, tables=dict(row.tables), sensors=list(row.sensors), created_at=row.created_at,
                   files=[StoredFile(name=f["name"], bytes=f["bytes"]) for f in row.file_keys],
                   bytes=row.total_bytes)


class JobCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    recording_id: str
    options: dict[str, Any] | None = Field(default=None, description="estimator.EstimationOptions fields")


class JobError(BaseModel):
    code: ErrorCode
    message: str


class JobOut(BaseModel):
    id: str
    recording_id: str
    status: JobStatus
    stage: str | None
    progress: float = Field(ge=0.0, le=1.0)
    error: JobError | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    options: dict[str, Any]
    iteration: int = Field(description="estimator iterations fused so far")
    chunks: int = Field(description="track chunks per iteration (spread over the workers)")

    @classmethod
    def of(cls, job: Job) -> JobOut:
        return cls(id=job.id, recording_id=job.recording_id, status=job.status, stage=job.stage,
                   progress=min(max(job.progress, 0.0), 1.0),
                   error=JobError(**job.error) if job.error else None, created_at=job.created_at,
                   started_at=job.started_at, finished_at=job.finished_at, options=dict(job.options),
                   iteration=job.iteration, chunks=job.chunks)


class ReportOut(BaseModel):
    job: JobOut
    sensors: list[dict[str, Any]]
    targets: list[dict[str, Any]]
    cells: list[dict[str, Any]]
    diagnostics: dict[str, Any] = Field(default_factory=dict)

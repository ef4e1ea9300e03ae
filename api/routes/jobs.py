"""``/jobs``: create (202 + Location), get, list, cancel."""

from __future__ import annotations

import logging
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import JSONResponse

from api.deps import CeleryDep, CurrentKeyDep, JobDep, SessionDep, SettingsDep, StorageDep
from api.errors import ApiError, not_found
from api.options import OptionsError, validate_options
from api.pagination import PageDep
from api.queue import enqueue_job
from api.schemas import JobCreate, JobOut
from atcbias.db import access
from atcbias.db.models import ID_PATTERN, RecordingRow, is_id
from atcbias.enums import ErrorCode, JobStatus

router = APIRouter(tags=["jobs"])
log = logging.getLogger("atcbias.api")


def validated_options(options: dict[str, Any] | None) -> dict[str, Any]:
    """The options as ``EstimationOptions.from_dict`` accepts them (all fields filled in); 422 otherwise
    (:func:`api.options.validate_options`: unknown options named, types strict, ranges, no NaN/Infinity)."""
    try:
        return validate_options(options)
    except OptionsError as exc:
        raise ApiError(ErrorCode.invalid_options, exc.message, exc.details) from None


def usable_recording(recording: RecordingRow) -> None:
    """422 unless the estimator can run on the recording: it needs radar plots (ADS-B and WAM are estimated
    against the radar-derived trajectories; they cannot be used alone). Checked from the stored table counts."""
    tables = {name: int(n) for name, n in (recording.tables or {}).items() if n}
    if not tables.get("radar"):
        have = ", ".join(f"{name}: {n} rows" for name, n in tables.items()) or "no rows"
        raise ApiError(
            ErrorCode.invalid_recording,
            f"recording {recording.id} cannot be estimated: it has no radar plots ({have}). The "
            "estimator needs a radar table (CSV/Parquet with range_m/azimuth_deg, or ASTERIX CAT048) "
            "with the radars declared in sensors.json; ADS-B and WAM are estimated against the radar "
            "trajectories and cannot be used alone",
            {"recording_id": recording.id, "tables": tables, "missing": ["radar"]},
        )


@router.post(
    "/jobs",
    status_code=202,
    response_model=JobOut,
    summary="Start an estimation job",
    responses={
        202: {"headers": {"Location": {"description": "/jobs/{id} of the new job", "schema": {"type": "string"}}}}
    },
)
def create_job(
    body: JobCreate, key: CurrentKeyDep, session: SessionDep, settings: SettingsDep, celery: CeleryDep
) -> JSONResponse:
    options = validated_options(body.options)
    recording = access.get_recording(session, recording_id=body.recording_id, api_key_id=key.id)
    if recording is None:
        raise not_found("recording", body.recording_id)
    usable_recording(recording)
    active = access.count_active_jobs(session, api_key_id=key.id)
    if active >= settings.max_active_jobs_per_key:
        raise ApiError(
            ErrorCode.too_many_active_jobs,
            f"this key has {active} queued/running jobs (limit {settings.max_active_jobs_per_key}); "
            "wait for some to finish or cancel them",
            {"active": active},
            headers={"Retry-After": "30"},
        )
    job = access.create_job(
        session, api_key_id=key.id, recording_id=body.recording_id, options=options, chunks=settings.chunks
    )
    session.commit()
    try:
        enqueue_job(celery, job_id=job.id, token=job.dispatches)
    except Exception as exc:
        log.exception("job %s: could not be queued", job.id)
        session.delete(job)
        session.commit()
        raise ApiError(
            ErrorCode.broker_unavailable,
            f"the job queue is not reachable ({exc!r}); nothing was created, try again later",
        ) from exc
    return JSONResponse(
        JobOut.of(job).model_dump(mode="json"), status_code=202, headers={"Location": f"/jobs/{job.id}"}
    )


@router.get("/jobs/{job_id}", response_model=JobOut, summary="A job: status, stage, progress, error")
def get_job(job: JobDep) -> JobOut:
    return JobOut.of(job)


@router.get("/jobs", response_model=list[JobOut], summary="List jobs, newest first")
def list_jobs(
    request: Request,
    response: Response,
    key: CurrentKeyDep,
    session: SessionDep,
    page: PageDep,
    status: Annotated[JobStatus | None, Query(description="only jobs in this state")] = None,
    recording_id: Annotated[
        str | None, Query(description="only jobs of this recording (a recording id)", pattern=ID_PATTERN)
    ] = None,
) -> list[JobOut]:
    rows, total = access.list_jobs(
        session, api_key_id=key.id, limit=page.limit, offset=page.offset, status=status, recording_id=recording_id
    )
    page.headers(response, request, total=total)
    return [JobOut.of(j) for j in rows]


@router.post(
    "/jobs/{job_id}/cancel",
    response_model=JobOut,
    summary="Cancel a job (idempotent; a finished job is returned unchanged)",
)
def cancel_job(job_id: str, key: CurrentKeyDep, session: SessionDep, storage: StorageDep) -> JobOut:
    job = access.cancel_job(session, job_id=job_id, api_key_id=key.id) if is_id(job_id) else None
    if job is None:
        raise not_found("job", job_id)
    session.commit()
    if job.status is JobStatus.cancelled:
        try:  # the problem its workers prepared (the worker that finds the job cancelled removes the rest)
            storage.delete_prefix(f"jobs/{job.id}/prepared")
        except Exception:  # the cancel stands; the files go with the recording
            log.warning("job %s: removing its prepared problem failed", job.id, exc_info=True)
    return JobOut.of(job)

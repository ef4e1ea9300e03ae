"""``/jobs``: create (202 + Location), get, list, cancel."""

from __future__ import annotations

import logging
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import JSONResponse

from api.deps import CeleryDep, CurrentKeyDep, JobDep, SessionDep, SettingsDep
from api.errors import ApiError, not_found
from api.pagination import PageDep
from api.queue import enqueue_job
from api.schemas import JobCreate, JobOut
from atcbias.db import access
from atcbias.enums import ErrorCode, JobStatus

router = APIRouter(tags=["jobs"])
log = logging.getLogger("atcbias.api")


def json_type(value: object) -> str:
    return {bool: "boolean", int: "number", float: "number", str: "string", list: "array", dict: "object",
            type(None): "null"}.get(type(value), type(value).__name__)


def validated_options(options: dict[str, Any] | None) -> dict[str, Any]:
    """The options as ``EstimationOptions.from_dict`` accepts them (all fields filled in); 422 otherwise."""
    from estimator.options import EstimationOptions

    if options is not None and not isinstance(options, dict):
        raise ApiError(ErrorCode.invalid_options, "options must be a JSON object")
    defaults = EstimationOptions().to_dict()
    for name, value in (options or {}).items():
        if name not in defaults:
            continue  # from_dict names every unknown option
        want = type(defaults[name])
        ok = (isinstance(value, bool) if want is bool else
              isinstance(value, (int, float)) and not isinstance(value, bool) if want is float else
              isinstance(value, want) and not isinstance(value, bool))
        if not ok:
            raise ApiError(ErrorCode.invalid_options, f"invalid options: {name} must be a {want.__name__}, "
                           f"not {json_type(value)}", {"option": name, "value": value})
    try:
        return EstimationOptions.from_dict(options).to_dict()
    except (ValueError, TypeError) as exc:
        raise ApiError(ErrorCode.invalid_options, f"invalid options: {exc}", {"options": options}) from exc


@router.post("/jobs", status_code=202, response_model=JobOut, summary="Start an estimation job")
def create_job(body: JobCreate, key: CurrentKeyDep, session: SessionDep, settings: SettingsDep,
               celery: CeleryDep) -> JSONResponse:
    options = validated_options(body.options)
    if access.get_recording(session, recording_id=body.recording_id, api_key_id=key.id) is None:
        raise not_found("recording", body.recording_id)
    active = access.count_active_jobs(session, api_key_id=key.id)
    if active >= settings.max_active_jobs_per_key:
        raise ApiError(ErrorCode.too_many_active_jobs,
                       f"this key has {active} queued/running jobs (limit {settings.max_active_jobs_per_key}); "
                       "wait for some to finish or cancel them", {"active": active},
                       headers={"Retry-After": "30"})
    job = access.create_job(session, api_key_id=key.id, recording_id=body.recording_id, options=options,
                            chunks=settings.chunks)
    session.commit()
    try:
        enqueue_job(celery, job_id=job.id, token=job.dispatches)
    except Exception as exc:
        log.exception("job %s: could not be queued", job.id)
        session.delete(job)
        session.commit()
        raise ApiError(ErrorCode.broker_unavailable, f"the job queue is not reachable ({exc!r}); nothing was "
                       "created, try again later") from exc
    return JSONResponse(JobOut.of(job).model_dump(mode="json"), status_code=202,
                        headers={"Location": f"/jobs/{job.id}"})


@router.get("/jobs/{job_id}", response_model=JobOut)
def get_job(job: JobDep) -> JobOut:
    return JobOut.of(job)


@router.get("/jobs", response_model=list[JobOut], summary="List jobs, newest first")
def list_jobs(request: Request, response: Response, key: CurrentKeyDep, session: SessionDep, page: PageDep,
              status: Annotated[JobStatus | None, Query(description="only jobs in this state")] = None,
              recording_id: Annotated[str | None, Query(description="only jobs of this recording")] = None,
              ) -> list[JobOut]:
    rows, total = access.list_jobs(session, api_key_id=key.id, limit=page.limit, offset=page.offset, status=status,
                                   recording_id=recording_id)
    page.headers(response, request, total=total)
    return [JobOut.of(j) for j in rows]


@router.post("/jobs/{job_id}/cancel", response_model=JobOut,
             summary="Cancel a job (idempotent; a finished job is returned unchanged)")
def cancel_job(job_id: str, key: CurrentKeyDep, session: SessionDep) -> JobOut:
    job = access.cancel_job(session, job_id=job_id, api_key_id=key.id)
    if job is None:
        raise not_found("job", job_id)
    session.commit()
    return JobOut.of(job)

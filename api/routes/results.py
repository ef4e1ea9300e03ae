"""Results of a succeeded job: report, sensor/target/cell rows (JSON or CSV), corrected tables (CSV)."""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse, Response, StreamingResponse
from sqlalchemy.orm import Session

from api.deps import CurrentKeyDep, SessionDep, StorageDep, owned_job
from api.errors import ApiError
from api.schemas import JobOut, ReportOut
from atcbias.db import access
from atcbias.db.models import ApiKey, Job
from atcbias.enums import ErrorCode, JobStatus

router = APIRouter(tags=["results"])

FormatQ = Annotated[Literal["json", "csv"], Query(description="json (default) or csv")]


NOT_FINISHED = {JobStatus.queued: "it has not started yet", JobStatus.running: "it is still running",
                JobStatus.failed: "it failed (see its error)", JobStatus.cancelled: "it was cancelled"}


def succeeded_job(job_id: str, key: ApiKey, session: Session) -> Job:
    """The caller's job ``job_id`` if it has succeeded (404 not found, 409 no results yet or ever). Called in
    the handlers rather than as a dependency, so that an invalid query or path value is answered 422 first."""
    job = owned_job(job_id, key, session)
    if job.status is not JobStatus.succeeded:
        raise ApiError(ErrorCode.job_not_finished, f"job {job.id} has no results: {NOT_FINISHED[job.status]}",
                       {"status": job.status.value, "error": job.error})
    return job


def _report(session: Session, job: Job) -> dict[str, Any]:
    report = access.get_report(session, job_id=job.id)
    if report is None:  # succeeded always comes with its report (same transaction)
        raise ApiError(ErrorCode.internal_error, f"job {job.id} succeeded but its report is missing")
    return report


def flatten(row: dict[str, Any]) -> dict[str, Any]:
    """One CSV row of a report row: a term ``t`` becomes ``t, t_sigma, t_ci95_low, t_ci95_high, t_crlb_sigma,
    t_observable``; other objects ``a: {b: v}`` become ``a_b``; ``cell: [x, y]`` becomes ``cell_x, cell_y``."""
    out: dict[str, Any] = {}
    for name, value in row.items():
        if isinstance(value, dict) and "estimate" in value:
            ci = value.get("ci95") or [None, None]
            out[name] = value.get("estimate")
            out[f"{name}_sigma"] = value.get("sigma")
            out[f"{name}_ci95_low"], out[f"{name}_ci95_high"] = ci[0], ci[1]
            out[f"{name}_crlb_sigma"] = value.get("crlb_sigma")
            out[f"{name}_observable"] = value.get("observable", True)
        elif isinstance(value, dict):
            for sub, v in flatten(value).items():
                out[f"{name}_{sub}"] = v
        elif name == "cell" and isinstance(value, list) and len(value) == 2:
            out["cell_x"], out["cell_y"] = value
        elif isinstance(value, list):
            for i, v in enumerate(value):
                out[f"{name}_{i}"] = v
        else:
            out[name] = value
    return out


def to_csv(rows: list[dict[str, Any]]) -> str:
    flat = [flatten(r) for r in rows]
    columns: dict[str, None] = {}
    for r in flat:
        columns.update(dict.fromkeys(r))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    for r in flat:
        writer.writerow({k: ("" if v is None else v) for k, v in r.items()})
    return buf.getvalue()


@router.get("/jobs/{job_id}/report", response_model=ReportOut, summary="The full bias report")
def get_report(job_id: str, key: CurrentKeyDep, session: SessionDep) -> dict[str, Any]:
    job = succeeded_job(job_id, key, session)
    report = _report(session, job)
    return {"job": JobOut.of(job), "sensors": report.get("sensors", []), "targets": report.get("targets", []),
            "cells": report.get("cells", []), "diagnostics": report.get("diagnostics", {})}


def _rows(section: str) -> Callable[..., Response]:
    def endpoint(job_id: str, key: CurrentKeyDep, session: SessionDep, format: FormatQ = "json") -> Response:
        job = succeeded_job(job_id, key, session)
        rows = _report(session, job).get(section, [])
        if format == "csv":
            return Response(to_csv(rows), media_type="text/csv; charset=utf-8",
                            headers={"Content-Disposition": f'attachment; filename="{job.id}-{section}.csv"'})
        return JSONResponse(rows)

    endpoint.__name__ = f"get_{section}"
    return endpoint


for _section, _what in (("sensors", "per virtual sensor"), ("targets", "per aircraft"), ("cells", "per WAM cell")):
    router.add_api_route(f"/jobs/{{job_id}}/{_section}", _rows(_section), methods=["GET"],
                         summary=f"Bias rows {_what} (JSON array, or CSV with ?format=csv)",
                         response_model=list[dict[str, Any]],
                         responses={200: {"content": {"text/csv": {}}}})


@router.get("/jobs/{job_id}/corrected/{table}", response_class=StreamingResponse,
            responses={200: {"content": {"text/csv": {}}}},
            summary="The recording's rows with the biases removed (CSV)")
def get_corrected(job_id: str, table: Literal["radar", "adsb", "wam"], key: CurrentKeyDep, session: SessionDep,
                  storage: StorageDep) -> StreamingResponse:
    job = succeeded_job(job_id, key, session)
    stored = ((job.result_keys or {}).get("corrected") or {}).get(table)
    session.commit()  # no transaction stays open while the file streams
    if stored is None:
        raise ApiError(ErrorCode.not_found, f"the recording of job {job.id} has no {table} table",
                       {"table": table})
    return StreamingResponse(storage.read_chunks(stored), media_type="text/csv; charset=utf-8",
                             headers={"Content-Disposition": f'attachment; filename="{job.id}-{table}-corrected.csv"'})

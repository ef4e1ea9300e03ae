"""Results of a succeeded job: report, sensor/target/cell rows (JSON, CSV or Parquet), corrected tables (CSV,
Parquet or ASTERIX)."""

from __future__ import annotations

import csv
import io
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query
from fastapi.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from sqlalchemy.orm import Session

from api.deps import CurrentKeyDep, SessionDep, SettingsDep, StorageDep, owned_job
from api.errors import ApiError
from api.schemas import REPORT_SECTIONS, SECTION_LISTS, JobOut, ReportOut
from atcbias.db import access
from atcbias.db.models import ApiKey, Job
from atcbias.enums import ErrorCode, JobStatus
from atcbias.storage import StorageBackend

router = APIRouter(tags=["results"])

RowFormat = Literal["json", "csv", "parquet"]
TableFormat = Literal["csv", "parquet"]
CorrectedFormat = Literal["csv", "parquet", "asterix"]
FormatQ = Annotated[RowFormat, Query(description="json (default), csv or parquet (flat columns as in CSV)")]
CorrectedFormatQ = Annotated[
    CorrectedFormat,
    Query(
        description="csv (default), parquet, or asterix: the corrected values as ASTERIX data blocks (radar "
        "CAT048 + CAT034 north markers, adsb CAT021, wam CAT020; needs the sensors' sac/sic in sensors.json)"
    ),
]

PARQUET = "application/vnd.apache.parquet"
CSV = "text/csv; charset=utf-8"
ASTERIX = "application/octet-stream"
_TABLE_CONTENT = {
    "text/csv": {"schema": {"type": "string"}},
    PARQUET: {"schema": {"type": "string", "format": "binary"}},
}
_CORRECTED_CONTENT = {**_TABLE_CONTENT, ASTERIX: {"schema": {"type": "string", "format": "binary"}}}

HTML_CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'"
"""Content-Security-Policy of the self-contained HTML pages: nothing may be fetched, inline style and script only."""

NOT_FINISHED = {
    JobStatus.queued: "it has not started yet",
    JobStatus.running: "it is still running",
    JobStatus.failed: "it failed (see its error)",
    JobStatus.cancelled: "it was cancelled",
}


def succeeded_job(job_id: str, key: ApiKey, session: Session) -> Job:
    """The caller's job ``job_id`` if it has succeeded (404 not found, 409 no results yet or ever). Called in
    the handlers rather than as a dependency, so that an invalid query or path value is answered 422 first."""
    job = owned_job(job_id, key, session)
    if job.status is not JobStatus.succeeded:
        raise ApiError(
            ErrorCode.job_not_finished,
            f"job {job.id} has no results: {NOT_FINISHED[job.status]}",
            {"status": job.status.value, "error": job.error},
        )
    return job


def _report(session: Session, job: Job) -> dict[str, Any]:
    report = access.get_report(session, job_id=job.id)
    if report is None:  # succeeded always comes with its report (same transaction)
        raise ApiError(ErrorCode.internal_error, f"job {job.id} succeeded but its report is missing")
    return report


def flatten(row: dict[str, Any]) -> dict[str, Any]:
    """One CSV row of a report row: a term ``t`` becomes ``t, t_sigma, t_ci95_low, t_ci95_high, t_crlb_sigma,
    t_observable, t_reference``; other objects ``a: {b: v}`` become ``a_b``; ``cell: [x, y]`` becomes
    ``cell_x, cell_y``."""
    out: dict[str, Any] = {}
    for name, value in row.items():
        if isinstance(value, dict) and "estimate" in value:
            ci = value.get("ci95") or [None, None]
            out[name] = value.get("estimate")
            out[f"{name}_sigma"] = value.get("sigma")
            out[f"{name}_ci95_low"], out[f"{name}_ci95_high"] = ci[0], ci[1]
            out[f"{name}_crlb_sigma"] = value.get("crlb_sigma")
            out[f"{name}_observable"] = value.get("observable", True)
            out[f"{name}_reference"] = value.get("reference", False)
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


def object_paths(row: dict[str, Any], prefix: str = "") -> set[str]:
    """The flat names (as :func:`flatten` makes them) of the objects of ``row`` that :func:`flatten` splits into
    sub-columns (terms excluded: a term keeps a column of its own name)."""
    out: set[str] = set()
    for name, value in row.items():
        if isinstance(value, dict) and "estimate" not in value:
            out.add(prefix + name)
            out |= object_paths(value, f"{prefix}{name}_")
    return out


def flat_rows(rows: list[dict[str, Any]]) -> tuple[list[str], list[dict[str, Any]]]:
    """The columns (in order of first appearance) and the flattened rows, each with every column.

    An object that is null in some rows and present in others (e.g. ``accuracy.adsb_reference.before_correction``
    of a channel without ADS-B) has only the sub-columns of the rows where it is present, empty in the others:
    no column of its own name."""
    flat = [flatten(r) for r in rows]
    objects: set[str] = set()
    for r in rows:
        objects |= object_paths(r)
    columns: dict[str, None] = {}
    for r in flat:
        columns.update(dict.fromkeys(c for c in r if c not in objects))
    return list(columns), [{c: r.get(c) for c in columns} for r in flat]


def to_csv(rows: list[dict[str, Any]]) -> str:
    columns, flat = flat_rows(rows)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for r in flat:
        writer.writerow({k: ("" if v is None else v) for k, v in r.items()})
    return buf.getvalue()


def to_parquet(rows: list[dict[str, Any]]) -> bytes:
    """The flattened rows as one Parquet file (the CSV's columns; numbers float64 or int64, flags boolean)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    _, flat = flat_rows(rows)
    table = pa.Table.from_pylist(flat)
    buf = io.BytesIO()
    pq.write_table(table, buf)
    return buf.getvalue()


def _attachment(name: str) -> dict[str, str]:
    return {"Content-Disposition": f'attachment; filename="{name}"'}


@router.get("/jobs/{job_id}/report", response_model=ReportOut, summary="The full bias report")
def get_report(job_id: str, key: CurrentKeyDep, session: SessionDep) -> JSONResponse:
    """The report as the estimator wrote it (docs/report.md explains every field), with the job in front."""
    job = succeeded_job(job_id, key, session)
    report = _report(session, job)
    body = {"job": JobOut.of(job).model_dump(mode="json"), **report}
    for section in REPORT_SECTIONS:
        body.setdefault(section, [])
    return JSONResponse(body)


@router.get(
    "/jobs/{job_id}/report.html",
    response_class=HTMLResponse,
    responses={200: {"content": {"text/html": {"schema": {"type": "string"}}}}},
    summary="The report as one self-contained HTML page (plots and tables; opens with no network)",
)
def get_report_html(job_id: str, key: CurrentKeyDep, session: SessionDep, storage: StorageDep) -> HTMLResponse:
    """The page of docs/report.md's fields with its plots; the numbers are those of ``GET /jobs/{id}/report``."""
    import json

    from htmlreport import render_report

    job = succeeded_job(job_id, key, session)
    body = {"job": JobOut.of(job).model_dump(mode="json"), **_report(session, job)}
    figures_key = (job.result_keys or {}).get("figures")
    session.commit()
    figures = None
    if figures_key and storage.exists(figures_key):
        figures = json.loads(b"".join(storage.read_chunks(figures_key)).decode("utf-8"))
    return HTMLResponse(
        render_report(body, figures),
        headers={"Content-Security-Policy": HTML_CSP},
    )


def _rows(section: str) -> Callable[..., Response]:
    def endpoint(job_id: str, key: CurrentKeyDep, session: SessionDep, format: FormatQ = "json") -> Response:
        job = succeeded_job(job_id, key, session)
        rows = _report(session, job).get(section, [])
        if format == "csv":
            return Response(to_csv(rows), media_type=CSV, headers=_attachment(f"{job.id}-{section}.csv"))
        if format == "parquet":
            return Response(to_parquet(rows), media_type=PARQUET, headers=_attachment(f"{job.id}-{section}.parquet"))
        return JSONResponse(rows)

    endpoint.__name__ = f"get_{section}"
    return endpoint


for _section, _what in (("sensors", "per virtual sensor"), ("targets", "per aircraft"), ("cells", "per WAM cell")):
    router.add_api_route(
        f"/jobs/{{job_id}}/{_section}",
        _rows(_section),
        methods=["GET"],
        summary=f"Bias rows {_what} (JSON array; CSV or Parquet with ?format=)",
        response_model=SECTION_LISTS[_section],
        responses={200: {"content": _TABLE_CONTENT}},
    )


def corrected_in(storage: StorageBackend, stored_key: str, fmt: TableFormat, scratch: Path) -> str:
    """The storage key of the corrected table stored at ``stored_key`` in ``fmt``: the stored file itself, or
    its conversion, made block by block on the first request and stored next to it.

    Workers store Parquet; CSV is made from it as :func:`recording.write_table` writes CSV, with formula-like
    cells neutralised (:mod:`atcbias.csv_safety`). Jobs finished before Parquet was the stored form have
    a stored CSV, from which the Parquet is made."""
    suffix = ".csv" if fmt == "csv" else ".parquet"
    if stored_key.endswith(suffix):
        return stored_key
    key = stored_key.rsplit(".", 1)[0] + suffix
    if storage.exists(key):
        return key
    scratch.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=scratch) as tmp:
        source = storage.local_path(stored_key, Path(tmp))
        out = Path(tmp) / f"table{suffix}"
        if fmt == "csv":
            from atcbias.csv_safety import neutralise_csv_file
            from recording import parquet_to_csv

            neutralise_csv_file(parquet_to_csv(source, out))
        else:
            _csv_to_parquet(source, out)
        storage.put_file(key, out, move=True)
    return key


def _csv_to_parquet(source: Path, out: Path) -> None:
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    from recording.tables import STRING_COLUMNS

    with open(source, encoding="utf-8") as fh:
        header = next(csv.reader([fh.readline()]))
    types = {c: (pa.string() if c in STRING_COLUMNS else pa.float64()) for c in header}
    reader = pacsv.open_csv(source, convert_options=pacsv.ConvertOptions(column_types=types, strings_can_be_null=True))
    with pq.ParquetWriter(out, reader.schema) as writer:
        for batch in reader:
            writer.write_batch(batch)


def corrected_asterix(storage: StorageBackend, stored_key: str, table: str, sensors_key: str, scratch: Path) -> str:
    """The storage key of the corrected table stored at ``stored_key`` as one ASTERIX file
    (:mod:`recording.asterix.corrected`: the corrected values, quantised as the encoder documents), made on the
    first request from the stored Parquet (itself made first from an older job's CSV) and the recording's
    sensors.json at ``sensors_key``, then stored next to it. Memory: the encoder's ~90 bytes a record and one
    batch of rows. Raises 422 ``not_encodable`` (nothing stored) for a table ASTERIX cannot carry."""
    from recording import load_sensors
    from recording.asterix.corrected import NotEncodable, ParquetSource, write_corrected_asterix

    key = stored_key.rsplit(".", 1)[0] + ".ast"
    if storage.exists(key):
        return key
    parquet = corrected_in(storage, stored_key, "parquet", scratch)
    scratch.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=scratch) as tmp:
        setup = load_sensors(storage.local_path(sensors_key, Path(tmp) / "sensors"))
        source = ParquetSource(table, storage.local_path(parquet, Path(tmp) / "table"))
        out = Path(tmp) / "table.ast"
        try:
            write_corrected_asterix(source, setup, out)
        except NotEncodable as exc:
            raise ApiError(ErrorCode.not_encodable, str(exc), {"format": "asterix", **exc.details()}) from None
        storage.put_file(key, out, move=True)
    return key


def _sensors_key(session: Session, job: Job) -> str:
    recording = access.get_recording(session, recording_id=job.recording_id, api_key_id=job.api_key_id)
    if recording is None:  # deleting a recording deletes its jobs: only a race with that delete gets here
        raise ApiError(ErrorCode.not_found, f"the recording of job {job.id} is gone", {"job": job.id})
    return recording.sensors_key


@router.get(
    "/jobs/{job_id}/corrected/{table}",
    response_class=StreamingResponse,
    responses={200: {"content": _CORRECTED_CONTENT}},
    summary="The recording's rows with the biases removed (CSV, or Parquet or ASTERIX with ?format=)",
)
def get_corrected(
    job_id: str,
    table: Literal["radar", "adsb", "wam"],
    key: CurrentKeyDep,
    session: SessionDep,
    storage: StorageDep,
    settings: SettingsDep,
    format: CorrectedFormatQ = "csv",
) -> StreamingResponse:
    """CSV and Parquet: the recording's columns and the corrected ones. ASTERIX: the corrected values in the
    place of the measured ones (``corrected_<table>.ast``); 422 ``not_encodable`` names the sensor, column and
    reason when ASTERIX cannot carry the table (a sensor without sac/sic, a range of 256 NM or more, ...)."""
    job = succeeded_job(job_id, key, session)
    stored = ((job.result_keys or {}).get("corrected") or {}).get(table)
    sensors_key = _sensors_key(session, job) if format == "asterix" and stored is not None else None
    session.commit()  # no transaction stays open while the file is made or streams
    if stored is None:
        raise ApiError(ErrorCode.not_found, f"the recording of job {job.id} has no {table} table", {"table": table})
    scratch = settings.data_path / "tmp"
    if sensors_key is not None:
        found = corrected_asterix(storage, stored, table, sensors_key, scratch)
        return StreamingResponse(
            storage.read_chunks(found), media_type=ASTERIX, headers=_attachment(f"corrected_{table}.ast")
        )
    fmt: TableFormat = "parquet" if format == "parquet" else "csv"
    found = corrected_in(storage, stored, fmt, scratch)
    name = f"{job.id}-{table}-corrected.{fmt}"
    return StreamingResponse(
        storage.read_chunks(found), media_type=PARQUET if fmt == "parquet" else CSV, headers=_attachment(name)
    )

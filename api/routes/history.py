"""Bias history of a sensor across the key's recordings: ``GET /sensors/{sensor}/history`` (JSON, or CSV with
``?format=csv`` / ``Accept: text/csv``) and ``GET /sensors/{sensor}/history.html`` (one self-contained page).

The points are the sensor's rows in the key's succeeded jobs, ordered by recording start; each term carries
its comparison with the previous recording and the alerts of the change test (:mod:`atcbias.history`:
``|Δ| > 3·sqrt(σ₁² + σ₂²)``, two-sided p-value ``2·norm.sf(|z|)``). Comparisons are made over the sensor's
whole series, then filtered: a point's comparison is the same on every page and with every filter.
"""

from __future__ import annotations

import csv
import io
from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import HTMLResponse, JSONResponse
from sqlalchemy.orm import Session

from api.deps import CurrentKeyDep, SessionDep
from api.errors import ApiError
from api.pagination import MAX_LIMIT, PageDep
from api.routes.results import CSV, HTML_CSP
from api.schemas import SensorHistoryOut
from atcbias import history
from atcbias.csv_safety import safe_cell
from atcbias.db import access
from atcbias.db.models import ApiKey
from atcbias.enums import ErrorCode

router = APIRouter(tags=["history"])

ChannelQ = Annotated[str | None, Query(max_length=16, description="only this channel (psr, ssr, modes, adsb, wam)")]
TermQ = Annotated[str | None, Query(max_length=64, description="only this term (range_bias_m, azimuth_bias_deg, ...)")]
FromQ = Annotated[
    datetime | None,
    Query(alias="from", description="only recordings starting at or after this time (ISO 8601; UTC if no zone)"),
]
ToQ = Annotated[
    datetime | None, Query(alias="to", description="only recordings starting at or before this time (ISO 8601)")
]
HistoryFormatQ = Annotated[
    Literal["json", "csv"] | None, Query(description="json (default) or csv; Accept: text/csv also selects CSV")
]


def _utc(t: datetime | None) -> datetime | None:
    if t is None:
        return None
    return t.replace(tzinfo=UTC) if t.tzinfo is None else t.astimezone(UTC)


def sensor_history(
    session: Session,
    key: ApiKey,
    sensor: str,
    *,
    channel: str | None,
    term: str | None,
    start: datetime | None,
    end: datetime | None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The sensor's history rows (:func:`atcbias.history.history_rows`: one per job and channel, each term with
    its ``change``), filtered, and the alerts among them; 404 when no succeeded job of the key has the sensor."""
    reports = access.finished_reports(session, api_key_id=key.id)
    session.commit()
    points = history.points_by_sensor(reports).get(sensor)
    if not points:
        raise ApiError(
            ErrorCode.not_found,
            f"no succeeded job of this API key has estimates of sensor {sensor!r}",
            {"sensor": sensor},
        )
    changes = history.series_changes(sensor, points)
    start, end = _utc(start), _utc(end)
    rows = []
    for row in history.history_rows(points, changes):
        t0 = history.parse_utc(row["recording_start_utc"])
        if (start is not None and t0 < start) or (end is not None and t0 > end):
            continue
        if channel is not None and row["channel"] != channel:
            continue
        if term is not None:
            if term not in row:
                continue
            row = {k: v for k, v in row.items() if not _is_term(v) or k == term}
        rows.append(row)
    alerts = [
        c
        for c in changes
        if c["alert"] and (channel is None or c["channel"] == channel) and (term is None or c["term"] == term)
    ]
    return rows, alerts


def _is_term(v: Any) -> bool:
    return isinstance(v, dict) and "estimate" in v


def _on_page(alerts: list[dict[str, Any]], rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The alerts whose later point (job and channel) is one of ``rows``."""
    shown = {(r["job_id"], r["channel"]) for r in rows}
    return [a for a in alerts if (a["job_id"], a["channel"]) in shown]


TERM_COLUMNS = ("", "_unit", "_sigma", "_ci95_low", "_ci95_high", "_crlb_sigma", "_observable", "_reference")
CHANGE_COLUMNS = ("previous_job_id", "delta", "combined_sigma", "z", "p_value", "alert")


def flat_history(sensor: str, row: dict[str, Any]) -> dict[str, Any]:
    """One CSV row of a history row: the columns of the job sensor downloads (a term ``t`` becomes ``t,
    t_unit, t_sigma, t_ci95_low, t_ci95_high, t_crlb_sigma, t_observable, t_reference``) and its comparison
    ``t_change_previous_job_id, t_change_delta, t_change_combined_sigma, t_change_z, t_change_p_value,
    t_change_alert``."""
    site = row.get("site") or {}
    out: dict[str, Any] = {
        "job_id": row["job_id"],
        "recording_id": row["recording_id"],
        "recording_start_utc": row["recording_start_utc"],
        "recording_end_utc": row["recording_end_utc"],
        "sensor": sensor,
        "site_lat_deg": site.get("lat_deg"),
        "site_lon_deg": site.get("lon_deg"),
        "site_alt_m": site.get("alt_m"),
        "channel": row["channel"],
    }
    for name, t in row.items():
        if not _is_term(t):
            continue
        ci = t.get("ci95") or [None, None]
        values = (
            t.get("estimate"),
            t.get("unit"),
            t.get("sigma"),
            ci[0],
            ci[1],
            t.get("crlb_sigma"),
            t.get("observable"),
            t.get("reference"),
        )
        out.update({f"{name}{suffix}": v for suffix, v in zip(TERM_COLUMNS, values, strict=True)})
        change = t.get("change") or {}
        out.update({f"{name}_change_{k}": change.get(k) for k in CHANGE_COLUMNS})
    return out


def history_csv(sensor: str, rows: list[dict[str, Any]]) -> str:
    """The rows as CSV (:func:`flat_history`; columns in order of first appearance), every text cell
    neutralised against formula injection (:func:`atcbias.csv_safety.safe_cell`)."""
    flat = [flat_history(sensor, r) for r in rows]
    columns: dict[str, None] = dict.fromkeys(
        flat_history(
            sensor,
            {"job_id": "", "recording_id": "", "recording_start_utc": "", "recording_end_utc": "", "channel": ""},
        )
    )
    for r in flat:
        columns.update(dict.fromkeys(r))
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(list(columns))
    for r in flat:
        writer.writerow(["" if r.get(c) is None else safe_cell(str(r[c])) for c in columns])
    return buf.getvalue()


def _wants_csv(request: Request, format: str | None) -> bool:
    if format is not None:
        return format == "csv"
    accept = request.headers.get("accept", "").lower()
    return "text/csv" in accept and "application/json" not in accept


@router.get(
    "/sensors/{sensor}/history",
    response_model=SensorHistoryOut,
    responses={200: {"content": {"text/csv": {"schema": {"type": "string"}}}}},
    summary="Bias history of a sensor across this key's recordings, with change alerts (JSON or CSV)",
)
def get_history(
    sensor: str,
    request: Request,
    key: CurrentKeyDep,
    session: SessionDep,
    page: PageDep,
    channel: ChannelQ = None,
    term: TermQ = None,
    start: FromQ = None,
    end: ToQ = None,
    format: HistoryFormatQ = None,
) -> Response:
    """Every term of the sensor in the key's succeeded jobs, one point per job and channel, oldest recording
    first (paginated with ``limit``/``offset``); each term's ``change`` compares it with the previous
    recording, and ``alerts`` lists the comparisons of this page's points with ``|z| > 3`` (docs/api.md)."""
    points, alerts = sensor_history(session, key, sensor, channel=channel, term=term, start=start, end=end)
    shown = points[page.offset : page.offset + page.limit]
    headers = {"Vary": "Accept"}  # JSON or CSV by the Accept header
    scratch = Response()
    page.headers(scratch, request, total=len(points))
    headers.update({k: v for k, v in scratch.headers.items() if k.lower() in ("x-total-count", "link")})
    if _wants_csv(request, format):
        headers["Content-Disposition"] = 'attachment; filename="sensor-history.csv"'
        return Response(history_csv(sensor, shown), media_type=CSV, headers=headers)
    body = SensorHistoryOut.model_validate(
        {
            "sensor": sensor,
            "test": history.TEST,
            "total": len(points),
            "points": shown,
            "alerts": _on_page(alerts, shown),
        }
    )
    return JSONResponse(body.model_dump(mode="json", exclude_unset=True), headers=headers)


@router.get(
    "/sensors/{sensor}/history.html",
    response_class=HTMLResponse,
    responses={200: {"content": {"text/html": {"schema": {"type": "string"}}}}},
    summary="The bias history of a sensor as one self-contained HTML page (charts with 95 % bands, alerts)",
)
def get_history_html(
    sensor: str,
    key: CurrentKeyDep,
    session: SessionDep,
    channel: ChannelQ = None,
    term: TermQ = None,
    start: FromQ = None,
    end: ToQ = None,
) -> HTMLResponse:
    """The points of ``GET /sensors/{sensor}/history`` (the latest 500 when there are more) drawn per channel
    and term: estimates with their 95 % bands, alerts marked, the numbers in a table beside each chart."""
    from htmlreport import render_history

    points, alerts = sensor_history(session, key, sensor, channel=channel, term=term, start=start, end=end)
    shown = points[-MAX_LIMIT:]
    page = render_history(
        {
            "sensor": sensor,
            "test": history.TEST,
            "total": len(points),
            "points": shown,
            "alerts": _on_page(alerts, shown),
        }
    )
    return HTMLResponse(page, headers={"Content-Security-Policy": HTML_CSP})

"""Bias history of a sensor across recordings, and the change test between consecutive estimates.

Pure functions on report JSON (no database, no service): the API (``GET /sensors/{sensor}/history``) and the
workers (the ``change_alerts`` block of a new job's report) both call them, so both give the same numbers.

**Points.** A succeeded job whose report has rows of sensor ``s`` gives one *point* of ``s``: the job and
recording ids, the recording span (``recording.span_utc`` of the report), the sensor's site (``lat_deg``,
``lon_deg``, ``alt_m`` of its ``recording.sensors`` entry, i.e. of sensors.json) and, per channel of its rows,
every term with ``estimate``, ``sigma`` (the report's 1-sigma, see ``sigma_definition``), ``observable`` and
``reference``. A sensor's points are ordered by recording start (then job finish time, then job id):
:func:`point_order`.

**Change test.** In the series of one ``(sensor, channel, term)``, each point ``b`` is compared with its
*previous* point ``a``: the nearest earlier point of the series from another recording (two jobs of one
recording are not independent estimates, so they are never compared). With both terms observable, neither a
reference, finite sigmas, and the same site (a sensor that moved starts a new series)::

    Δ = x_b − x_a,   σ_Δ = sqrt(σ_a² + σ_b²),   z = Δ / σ_Δ,   p = 2 · Φ̄(|z|) = 2 · norm.sf(|z|)

(independent recordings: var(Δ) = σ_a² + σ_b²). An *alert* is raised when ``|z| > Z_ALERT`` (3), i.e.
``|Δ| > 3 σ_Δ``. Under no change, with Gaussian estimates whose sigmas are right, ``z ~ N(0, 1)`` and the
false-alarm probability is ``P(|z| > 3) = 2 Φ̄(3) = 0.0027`` per comparison (:data:`FALSE_ALARM_RATE`); a step
of size ``d`` is detected with probability ``Φ(|d|/σ_Δ − 3) + Φ(−|d|/σ_Δ − 3)``, about one half when
``|d| = 3 σ_Δ``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from typing import Any
from urllib.parse import quote

__all__ = [
    "FALSE_ALARM_RATE",
    "TEST",
    "Z_ALERT",
    "change_alerts_block",
    "compare_terms",
    "parse_utc",
    "point_order",
    "points_by_sensor",
    "history_rows",
    "sensor_points",
    "series_changes",
]

Z_ALERT = 3.0
"""Alert threshold on ``|z| = |Δ| / sqrt(σ₁² + σ₂²)``."""
FALSE_ALARM_RATE = 0.0026997960632601866
"""``2 · norm.sf(Z_ALERT)``: the probability of an alert per comparison when nothing changed."""
TEST: dict[str, Any] = {
    "statistic": "z = (x_b - x_a) / sqrt(sigma_a^2 + sigma_b^2) between consecutive recordings",
    "threshold_z": Z_ALERT,
    "p_value": "two-sided: 2 * norm.sf(|z|)",
    "false_alarm_rate": FALSE_ALARM_RATE,
}
"""The test's description as carried in the history response and the report's ``change_alerts`` block."""

Point = dict[str, Any]
_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


def parse_utc(text: str) -> datetime:
    """An ISO 8601 UTC time stamp of the report (``...Z`` or ``+00:00``) as an aware datetime."""
    return datetime.fromisoformat(text.replace("Z", "+00:00"))


def _finite(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def _site(recording: dict[str, Any], sensor: str) -> dict[str, float | None] | None:
    for entry in recording.get("sensors") or []:
        if isinstance(entry, dict) and entry.get("id") == sensor:
            return {k: _finite(entry.get(k)) for k in ("lat_deg", "lon_deg", "alt_m")}
    return None


def sensor_points(
    *,
    job_id: str,
    recording_id: str,
    finished_at: str | None,
    recording: dict[str, Any] | None,
    sensors: Sequence[dict[str, Any]] | None,
    units: dict[str, str] | None = None,
) -> dict[str, Point]:
    """The points of one job's report, per sensor id (module docstring): ``recording``, ``sensors`` and
    ``units`` are the report's blocks of those names. A report without a recording span gives no point."""
    span = (recording or {}).get("span_utc")
    if not isinstance(span, (list, tuple)) or len(span) != 2 or not all(isinstance(t, str) for t in span):
        return {}
    units = units or {}
    out: dict[str, Point] = {}
    for row in sensors or []:
        sensor, channel = row.get("sensor"), row.get("channel")
        if not isinstance(sensor, str) or not isinstance(channel, str):
            continue
        point = out.get(sensor)
        if point is None:
            point = out[sensor] = {
                "job_id": job_id,
                "recording_id": recording_id,
                "job_finished_at": finished_at,
                "recording_start_utc": span[0],
                "recording_end_utc": span[1],
                "site": _site(recording or {}, sensor),
                "channels": [],
            }
        terms = []
        for name, t in row.items():
            if isinstance(t, dict) and "estimate" in t:
                ci = t.get("ci95")
                terms.append(
                    {
                        "term": name,
                        "unit": units.get(name),
                        "estimate": _finite(t.get("estimate")),
                        "sigma": _finite(t.get("sigma")),
                        "ci95": [_finite(ci[0]), _finite(ci[1])]
                        if isinstance(ci, (list, tuple)) and len(ci) == 2
                        else [None, None],
                        "crlb_sigma": _finite(t.get("crlb_sigma")),
                        "observable": t.get("observable", True) is not False,
                        "reference": bool(t.get("reference", False)),
                    }
                )
        point["channels"].append({"channel": channel, "terms": terms})
    return out


def point_order(point: Point) -> tuple[datetime, datetime, str]:
    """Sort key of a sensor's points: recording start, then job finish time, then job id."""
    finished = point.get("job_finished_at")
    return (
        parse_utc(point["recording_start_utc"]),
        parse_utc(finished) if isinstance(finished, str) else _EPOCH,
        point["job_id"],
    )


def compare_terms(previous: dict[str, Any], current: dict[str, Any]) -> dict[str, float] | None:
    """``{delta, combined_sigma, z, p_value, alert}`` of two terms (module docstring), or None when they cannot be
    compared (either unobservable or a reference, a sigma or estimate missing, both sigmas zero). The p-value
    ``2·norm.sf(|z|)`` is computed as ``erfc(|z|/√2)`` (the same function, without scipy's per-call cost)."""
    for t in (previous, current):
        if not t.get("observable", True) or t.get("reference"):
            return None
    xa, xb = _finite(previous.get("estimate")), _finite(current.get("estimate"))
    sa, sb = _finite(previous.get("sigma")), _finite(current.get("sigma"))
    if xa is None or xb is None or sa is None or sb is None:
        return None
    combined = math.hypot(sa, sb)
    if not combined > 0.0:
        return None
    delta = xb - xa
    z = delta / combined
    return {
        "delta": delta,
        "combined_sigma": combined,
        "z": z,
        "p_value": math.erfc(abs(z) / math.sqrt(2.0)),
        "alert": abs(z) > Z_ALERT,
    }


def _ref(point: Point, term: dict[str, Any]) -> dict[str, Any]:
    return {
        "job_id": point["job_id"],
        "recording_id": point["recording_id"],
        "recording_start_utc": point["recording_start_utc"],
        "estimate": term.get("estimate"),
        "sigma": term.get("sigma"),
    }


def series_changes(sensor: str, points: Iterable[Point]) -> list[dict[str, Any]]:
    """Every comparison of consecutive points of ``sensor`` (module docstring), in the order of the later
    point: ``{sensor, job_id, channel, term, unit, previous: {job_id, recording_id, recording_start_utc,
    estimate, sigma}, current: {...}, delta, combined_sigma, z, p_value, alert, change, sigma}`` (``job_id``:
    the later point's job; ``change`` and ``sigma``: ``delta`` and ``combined_sigma`` again, under the names of
    the service contract). Alerts are those with ``alert`` true."""
    ordered = sorted(points, key=point_order)
    series: dict[tuple[str, str], list[tuple[Point, dict[str, Any]]]] = {}
    for p in ordered:
        for ch in p["channels"]:
            for t in ch["terms"]:
                series.setdefault((ch["channel"], t["term"]), []).append((p, t))
    out: list[tuple[int, dict[str, Any]]] = []
    index = {id(p): i for i, p in enumerate(ordered)}
    for (channel, name), seq in series.items():
        for i, (pb, tb) in enumerate(seq):
            prev = next((s for s in reversed(seq[:i]) if s[0]["recording_id"] != pb["recording_id"]), None)
            if prev is None:
                continue
            pa, ta = prev
            if pa.get("site") != pb.get("site"):
                continue
            result = compare_terms(ta, tb)
            if result is None:
                continue
            out.append(
                (
                    index[id(pb)],
                    {
                        "sensor": sensor,
                        "job_id": pb["job_id"],
                        "channel": channel,
                        "term": name,
                        "unit": tb.get("unit"),
                        "previous": _ref(pa, ta),
                        "current": _ref(pb, tb),
                        **result,
                        "change": result["delta"],
                        "sigma": result["combined_sigma"],
                    },
                )
            )
    out.sort(key=lambda item: item[0])
    return [c for _, c in out]


def change_alerts_block(
    *, job_id: str, current: dict[str, Point], earlier: dict[str, list[Point]], history_url: str = "/sensors/{}/history"
) -> dict[str, Any]:
    """The ``change_alerts`` block of a new job's report: for every sensor of the job (``current``, from
    :func:`sensor_points` of its report), the comparison of its terms with the previous points of the same key
    (``earlier[sensor]``: the points of the key's other succeeded jobs; only those before the new point in
    :func:`point_order` matter)::

        {"test": TEST,
         "sensors": [{"sensor", "previous": {job_id, recording_id, recording_start_utc, recording_end_utc} | null,
                      "compared": n, "alerts": n, "history": "/sensors/<id>/history"}],
         "alerts": [alert, ...]}
    """
    sensors, alerts = [], []
    for sensor, point in current.items():
        before = [p for p in earlier.get(sensor, []) if p["job_id"] != job_id and point_order(p) < point_order(point)]
        changes = [c for c in series_changes(sensor, [*before, point]) if c["current"]["job_id"] == job_id]
        previous = max((p for p in before if p["recording_id"] != point["recording_id"]), key=point_order, default=None)
        found = [c for c in changes if c["alert"]]
        alerts += found
        sensors.append(
            {
                "sensor": sensor,
                "previous": None
                if previous is None
                else {k: previous[k] for k in ("job_id", "recording_id", "recording_start_utc", "recording_end_utc")},
                "compared": len(changes),
                "alerts": len(found),
                "history": history_url.format(quote(sensor, safe="")),
            }
        )
    return {"test": dict(TEST), "sensors": sensors, "alerts": alerts}


def points_by_sensor(reports: Iterable[Any]) -> dict[str, list[Point]]:
    """The points of many jobs per sensor id, each list in :func:`point_order`. ``reports``: objects with
    ``job_id``, ``recording_id``, ``finished_at`` (datetime or None), ``recording``, ``sensors`` and ``units``
    (``atcbias.db.access.FinishedReport``)."""
    out: dict[str, list[Point]] = {}
    for r in reports:
        finished = r.finished_at.isoformat().replace("+00:00", "Z") if r.finished_at is not None else None
        for sensor, point in sensor_points(
            job_id=r.job_id,
            recording_id=r.recording_id,
            finished_at=finished,
            recording=r.recording,
            sensors=r.sensors,
            units=r.units,
        ).items():
            out.setdefault(sensor, []).append(point)
    for points in out.values():
        points.sort(key=point_order)
    return out


def history_rows(points: Iterable[Point], changes: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows of ``GET /sensors/{sensor}/history``: one per point and channel, in the points' order::

        {"job_id", "recording_id", "job_finished_at", "span": [start, end], "recording_start_utc",
         "recording_end_utc", "site", "channel",
         "<term>": {"estimate", "sigma", "ci95", "crlb_sigma", "observable", "reference", "unit",
                    "change": {"previous_job_id", "delta", "combined_sigma", "z", "p_value", "alert"} | null}, ...}

    ``change`` is the term's comparison with the previous recording (from ``changes``, the output of
    :func:`series_changes` over the same points)."""
    by_term = {(c["current"]["job_id"], c["channel"], c["term"]): c for c in changes}
    rows = []
    for p in points:
        for ch in p["channels"]:
            row: dict[str, Any] = {
                "job_id": p["job_id"],
                "recording_id": p["recording_id"],
                "job_finished_at": p.get("job_finished_at"),
                "span": [p["recording_start_utc"], p["recording_end_utc"]],
                "recording_start_utc": p["recording_start_utc"],
                "recording_end_utc": p["recording_end_utc"],
                "site": p.get("site"),
                "channel": ch["channel"],
            }
            for t in ch["terms"]:
                c = by_term.get((p["job_id"], ch["channel"], t["term"]))
                change = None
                if c is not None:
                    change = {"previous_job_id": c["previous"]["job_id"]}
                    change.update({k: c[k] for k in ("delta", "combined_sigma", "z", "p_value", "alert")})
                row[t["term"]] = {k: v for k, v in t.items() if k != "term"} | {"change": change}
            rows.append(row)
    return rows

"""Prometheus metrics of the API (``GET /metrics``) and the middleware that measures requests and writes the
access log.

Counted in this process (since it started):

- ``atcbias_http_requests_total{method,route,status}`` and ``atcbias_http_request_duration_seconds{method,route}``
  (histogram); ``route`` is the path template (``/jobs/{job_id}``), so ids do not multiply the series;
- ``atcbias_upload_bytes_total``: bytes of upload bodies received (``POST /recordings``, rejected ones too);
- ``atcbias_upload_parses{state}``: uploads being parsed now (``running``, at most
  ``ATCBIAS_MAX_CONCURRENT_PARSES``) and waiting for their turn (``waiting``);
- ``atcbias_stage_duration_seconds{stage}`` (histogram): the stage timings (``diagnostics.timings_s``) of the
  jobs that succeeded since this process started, read from their reports;
- ``atcbias_job_duration_seconds{phase,status}`` (histogram): ``phase="wait"`` from creation to start,
  ``phase="run"`` from start to end, of the jobs that ended since this process started.

Read from the database at every scrape (the same in every API process of a deployment):

- ``atcbias_jobs{status}``: jobs per state; ``atcbias_queue_depth``: jobs queued for a worker;
  ``atcbias_queue_oldest_age_seconds``: how long the oldest of them has waited;
- ``atcbias_recordings`` and ``atcbias_recording_bytes``: recordings stored and their size.

``prometheus_client`` (the ``[service]`` extra) writes the exposition format; without it ``/metrics`` answers
503 naming the missing package, and everything else works.
"""

from __future__ import annotations

import bisect
import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

from sqlalchemy import func, select

from atcbias.db.models import Job, JobReport, RecordingRow
from atcbias.enums import JobStatus

if TYPE_CHECKING:
    from sqlalchemy.orm import Session, sessionmaker
    from starlette.types import ASGIApp, Message, Receive, Scope, Send

    from api.upload_check import ParseSlots

__all__ = ["Histogram", "Metrics", "RequestObserver", "render"]

access_log = logging.getLogger("atcbias.access")

HTTP_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0)
JOB_BUCKETS = (1.0, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0, 3600.0, 7200.0, 21600.0, 86400.0)
REPORT_BATCH = 200
"""Reports read per scrape at most (the rest at the next scrapes)."""


@dataclass
class Histogram:
    """Counts of observations per upper bound (non-cumulative), their sum and count."""

    bounds: tuple[float, ...]
    counts: list[int] = field(default_factory=list)
    total: float = 0.0
    n: int = 0

    def __post_init__(self) -> None:
        self.counts = [0] * (len(self.bounds) + 1)

    def observe(self, value: float) -> None:
        self.counts[bisect.bisect_left(self.bounds, value)] += 1
        self.total += value
        self.n += 1

    def cumulative(self) -> list[tuple[str, float]]:
        """``[(le, cumulative count), ..., ("+Inf", n)]`` as Prometheus wants them."""
        out, running = [], 0
        for bound, count in zip((*self.bounds, float("inf")), self.counts, strict=True):
            running += count
            out.append(("+Inf" if bound == float("inf") else repr(bound), float(running)))
        return out


class Metrics:
    """What this API process counts, plus the database reads of a scrape."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions
        self.started = datetime.now(UTC)
        self.requests: dict[tuple[str, str, str], int] = {}
        self.durations: dict[tuple[str, ...], Histogram] = {}
        self.upload_bytes = 0
        self.parse_slots: ParseSlots | None = None
        """The API's upload parse slots (set by ``create_app``)."""
        self.stages: dict[str, Histogram] = {}
        self.jobs: dict[tuple[str, ...], Histogram] = {}
        self._reports_after = self.started
        self._jobs_after = self.started

    def request(self, method: str, route: str, status: int, seconds: float) -> None:
        key = (method, route, str(status))
        self.requests[key] = self.requests.get(key, 0) + 1
        self.durations.setdefault((method, route), Histogram(HTTP_BUCKETS)).observe(seconds)

    def _read_finished(self, session: Session) -> None:
        """Fold the reports and ends of jobs finished since the last scrape into the histograms."""
        rows = session.execute(
            select(JobReport.created_at, JobReport.report)
            .where(JobReport.created_at > self._reports_after)
            .order_by(JobReport.created_at)
            .limit(REPORT_BATCH)
        ).all()
        for created, report in rows:
            timings = ((report or {}).get("diagnostics") or {}).get("timings_s") or {}
            for stage, seconds in timings.items():
                if isinstance(seconds, (int, float)):
                    self.stages.setdefault(stage, Histogram(JOB_BUCKETS)).observe(float(seconds))
            self._reports_after = max(self._reports_after, created)
        ended = session.execute(
            select(Job.status, Job.created_at, Job.started_at, Job.finished_at)
            .where(Job.finished_at > self._jobs_after)
            .order_by(Job.finished_at)
            .limit(REPORT_BATCH)
        ).all()
        for status, created, started, finished in ended:
            if finished is None:
                continue
            if started is not None:
                self.jobs.setdefault(("wait", status.value), Histogram(JOB_BUCKETS)).observe(
                    max((started - created).total_seconds(), 0.0)
                )
                self.jobs.setdefault(("run", status.value), Histogram(JOB_BUCKETS)).observe(
                    max((finished - started).total_seconds(), 0.0)
                )
            self._jobs_after = max(self._jobs_after, finished)

    def snapshot(self) -> dict[str, Any]:
        """The database-derived values of one scrape (and the histograms brought up to date)."""
        with self.sessions() as session:
            self._read_finished(session)
            by_status = dict(session.execute(select(Job.status, func.count()).group_by(Job.status)).all())
            oldest = session.scalar(select(func.min(Job.created_at)).where(Job.status == JobStatus.queued))
            recordings, stored = session.execute(
                select(func.count(), func.coalesce(func.sum(RecordingRow.total_bytes), 0))
            ).one()
        if isinstance(oldest, datetime) and oldest.tzinfo is None:
            oldest = oldest.replace(tzinfo=UTC)
        age = (datetime.now(UTC) - oldest).total_seconds() if oldest is not None else 0.0
        return {
            "jobs": {s.value: int(by_status.get(s, 0)) for s in JobStatus},
            "queue_oldest_age_s": max(age, 0.0),
            "recordings": int(recordings),
            "recording_bytes": int(stored),
        }


def _families(metrics: Metrics) -> Iterator[Any]:
    from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily

    snap = metrics.snapshot()
    jobs = GaugeMetricFamily("atcbias_jobs", "Jobs per state (database)", labels=["status"])
    for status, n in snap["jobs"].items():
        jobs.add_metric([status], n)
    yield jobs
    yield GaugeMetricFamily(
        "atcbias_queue_depth", "Jobs queued for a worker (database)", value=snap["jobs"][JobStatus.queued.value]
    )
    yield GaugeMetricFamily(
        "atcbias_queue_oldest_age_seconds", "Age of the oldest queued job, 0 if none", value=snap["queue_oldest_age_s"]
    )
    yield GaugeMetricFamily("atcbias_recordings", "Recordings stored (database)", value=snap["recordings"])
    yield GaugeMetricFamily(
        "atcbias_recording_bytes", "Bytes of the recordings stored (database)", value=snap["recording_bytes"]
    )
    yield CounterMetricFamily(
        "atcbias_upload_bytes", "Bytes of upload bodies received by this process", value=metrics.upload_bytes
    )
    if metrics.parse_slots is not None:
        parses = GaugeMetricFamily(
            "atcbias_upload_parses", "Uploads being parsed and waiting for a parse slot now", labels=["state"]
        )
        parses.add_metric(["running"], metrics.parse_slots.busy)
        parses.add_metric(["waiting"], metrics.parse_slots.waiting)
        yield parses
    requests = CounterMetricFamily(
        "atcbias_http_requests", "HTTP requests answered by this process", labels=["method", "route", "status"]
    )
    for request_key, n in sorted(metrics.requests.items()):
        requests.add_metric(list(request_key), n)
    yield requests
    histograms: list[tuple[str, str, list[str], dict[tuple[str, ...], Histogram]]] = [
        (
            "atcbias_http_request_duration_seconds",
            "HTTP request duration",
            ["method", "route"],
            dict(metrics.durations),
        ),
        (
            "atcbias_stage_duration_seconds",
            "Estimator stage durations of the jobs that succeeded since this "
            "process started (report diagnostics.timings_s)",
            ["stage"],
            {(k,): v for k, v in metrics.stages.items()},
        ),
        (
            "atcbias_job_duration_seconds",
            "Wait (created to started) and run (started to finished) time of the "
            "jobs that ended since this process started",
            ["phase", "status"],
            dict(metrics.jobs),
        ),
    ]
    for name, doc, labels, table in histograms:
        family = HistogramMetricFamily(name, doc, labels=labels)
        for key, hist in sorted(table.items()):
            family.add_metric(list(key), hist.cumulative(), sum_value=hist.total)
        yield family


def render(metrics: Metrics) -> tuple[bytes, str]:
    """The exposition text of one scrape and its content type (``ImportError`` without prometheus_client)."""
    from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest

    class _Collector:
        def collect(self) -> Iterator[Any]:
            return _families(metrics)

    registry = CollectorRegistry(auto_describe=False)
    registry.register(_Collector())
    return generate_latest(registry), CONTENT_TYPE_LATEST


class RequestObserver:
    """ASGI middleware: request counts and durations per route, upload bytes, and the access log (one line per
    request on logger ``atcbias.access`` with ``method``, ``path``, ``status``, ``duration_ms``, ``bytes``,
    ``client`` as extra fields)."""

    def __init__(self, app: ASGIApp, *, metrics: Metrics, access_log: bool) -> None:
        self.app = app
        self.metrics = metrics
        self.access_log = access_log

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        method = scope["method"]
        is_upload = method == "POST" and scope["path"] == "/recordings"
        status = 500
        sent = 0

        async def counting_receive() -> Message:
            message = await receive()
            if is_upload and message["type"] == "http.request":
                self.metrics.upload_bytes += len(message.get("body", b""))
            return message

        async def observing_send(message: Message) -> None:
            nonlocal status, sent
            if message["type"] == "http.response.start":
                status = message["status"]
            elif message["type"] == "http.response.body":
                sent += len(message.get("body", b""))
            await send(message)

        try:
            await self.app(scope, counting_receive, observing_send)
        finally:
            seconds = time.perf_counter() - start
            route = scope.get("route")
            template = getattr(route, "path", None) or getattr(route, "path_format", None) or "unmatched"
            self.metrics.request(method, template, status, seconds)
            if self.access_log:
                client = scope.get("client")
                where = f"{client[0]}:{client[1]}" if client else "-"
                query = scope.get("query_string", b"").decode("latin-1")
                path = scope["path"] + (f"?{query}" if query else "")
                access_log.info(
                    '%s "%s %s" %d %.1f ms %d B',
                    where,
                    method,
                    path,
                    status,
                    1e3 * seconds,
                    sent,
                    extra={
                        "method": method,
                        "path": path,
                        "route": template,
                        "status": status,
                        "duration_ms": round(1e3 * seconds, 3),
                        "bytes": sent,
                        "client": where,
                    },
                )

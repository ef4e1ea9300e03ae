"""``/healthz``: database, broker, result backend, storage and workers (no API key needed).

Anonymous callers get status words only, one per dependency (``"ok"`` or ``"down"``; the workers also
``"idle"``), and the age of the oldest queued job: no host, port or exception text. What went wrong is
written to the log.

Workers are judged from their signs of life (every worker's sweeper stamps ``worker_beats`` every
``ATCBIAS_SWEEP_INTERVAL_S`` and removes its row when it stops cleanly; one counts as alive while its last stamp
is younger than ``ATCBIAS_STALE_AFTER_S`` and five sweep intervals) and from the job rows (a worker stamps the
heartbeat of the job it works on every ``ATCBIAS_HEARTBEAT_INTERVAL_S``; dispatching a lost job again is no
work):

- ``down`` (503): there are active jobs, no worker worked on any of them for ``ATCBIAS_STALE_AFTER_S`` and
  the oldest queued job has waited that long too: nobody consumes (dead or jammed);
- ``none``: no active job, and every worker that registered is silent (killed or frozen; nothing waits, so the
  service still answers 200, but the next job would wait);
- ``idle``: no active job, and a worker is alive (or none ever registered: nothing tells);
- ``ok``: active jobs being worked on (or the oldest queued job is younger than ``ATCBIAS_STALE_AFTER_S``).

``workers_alive`` counts the workers alive.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from fastapi import APIRouter
from sqlalchemy import text
from starlette.concurrency import run_in_threadpool

from api.deps import SessionMakerDep, SettingsDep, StorageDep
from api.errors import ApiError
from api.queue import check_url
from atcbias.db import access
from atcbias.enums import ErrorCode
from atcbias.settings import Settings

router = APIRouter(tags=["health"])
log = logging.getLogger("atcbias.api")


def _probe(name: str, fn: Callable[[], object]) -> str:
    try:
        fn()
        return "ok"
    except Exception as exc:
        log.warning("healthz: %s down: %s: %s", name, type(exc).__name__, exc)
        return "down"


def alive_window_s(settings: Settings) -> float:
    """How recent a worker's sign of life must be for it to count as alive (a few missed rounds of a busy
    sweeper are no death)."""
    return max(settings.stale_after_s, 5 * settings.sweep_interval_s)


def workers_state(health: access.WorkHealth, settings: Settings) -> str:
    """``ok`` / ``idle`` / ``none`` / ``down`` of the workers (module docstring)."""
    limit = settings.stale_after_s
    registered_but_silent = health.last_worker_beat_s is not None and health.last_worker_beat_s > alive_window_s(
        settings
    )
    if health.active == 0:
        return "none" if registered_but_silent else "idle"
    beat_recent = health.last_heartbeat_s is not None and health.last_heartbeat_s < limit
    queue_young = health.oldest_queued_s is None or health.oldest_queued_s < limit
    return "ok" if beat_recent or queue_young else "down"


@router.get(
    "/healthz",
    summary="Service health",
    responses={503: {"description": "a dependency is down; the details say which (status words only)"}},
)
async def healthz(settings: SettingsDep, sessions: SessionMakerDep, storage: StorageDep) -> dict[str, Any]:
    def checks() -> dict[str, Any]:
        health: list[access.WorkHealth] = []

        def database() -> None:
            with sessions() as s:
                s.execute(text("SELECT 1"))
                health.append(access.work_health(s, alive_within_s=alive_window_s(settings)))

        out: dict[str, Any] = {
            "database": _probe("database", database),
            "broker": _probe("broker", lambda: check_url(settings.effective_broker_url)),
        }
        if settings.effective_result_backend != settings.effective_broker_url:
            out["result_backend"] = _probe("result backend", lambda: check_url(settings.effective_result_backend))
        out["storage"] = _probe("storage", storage.check)
        if health:
            out["workers"] = workers_state(health[0], settings)
            out["workers_alive"] = health[0].workers_alive
            oldest = health[0].oldest_queued_s
            out["oldest_queued_s"] = None if oldest is None else round(oldest, 1)
            if out["workers"] == "down":
                log.warning(
                    "healthz: workers down: %d active jobs, last job heartbeat %.0f s ago, oldest queued job %.0f s "
                    "old, last sign of life of any worker %s s ago",
                    health[0].active,
                    health[0].last_heartbeat_s or 0.0,
                    oldest or 0.0,
                    "never" if health[0].last_worker_beat_s is None else f"{health[0].last_worker_beat_s:.0f}",
                )
        return out

    status = await run_in_threadpool(checks)
    down = [name for name, state in status.items() if state == "down"]
    if down:
        raise ApiError(ErrorCode.service_unavailable, f"{', '.join(down)} down (the server log has details)", status)
    return status

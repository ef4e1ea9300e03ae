"""``/healthz``: database, broker, result backend and storage reachable (no API key needed)."""

from __future__ import annotations

from collections.abc import Callable

from fastapi import APIRouter
from sqlalchemy import text
from starlette.concurrency import run_in_threadpool

from api.deps import SessionMakerDep, SettingsDep, StorageDep
from api.errors import ApiError
from api.queue import check_url
from atcbias.enums import ErrorCode

router = APIRouter(tags=["health"])


def _probe(fn: Callable[[], object]) -> str:
    try:
        fn()
        return "ok"
    except Exception as exc:
        return f"down: {type(exc).__name__}: {exc}"[:300]


@router.get("/healthz", summary="Service health",
            responses={503: {"description": "a dependency is down; details name which"}})
async def healthz(settings: SettingsDep, sessions: SessionMakerDep, storage: StorageDep) -> dict[str, str]:
    def database() -> None:
        with sessions() as s:
            s.execute(text("SELECT 1"))

    def checks() -> dict[str, str]:
        out = {"database": _probe(database), "broker": _probe(lambda: check_url(settings.effective_broker_url))}
        if settings.effective_result_backend != settings.effective_broker_url:
            out["result_backend"] = _probe(lambda: check_url(settings.effective_result_backend))
        out["storage"] = _probe(storage.check)
        return out

    status = await run_in_threadpool(checks)
    down = [name for name, state in status.items() if state != "ok"]
    if down:
        raise ApiError(ErrorCode.service_unavailable, f"{', '.join(down)} down: "
                       + "; ".join(f"{n}: {status[n][6:]}" for n in down), status)
    return status

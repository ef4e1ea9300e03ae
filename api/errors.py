"""Errors of the HTTP API: one exception type (:class:`ApiError`) with a code of
:class:`atcbias.enums.ErrorCode` and one handler that turns it, FastAPI's request validation errors, unknown
routes and unexpected failures into the contract's shape::

    {"error": {"code": "<machine_code>", "message": "<what is wrong and how to fix it>", "details": {...}}}

The body is always encodable: details are made JSON-safe (non-finite numbers as their text, long strings and
lists cut short), so that a hostile value echoed back cannot turn a 4xx into a 500. A database that does not
answer is 503 ``database_unavailable`` and full or unreachable storage 503 ``storage_unavailable`` (with
``Retry-After``), never 500. A value the database refuses (SQLAlchemy's ``DataError``: PostgreSQL takes no NUL
character in text, no string longer than its column) is the request's fault: 422 ``invalid_request`` — a safety
net, since the routes check ids before any query (:func:`atcbias.db.models.is_id`).
"""

from __future__ import annotations

import errno
import logging
import math
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy import exc as sa_exc
from starlette.exceptions import HTTPException as StarletteHTTPException

from atcbias.enums import ErrorCode
from atcbias.storage import StorageError

__all__ = ["HTTP_STATUS", "ApiError", "install_error_handler", "not_found"]

log = logging.getLogger("atcbias.api")


HTTP_STATUS: dict[ErrorCode, int] = {
    ErrorCode.bad_request: 400,
    ErrorCode.invalid_upload: 400,
    ErrorCode.invalid_recording: 422,
    ErrorCode.missing_api_key: 401,
    ErrorCode.invalid_api_key: 401,
    ErrorCode.revoked_api_key: 403,
    ErrorCode.not_found: 404,
    ErrorCode.method_not_allowed: 405,
    ErrorCode.job_not_finished: 409,
    ErrorCode.upload_too_large: 413,
    ErrorCode.unsupported_media_type: 415,
    ErrorCode.invalid_request: 422,
    ErrorCode.invalid_options: 422,
    ErrorCode.not_encodable: 422,
    ErrorCode.too_many_active_jobs: 429,
    ErrorCode.too_many_recordings: 429,
    ErrorCode.storage_quota_exceeded: 413,
    ErrorCode.service_unavailable: 503,
    ErrorCode.broker_unavailable: 503,
    ErrorCode.database_unavailable: 503,
    ErrorCode.storage_unavailable: 503,
    ErrorCode.internal_error: 500,
}
"""HTTP status of every code the API answers with (the job-only codes of :class:`ErrorCode` are absent)."""

MAX_DETAIL_STRING = 500
MAX_DETAIL_ITEMS = 50
MAX_DETAIL_DEPTH = 8
RETRY_AFTER_S = "5"
FULL_DISK = (errno.ENOSPC, errno.EDQUOT)


def json_safe_details(value: Any, depth: int = 0) -> Any:
    """``value`` as plain JSON: non-finite floats as their text (``"nan"``, ``"inf"``), strings cut at
    :data:`MAX_DETAIL_STRING` characters, lists and objects at :data:`MAX_DETAIL_ITEMS` items and
    :data:`MAX_DETAIL_DEPTH` levels, anything else as its ``repr`` (cut as well)."""
    if depth > MAX_DETAIL_DEPTH:
        return "..."
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, int):
        return value if abs(value) < 1 << 63 else f"{str(value)[:20]}...({len(str(value))} digits)"
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)
    if isinstance(value, str):
        return value if len(value) <= MAX_DETAIL_STRING else value[:MAX_DETAIL_STRING] + "..."
    if isinstance(value, dict):
        items = list(value.items())[:MAX_DETAIL_ITEMS]
        return {str(json_safe_details(k, depth + 1)): json_safe_details(v, depth + 1) for k, v in items}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [json_safe_details(v, depth + 1) for v in list(value)[:MAX_DETAIL_ITEMS]]
    try:
        encoded = jsonable_encoder(value)  # dates, enums, pydantic models: primitives, lists and dicts
    except Exception:
        encoded = repr(value)
    return json_safe_details(encoded, depth + 1)


class ApiError(Exception):
    """The one error type of the API."""

    def __init__(
        self,
        code: ErrorCode,
        message: str,
        details: dict[str, Any] | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.details = details or {}
        self.headers = headers

    def body(self) -> dict[str, Any]:
        limit = 4 * MAX_DETAIL_STRING
        message = self.message if len(self.message) <= limit else self.message[:limit] + "..."
        return {"error": {"code": self.code.value, "message": message, "details": json_safe_details(self.details)}}

    def response(self) -> JSONResponse:
        return JSONResponse(self.body(), status_code=self.status, headers=self.headers)

    @property
    def status(self) -> int:
        return HTTP_STATUS.get(self.code, 500)


def not_found(what: str, ident: str) -> ApiError:
    return ApiError(ErrorCode.not_found, f"no {what} {ident!r} for this API key", {what: ident})


def _from_http(exc: StarletteHTTPException) -> ApiError:
    if exc.status_code == 404:
        return ApiError(ErrorCode.not_found, "no such resource; see /openapi.json for the endpoints")
    if exc.status_code == 405:
        return ApiError(
            ErrorCode.method_not_allowed, f"method not allowed: {exc.detail}", headers=dict(exc.headers or {})
        )
    code = {
        400: ErrorCode.bad_request,
        401: ErrorCode.invalid_api_key,
        413: ErrorCode.upload_too_large,
        415: ErrorCode.unsupported_media_type,
        422: ErrorCode.invalid_request,
        503: ErrorCode.service_unavailable,
    }.get(exc.status_code, ErrorCode.internal_error)
    return ApiError(code, str(exc.detail), headers=dict(exc.headers or {}))


def _from_validation(exc: RequestValidationError) -> ApiError:
    problems = []
    for err in exc.errors():
        loc = [str(p) for p in err.get("loc", ())]
        problems.append({"location": ".".join(loc), "message": err.get("msg", ""), "type": err.get("type", "")})
    summary = "; ".join(f"{p['location']}: {p['message']}" for p in problems[:5])
    return ApiError(ErrorCode.invalid_request, f"invalid request: {summary}", {"errors": problems})


def _database_down_types() -> tuple[type[Exception], ...]:
    types: list[type[Exception]] = [
        sa_exc.OperationalError,
        sa_exc.InterfaceError,
        sa_exc.DisconnectionError,
        sa_exc.TimeoutError,
    ]
    try:
        import psycopg

        types.append(psycopg.OperationalError)
    except ImportError:  # pragma: no cover - psycopg is a dependency of the service
        pass
    return tuple(types)


_DATABASE_DOWN = _database_down_types()


def unavailable(exc: BaseException) -> ApiError | None:
    """503 for a database that does not answer and for full or unreachable storage; None for anything else."""
    if isinstance(exc, _DATABASE_DOWN):
        return ApiError(
            ErrorCode.database_unavailable,
            "the service database is not reachable right now; try again later",
            headers={"Retry-After": RETRY_AFTER_S},
        )
    if isinstance(exc, OSError) and exc.errno in FULL_DISK:
        return ApiError(
            ErrorCode.storage_unavailable,
            "the service's storage is full; nothing was stored, try again later",
            headers={"Retry-After": RETRY_AFTER_S},
        )
    if isinstance(exc, StorageError):
        return ApiError(
            ErrorCode.storage_unavailable,
            "the service's storage is not usable right now; try again later",
            headers={"Retry-After": RETRY_AFTER_S},
        )
    return None


def refused_value(exc: sa_exc.DataError) -> ApiError:
    """422 for a value of the request that the database refuses to take or compare."""
    reason = str(exc.orig).strip().splitlines()[0][:200] if exc.orig is not None else type(exc).__name__
    return ApiError(
        ErrorCode.invalid_request,
        f"a value of the request cannot be used by the database ({reason}); check the ids and parameters sent",
        {"reason": reason},
    )


async def _handle(request: Request, exc: Exception) -> JSONResponse:
    down = None if isinstance(exc, (ApiError, StarletteHTTPException, RequestValidationError)) else unavailable(exc)
    if isinstance(exc, ApiError):
        err = exc
    elif isinstance(exc, RequestValidationError):
        err = _from_validation(exc)
    elif isinstance(exc, StarletteHTTPException):
        err = _from_http(exc)
    elif down is not None:
        log.warning("%s %s: %s (%s: %s)", request.method, request.url.path, down.code.value, type(exc).__name__, exc)
        err = down
    elif isinstance(exc, sa_exc.DataError):
        log.warning("%s %s: the database refused a value: %s", request.method, request.url.path, exc.orig)
        err = refused_value(exc)
    else:
        log.exception("unexpected error on %s %s", request.method, request.url.path)
        err = ApiError(ErrorCode.internal_error, f"internal error ({type(exc).__name__}); the server log has details")
    return err.response()


_UNAVAILABLE = (*_DATABASE_DOWN, sa_exc.DataError, OSError, StorageError)
"""Handled like ApiError (not as a server error that Starlette logs and re-raises): each becomes 503, 422 or
500."""


def install_error_handler(app: FastAPI) -> None:
    """Register :func:`_handle` for every exception type the API can raise."""
    for exc_type in (ApiError, RequestValidationError, StarletteHTTPException, *_UNAVAILABLE, Exception):
        app.add_exception_handler(exc_type, _handle)

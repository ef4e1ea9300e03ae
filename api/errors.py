"""Errors of the HTTP API: one exception type (:class:`ApiError`) with a code of
:class:`atcbias.enums.ErrorCode` and one handler that turns it, FastAPI's request validation errors, unknown
routes and unexpected failures into the contract's shape::

    {"error": {"code": "<machine_code>", "message": "<what is wrong and how to fix it>", "details": {...}}}
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from atcbias.enums import ErrorCode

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
    ErrorCode.too_many_active_jobs: 429,
    ErrorCode.service_unavailable: 503,
    ErrorCode.broker_unavailable: 503,
    ErrorCode.internal_error: 500,
}
"""HTTP status of every code the API answers with (the job-only codes of :class:`ErrorCode` are absent)."""


class ApiError(Exception):
    """The one error type of the API."""

    def __init__(self, code: ErrorCode, message: str, details: dict[str, Any] | None = None,
                 headers: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.details = details or {}
        self.headers = headers

    def body(self) -> dict[str, Any]:
        return {"error": {"code": self.code.value, "message": self.message, "details": jsonable_encoder(self.details)}}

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
        return ApiError(ErrorCode.method_not_allowed, f"method not allowed: {exc.detail}",
                        headers=dict(exc.headers or {}))
    code = {400: ErrorCode.bad_request, 401: ErrorCode.invalid_api_key, 413: ErrorCode.upload_too_large,
            415: ErrorCode.unsupported_media_type, 422: ErrorCode.invalid_request,
            503: ErrorCode.service_unavailable}.get(exc.status_code, ErrorCode.internal_error)
    return ApiError(code, str(exc.detail), headers=dict(exc.headers or {}))


def _from_validation(exc: RequestValidationError) -> ApiError:
    problems = []
    for err in exc.errors():
        loc = [str(p) for p in err.get("loc", ())]
        problems.append({"location": ".".join(loc), "message": err.get("msg", ""), "type": err.get("type", "")})
    summary = "; ".join(f"{p['location']}: {p['message']}" for p in problems[:5])
    return ApiError(ErrorCode.invalid_request, f"invalid request: {summary}", {"errors": problems})


async def _handle(request: Request, exc: Exception) -> JSONResponse:
    if isinstance(exc, ApiError):
        err = exc
    elif isinstance(exc, RequestValidationError):
        err = _from_validation(exc)
    elif isinstance(exc, StarletteHTTPException):
        err = _from_http(exc)
    else:
        log.exception("unexpected error on %s %s", request.method, request.url.path)
        err = ApiError(ErrorCode.internal_error, f"internal error ({type(exc).__name__}); the server log has details")
    return err.response()


def install_error_handler(app: FastAPI) -> None:
    """Register :func:`_handle` for every exception type the API can raise."""
    for exc_type in (ApiError, RequestValidationError, StarletteHTTPException, Exception):
        app.add_exception_handler(exc_type, _handle)

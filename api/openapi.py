"""The OpenAPI document of the API (``/openapi.json``, checked in as ``docs/openapi.json``).

FastAPI writes the paths and the models; :func:`build_openapi` adds what it cannot know: the bearer security
scheme (Swagger UI's *Authorize* button) on every route but the anonymous ones, the real error model
(:class:`api.schemas.ErrorResponse`) in place of FastAPI's validation-error shape, and every error status each
route can answer with the error codes it carries (:data:`ROUTE_ERRORS`).
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from api.options import OptionsModel
from api.schemas import ErrorResponse

__all__ = ["ANONYMOUS", "ROUTE_ERRORS", "build_openapi"]

SECURITY_SCHEME = "bearerAuth"
ANONYMOUS = {"/healthz", "/metrics"}
"""Paths that need no API key."""

_AUTH = {401: ["missing_api_key", "invalid_api_key"], 403: ["revoked_api_key"]}
_QUERY = {422: ["invalid_request"]}
_RESULTS = {**_AUTH, 404: ["not_found"], 409: ["job_not_finished"], **_QUERY}
ROUTE_ERRORS: dict[tuple[str, str], dict[int, list[str]]] = {
    ("post", "/recordings"): {
        **_AUTH,
        400: ["invalid_upload", "bad_request"],
        413: ["upload_too_large", "storage_quota_exceeded"],
        415: ["unsupported_media_type"],
        422: ["invalid_recording", "invalid_request"],
        429: ["too_many_recordings"],
        503: ["service_unavailable"],
    },
    ("get", "/recordings"): {**_AUTH, **_QUERY},
    ("get", "/recordings/{recording_id}"): {**_AUTH, 404: ["not_found"]},
    ("delete", "/recordings/{recording_id}"): {**_AUTH, 404: ["not_found"]},
    ("post", "/jobs"): {
        **_AUTH,
        400: ["bad_request"],
        404: ["not_found"],
        422: ["invalid_options", "invalid_recording", "invalid_request"],
        429: ["too_many_active_jobs"],
        503: ["broker_unavailable"],
    },
    ("get", "/jobs"): {**_AUTH, **_QUERY},
    ("get", "/jobs/{job_id}"): {**_AUTH, 404: ["not_found"]},
    ("post", "/jobs/{job_id}/cancel"): {**_AUTH, 404: ["not_found"]},
    ("get", "/jobs/{job_id}/report"): {**_AUTH, 404: ["not_found"], 409: ["job_not_finished"]},
    ("get", "/jobs/{job_id}/report.html"): {**_AUTH, 404: ["not_found"], 409: ["job_not_finished"]},
    ("get", "/jobs/{job_id}/sensors"): _RESULTS,
    ("get", "/jobs/{job_id}/targets"): _RESULTS,
    ("get", "/jobs/{job_id}/cells"): _RESULTS,
    ("get", "/jobs/{job_id}/corrected/{table}"): {**_RESULTS, 422: ["invalid_request", "not_encodable"]},
    ("get", "/sensors/{sensor}/history"): {**_AUTH, 404: ["not_found"], **_QUERY},
    ("get", "/sensors/{sensor}/history.html"): {**_AUTH, 404: ["not_found"], **_QUERY},
    ("get", "/healthz"): {503: ["service_unavailable"]},
    ("get", "/metrics"): {503: ["service_unavailable"]},
}
"""Error statuses of every route and the codes each carries (tests check that every route is listed, that each
code has that status in :data:`api.errors.HTTP_STATUS`, and that no route answers an undocumented status)."""


def _keyed(errors: dict[int, list[str]]) -> dict[int, list[str]]:
    """A route that reads the API key reads the database first: it may answer 503 ``database_unavailable``."""
    if 401 not in errors:
        return errors
    unavailable = [code for code in errors.get(503, []) if code != "database_unavailable"]
    return {**errors, 503: [*unavailable, "database_unavailable"]}


ROUTE_ERRORS = {route: _keyed(errors) for route, errors in ROUTE_ERRORS.items()}

STATUS_TEXT = {
    400: "Malformed request: a body that cannot be parsed (bytes that are not UTF-8 JSON) or a broken multipart form",
    401: "No API key, or an unknown one",
    403: "The API key was revoked",
    404: "No such recording or job for this API key (or no such table, or no estimates of that sensor)",
    409: "The job has no results (not finished, failed or cancelled)",
    413: "The upload exceeds the size limit",
    415: "The upload is not multipart/form-data",
    422: "Invalid parameters, body or options, an invalid recording, or a recording the estimator cannot use",
    429: "Too many queued/running jobs, or too many recordings, for this API key",
    503: "A dependency (database, broker, storage) is not reachable, an optional package is missing, or every "
    "upload parser stayed busy (try again after Retry-After)",
}


def _error_response(status: int, codes: list[str]) -> dict[str, Any]:
    example = {"error": {"code": codes[0], "message": STATUS_TEXT.get(status, ""), "details": {}}}
    return {
        "description": f"{STATUS_TEXT.get(status, 'Error')}. Codes: {', '.join(codes)}.",
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorResponse"}, "example": example}},
    }


def build_openapi(app: FastAPI) -> dict[str, Any]:
    """The document of ``app`` with security, error model and error responses filled in."""
    doc = get_openapi(
        title=app.title, version=app.version, description=app.description, routes=app.routes, tags=app.openapi_tags
    )
    schemas = doc.setdefault("components", {}).setdefault("schemas", {})
    schemas.pop("HTTPValidationError", None)
    schemas.pop("ValidationError", None)
    error_schema = ErrorResponse.model_json_schema(ref_template="#/components/schemas/{model}")
    for name, sub in error_schema.pop("$defs", {}).items():
        schemas[name] = sub
    schemas["ErrorResponse"] = error_schema
    schemas["EstimationOptions"] = OptionsModel.model_json_schema(ref_template="#/components/schemas/{model}")
    doc["components"]["securitySchemes"] = {
        SECURITY_SCHEME: {
            "type": "http",
            "scheme": "bearer",
            "description": "An API key: `atcbias keys create NAME` prints one (shown once).",
        }
    }
    for path, item in doc["paths"].items():
        for method, op in item.items():
            if path not in ANONYMOUS:
                op["security"] = [{SECURITY_SCHEME: []}]
            responses = op.setdefault("responses", {})
            responses.pop("422", None)
            for status, codes in sorted(ROUTE_ERRORS.get((method, path), {}).items()):
                responses[str(status)] = _error_response(status, codes)
    return doc

"""Two ASGI middlewares that hold for every route, present and future.

**Strict JSON request bodies.** JSON has no NaN or Infinity, but Python's parser accepts ``NaN``, ``Infinity``
and turns ``1e400`` into ``inf``; deeply nested arrays exhaust the stack and integers of thousands of digits
are refused with a ValueError. A JSON body (``application/json`` or ``+json``) is parsed here first, and any
of those is answered 422 ``invalid_request`` naming where it is (``body.options.gate``) before a route, a
schema or the estimator's options model sees it. Bodies beyond :data:`MAX_JSON_BODY` octets are 413.

**CSV downloads without formulas.** Every ``text/csv`` response is rewritten as it streams by
:class:`atcbias.csv_safety.CsvNeutraliser`: a cell that a spreadsheet would run as a formula (it starts with
``=``, ``+``, ``-``, ``@``, a tab or a carriage return and is no number) gets a leading ``'``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from fastapi import FastAPI

from api.errors import ApiError
from atcbias.csv_safety import CsvNeutraliser
from atcbias.enums import ErrorCode

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

MAX_JSON_BODY = 1024 * 1024
MAX_JSON_DEPTH = 64
MAX_INT_DIGITS = 30


# --------------------------------------------------------------------------------------------------
# JSON bodies
# --------------------------------------------------------------------------------------------------


class _Refused(Exception):
    def __init__(self, message: str, location: str = "body") -> None:
        super().__init__(message)
        self.message, self.location = message, location


def _int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise _Refused(f"an integer of {len(text)} digits (at most {MAX_INT_DIGITS})")
    return int(text)


def _check(value: Any, path: str, depth: int) -> None:
    """Raise :class:`_Refused` at the first non-finite number or beyond :data:`MAX_JSON_DEPTH` levels."""
    if depth > MAX_JSON_DEPTH:
        raise _Refused(f"nested deeper than {MAX_JSON_DEPTH} levels", path)
    if isinstance(value, float) and not math.isfinite(value):
        raise _Refused(
            "a number that is not finite (NaN, Infinity or beyond the float range, e.g. 1e400); JSON "
            "numbers must be finite",
            path,
        )
    if isinstance(value, dict):
        for k, v in value.items():
            _check(v, f"{path}.{k}", depth + 1)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check(v, f"{path}.{i}", depth + 1)


def check_json(body: bytes) -> None:
    """Raise :class:`_Refused` if ``body`` is JSON that the API must not accept (module docstring). Text that
    is not JSON at all passes: the route's own parser answers it with 422."""
    depth = max_depth = 0
    in_string = escaped = False
    for byte in body:  # nesting is bounded before the (recursive) parser runs
        if in_string:
            if escaped:
                escaped = False
            elif byte == 0x5C:
                escaped = True
            elif byte == 0x22:
                in_string = False
        elif byte == 0x22:
            in_string = True
        elif byte in (0x5B, 0x7B):
            depth += 1
            max_depth = max(max_depth, depth)
            if max_depth > MAX_JSON_DEPTH:
                raise _Refused(f"nested deeper than {MAX_JSON_DEPTH} levels")
        elif byte in (0x5D, 0x7D):
            depth -= 1
    try:
        value = json.loads(body, parse_int=_int)
    except _Refused:
        raise
    except (ValueError, RecursionError):
        return
    _check(value, "body", 0)


def _is_json(scope: Scope) -> bool:
    """A JSON body, or a body without Content-Type (which FastAPI parses as JSON too)."""
    for name, value in scope.get("headers", ()):
        if name == b"content-type":
            mime = value.split(b";", 1)[0].strip().lower()
            return mime == b"application/json" or mime.endswith(b"+json")
    return scope.get("method") in ("POST", "PUT", "PATCH")


class StrictJsonBodies:
    """Refuse JSON request bodies with non-finite numbers, huge integers or deep nesting (module docstring)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not _is_json(scope):
            await self.app(scope, receive, send)
            return
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:
            message = await receive()
            if message["type"] != "http.request":  # client gone
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > MAX_JSON_BODY:
                err = ApiError(
                    ErrorCode.upload_too_large,
                    f"a JSON body may have at most {MAX_JSON_BODY} octets",
                    {"max_bytes": MAX_JSON_BODY},
                )
                await err.response()(scope, receive, send)
                return
            chunks.append(chunk)
            more = message.get("more_body", False)
        body = b"".join(chunks)
        try:
            check_json(body)
        except _Refused as exc:
            err = ApiError(
                ErrorCode.invalid_request,
                f"invalid request: {exc.location}: {exc.message}",
                {"errors": [{"location": exc.location, "message": exc.message, "type": "json_refused"}]},
            )
            await err.response()(scope, receive, send)
            return
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


# --------------------------------------------------------------------------------------------------
# CSV responses
# --------------------------------------------------------------------------------------------------


class NeutraliseCsv:
    """Rewrite every ``text/csv`` response through a :class:`CsvNeutraliser`."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        rewriter: CsvNeutraliser | None = None

        async def wrapped(message: Message) -> None:
            nonlocal rewriter
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", ()))
                ctype = next((v for k, v in headers if k.lower() == b"content-type"), b"")
                if ctype.split(b";", 1)[0].strip().lower() == b"text/csv":
                    rewriter = CsvNeutraliser()
                    message = {**message, "headers": [(k, v) for k, v in headers if k.lower() != b"content-length"]}
            elif message["type"] == "http.response.body" and rewriter is not None:
                body = rewriter.feed(message.get("body", b""))
                if not message.get("more_body", False):
                    body += rewriter.close()
                message = {**message, "body": body}
            await send(message)

        await self.app(scope, receive, wrapped)


def install_guards(app: FastAPI) -> None:
    """Add both middlewares to ``app``."""
    app.add_middleware(NeutraliseCsv)
    app.add_middleware(StrictJsonBodies)

"""Log output of the service processes: plain text or one JSON object per line (``ATCBIAS_LOG_FORMAT``).

:func:`configure_logging` gives the root logger one handler on stderr (replacing the one it added before, never
touching handlers that others added) at ``ATCBIAS_LOG_LEVEL``; with ``json`` it also gives uvicorn's own loggers
the JSON format. A JSON line carries ``time`` (ISO 8601 UTC), ``level``, ``logger``, ``message``, the exception
text if any, and the fields passed as ``extra`` (the access log's ``method``, ``path``, ``status``,
``duration_ms``, ``bytes``, ``client``).
"""

from __future__ import annotations

import json
import logging
import sys
from datetime import UTC, datetime
from typing import Any

__all__ = ["JsonFormatter", "configure_logging"]

_STANDARD = set(vars(logging.LogRecord("", 0, "", 0, "", None, None))) | {"message", "asctime", "taskName"}
"""Attributes every LogRecord has; anything else on a record came from ``extra``."""

TEXT_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
UVICORN_LOGGERS = ("uvicorn", "uvicorn.error", "uvicorn.access")


class JsonFormatter(logging.Formatter):
    """One JSON object per record."""

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "time": datetime.fromtimestamp(record.created, tz=UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname.lower(),
            "logger": record.name,
            "message": record.getMessage(),
        }
        for key, value in vars(record).items():
            if key not in _STANDARD and not key.startswith("_"):
                out[key] = value
        if record.exc_info:
            out["exception"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str, ensure_ascii=False)


def _formatter(log_format: str) -> logging.Formatter:
    return JsonFormatter() if log_format == "json" else logging.Formatter(TEXT_FORMAT)


def configure_logging(log_level: str = "info", log_format: str = "text") -> logging.Handler:
    """Route every log record of the process to stderr in ``log_format`` (``text`` or ``json``); returns the
    handler. Idempotent."""
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, "_atcbias", False):
            root.removeHandler(h)
    handler = logging.StreamHandler(sys.stderr)
    handler._atcbias = True  # type: ignore[attr-defined]
    handler.setFormatter(_formatter(log_format))
    root.addHandler(handler)
    root.setLevel(log_level.upper())
    if log_format == "json":
        for name in UVICORN_LOGGERS:
            for h in logging.getLogger(name).handlers:
                h.setFormatter(JsonFormatter())
    return handler

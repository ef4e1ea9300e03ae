"""The recording loader's per-file limits from the service settings.

``ATCBIAS_MAX_DECOMPRESSED_BYTES`` and ``ATCBIAS_MAX_ROWS_PER_FILE`` are handed to the contract parser as a
``recording.Limits`` wherever the service parses a recording (the API's upload check, the worker's load),
if the installed parser takes one (``load_recording(..., limits=...)``); otherwise the API's own streaming
pre-check (``api/upload_check.py``) is what enforces them.
"""

from __future__ import annotations

import inspect
from typing import Any

from atcbias.settings import Settings


def loader_kwargs(settings: Settings) -> dict[str, Any]:
    """``{"limits": recording.Limits(...)}`` for ``recording.load_recording``, or ``{}`` when the installed
    parser has no limits parameter."""
    import recording

    limits_type = getattr(recording, "Limits", None)
    try:
        accepts = "limits" in inspect.signature(recording.load_recording).parameters
    except (TypeError, ValueError):
        accepts = False
    if limits_type is None or not accepts:
        return {}
    fields = inspect.signature(limits_type).parameters
    values: dict[str, Any] = {}
    for name in ("max_decompressed_bytes",):
        if name in fields:
            values[name] = settings.max_decompressed_bytes
    for name in ("max_rows", "max_rows_per_file"):
        if name in fields:
            values[name] = settings.max_rows_per_file
    return {"limits": limits_type(**values)}

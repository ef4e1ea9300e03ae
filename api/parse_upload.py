"""The child process that parses a staged upload (``python -m api.parse_upload``), so that whatever an
upload expands to in memory is never the API process's memory: the API starts it with an address-space
limit (``ATCBIAS_VALIDATION_MAX_MEMORY_BYTES``) and reads one JSON line from its standard output.

Input (standard input, JSON): ``{"sensors": path, "files": [path, ...], "settings": {ATCBIAS settings},
"max_memory_bytes": n}``; the address-space limit is set first thing, before the parser is imported.
Output: ``{"ok": {"sensors": [...], "tables": {...}, "ingest": {...} | null}}``, or
``{"recording_error": {"message", "details", "code"}}`` (the parser's :class:`recording.RecordingError`), or
``{"memory_error": message}``. Kept free of the web framework so that it starts quickly.
"""

from __future__ import annotations

import json
import sys
from typing import Any


def parse(request: dict[str, Any]) -> dict[str, Any]:
    import recording
    from atcbias.limits import loader_kwargs
    from atcbias.settings import Settings

    settings = Settings(_env_file=None, **request.get("settings", {}))
    kwargs = loader_kwargs(settings)
    try:
        summary = None
        with_summary = getattr(recording, "load_recording_with_summary", None)
        if with_summary is not None:
            rec, summary = with_summary(request["sensors"], request["files"], **kwargs)
        else:
            rec = recording.load_recording(request["sensors"], request["files"], **kwargs)
    except recording.RecordingError as exc:
        return {
            "recording_error": {"message": str(exc), "details": exc.to_details(), "code": getattr(exc, "code", None)}
        }
    except MemoryError as exc:
        return {"memory_error": str(exc) or "out of memory"}
    ingest = summary.to_dict() if summary is not None and hasattr(summary, "to_dict") else None
    return {"ok": {"sensors": list(rec.setup.sensor_ids), "tables": rec.table_counts(), "ingest": ingest}}


def limit_memory(max_bytes: int) -> None:
    """Cap this process's address space (RLIMIT_AS) and end it when the API process ends (Linux)."""
    import resource
    import signal

    resource.setrlimit(resource.RLIMIT_AS, (max_bytes, max_bytes))
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def main() -> int:
    request = json.loads(sys.stdin.read())
    if request.get("max_memory_bytes"):
        limit_memory(int(request["max_memory_bytes"]))
    try:
        out = parse(request)
    except MemoryError as exc:
        out = {"memory_error": str(exc) or "out of memory"}
    sys.stdout.write(json.dumps(out, default=str) + "\n")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The child process that parses a staged upload (``python -m api.parse_upload``), so that whatever an
upload expands to in memory is never the API process's memory: the API starts it with an address-space
limit (``ATCBIAS_VALIDATION_MAX_MEMORY_BYTES``) and reads its standard output, one JSON object a line.

Input (standard input, JSON): ``{"sensors": path, "files": [path, ...], "settings": {ATCBIAS settings},
"max_memory_bytes": n, "out_dir": path}``; the address-space limit is set first thing, before the parser is
imported. With ``out_dir``, the tables are read, checked and written there chunk by chunk
(``recording.ingest_recording``, ``ATCBIAS_INGEST_CHUNK_ROWS`` rows at a time) in the stored form of
:mod:`recording.stored`, so that this process's memory is that of a chunk rather than of the recording.

Output: a line ``{"parsing": path}`` before each file is read (``sensors.json`` first) and ``{"parsing":
null}`` once all are read, so that the API can name the file even when this process is killed (the kernel's
OOM killer) or crashes in native code; then the result, one of

- ``{"ok": {"sensors": [...], "tables": {...}, "ingest": {...} | null, "stored": {"dir", "parts"}}}`` (``stored``
  only with ``out_dir``: the parts written, in order, and their ``manifest.json`` in ``dir``);
- ``{"recording_error": {"message", "details", "code"}}`` (the parser's :class:`recording.RecordingError`);
- ``{"memory_error": {"message", "file"}}`` (Python's MemoryError under the address-space limit);
- ``{"crash": {"type", "message", "traceback", "file", "started"}}``: any other exception, with the file being
  read (None before the first or after the last) and whether parsing had started (False: the parser could not
  even be set up, which is no fault of the upload).

Kept free of the web framework so that it starts quickly.
"""

from __future__ import annotations

import inspect
import json
import sys
import traceback
from pathlib import Path
from typing import Any

MAX_MESSAGE = 1000
"""Characters of an exception's text passed on to the API (and to the client)."""
MAX_TRACEBACK = 20_000
"""Last characters of a traceback passed on to the API (for its log)."""


class _Progress:
    """The file being read, written to standard output as it changes."""

    def __init__(self) -> None:
        self.file: str | None = None
        self.started = False

    def __call__(self, path: Path | str | None) -> None:
        self.started = True
        self.file = None if path is None else str(path)
        _emit({"parsing": self.file})


def _emit(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj, default=str) + "\n")
    sys.stdout.flush()


def parse(request: dict[str, Any], progress: _Progress | None = None) -> dict[str, Any]:
    """Parse the upload of ``request``; the result object of the module docstring."""
    progress = progress or _Progress()
    try:
        return _parse(request, progress)
    except MemoryError as exc:
        return {"memory_error": {"message": str(exc) or "out of memory", "file": progress.file}}
    except Exception as exc:
        return {
            "crash": {
                "type": type(exc).__name__,
                "message": str(exc)[:MAX_MESSAGE],
                "traceback": traceback.format_exc()[-MAX_TRACEBACK:],
                "file": progress.file,
                "started": progress.started,
            }
        }


def _parse(request: dict[str, Any], progress: _Progress) -> dict[str, Any]:
    import recording
    from atcbias.limits import loader_kwargs
    from atcbias.settings import Settings

    settings = Settings(_env_file=None, **request.get("settings", {}))
    kwargs = loader_kwargs(settings)
    summary = None
    with_summary = getattr(recording, "load_recording_with_summary", None)
    ingest_into = request.get("out_dir")
    try:
        if ingest_into and hasattr(recording, "ingest_recording"):
            done = recording.ingest_recording(
                request["sensors"],
                request["files"],
                ingest_into,
                progress=progress,
                chunk_rows=settings.ingest_chunk_rows,
                **kwargs,
            )
            return {
                "ok": {
                    "sensors": list(done.setup.sensor_ids),
                    "tables": done.tables,
                    "ingest": done.summary.to_dict(),
                    "stored": {"dir": str(ingest_into), "parts": done.parts.parts},
                }
            }
        if with_summary is not None:
            if "progress" in inspect.signature(with_summary).parameters:
                kwargs["progress"] = progress
            else:
                progress(request["sensors"])
            rec, summary = with_summary(request["sensors"], request["files"], **kwargs)
        else:
            progress(request["sensors"])
            rec = recording.load_recording(request["sensors"], request["files"], **kwargs)
    except recording.RecordingError as exc:
        return {
            "recording_error": {"message": str(exc), "details": exc.to_details(), "code": getattr(exc, "code", None)}
        }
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
    progress = _Progress()
    try:
        out = parse(request, progress)
    except MemoryError as exc:  # while reporting another error
        out = {"memory_error": {"message": str(exc) or "out of memory", "file": progress.file}}
    _emit(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

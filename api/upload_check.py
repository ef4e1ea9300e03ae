"""Checks of a staged upload before anything is stored, with the API process's memory bounded whatever the
upload expands to.

1. :func:`precheck` measures every measurement file in a streaming pass (gzip members decompressed piece by
   piece into a counter, never into memory; Parquet from its footer; plain CSV by counting its lines) and
   answers 413 ``upload_too_large`` naming the file and the limit as soon as one of
   ``ATCBIAS_MAX_DECOMPRESSED_BYTES`` / ``ATCBIAS_MAX_ROWS_PER_FILE`` (per file) or
   ``ATCBIAS_MAX_UPLOAD_DECOMPRESSED_BYTES`` / ``ATCBIAS_MAX_UPLOAD_ROWS`` (all files) is passed. A 3 MB
   gzip bomb is refused after reading its first few hundred MB of expansion, in a few MB of memory.
2. :func:`parse_staged` runs the contract parser (``recording.load_recording``, given ``recording.Limits``
   when it takes them) in a child process (:mod:`api.parse_upload`) under an address-space limit
   (``ATCBIAS_VALIDATION_MAX_MEMORY_BYTES``): a file that needs more memory is refused with 413, and the API
   process does not grow by what the recording takes in memory.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from api.errors import ApiError
from api.uploads import StagedUpload, rename_paths
from atcbias.enums import ErrorCode
from atcbias.settings import Settings

READ_BYTES = 1024 * 1024
"""Compressed input read at a time."""
OUT_BYTES = 4 * 1024 * 1024
"""Most decompressed octets produced (and dropped) at a time: the pre-check's memory."""
GZIP_MAGIC = b"\x1f\x8b"
PARQUET_MAGIC = b"PAR1"


@dataclass
class Measure:
    """Decompressed octets and rows of one file (rows: line breaks of text tables, rows of Parquet)."""

    file: str
    bytes: int = 0
    rows: int = 0


@dataclass
class Parsed:
    """What the parser found in a valid upload."""

    sensors: list[str]
    tables: dict[str, int]
    ingest: dict[str, Any] | None = field(default=None)


def _too_large(file: str, what: str, limit: int, setting: str) -> ApiError:
    return ApiError(
        ErrorCode.upload_too_large,
        f"{file}: more than {limit} {what} ({setting}); split the recording into smaller uploads",
        {"file": file, "limit": setting, "max": limit},
    )


def _is_text_table(name: str) -> bool:
    suffixes = {s.lower() for s in Path(name).suffixes}
    return ".csv" in suffixes or ".txt" in suffixes


class _Counter:
    def __init__(self, measure: Measure, *, count_rows: bool, max_bytes: int, max_rows: int) -> None:
        self.m, self.count_rows, self.max_bytes, self.max_rows = measure, count_rows, max_bytes, max_rows

    def add(self, data: bytes) -> None:
        self.m.bytes += len(data)
        if self.count_rows:
            self.m.rows += data.count(b"\n")
        if self.m.bytes > self.max_bytes:
            raise _too_large(self.m.file, "octets once decompressed", self.max_bytes, "ATCBIAS_MAX_DECOMPRESSED_BYTES")
        if self.m.rows > self.max_rows:
            raise _too_large(self.m.file, "rows", self.max_rows, "ATCBIAS_MAX_ROWS_PER_FILE")


def _gunzip_count(fh: Any, counter: _Counter) -> None:
    """Decompress every gzip member of ``fh`` piece by piece into ``counter``; stops quietly at damaged data
    (the parser names that problem)."""
    inflater = zlib.decompressobj(31)
    while True:
        data = fh.read(READ_BYTES)
        if not data:
            return
        while data:
            try:
                counter.add(inflater.decompress(data, OUT_BYTES))
                while inflater.unconsumed_tail:
                    counter.add(inflater.decompress(inflater.unconsumed_tail, OUT_BYTES))
            except zlib.error:
                return
            if inflater.eof:  # next member, if any
                data = inflater.unused_data
                if data and not data.startswith(GZIP_MAGIC):
                    return
                inflater = zlib.decompressobj(31)
            else:
                data = b""


def measure_file(path: Path, name: str, *, max_bytes: int, max_rows: int) -> Measure:
    """Decompressed size and rows of one staged file; 413 as soon as a per-file limit is passed."""
    m = Measure(file=name)
    counter = _Counter(m, count_rows=_is_text_table(name), max_bytes=max_bytes, max_rows=max_rows)
    with open(path, "rb") as fh:
        head = fh.read(4)
        fh.seek(0)
        if head.startswith(GZIP_MAGIC):
            _gunzip_count(fh, counter)
        elif head == PARQUET_MAGIC:
            try:
                import pyarrow.parquet as pq

                meta = pq.read_metadata(path)
                m.rows = int(meta.num_rows)
                m.bytes = sum(int(meta.row_group(i).total_byte_size) for i in range(meta.num_row_groups))
            except Exception:  # not a readable Parquet footer: the parser names the problem
                m.bytes = path.stat().st_size
            counter.add(b"")
        else:
            while data := fh.read(READ_BYTES):
                counter.add(data)
    return m


def precheck(staged: StagedUpload, settings: Settings) -> list[Measure]:
    """:func:`measure_file` of every measurement file, then the upload's totals (413 beyond a limit)."""
    out = []
    for f in staged.files:
        out.append(
            measure_file(f.path, f.name, max_bytes=settings.max_decompressed_bytes, max_rows=settings.max_rows_per_file)
        )
    total_bytes, total_rows = sum(m.bytes for m in out), sum(m.rows for m in out)
    if total_bytes > settings.max_upload_decompressed_bytes:
        raise _too_large(
            "the upload",
            "octets once decompressed",
            settings.max_upload_decompressed_bytes,
            "ATCBIAS_MAX_UPLOAD_DECOMPRESSED_BYTES",
        )
    if total_rows > settings.max_upload_rows:
        raise _too_large("the upload", "rows", settings.max_upload_rows, "ATCBIAS_MAX_UPLOAD_ROWS")
    return out


_MEMORY_WORDS = (b"MemoryError", b"Out of memory", b"out of memory", b"bad_alloc", b"Cannot allocate memory")


def out_of_memory(returncode: int, stderr: bytes) -> bool:
    """True if the parser child ended for want of memory: killed outright (the kernel's OOM killer), or it
    stopped (Python's MemoryError, Arrow's abort on a failed allocation) saying so."""
    if returncode == -signal.SIGKILL:
        return True
    return any(word in stderr for word in _MEMORY_WORDS)


def parse_staged(staged: StagedUpload, settings: Settings) -> Parsed:
    """Run the contract parser over the staged files in a memory-bounded child process.
    RecordingError -> 422 naming file, row, column (413 for a parser limit); out of memory -> 413."""
    names = staged.display_names()
    request = {
        "sensors": str(staged.sensors.path),
        "files": [str(f.path) for f in staged.files],
        "settings": {
            "max_decompressed_bytes": settings.max_decompressed_bytes,
            "max_rows_per_file": settings.max_rows_per_file,
        },
        "max_memory_bytes": settings.validation_max_memory_bytes,
    }
    memory = settings.validation_max_memory_bytes
    too_big = ApiError(
        ErrorCode.upload_too_large,
        f"parsing this upload needs more than {memory} octets of memory "
        "(ATCBIAS_VALIDATION_MAX_MEMORY_BYTES); split the recording into smaller uploads",
        {"limit": "ATCBIAS_VALIDATION_MAX_MEMORY_BYTES", "max": memory},
    )
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "api.parse_upload"],
            input=json.dumps(request).encode(),
            capture_output=True,
            timeout=settings.validation_timeout_s,
            env=_child_env(),
        )
    except subprocess.TimeoutExpired as exc:
        raise ApiError(
            ErrorCode.upload_too_large,
            f"parsing this upload takes longer than "
            f"{settings.validation_timeout_s:.0f} s (ATCBIAS_VALIDATION_TIMEOUT_S); split the recording "
            "into smaller uploads",
            {"limit": "ATCBIAS_VALIDATION_TIMEOUT_S"},
        ) from exc
    lines = proc.stdout.decode("utf-8", "replace").strip().splitlines()
    try:
        out = json.loads(lines[-1]) if lines else None
    except ValueError:
        out = None
    if not isinstance(out, dict):
        if out_of_memory(proc.returncode, proc.stderr):
            raise too_big
        raise RuntimeError(
            f"the upload parser exited with {proc.returncode}: {proc.stderr.decode('utf-8', 'replace')[-2000:]}"
        )
    if "memory_error" in out:
        raise too_big
    if "recording_error" in out:
        err = out["recording_error"]
        code = ErrorCode.upload_too_large if err.get("code") == "limit_exceeded" else ErrorCode.invalid_recording
        raise ApiError(code, rename_paths(err["message"], names), rename_paths(err.get("details") or {}, names))
    ok = out["ok"]
    return Parsed(sensors=list(ok["sensors"]), tables=dict(ok["tables"]), ingest=ok.get("ingest"))


def _child_env() -> dict[str, str]:
    """The API's environment, with this checkout importable (``python -m api.parse_upload``)."""
    env = os.environ.copy()
    root = str(Path(__file__).resolve().parents[1])
    paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    if root not in paths:
        env["PYTHONPATH"] = os.pathsep.join([root, *paths])
    return env

"""Checks of a staged upload before anything is stored, with the API process's memory bounded whatever the
upload expands to.

1. :func:`precheck` measures every measurement file in a streaming pass (gzip members decompressed piece by
   piece into a counter, never into memory; Parquet from its footer; text tables, whatever their name, by
   counting their lines) and answers 413 ``upload_too_large`` naming the file and the limit as soon as one of
   ``ATCBIAS_MAX_DECOMPRESSED_BYTES`` / ``ATCBIAS_MAX_ROWS_PER_FILE`` (per file) or
   ``ATCBIAS_MAX_UPLOAD_DECOMPRESSED_BYTES`` / ``ATCBIAS_MAX_UPLOAD_ROWS`` (all files) is passed. A 3 MB
   gzip bomb is refused after reading its first few hundred MB of expansion, in a few MB of memory. ASTERIX
   records are counted by the parser (per file, within its ``recording.Limits``); the rows of every format
   together are checked against ``ATCBIAS_MAX_UPLOAD_ROWS`` again on what the parser read.
2. :func:`parse_staged` runs the contract parser (``recording.ingest_recording``, given ``recording.Limits``;
   it writes the checked tables ``ATCBIAS_INGEST_CHUNK_ROWS`` rows at a time into the staging folder in the
   stored form of ``recording.stored``) in a child process (:mod:`api.parse_upload`) under an address-space limit
   (``ATCBIAS_VALIDATION_MAX_MEMORY_BYTES``): a file that needs more memory is refused with 413 naming the
   file, and the API process does not grow by what the recording takes in memory. At most
   ``ATCBIAS_MAX_CONCURRENT_PARSES`` children run at once (:class:`ParseSlots`); an upload waits for its turn
   up to ``ATCBIAS_PARSE_QUEUE_TIMEOUT_S``, then answers 503 ``service_unavailable`` with ``Retry-After``.
3. Whatever else ends the child is mapped, never a 500: an exception or a crash (a fatal signal) while it reads
   the upload is the upload's problem, 422 ``invalid_recording`` naming the file and the exception (its
   traceback goes to the server log); a child that cannot start or be set up is the service's, 503
   ``service_unavailable``.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
import zlib
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from api.errors import ApiError
from api.uploads import StagedUpload, rename_paths
from atcbias.enums import ErrorCode
from atcbias.settings import Settings

log = logging.getLogger("atcbias.api")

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
    stored: Path | None = field(default=None)
    """The folder of the checked tables in their stored form (``recording.stored``: parts and manifest)."""


def _too_large(file: str, what: str, limit: int, setting: str) -> ApiError:
    return ApiError(
        ErrorCode.upload_too_large,
        f"{file}: more than {limit} {what} ({setting}); split the recording into smaller uploads",
        {"file": file, "limit": setting, "max": limit},
    )


class _Counter:
    """Adds up the decompressed octets of a file and, if its content is text (decided on its first octets, as
    the parser decides), its line breaks; 413 as soon as a per-file limit is passed."""

    def __init__(self, measure: Measure, *, max_bytes: int, max_rows: int) -> None:
        self.m, self.max_bytes, self.max_rows = measure, max_bytes, max_rows
        self.count_rows: bool | None = None

    def add(self, data: bytes) -> None:
        if self.count_rows is None and data:
            from recording.tablefiles import sniff_format

            self.count_rows = sniff_format(data[:4096]) == "text"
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
    counter = _Counter(m, max_bytes=max_bytes, max_rows=max_rows)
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


_MEMORY_WORDS = ("MemoryError", "Out of memory", "out of memory", "bad_alloc", "Cannot allocate memory")
CRASH_SIGNALS = frozenset({signal.SIGSEGV, signal.SIGBUS, signal.SIGILL, signal.SIGFPE, signal.SIGABRT})
"""Signals by which a process dies of its own fault (native code crashing on what it reads): the upload's."""
RETRY_AFTER_S = "30"
"""``Retry-After`` of a 503 of the upload check (a parse slot taken, the parser not starting)."""


def out_of_memory(returncode: int, stderr: bytes) -> bool:
    """True if the parser child ended for want of memory: killed outright (the kernel's OOM killer), or it
    stopped (Python's MemoryError, Arrow's abort on a failed allocation) saying so."""
    if returncode == -signal.SIGKILL:
        return True
    return any(word.encode() in stderr for word in _MEMORY_WORDS)


class ParseSlots:
    """At most ``size`` upload parses at once in this API process (``ATCBIAS_MAX_CONCURRENT_PARSES``), taken in
    the order the uploads asked for them.

    :meth:`acquire` waits without holding a thread (it polls every :data:`POLL_S`), so that uploads waiting for
    their turn do not take the threads that the API's other requests run in; :meth:`release` may be called from
    any thread (the parse's own, when the child has ended).
    """

    POLL_S = 0.05

    def __init__(self, size: int) -> None:
        self.size = size
        self._lock = threading.Lock()
        self._busy = 0
        self._queue: deque[object] = deque()

    @property
    def busy(self) -> int:
        """Parses running now."""
        return self._busy

    @property
    def waiting(self) -> int:
        """Uploads waiting for a parse slot now."""
        return len(self._queue)

    def _take(self, ticket: object) -> bool:
        with self._lock:
            if self._busy < self.size and self._queue and self._queue[0] is ticket:
                self._queue.popleft()
                self._busy += 1
                return True
            return False

    async def acquire(self, timeout_s: float) -> bool:
        """Take a slot, waiting at most ``timeout_s`` behind the uploads that asked earlier; False if none
        came free in time."""
        ticket = object()
        with self._lock:
            self._queue.append(ticket)
        deadline = time.monotonic() + timeout_s
        try:
            while not self._take(ticket):
                if time.monotonic() >= deadline:
                    return False
                await asyncio.sleep(self.POLL_S)
            return True
        finally:
            with self._lock:
                if ticket in self._queue:  # timed out or cancelled while waiting
                    self._queue.remove(ticket)

    def release(self) -> None:
        with self._lock:
            self._busy -= 1


def no_parse_slot(settings: Settings) -> ApiError:
    """503 for an upload that waited ``parse_queue_timeout_s`` for a parse slot in vain."""
    return ApiError(
        ErrorCode.service_unavailable,
        f"{settings.max_concurrent_parses} uploads are being checked (ATCBIAS_MAX_CONCURRENT_PARSES) and this "
        f"one waited {settings.parse_queue_timeout_s:g} s for its turn (ATCBIAS_PARSE_QUEUE_TIMEOUT_S); nothing "
        "was stored, send it again later",
        {"limit": "ATCBIAS_MAX_CONCURRENT_PARSES", "max": settings.max_concurrent_parses},
        headers={"Retry-After": RETRY_AFTER_S},
    )


async def parse_in_slot(slots: ParseSlots, staged: StagedUpload, settings: Settings) -> Parsed:
    """:func:`parse_staged` in a thread once ``slots`` has a slot free (503 after ``parse_queue_timeout_s``);
    the slot is given back when the child has ended, even if the request is cancelled meanwhile."""
    from starlette.concurrency import run_in_threadpool

    if not await slots.acquire(settings.parse_queue_timeout_s):
        raise no_parse_slot(settings)
    started = False

    def work() -> Parsed:
        nonlocal started
        started = True
        try:
            return parse_staged(staged, settings)
        finally:
            slots.release()

    try:
        return await run_in_threadpool(work)
    finally:
        if not started:  # cancelled before the thread ran
            slots.release()


@dataclass
class _ChildOutput:
    """What the parser child wrote: its result object, the file it was reading last, whether it began."""

    result: dict[str, Any] | None
    file: str | None
    started: bool


def _read_output(stdout: bytes | None) -> _ChildOutput:
    result, file, started = None, None, False
    for line in (stdout or b"").decode("utf-8", "replace").splitlines():
        try:
            obj = json.loads(line)
        except ValueError:
            continue
        if not isinstance(obj, dict):
            continue
        if "parsing" in obj:
            started, file = True, obj["parsing"]
        elif obj.keys() & {"ok", "recording_error", "memory_error", "crash"}:
            result = obj
    return _ChildOutput(result, file, started)


def _signal_name(returncode: int) -> str:
    try:
        return signal.Signals(-returncode).name
    except ValueError:
        return f"signal {-returncode}"


def parse_staged(staged: StagedUpload, settings: Settings) -> Parsed:
    """Run the contract parser over the staged files in a memory-bounded child process.

    RecordingError -> 422 naming file, row, column (413 for a parser limit); out of memory or time -> 413
    naming the file being read; any other exception or a crash while reading -> 422 naming the file and the
    exception; a child that cannot start or be set up -> 503. More rows than ``ATCBIAS_MAX_UPLOAD_ROWS`` in all
    tables together -> 413."""
    names = staged.display_names()
    request = {
        "sensors": str(staged.sensors.path),
        "files": [str(f.path) for f in staged.files],
        "settings": {
            "max_decompressed_bytes": settings.max_decompressed_bytes,
            "max_rows_per_file": settings.max_rows_per_file,
            "ingest_chunk_rows": settings.ingest_chunk_rows,
        },
        "max_memory_bytes": settings.validation_max_memory_bytes,
        "out_dir": str(staged.tables_dir),
    }
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "api.parse_upload"],
            input=json.dumps(request).encode(),
            capture_output=True,
            timeout=settings.validation_timeout_s,
            env=_child_env(),
        )
    except subprocess.TimeoutExpired as exc:
        file = _name_of(_read_output(exc.stdout).file, names)
        raise ApiError(
            ErrorCode.upload_too_large,
            f"{file + ': ' if file else ''}parsing this upload takes longer than "
            f"{settings.validation_timeout_s:.0f} s (ATCBIAS_VALIDATION_TIMEOUT_S); split the recording "
            "into smaller uploads",
            {**({"file": file} if file else {}), "limit": "ATCBIAS_VALIDATION_TIMEOUT_S"},
        ) from exc
    except OSError as exc:  # no process to be had (EAGAIN, ENOMEM): the host, not the upload
        log.error("the upload parser could not be started: %s: %s", type(exc).__name__, exc)
        raise _parser_unavailable(f"the upload parser could not be started ({type(exc).__name__})") from exc
    child = _read_output(proc.stdout)
    out = child.result
    if out is None:
        raise _without_result(proc, child, names, settings)
    if "memory_error" in out:
        err = out["memory_error"]
        raise _too_much_memory(err.get("file") if isinstance(err, dict) else child.file, names, settings)
    if "crash" in out:
        raise _crashed(out["crash"], names, settings)
    if "recording_error" in out:
        err = out["recording_error"]
        code = ErrorCode.upload_too_large if err.get("code") == "limit_exceeded" else ErrorCode.invalid_recording
        raise ApiError(code, rename_paths(err["message"], names), rename_paths(err.get("details") or {}, names))
    ok = out["ok"]
    stored = ok.get("stored")
    parsed = Parsed(
        sensors=list(ok["sensors"]),
        tables=dict(ok["tables"]),
        ingest=ok.get("ingest"),
        stored=Path(stored["dir"]) if isinstance(stored, dict) and stored.get("dir") else None,
    )
    rows = sum(int(n or 0) for n in parsed.tables.values())
    if rows > settings.max_upload_rows:
        raise _too_large("the upload", "rows", settings.max_upload_rows, "ATCBIAS_MAX_UPLOAD_ROWS")
    return parsed


def _name_of(path: str | None, names: dict[str, str]) -> str | None:
    """The client's name of a staged file (None for None)."""
    return None if path is None else names.get(path, Path(path).name)


def _too_much_memory(path: str | None, names: dict[str, str], settings: Settings) -> ApiError:
    """413 for a parse beyond ``ATCBIAS_VALIDATION_MAX_MEMORY_BYTES``, naming the file being read if known."""
    memory = settings.validation_max_memory_bytes
    file = _name_of(path, names)
    what = f"{file}: parsing it" if file else "parsing this upload"
    return ApiError(
        ErrorCode.upload_too_large,
        f"{what} needs more than {memory} octets of memory (ATCBIAS_VALIDATION_MAX_MEMORY_BYTES); split the "
        "recording into smaller uploads",
        {**({"file": file} if file else {}), "limit": "ATCBIAS_VALIDATION_MAX_MEMORY_BYTES", "max": memory},
    )


def _without_result(
    proc: subprocess.CompletedProcess[bytes], child: _ChildOutput, names: dict[str, str], settings: Settings
) -> ApiError:
    """The answer for a child that ended without a result: killed (413 if for want of memory), crashed (422),
    stopped from outside or never started reading (503)."""
    code, stderr = proc.returncode, proc.stderr.decode("utf-8", "replace")[-4000:]
    if out_of_memory(code, proc.stderr):
        return _too_much_memory(child.file, names, settings)
    if not child.started:
        log.error("the upload parser exited with %s before it read anything:\n%s", code, stderr)
        return _parser_unavailable(f"the upload parser exited with {code} before it read anything")
    file = _name_of(child.file, names)
    if code < 0 and -code not in CRASH_SIGNALS:  # stopped from outside (SIGTERM, SIGINT, ...)
        log.error("the upload parser was stopped (%s) while reading %s", _signal_name(code), file)
        return _parser_unavailable(f"the upload parser was stopped ({_signal_name(code)})")
    how = (
        f"the parser process crashed ({_signal_name(code)})"
        if code < 0
        else f"the parser process ended with exit status {code} and no result"
    )
    log.error("%s while reading %s (%s):\n%s", how, file, child.file, stderr)
    return _unparsable(file, how, None)


def _crashed(crash: dict[str, Any], names: dict[str, str], settings: Settings) -> ApiError:
    """The answer for an exception the child reported: 413 if it is about memory, 503 if the parser could not
    be set up, else 422 naming the file and the exception (the traceback goes to the log)."""
    kind, message = str(crash.get("type")), rename_paths(str(crash.get("message", "")), names)
    if any(word in f"{kind}: {message}" for word in _MEMORY_WORDS):
        return _too_much_memory(crash.get("file"), names, settings)
    if not crash.get("started"):
        log.error("the upload parser could not be set up: %s", crash.get("traceback"))
        return _parser_unavailable(f"the upload parser could not be set up ({kind})")
    file = _name_of(crash.get("file"), names)
    log.error(
        "the upload parser failed on %s (%s): %s", file or "the upload", crash.get("file"), crash.get("traceback")
    )
    return _unparsable(file, f"{kind}: {message}" if message else kind, kind)


def _unparsable(file: str | None, what: str, exception: str | None) -> ApiError:
    """422 for an upload the parser failed on in an unforeseen way (the server log has the traceback)."""
    return ApiError(
        ErrorCode.invalid_recording,
        f"{file + ': the file' if file else 'the upload'} could not be parsed: {what}. If the file is valid, "
        "tell the service operator (the server log has the details)",
        {**({"file": file} if file else {}), **({"exception": exception} if exception else {})},
    )


def _parser_unavailable(what: str) -> ApiError:
    """503 when the parser cannot run at all (the service's problem, not the upload's)."""
    return ApiError(
        ErrorCode.service_unavailable,
        f"{what}; nothing was stored, try again later (the server log has the details)",
        headers={"Retry-After": RETRY_AFTER_S},
    )


def _child_env() -> dict[str, str]:
    """The API's environment, with this checkout importable (``python -m api.parse_upload``)."""
    env = os.environ.copy()
    root = str(Path(__file__).resolve().parents[1])
    paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    if root not in paths:
        env["PYTHONPATH"] = os.pathsep.join([root, *paths])
    return env

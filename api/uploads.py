"""Streaming multipart upload of recordings.

The request body is parsed as it arrives (``python_multipart``'s push parser) and every file part is written
straight to a staging directory in pieces of ``ATCBIAS_UPLOAD_CHUNK_BYTES``: no file is ever held whole in
memory, and the upload is cut off with 413 as soon as it exceeds ``ATCBIAS_MAX_UPLOAD_BYTES``. The staged files
are then validated by the contract parser (``recording.load_recording``) and only a valid recording is moved
into storage.

File names: the part headers are taken as bytes. ``filename="..."`` is read as UTF-8 (what browsers and HTTP
libraries send, RFC 7578 §4.2; Latin-1 if it is not valid UTF-8), and an RFC 5987 ``filename*=UTF-8''...``
parameter, which some clients add, takes precedence. The client's name is kept for display; the stored name
is a safe ASCII version of it (:func:`safe_name`), made unique within the upload.
"""

from __future__ import annotations

import codecs
import re
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO
from urllib.parse import unquote

from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request

from api.errors import ApiError
from atcbias.enums import ErrorCode

if TYPE_CHECKING:
    from python_multipart.multipart import MultipartCallbacks

FIELDS = ("sensors", "files")
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")
_EXTENDED_FILENAME = re.compile(r";\s*filename\*\s*=\s*([^;]*)", re.IGNORECASE)
MAX_STORED_NAME = 120
"""Longest stored file name (file systems allow 255 octets; the suffixes are kept)."""


@dataclass
class StagedFile:
    field: str
    name: str
    """The file name the client sent."""
    path: Path
    bytes: int = 0


@dataclass
class StagedUpload:
    sensors: StagedFile
    files: list[StagedFile]
    total_bytes: int
    staging: Path | None = None

    @property
    def tables_dir(self) -> Path:
        """Where the upload parser writes the checked tables (next to the staged files)."""
        root = self.staging if self.staging is not None else self.sensors.path.parent.parent
        return root / "tables"

    def display_names(self) -> dict[str, str]:
        """Staged path -> the client's file name (to name files in errors as the user knows them)."""
        return {str(f.path): f.name for f in (self.sensors, *self.files)}


def safe_name(name: str) -> str:
    """A file name usable as a storage key part: the base name, other characters than ``A-Za-z0-9._-`` as ``_``."""
    base = name.replace("\\", "/").rsplit("/", 1)[-1].strip()
    safe = _UNSAFE.sub("_", base).lstrip(".")
    if not safe:
        raise ApiError(ErrorCode.invalid_upload, f"file name {name!r} is not usable", {"file": name[:200]})
    if len(safe) > MAX_STORED_NAME:
        stem, dot, suffixes = safe.partition(".")
        suffixes = suffixes[-40:]
        safe = stem[: MAX_STORED_NAME - len(suffixes) - 1] + dot + suffixes
    return safe


def _decode_filename(raw: bytes) -> str:
    """``filename="..."``: UTF-8 as clients send it, Latin-1 when it is not valid UTF-8."""
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def extended_filename(disposition: str) -> str | None:
    """The RFC 5987 / RFC 8187 ``filename*=charset'language'percent-encoded`` of a Content-Disposition header
    (given as its octets decoded as Latin-1), or None when there is none."""
    match = _EXTENDED_FILENAME.search(disposition)
    if match is None:
        return None
    value = match.group(1).strip().strip('"')
    charset, quote1, rest = value.partition("'")
    _language, quote2, encoded = rest.partition("'")
    if not (quote1 and quote2):
        raise ApiError(
            ErrorCode.invalid_upload,
            "filename* must be charset'language'percent-encoded-name "
            "(RFC 5987), e.g. filename*=UTF-8''%C5%81%C3%B3d%C5%BA.csv",
            {"filename*": value[:200]},
        )
    try:
        codecs.lookup(charset or "utf-8")
        return unquote(encoded, encoding=charset or "utf-8", errors="strict")
    except (LookupError, UnicodeDecodeError) as exc:
        raise ApiError(
            ErrorCode.invalid_upload, f"filename* is not valid {charset or 'utf-8'}: {exc}", {"filename*": value[:200]}
        ) from exc


class _Receiver:
    """Callbacks of the push parser: one staged file per form part."""

    def __init__(self, staging: Path, buffer_bytes: int) -> None:
        self.staging = staging
        self.buffer_bytes = buffer_bytes
        self.parts: list[StagedFile] = []
        self._headers: dict[str, str] = {}
        self._field = bytearray()
        self._value = bytearray()
        self._current: StagedFile | None = None
        self._fh: BinaryIO | None = None
        self._names: set[tuple[str, str]] = set()
        self._originals: set[tuple[str, str]] = set()

    def callbacks(self) -> MultipartCallbacks:
        return {
            "on_part_begin": self.part_begin,
            "on_header_field": self.header_field,
            "on_header_value": self.header_value,
            "on_header_end": self.header_end,
            "on_headers_finished": self.headers_finished,
            "on_part_data": self.part_data,
            "on_part_end": self.part_end,
        }

    def part_begin(self) -> None:
        self._headers = {}

    def header_field(self, data: bytes, start: int, end: int) -> None:
        self._field += data[start:end]

    def header_value(self, data: bytes, start: int, end: int) -> None:
        self._value += data[start:end]

    def header_end(self) -> None:
        # octets as Latin-1 characters, one each: parse_options_header gives the octets back unchanged
        self._headers[self._field.decode("latin-1").lower()] = self._value.decode("latin-1")
        self._field.clear()
        self._value.clear()

    def headers_finished(self) -> None:
        header = self._headers.get("content-disposition", "")
        disposition, params = parse_options_header(header)
        name = params.get(b"name", b"").decode("utf-8", "replace")
        plain = params.get(b"filename")
        extended = extended_filename(header)
        filename = extended if extended is not None else None if plain is None else _decode_filename(plain)
        if disposition != b"form-data" or not name:
            raise ApiError(
                ErrorCode.invalid_upload,
                "every multipart part needs 'Content-Disposition: form-data; name=...; filename=...'",
            )
        if name not in FIELDS:
            raise ApiError(
                ErrorCode.invalid_upload,
                f"unexpected form field {name!r}; send 'sensors' (sensors.json) "
                "and 'files' (one or more measurement files)",
                {"field": name},
            )
        if filename is None:
            raise ApiError(
                ErrorCode.invalid_upload, f"form field {name!r} must be a file (with a filename)", {"field": name}
            )
        original = filename
        if (name, original) in self._originals:
            raise ApiError(ErrorCode.invalid_upload, f"file {original!r} is sent twice", {"file": original})
        self._originals.add((name, original))
        stored = safe_name(original)
        n = 1
        while (name, stored) in self._names:  # two names with the same safe version (e.g. non-ASCII letters)
            n += 1
            stored = f"{n}-{safe_name(original)}"
        self._names.add((name, stored))
        path = self.staging / name / stored
        path.parent.mkdir(parents=True, exist_ok=True)
        self._current = StagedFile(field=name, name=original, path=path)
        self._fh = open(path, "wb", buffering=self.buffer_bytes)

    def part_data(self, data: bytes, start: int, end: int) -> None:
        assert self._fh is not None and self._current is not None
        self._fh.write(data[start:end])
        self._current.bytes += end - start

    def part_end(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if self._current is not None:
            self.parts.append(self._current)
            self._current = None

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


async def receive_upload(request: Request, *, staging: Path, max_bytes: int, chunk_bytes: int) -> StagedUpload:
    """Stream the multipart body of ``request`` into ``staging`` (created by the caller, removed by the caller)."""
    mime, params = parse_options_header(request.headers.get("content-type", ""))
    if mime != b"multipart/form-data":
        raise ApiError(
            ErrorCode.unsupported_media_type,
            "upload recordings as multipart/form-data with parts 'sensors' and 'files'",
            {"content_type": request.headers.get("content-type")},
        )
    boundary = params.get(b"boundary")
    if not boundary:
        raise ApiError(ErrorCode.invalid_upload, "multipart/form-data without boundary")
    too_large = ApiError(
        ErrorCode.upload_too_large,
        f"the upload is larger than the limit of {max_bytes} bytes (ATCBIAS_MAX_UPLOAD_BYTES)",
        {"max_bytes": max_bytes},
    )
    length = request.headers.get("content-length")
    if length is not None and length.isdigit() and int(length) > max_bytes:
        raise too_large
    receiver = _Receiver(staging, chunk_bytes)
    parser = MultipartParser(boundary, receiver.callbacks())
    total = 0
    pending = bytearray()
    try:
        async for piece in request.stream():
            total += len(piece)
            if total > max_bytes:
                raise too_large
            pending += piece
            if len(pending) >= chunk_bytes:
                block = bytes(pending)
                pending.clear()
                await run_in_threadpool(parser.write, block)
        if pending:
            await run_in_threadpool(parser.write, bytes(pending))
        parser.finalize()
    except ApiError:
        raise
    except Exception as exc:  # a malformed body (python_multipart raises its own error types)
        raise ApiError(ErrorCode.invalid_upload, f"malformed multipart body: {exc}") from exc
    finally:
        receiver.close()
    if receiver._current is not None:
        raise ApiError(ErrorCode.invalid_upload, "the multipart body ends inside a part (upload cut short?)")
    sensors = [p for p in receiver.parts if p.field == "sensors"]
    files = [p for p in receiver.parts if p.field == "files"]
    if len(sensors) != 1:
        raise ApiError(ErrorCode.invalid_upload, f"send exactly one 'sensors' file (sensors.json), got {len(sensors)}")
    if not files:
        raise ApiError(ErrorCode.invalid_upload, "send one or more measurement files as 'files'")
    return StagedUpload(
        sensors=sensors[0],
        files=files,
        total_bytes=sum(p.bytes for p in files) + sensors[0].bytes,
        staging=staging,
    )


def rename_paths(value: Any, names: dict[str, str]) -> Any:
    """``value`` (error text or details) with staged paths replaced by the client's file names."""
    if isinstance(value, str):
        for path, name in names.items():
            value = value.replace(path, name)
        return value
    if isinstance(value, dict):
        return {k: rename_paths(v, names) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [rename_paths(v, names) for v in value]
    return value


def sweep_staging(root: Path, max_age_s: float, now: float | None = None) -> int:
    """Remove the staging folders below ``root`` in which nothing changed for ``max_age_s`` (left by an upload
    that a crash interrupted: a live upload writes into its folder all the time); returns how many."""
    if not root.is_dir():
        return 0
    now = time.time() if now is None else now
    removed = 0
    for folder in root.iterdir():
        try:
            newest = max([folder.stat().st_mtime] + [p.stat().st_mtime for p in folder.rglob("*")])
        except FileNotFoundError:  # finished meanwhile
            continue
        if now - newest > max_age_s:
            if folder.is_dir():
                shutil.rmtree(folder, ignore_errors=True)
            else:
                folder.unlink(missing_ok=True)
            removed += 1
    return removed

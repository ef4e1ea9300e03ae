"""Table files as bytes on disk: format detection and raw reading of CSV, CSV.gz and Parquet, within limits.

:func:`read_csv_raw` and :func:`read_parquet_raw` give a pyarrow table of the file's columns (numeric columns
parsed as float64, the others as text) and the mapping from data rows to file lines that error messages need;
checking the values is :mod:`recording.tables`' job.

Limits (:class:`recording.limits.Limits`) are enforced while the file is read, so that a hostile file costs no
more memory than the limits allow:

The data are read in chunks of ``chunk_rows`` rows (:attr:`Raw.chunks`, in file order), so that reading costs
the memory of one chunk, not of the file: CSV as pieces of text that end at a line break (each parsed by
pyarrow's multi-threaded CSV reader), Parquet batch by batch within its row groups; the chunks are cut to exactly
``chunk_rows`` rows (the last one shorter) whatever the pieces or row groups.

- CSV and CSV.gz are read through :class:`CountingReader`, which decompresses incrementally (pyarrow's gzip
  stream, one block at a time), counts the octets of text and the line breaks, and raises
  :class:`~recording.errors.LimitExceeded` as soon as either passes its limit (``max_decompressed_bytes``,
  ``max_rows`` + 1 lines for the header); at most one read block (1 MiB) past the limit is ever held. Every
  pass over the file (the parse, the re-parse as text after a bad cell, the scan for line numbers) goes through
  it.
- Parquet declares its row count and column types in the footer: the row limit and the size of the numeric
  columns (8 octets per value) are checked before any data is read; text columns are read dictionary-encoded
  (a repeated string costs its length once) and the size of the table they would make (the octets of every
  cell) is checked chunk by chunk before they are expanded, on the octets of the chunks read so far.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pv
import pyarrow.parquet as pq

from .errors import MAX_ERRORS, LimitExceeded, RecordingError, RecordingErrors
from .limits import Limits

__all__ = [
    "sniff_format",
    "read_head",
    "Raw",
    "CountingReader",
    "NotNumbers",
    "read_csv_raw",
    "read_parquet_raw",
    "rebatch",
    "DEFAULT_CHUNK_ROWS",
]

READ_BLOCK = 1 << 20
DEFAULT_CHUNK_ROWS = 250_000
"""Rows of a chunk when the caller gives none (the service's ``ATCBIAS_INGEST_CHUNK_ROWS``)."""
CSV_PIECE_OCTETS_PER_ROW = 64
"""Octets of text read per row of a chunk (a piece of a CSV file: about one chunk of typical rows)."""


# --------------------------------------------------------------------------------------------
# Format detection
# --------------------------------------------------------------------------------------------


def sniff_format(head: bytes) -> Literal["parquet", "gzip", "text", "binary", "empty"]:
    """Classify a file by its first bytes (a few KiB are enough).

    Text is anything without NUL bytes or other control characters than tab, CR, LF and FF; it need not be
    valid UTF-8 (a Latin-1 CSV is still meant as a table, and the CSV reader names the offending line).
    Binary surveillance data (ASTERIX blocks, pcap headers) always holds such bytes within a few KiB.
    """
    if not head:
        return "empty"
    if head[:4] == b"PAR1":
        return "parquet"
    if head[:2] == b"\x1f\x8b":
        return "gzip"
    controls = head.translate(None, _TEXT_BYTES)
    return "binary" if controls else "text"


_TEXT_BYTES = bytes(b for b in range(256) if b >= 32 or b in (9, 10, 12, 13))


def read_head(path: Path, n: int = 4096) -> bytes:
    with open(path, "rb") as f:
        return f.read(n)


# --------------------------------------------------------------------------------------------
# Limits while streaming
# --------------------------------------------------------------------------------------------


def octets(n: int) -> str:
    for unit, k in (("GiB", 30), ("MiB", 20), ("KiB", 10)):
        if n >= 1 << k:
            return f"{n} octets ({n / (1 << k):.3g} {unit})"
    return f"{n} octets"


def bytes_exceeded(
    name: str, limits: Limits, what: str = "the file decompresses to", detail: str = "", **where
) -> LimitExceeded:
    """The error for a file past ``max_decompressed_bytes``."""
    n = limits.max_decompressed_bytes
    return LimitExceeded(
        name,
        "max_decompressed_bytes",
        n,
        f"{what} more than {octets(n)}{detail}, the limit max_decompressed_bytes; split the "
        "recording into several files",
        **where,
    )


def rows_exceeded(name: str, limits: Limits, what: str = "rows", **where) -> LimitExceeded:
    """The error for a file past ``max_rows``."""
    n = limits.max_rows
    return LimitExceeded(
        name,
        "max_rows",
        n,
        f"the file has more than {n} {what}, the limit max_rows; split the recording into several files",
        **where,
    )


class CountingReader(io.RawIOBase):
    """Binary reader of a file (gzip-decompressed incrementally if ``gz``) that counts octets and line breaks.

    Raises :class:`LimitExceeded` once more than ``limits.max_decompressed_bytes`` octets or (with
    ``count_lines``) more than ``limits.max_rows + 1`` line breaks have been read. ``read(n)`` returns at
    most ``n`` octets (a block at a time when ``n`` is negative), so the caller never holds more than one
    block past a limit.
    """

    def __init__(self, path: Path, gz: bool, name: str, limits: Limits, *, count_lines: bool = True) -> None:
        super().__init__()
        # Python's open, not pyarrow's: it takes every file name the OS does (pyarrow refuses names that are
        # not valid UTF-8)
        self._file = open(path, "rb")
        self._raw = pa.CompressedInputStream(pa.PythonFile(self._file, mode="r"), "gzip") if gz else self._file
        self.name, self.limits, self.count_lines = name, limits, count_lines
        self.octets = 0
        self.lines = 0

    def readable(self) -> bool:
        return True

    def _take(self, data: bytes) -> bytes:
        self.octets += len(data)
        if self.octets > self.limits.max_decompressed_bytes:
            raise bytes_exceeded(
                self.name, self.limits, "the file decompresses to" if self._raw is not self._file else "the file has"
            )
        if self.count_lines:
            self.lines += data.count(b"\n")
            if self.lines > self.limits.max_rows + 1:
                raise rows_exceeded(self.name, self.limits, "rows (line breaks after the header)")
        return data

    def read(self, n: int | None = -1) -> bytes:
        if n is None or n < 0:
            parts = []
            while part := self._take(self._raw.read(READ_BLOCK)):
                parts.append(part)
            return b"".join(parts)
        return self._take(self._raw.read(min(n, READ_BLOCK)))

    def readinto(self, b) -> int:
        data = self.read(len(b))
        b[: len(data)] = data
        return len(data)

    def close(self) -> None:
        if not self.closed:
            self._raw.close()
            self._file.close()
        super().close()


def _open_text(path: Path, gz: bool, name: str, limits: Limits) -> io.BufferedReader:
    return io.BufferedReader(CountingReader(path, gz, name, limits), READ_BLOCK)


# --------------------------------------------------------------------------------------------
# Raw reading: the file's columns chunk by chunk, plus row -> line mapping
# --------------------------------------------------------------------------------------------


class NotNumbers(Exception):
    """A numeric column of a CSV file holds a cell that is not a number: read the file again as text
    (``Raw.chunks(text=True)``), which finds every bad cell rather than the first."""


@dataclass
class Raw:
    names: list[str]
    chunks: Callable[..., Iterator[pa.Table]]
    """``chunks(text=False)``: the data as pyarrow tables of ``chunk_rows`` rows (the last shorter; at least one,
    possibly empty), in file order; each call reads the file again. CSV: numeric columns as float64 (raises
    :class:`NotNumbers` at a cell that is none; ``text=True`` reads every column as text), the others as text;
    Parquet: the file's types, text columns as plain strings."""
    line_of: Callable[[np.ndarray], np.ndarray | None]  # 0-based data rows -> 1-based file lines
    header_line: int | None  # 1 for CSV, None for Parquet


CheckNames = Callable[[list[str], int | None], None]
"""Checks a header (names, header line) and raises for unusable names, before any data is parsed."""


def rebatch(parts: Iterable[pa.Table | pa.RecordBatch], rows: int, empty: pa.Schema) -> Iterator[pa.Table]:
    """The rows of ``parts`` as tables of exactly ``rows`` rows (the last one shorter), at least one (an empty
    table of schema ``empty`` when there is no row)."""
    pending: list[pa.Table] = []
    have = 0
    given = False
    for part in parts:
        t = part if isinstance(part, pa.Table) else pa.Table.from_batches([part])
        if not t.num_rows:
            continue
        pending.append(t)
        have += t.num_rows
        while have >= rows:
            whole = pa.concat_tables(pending) if len(pending) > 1 else pending[0]
            yield whole.slice(0, rows)
            given = True
            rest = whole.slice(rows)
            pending, have = ([rest] if rest.num_rows else []), rest.num_rows
    if have:
        yield pa.concat_tables(pending) if len(pending) > 1 else pending[0]
    elif not given:
        yield empty.empty_table()


def _nonempty_lines(path: Path, gz: bool, name: str, limits: Limits) -> Iterator[np.ndarray]:
    """1-based numbers of the non-empty lines of the file (the CSV parser skips the empty ones: no octet, or
    only a carriage return), block by block; memory of one block whatever the file."""
    line0 = 1  # number of the first line that starts in ``buf``
    carry = b""
    with _open_text(path, gz, name, limits) as f:
        while True:
            block = f.read(1 << 24)
            buf = carry + block if carry else block
            if not block:
                if buf and buf != b"\r":
                    yield np.array([line0], dtype=np.int64)
                return
            a = np.frombuffer(buf, dtype=np.uint8)
            nl = np.flatnonzero(a == 10)
            if not nl.size:
                carry = buf
                continue
            starts = np.concatenate([[0], nl[:-1] + 1])
            length = nl - starts
            empty = (length == 0) | ((length == 1) & (a[np.maximum(nl - 1, 0)] == 13))
            yield line0 + np.flatnonzero(~empty)
            line0 += nl.size
            carry = buf[int(nl[-1]) + 1 :]


class _CsvLines:
    """Maps 0-based data rows to 1-based file lines by scanning the file (error path only; memory of a block)."""

    def __init__(self, path: Path, gz: bool, name: str, limits: Limits) -> None:
        self.path, self.gz, self.name, self.limits = path, gz, name, limits

    def _data_lines(self) -> Iterator[np.ndarray]:
        for lines in _nonempty_lines(self.path, self.gz, self.name, self.limits):
            yield lines[lines >= 2]  # line 1 is the header

    def __call__(self, rows: np.ndarray) -> np.ndarray:
        rows = np.asarray(rows, dtype=np.int64)
        out = rows + 2  # the line if no empty line came before (used only past the scanned end)
        if not rows.size:
            return out
        last = int(rows.max())
        first = 0  # data row of the first line of ``lines``
        for lines in self._data_lines():
            inside = (rows >= first) & (rows < first + lines.size)
            out[inside] = lines[rows[inside] - first]
            first += lines.size
            if first > last:
                break
        return out

    def row_at(self, line: int) -> int | None:
        """The 0-based data row on file line ``line``, None if that line is no data row."""
        first = 0
        for lines in self._data_lines():
            if lines.size and lines[-1] >= line:
                k = int(np.searchsorted(lines, line))
                return first + k if lines[k] == line else None
            first += lines.size
        return None


def _read_header(path: Path, gz: bool, name: str, limits: Limits) -> list[str]:
    import csv

    try:
        with _open_text(path, gz, name, limits) as f:
            first = f.readline(1 << 20)
    except (OSError, EOFError) as exc:
        raise RecordingError(name, f"cannot read the file: {exc}") from None
    if not first.strip():
        raise RecordingError(
            name,
            "line 1 must be the header row (column names); it is empty"
            if first
            else "the file is empty; expected a header row and data rows",
            line=1,
        )
    try:
        text = first.decode("utf-8-sig").rstrip("\r\n")
    except UnicodeDecodeError:
        raise RecordingError(name, "the header row is not UTF-8 text", line=1) from None
    return [c.strip() for c in next(csv.reader([text]))]


def _pieces(path: Path, gz: bool, name: str, limits: Limits, octets_: int) -> Iterator[bytes]:
    """The text after the header line in pieces of at least ``octets_`` octets (unless the file ends first),
    each ending at a line break (the last one at the end of the file): a CSV reader parses each piece as it
    would have parsed the lines within the whole file (cells hold no line breaks)."""
    with _open_text(path, gz, name, limits) as f:
        f.readline()  # the header
        carry = b""
        while True:
            block = f.read(octets_)
            if not block:
                break
            buf = carry + block if carry else block
            cut = buf.rfind(b"\n") + 1
            if cut == 0:
                carry = buf
                continue
            piece, carry = (buf, b"") if cut == len(buf) else (buf[:cut], buf[cut:])
            yield piece
        if carry:
            yield carry


def _csv_piece(
    piece: bytes,
    names: list[str],
    types: dict[str, pa.DataType],
    *,
    threads: bool = True,
    on_invalid: Callable | None = None,
    include: list[str] | None = None,
) -> pa.Table:
    return pv.read_csv(
        pa.BufferReader(piece),
        read_options=pv.ReadOptions(column_names=names, use_threads=threads, block_size=1 << 22),
        parse_options=pv.ParseOptions(delimiter=",", newlines_in_values=False, invalid_row_handler=on_invalid),
        convert_options=pv.ConvertOptions(
            column_types=types,
            null_values=[""],
            strings_can_be_null=True,
            quoted_strings_can_be_null=True,
            check_utf8=True,
            include_columns=include or [],
        ),
    )


def read_csv_raw(
    path: Path,
    gz: bool,
    name: str,
    limits: Limits,
    check_names: CheckNames,
    numeric: frozenset[str],
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
) -> Raw:
    """Open a CSV or CSV.gz file: the header is read and checked here, the data chunk by chunk by
    :attr:`Raw.chunks` (columns in ``numeric`` as float64, the others as text; see module docstring).

    A cell that is no number makes :attr:`Raw.chunks` raise :class:`NotNumbers` (the caller reads the file again
    as text and finds every bad cell); rows with the wrong number of cells and text that is not UTF-8 raise from
    it, naming rows and lines.
    """
    if not gz and os.path.getsize(path) > limits.max_decompressed_bytes:
        raise bytes_exceeded(name, limits, "the file has")
    names = _read_header(path, gz, name, limits)
    check_names(names, 1)
    line_of = _CsvLines(path, gz, name, limits)
    piece_octets = max(READ_BLOCK, min(64 * READ_BLOCK, chunk_rows * CSV_PIECE_OCTETS_PER_ROW))

    def chunks(text: bool = False) -> Iterator[pa.Table]:
        types = {c: (pa.float64() if c in numeric and not text else pa.string()) for c in names}
        schema = pa.schema([(c, types[c]) for c in names])
        invalid = [0]

        def on_invalid(row) -> str:
            invalid[0] += 1
            return "skip"

        def parsed() -> Iterator[pa.Table]:
            try:
                for piece in _pieces(path, gz, name, limits, piece_octets):
                    table = _csv_piece(piece, names, types, on_invalid=on_invalid)
                    if not invalid[0]:  # past a row with the wrong number of cells, the rows are only parsed
                        yield table
            except pa.ArrowInvalid as exc:
                if not text:
                    raise NotNumbers(str(exc)) from None
                raise _locate_text_problem(path, gz, name, limits, line_of, str(exc)) from None
            except (OSError, EOFError) as exc:
                raise RecordingError(name, f"cannot read the file: {exc}") from None
            if invalid[0]:
                _raise_invalid_rows(path, gz, name, limits, names, line_of, piece_octets)

        yield from rebatch(parsed(), chunk_rows, schema)

    return Raw(names=names, chunks=chunks, line_of=line_of, header_line=1)


def _raise_invalid_rows(
    path: Path, gz: bool, name: str, limits: Limits, names: list[str], line_of: _CsvLines, piece_octets: int
) -> None:
    """Rows with the wrong number of cells: the file read again piece by piece single-threaded, where the parser
    numbers them (within the piece: the rows of the pieces before are added)."""
    rows: list[tuple[int, object]] = []
    count = 0
    before = 1  # non-empty lines before the piece: the header

    for piece in _pieces(path, gz, name, limits, piece_octets):
        found: list = []

        def keep(row, found=found) -> str:
            found.append(row)
            return "skip"

        _csv_piece(piece, names, {names[0]: pa.string()}, threads=False, on_invalid=keep, include=[names[0]])
        for r in found:
            count += 1
            if len(rows) < MAX_ERRORS:
                rows.append((before + r.number if r.number is not None else -1, r))
        a = np.frombuffer(piece, dtype=np.uint8)
        nl = np.flatnonzero(a == 10)
        starts = np.concatenate([[0], nl + 1])
        ends = np.concatenate([nl, [a.size]])
        length = ends - starts
        empty = (length == 0) | ((length == 1) & (a[np.minimum(starts, max(a.size - 1, 0))] == 13))
        before += int((~empty).sum())
    data_rows = np.array([number - 2 if number >= 0 else -1 for number, _ in rows], dtype=np.int64)
    lines = line_of(np.maximum(data_rows, 0))
    errors = [
        RecordingError(
            name,
            f"has {r.actual_columns} cell{'s' if r.actual_columns != 1 else ''}, the header has {r.expected_columns}",
            row=int(d) + 1 if d >= 0 else None,
            line=int(ln) if d >= 0 else None,
        )
        for (_, r), d, ln in zip(rows, data_rows, lines)
    ]
    if count == 1:
        raise errors[0]
    raise RecordingErrors(errors, total=count)


def _locate_text_problem(
    path: Path, gz: bool, name: str, limits: Limits, line_of: _CsvLines, message: str
) -> RecordingError:
    """Find the first line that is not UTF-8 (the usual reason a text read fails)."""
    with _open_text(path, gz, name, limits) as f:
        for lineno, raw in enumerate(f, start=1):
            try:
                raw.decode("utf-8")
            except UnicodeDecodeError as exc:
                row = line_of.row_at(lineno)
                return RecordingError(
                    name,
                    f"not UTF-8 text (byte {exc.start + 1} of the line); save the file as UTF-8",
                    row=row + 1 if row is not None else None,
                    line=lineno,
                )
    return RecordingError(name, f"cannot parse the file as CSV: {message}")


# --------------------------------------------------------------------------------------------
# Parquet
# --------------------------------------------------------------------------------------------


def _is_text(t: pa.DataType) -> bool:
    if pa.types.is_dictionary(t):
        t = t.value_type
    return pa.types.is_string(t) or pa.types.is_large_string(t)


def _width(t: pa.DataType) -> int | None:
    """Octets per value of a fixed-width type once decoded (dictionaries: of their values), else None."""
    if pa.types.is_dictionary(t):
        t = t.value_type
    if pa.types.is_null(t):
        return 0
    try:
        return max(t.bit_width // 8, 1)
    except (ValueError, AttributeError):
        return None


def _text_octets(col: pa.ChunkedArray) -> int:
    """Octets the cells of a dictionary-encoded text column take once expanded (offsets included)."""
    total = 4 * len(col)
    for chunk in col.chunks:
        if not len(chunk):
            continue
        if not pa.types.is_dictionary(chunk.type):
            total += int(pc.sum(pc.binary_length(chunk)).as_py() or 0)
            continue
        lengths = pc.binary_length(chunk.dictionary).to_numpy(zero_copy_only=False)
        idx = chunk.indices
        valid = np.asarray(pc.fill_null(idx, -1).to_numpy(zero_copy_only=False), dtype=np.int64)
        total += int(lengths[valid[valid >= 0]].astype(np.int64).sum())
    return total


def read_parquet_raw(
    path: Path, name: str, limits: Limits, check_names: CheckNames, chunk_rows: int = DEFAULT_CHUNK_ROWS
) -> Raw:
    """Open a Parquet file within ``limits`` (module docstring): the footer is read and checked here, the data
    chunk by chunk by :attr:`Raw.chunks` (text columns as plain strings)."""
    try:
        with open(path, "rb") as f:
            with pq.ParquetFile(f) as pf:
                schema, n = pf.schema_arrow, pf.metadata.num_rows
    except (pa.ArrowException, OSError) as exc:
        raise RecordingError(name, f"cannot read the Parquet file: {exc}") from None
    names = list(schema.names)
    check_names(names, None)
    if n > limits.max_rows:
        raise rows_exceeded(name, limits, f"rows (it declares {n})")
    fixed = 0
    for fld in schema:
        if _is_text(fld.type):
            continue
        w = _width(fld.type)
        if w is None:
            raise RecordingError(
                name, f"column {fld.name} must hold numbers or text, its Parquet type is {fld.type}", column=fld.name
            )
        fixed += 8 * n  # every numeric column becomes float64
    if fixed > limits.max_decompressed_bytes:
        raise bytes_exceeded(name, limits, "the table decodes to", f" ({fixed} octets of numbers for {n} rows)")
    texts = [fld.name for fld in schema if _is_text(fld.type)]
    plain = pa.schema([(fld.name, pa.string()) if fld.name in texts else fld for fld in schema])

    def chunks(text: bool = False) -> Iterator[pa.Table]:  # noqa: ARG001 (Parquet has its types)
        try:
            with open(path, "rb") as f, pq.ParquetFile(f, read_dictionary=texts) as pf:
                size, done = fixed, 0
                for table in rebatch(pf.iter_batches(batch_size=chunk_rows), chunk_rows, plain):
                    size += sum(_text_octets(table[c]) for c in texts)
                    done += table.num_rows
                    if size > limits.max_decompressed_bytes:
                        where = "" if done >= n else f" in its first {done} rows"
                        raise bytes_exceeded(name, limits, "the table decodes to", f" ({size} octets{where})")
                    for c in texts:
                        i = table.schema.get_field_index(c)
                        table = table.set_column(i, c, table[c].cast(pa.string()))
                    yield table
        except (pa.ArrowException, OSError) as exc:
            raise RecordingError(name, f"cannot read the Parquet file: {exc}") from None

    return Raw(names=names, chunks=chunks, line_of=lambda rows: None, header_line=None)

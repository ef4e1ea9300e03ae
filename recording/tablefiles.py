"""Table files as bytes on disk: format detection and raw reading of CSV, CSV.gz and Parquet, within limits.

:func:`read_csv_raw` and :func:`read_parquet_raw` give a pyarrow table of the file's columns (numeric columns
parsed as float64, the others as text) and the mapping from data rows to file lines that error messages need;
checking the values is :mod:`recording.tables`' job.

Limits (:class:`recording.limits.Limits`) are enforced while the file is read, so that a hostile file costs no
more memory than the limits allow:

- CSV and CSV.gz are read through :class:`CountingReader`, which decompresses incrementally (pyarrow's gzip
  stream, one block at a time), counts the octets of text and the line breaks, and raises
  :class:`~recording.errors.LimitExceeded` as soon as either passes its limit (``max_decompressed_bytes``,
  ``max_rows`` + 1 lines for the header); at most one read block (1 MiB) past the limit is ever held. Every
  pass over the file (the parse, the re-parse as text after a bad cell, the scan for line numbers) goes through
  it.
- Parquet declares its row count and column types in the footer: the row limit and the size of the numeric
  columns (8 octets per value) are checked before any data is read; text columns are read dictionary-encoded
  (a repeated string costs its length once) and the size of the table they would make (the octets of every
  cell) is checked before they are expanded.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable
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

__all__ = ["sniff_format", "read_head", "Raw", "CountingReader", "read_csv_raw", "read_parquet_raw"]

READ_BLOCK = 1 << 20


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
# Raw reading: a pyarrow table of the file's columns plus row -> line mapping
# --------------------------------------------------------------------------------------------


@dataclass
class Raw:
    names: list[str]
    table: pa.Table
    line_of: Callable[[np.ndarray], np.ndarray | None]  # 0-based data rows -> 1-based file lines
    header_line: int | None  # 1 for CSV, None for Parquet


CheckNames = Callable[[list[str], int | None], None]
"""Checks a header (names, header line) and raises for unusable names, before any data is parsed."""


def _data_row_lines(path: Path, gz: bool, name: str, limits: Limits) -> np.ndarray:
    """1-based file line of every data row (0-based index), skipping empty lines as the CSV parser does.

    Error path only; reads the decompressed file in blocks and works on newline positions with numpy.
    """
    nl_parts, cr_parts = [], []
    offset = 0
    prev = -1
    with _open_text(path, gz, name, limits) as f:
        while True:
            chunk = f.read(1 << 24)
            if not chunk:
                break
            a = np.frombuffer(chunk, dtype=np.uint8)
            idx = np.flatnonzero(a == 10)
            before = np.empty(idx.size, dtype=np.int16)
            inner = idx > 0
            before[inner] = a[idx[inner] - 1]
            before[~inner] = prev
            nl_parts.append(idx + offset)
            cr_parts.append(before == 13)
            offset += a.size
            prev = int(a[-1])
    nl = np.concatenate(nl_parts) if nl_parts else np.zeros(0, dtype=np.int64)
    cr = np.concatenate(cr_parts) if cr_parts else np.zeros(0, dtype=bool)
    starts = np.concatenate([[0], nl + 1])
    ends = np.concatenate([nl, [offset]])
    cr = np.concatenate([cr, [prev == 13]])
    length = ends - starts
    empty = (length == 0) | ((length == 1) & cr)
    return np.flatnonzero(~empty[1:]) + 2


class _CsvLines:
    """Maps 0-based data rows to 1-based file lines; the file is scanned on first use (error path only)."""

    def __init__(self, path: Path, gz: bool, name: str, limits: Limits) -> None:
        self.path, self.gz, self.name, self.limits = path, gz, name, limits
        self._lines: np.ndarray | None = None

    def lines(self) -> np.ndarray:
        if self._lines is None:
            self._lines = _data_row_lines(self.path, self.gz, self.name, self.limits)
        return self._lines

    def __call__(self, rows: np.ndarray) -> np.ndarray:
        lines = self.lines()
        rows = np.asarray(rows, dtype=np.int64)
        out = rows + 2  # the line if no empty line came before (used only past the scanned end)
        inside = rows < lines.size
        out[inside] = lines[rows[inside]]
        return out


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


def _csv_read(
    path: Path,
    gz: bool,
    name: str,
    limits: Limits,
    names: list[str],
    types: dict[str, pa.DataType],
    *,
    threads: bool = True,
    on_invalid: Callable | None = None,
) -> pa.Table:
    # a stream, not a path: pyarrow would pick the compression from the suffix instead of the content
    with CountingReader(path, gz, name, limits) as source:
        return pv.read_csv(
            source,
            read_options=pv.ReadOptions(column_names=names, skip_rows=1, use_threads=threads),
            parse_options=pv.ParseOptions(delimiter=",", newlines_in_values=False, invalid_row_handler=on_invalid),
            convert_options=pv.ConvertOptions(
                column_types=types,
                null_values=[""],
                strings_can_be_null=True,
                quoted_strings_can_be_null=True,
                check_utf8=True,
            ),
        )


def read_csv_raw(
    path: Path, gz: bool, name: str, limits: Limits, check_names: CheckNames, numeric: frozenset[str]
) -> Raw:
    """Parse a CSV or CSV.gz file: columns in ``numeric`` as float64, the others as text (see module docstring).

    A cell that is no number makes the whole file be read as text (the caller then finds every bad cell);
    rows with the wrong number of cells and text that is not UTF-8 raise here, naming rows and lines.
    """
    if not gz and os.path.getsize(path) > limits.max_decompressed_bytes:
        raise bytes_exceeded(name, limits, "the file has")
    names = _read_header(path, gz, name, limits)
    check_names(names, 1)
    line_of = _CsvLines(path, gz, name, limits)

    invalid: list = []

    def on_invalid(row) -> str:
        invalid.append(row)
        return "skip"

    types = {c: (pa.float64() if c in numeric else pa.string()) for c in names}
    try:
        table = _csv_read(path, gz, name, limits, names, types, on_invalid=on_invalid)
    except pa.ArrowInvalid:
        # a cell that is no number (or bad bytes): read everything as text and check the cells one column
        # at a time, which finds every bad cell rather than the first
        invalid.clear()
        try:
            table = _csv_read(path, gz, name, limits, names, {c: pa.string() for c in names}, on_invalid=on_invalid)
        except pa.ArrowInvalid as exc:
            raise _locate_text_problem(path, gz, name, limits, line_of, str(exc)) from None
    except (OSError, EOFError) as exc:
        raise RecordingError(name, f"cannot read the file: {exc}") from None
    if invalid:
        _raise_invalid_rows(path, gz, name, limits, names, len(invalid), line_of)
    return Raw(names=names, table=table, line_of=line_of, header_line=1)


def _raise_invalid_rows(
    path: Path, gz: bool, name: str, limits: Limits, names: list[str], count: int, line_of: _CsvLines
) -> None:
    """Rows with the wrong number of cells: re-read single-threaded, where the parser numbers them."""
    rows: list = []

    def keep(row) -> str:
        if len(rows) < MAX_ERRORS:
            rows.append(row)
        return "skip"

    _csv_read(path, gz, name, limits, names, {c: pa.string() for c in names}, threads=False, on_invalid=keep)
    data_rows = np.array([r.number - 2 if r.number is not None else -1 for r in rows], dtype=np.int64)
    lines = line_of(np.maximum(data_rows, 0))
    errors = [
        RecordingError(
            name,
            f"has {r.actual_columns} cell{'s' if r.actual_columns != 1 else ''}, the header has {r.expected_columns}",
            row=int(d) + 1 if d >= 0 else None,
            line=int(ln) if d >= 0 else None,
        )
        for r, d, ln in zip(rows, data_rows, lines)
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
                rows = np.flatnonzero(line_of.lines() == lineno)
                return RecordingError(
                    name,
                    f"not UTF-8 text (byte {exc.start + 1} of the line); save the file as UTF-8",
                    row=int(rows[0]) + 1 if rows.size else None,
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
        lengths = pc.binary_length(chunk.dictionary).to_numpy(zero_copy_only=False)
        idx = chunk.indices
        valid = np.asarray(pc.fill_null(idx, -1).to_numpy(zero_copy_only=False), dtype=np.int64)
        total += int(lengths[valid[valid >= 0]].astype(np.int64).sum())
    return total


def read_parquet_raw(path: Path, name: str, limits: Limits, check_names: CheckNames) -> Raw:
    """Read a Parquet file within ``limits`` (module docstring); text columns come back as plain strings."""
    try:
        with open(path, "rb") as f:
            with pq.ParquetFile(f) as pf:
                schema, n = pf.schema_arrow, pf.metadata.num_rows
            return _read_parquet(f, schema, n, name, limits, check_names)
    except (pa.ArrowException, OSError) as exc:
        raise RecordingError(name, f"cannot read the Parquet file: {exc}") from None


def _read_parquet(fh, schema: pa.Schema, n: int, name: str, limits: Limits, check_names: CheckNames) -> Raw:
    names = list(schema.names)
    check_names(names, None)
    if n > limits.max_rows:
        raise rows_exceeded(name, limits, f"rows (it declares {n})")
    fixed = 0
    for f in schema:
        if _is_text(f.type):
            continue
        w = _width(f.type)
        if w is None:
            raise RecordingError(
                name, f"column {f.name} must hold numbers or text, its Parquet type is {f.type}", column=f.name
            )
        fixed += 8 * n  # every numeric column becomes float64
    if fixed > limits.max_decompressed_bytes:
        raise bytes_exceeded(name, limits, "the table decodes to", f" ({fixed} octets of numbers for {n} rows)")
    text = [f.name for f in schema if _is_text(f.type)]
    fh.seek(0)
    with pq.ParquetFile(fh, read_dictionary=text) as pf:
        table = pf.read()
    size = fixed + sum(_text_octets(table[c]) for c in text)
    if size > limits.max_decompressed_bytes:
        raise bytes_exceeded(name, limits, "the table decodes to", f" ({size} octets)")
    for c in text:
        i = table.schema.get_field_index(c)
        table = table.set_column(i, c, table[c].cast(pa.string()))
    return Raw(names=names, table=table, line_of=lambda rows: None, header_line=None)

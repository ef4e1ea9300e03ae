"""CSV cells that a spreadsheet would run as formulas, neutralised (CSV injection).

A cell that starts with ``=``, ``+``, ``-``, ``@``, a tab or a carriage return is taken for a formula by
spreadsheet programs: a track label ``=1+2`` (or ``=HYPERLINK(...)``) in a download would be run on the
engineer's machine. :func:`safe_cell` prefixes such a cell with ``'`` unless it is a plain number
(``-12.5``, ``+3``, ``-inf`` stay as they are); the prefix makes the cell text, and a cell that already starts
with ``'`` is left alone, so neutralising twice changes nothing. :class:`CsvNeutraliser` does it to a byte
stream cut anywhere (records end at line breaks outside quotes), in memory bounded by the longest record.
Used where the workers write corrected tables and where the API serves any CSV.
"""

from __future__ import annotations

import csv
import io
import os
import re
from pathlib import Path

__all__ = ["FORMULA_START", "CsvNeutraliser", "neutralise_csv_file", "neutralise_records", "safe_cell"]

FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
_SUSPECT = re.compile(rb'(?:^|,)"?[=+\-@\t\r]', re.MULTILINE)
csv.field_size_limit(1 << 30)  # a long cell must not escape the rewrite by making the reader fail


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def safe_cell(cell: str) -> str:
    """``cell`` with a leading ``'`` if a spreadsheet would take it for a formula (numbers stay)."""
    if cell.startswith(FORMULA_START) and not _is_number(cell):
        return "'" + cell
    return cell


def neutralise_records(block: bytes) -> bytes:
    """Whole CSV records (``block`` ends at a record boundary) with every formula cell neutralised; a block
    without any suspect cell is returned as it is."""
    if not _SUSPECT.search(block):
        return block
    text = block.decode("utf-8", "surrogateescape")
    terminator = "\r\n" if "\r\n" in text else "\n"
    out = io.StringIO()
    writer = csv.writer(out, lineterminator=terminator)
    for row in csv.reader(io.StringIO(text, newline="")):
        writer.writerow([safe_cell(c) for c in row])
    return out.getvalue().encode("utf-8", "surrogateescape")


class CsvNeutraliser:
    """Incremental :func:`neutralise_records` over a byte stream cut anywhere."""

    def __init__(self) -> None:
        self._pending = b""

    def feed(self, data: bytes) -> bytes:
        buf = self._pending + data
        end = buf.rfind(b"\n")
        while end >= 0 and buf.count(b'"', 0, end) % 2:  # that line break is inside a quoted cell
            end = buf.rfind(b"\n", 0, end)
        if end < 0:
            self._pending = buf
            return b""
        self._pending = buf[end + 1 :]
        return neutralise_records(buf[: end + 1])

    def close(self) -> bytes:
        rest, self._pending = self._pending, b""
        return neutralise_records(rest) if rest else b""


def neutralise_csv_file(path: Path, chunk_bytes: int = 1024 * 1024) -> Path:
    """Rewrite the CSV file at ``path`` in place (through a temporary file next to it); returns ``path``."""
    path = Path(path)
    tmp = path.with_name(path.name + ".safe")
    rewriter = CsvNeutraliser()
    try:
        with open(path, "rb") as src, open(tmp, "wb") as dst:
            while data := src.read(chunk_bytes):
                dst.write(rewriter.feed(data))
            dst.write(rewriter.close())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path

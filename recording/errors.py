"""Errors raised for invalid recordings.

Every problem with an uploaded recording is a :class:`RecordingError` that names the file, the place in it
(data row and file line for tables, byte offset for binary formats, the JSON path for ``sensors.json``), the
column and the reason, so that a user can find and fix it. :class:`RecordingErrors` bundles several of them
(the first :data:`MAX_ERRORS` are kept, all are counted) so that one upload attempt shows many problems.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

MAX_ERRORS = 20
"""How many individual errors a :class:`RecordingErrors` keeps (the total is still counted)."""


class RecordingError(ValueError):
    """One problem in one file of a recording.

    Attributes
    ----------
    file:   base name of the file (``"radar.csv"``, ``"sensors.json"``).
    row:    1-based data row (the header is not a row), or ``None``.
    line:   1-based line of the file (CSV: the header is line 1), or ``None``.
    column: column name; for ``sensors.json`` the JSON path (``"sensors[2].channels"``); or ``None``.
    reason: what is wrong, in words.
    offset: byte offset in a binary file (ASTERIX, pcap), or ``None``.
    code:   machine-readable kind of problem for the few that callers treat apart (``"limit_exceeded"``),
            or ``None``.
    """

    code: str | None = None

    def __init__(
        self,
        file: str,
        reason: str,
        *,
        row: int | None = None,
        line: int | None = None,
        column: str | None = None,
        offset: int | None = None,
        code: str | None = None,
    ) -> None:
        self.file = file
        self.row = row
        self.line = line
        self.column = column
        self.reason = reason
        self.offset = offset
        if code is not None:
            self.code = code
        super().__init__(self._format())

    def _location(self) -> str:
        parts = [self.file] if self.file else []
        if self.row is not None:
            parts.append(f"row {self.row}" + (f" (line {self.line})" if self.line is not None else ""))
        elif self.line is not None:
            parts.append(f"line {self.line}")
        if self.offset is not None:
            parts.append(f"offset {self.offset}")
        if self.column is not None:
            parts.append(f"column {self.column}")
        return ", ".join(parts)

    def _format(self) -> str:
        where = self._location()
        return f"{where}: {self.reason}" if where else self.reason

    def __str__(self) -> str:
        return self._format()

    def __reduce__(self):  # picklable (Celery, multiprocessing) despite keyword-only arguments
        return (_rebuild_error, (type(self), self.__dict__.copy()))

    def to_details(self) -> dict[str, Any]:
        """JSON-ready description for the API's error ``details`` (``code`` only where there is one)."""
        d: dict[str, Any] = {
            "file": self.file,
            "row": self.row,
            "line": self.line,
            "column": self.column,
            "offset": self.offset,
            "reason": self.reason,
        }
        if self.code is not None:
            d["code"] = self.code
        return d


class LimitExceeded(RecordingError):
    """A file is larger than a configured limit (:class:`recording.limits.Limits`); ``code`` is
    ``"limit_exceeded"``, ``limit`` the name of the limit and ``value`` its setting."""

    code = "limit_exceeded"

    def __init__(self, file: str, limit: str, value: int, reason: str, **where: Any) -> None:
        self.limit = limit
        self.value = value
        super().__init__(file, reason, **where)


def _rebuild_error(cls, state):
    obj = cls.__new__(cls)
    obj.__dict__.update(state)
    ValueError.__init__(obj, obj._format())
    return obj


class RecordingErrors(RecordingError):
    """Several problems at once (possibly in several files).

    ``errors`` holds the first :data:`MAX_ERRORS` individual errors in the order given, ``total`` counts all
    of them (``total >= len(errors)``). The location attributes (``file``, ``row``, ...) are those of the first
    error, so code that handles a single :class:`RecordingError` still points somewhere sensible.
    """

    def __init__(self, errors: Iterable[RecordingError], total: int | None = None) -> None:
        flat: list[RecordingError] = []
        counted = 0
        for e in errors:
            if isinstance(e, RecordingErrors):
                flat.extend(e.errors)
                counted += e.total
            else:
                flat.append(e)
                counted += 1
        if not flat:
            raise ValueError("RecordingErrors needs at least one error")
        self.errors: list[RecordingError] = flat[:MAX_ERRORS]
        self.total: int = max(counted, total or 0, len(self.errors))
        first = self.errors[0]
        super().__init__(
            first.file, first.reason, row=first.row, line=first.line, column=first.column, offset=first.offset
        )

    def _format(self) -> str:
        files = list(dict.fromkeys(e.file for e in self.errors if e.file))
        head = f"{self.total} problem{'s' if self.total != 1 else ''}"
        if files:
            head += f" in {', '.join(files)}"
        if self.total > len(self.errors):
            head += f" (first {len(self.errors)} shown)"
        return head + ":\n" + "\n".join(f"  {RecordingError._format(e)}" for e in self.errors)

    def to_details(self) -> dict[str, Any]:
        d = RecordingError.to_details(self)
        d["error_count"] = self.total
        d["errors"] = [RecordingError.to_details(e) for e in self.errors]
        return d


def raise_collected(errors: list[RecordingError], total: int | None = None) -> None:
    """Raise nothing for no errors, the error itself for one, a :class:`RecordingErrors` for several."""
    if not errors:
        return
    n = max(total or 0, sum(e.total if isinstance(e, RecordingErrors) else 1 for e in errors))
    if n == 1:
        raise errors[0]
    raise RecordingErrors(errors, total=n)

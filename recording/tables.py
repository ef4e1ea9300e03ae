"""Reading and checking measurement tables (CSV, CSV.gz, Parquet) of shared/contract/recording.md.

:func:`read_table` returns a :class:`~estimator.types.RadarPlots`, :class:`~estimator.types.AdsbReports` or
:class:`~estimator.types.WamReports`; any problem raises :class:`RecordingError` (one) or
:class:`RecordingErrors` (several; the first 20 by row are kept, all are counted), each naming file, data row
(1-based, the header is not a row), file line (CSV) and column.

Format detection is by content: ``PAR1`` at the start is Parquet, the gzip magic ``1f 8b`` is gzip-compressed
CSV, UTF-8 text is CSV (comma separated, header row on line 1, empty lines skipped, cells must not contain line
breaks). Empty cell = missing value; white space around a cell is ignored.

Table kind (decided by the header, then by the sensors named):

1. a ``range_m`` or ``azimuth_deg`` column makes a ``radar`` table;
2. otherwise a ``lat_deg`` or ``lon_deg`` column makes an ADS-B or WAM table: a ``nacp`` column (ADS-B only)
   makes it ``adsb``, a ``mode3a`` column (WAM only) makes it ``wam`` (both at once is an error); failing
   that, the kind of the sensor of the first row that names a known ADS-B or WAM sensor decides; failing that
   (no such row), the setup decides if it has only one of the two kinds, else the file is rejected.
   Rows whose sensor is of another kind than the table's are errors: ADS-B and WAM go in separate files.
3. anything else is rejected.

Columns not in the contract table of that kind are rejected (a misspelt ``flight_lvl`` would otherwise be
dropped silently); so are duplicate column names.

Row checks (each an error naming row, line and column): empty required cell; unparsable number; NaN or
infinity; unknown sensor id; sensor of the wrong kind; ``channel`` not psr/ssr/modes or not among that radar's
channels (case-insensitive, stored lower case); a value outside its plausible range (table below); ``mode3a``
not 4 octal digits; ``address`` not 6 hex digits (stored upper case); time of a row more than one rotation
period (radar) or 1 s (ADS-B, WAM) earlier than an earlier row of the same sensor in file order. Rows need not
be sorted otherwise.

Plausible ranges (:data:`PLAUSIBLE`; a value outside is an error, not clipped: it is a unit mix-up, a corrupt
file or hostile input, and it would otherwise reach the estimator as an enormous residual):

======================  ===========================================  ==================================================
column                  accepted                                     why
======================  ===========================================  ==================================================
time                    finite; with a ``date`` in sensors.json      UTC seconds since the epoch; a recording covers
                        within [midnight of that day - 2 d,          ``days`` days (default 1) from ``date``, and the
                        midnight + ``days`` d + 2 d), else within    margin takes time zones, sensor clock errors and
                        [1970-01-01, 2100-01-01)                     recordings running past midnight
range_m                 (0, 3,000,000] m                             slant range; the radio horizon of an aircraft at
                                                                     FL 1000 is about 700 km
azimuth_deg             [0, 360)                                     degrees clockwise from north
flight_level            [-15, 1000]                                  FL -15 = -1,500 ft (below-sea-level airfields
                                                                     under high pressure); FL 1000 = 100,000 ft
lat_deg                 [-90, 90]                                    WGS-84 latitude
lon_deg                 [-180, 180]                                  WGS-84 longitude
nacp                    integer 0..11                                the NACp codes of DO-260B (12-15 are reserved)
geometric_height_m      [-1,000, 30,000] m                           height above the ellipsoid (geoid down to
                                                                     -106 m, lowest land -430 m); 30 km is above
                                                                     FL 1000
======================  ===========================================  ==================================================

The file is read and checked in chunks of rows (:func:`stream_table`, ``chunk_rows``), so that its memory is
that of a chunk; what spans the file (the table kind, the time order within a sensor, the errors kept and
counted) is carried from chunk to chunk, and errors name the row in the whole file.

Everything is vectorised: pyarrow parses the file with explicit column types, numpy checks whole columns,
string checks run on the distinct values only. Python loops run per distinct value, per sensor, or to format
the first few errors.
"""

from __future__ import annotations

import dataclasses
import difflib
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from estimator.types import RADAR_CHANNELS, AdsbReports, RadarPlots, SensorSetup, WamReports

from .errors import MAX_ERRORS, RecordingError, RecordingErrors
from .limits import DEFAULT_LIMITS, Limits
from .tablefiles import (
    DEFAULT_CHUNK_ROWS,
    NotNumbers,
    Raw,
    read_csv_raw,
    read_head,
    read_parquet_raw,
    sniff_format,
)

__all__ = [
    "TableKind",
    "TABLE_TYPES",
    "TABLE_COLUMNS",
    "REQUIRED_COLUMNS",
    "NUMERIC_COLUMNS",
    "STRING_COLUMNS",
    "OPTIONAL_COLUMNS",
    "PLAUSIBLE",
    "time_window",
    "read_table",
    "stream_table",
    "open_raw",
    "sniff_format",
    "table_kind_of",
]

TableKind = Literal["radar", "adsb", "wam"]
Table = RadarPlots | AdsbReports | WamReports

TABLE_TYPES: dict[str, type] = {"radar": RadarPlots, "adsb": AdsbReports, "wam": WamReports}
TABLE_COLUMNS: dict[str, tuple[str, ...]] = {k: t.columns() for k, t in TABLE_TYPES.items()}
REQUIRED_COLUMNS: dict[str, tuple[str, ...]] = {
    "radar": ("time", "sensor", "channel", "range_m", "azimuth_deg"),
    "adsb": ("time", "sensor", "address", "lat_deg", "lon_deg"),
    "wam": ("time", "sensor", "lat_deg", "lon_deg"),
}
NUMERIC_COLUMNS = frozenset(
    {"time", "range_m", "azimuth_deg", "flight_level", "lat_deg", "lon_deg", "nacp", "geometric_height_m"}
)
STRING_COLUMNS = frozenset({"sensor", "channel", "mode3a", "address", "track"})
OPTIONAL_COLUMNS: dict[str, tuple[str, ...]] = {
    k: tuple(f.name for f in dataclasses.fields(t) if f.kw_only) for k, t in TABLE_TYPES.items()
}
"""Columns added to the contract later (``geometric_height_m``): written only where they hold a value."""

FLIGHT_LEVEL_RANGE = (-15.0, 1000.0)
NACP_RANGE = (0, 11)
RANGE_M_MAX = 3_000_000.0
GEOMETRIC_HEIGHT_RANGE_M = (-1000.0, 30_000.0)
TIME_RANGE_NO_DATE_S = (0.0, 4_102_444_800.0)  # [1970-01-01, 2100-01-01) UTC
DATE_MARGIN_S = 2 * 86400.0
PLAUSIBLE: dict[str, str] = {
    "time": "finite; [midnight of the sensors.json date - 2 d, midnight + days + 2 d) (days: 1 unless "
    "sensors.json gives them), without a date [1970-01-01, 2100-01-01)",
    "range_m": f"(0, {RANGE_M_MAX:.0f}] m",
    "azimuth_deg": "[0, 360)",
    "flight_level": f"[{FLIGHT_LEVEL_RANGE[0]:g}, {FLIGHT_LEVEL_RANGE[1]:g}]",
    "lat_deg": "[-90, 90]",
    "lon_deg": "[-180, 180]",
    "nacp": f"integer {NACP_RANGE[0]}..{NACP_RANGE[1]}",
    "geometric_height_m": f"[{GEOMETRIC_HEIGHT_RANGE_M[0]:g}, {GEOMETRIC_HEIGHT_RANGE_M[1]:g}] m",
}
"""Accepted values per numeric column (the table of the module docstring)."""
TIME_TOLERANCE_NON_RADAR_S = 1.0

_FLOAT_RE = r"^[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)$"
_MODE3A_RE = re.compile(r"[0-7]{4}")
_ADDRESS_RE = re.compile(r"[0-9A-F]{6}")


def table_kind_of(table: Table) -> TableKind:
    for kind, t in TABLE_TYPES.items():
        if isinstance(table, t):
            return kind  # type: ignore[return-value]
    raise TypeError(f"not a measurement table: {type(table).__name__}")


# --------------------------------------------------------------------------------------------
# Error collection
# --------------------------------------------------------------------------------------------


@dataclass
class _Check:
    rows: np.ndarray  # 0-based table row indices (sorted), all violations
    column: str
    reason: Callable[[int], str]  # reason for the row index


@dataclass
class _Errors:
    """Collects vectorised checks; formats only the first MAX_ERRORS by (row, column order)."""

    file: str
    columns: list[str]
    checks: list[_Check] = field(default_factory=list)

    def add(self, mask_or_rows: np.ndarray, column: str, reason: Callable[[int], str]) -> None:
        rows = np.asarray(mask_or_rows)
        if rows.dtype == bool:
            rows = np.flatnonzero(rows)
        if rows.size:
            self.checks.append(_Check(np.sort(rows), column, reason))

    def __bool__(self) -> bool:
        return bool(self.checks)

    def total(self) -> int:
        return sum(c.rows.size for c in self.checks)

    def first(self, count: int) -> list[tuple[int, str, str]]:
        """The first ``count`` problems by (row, column order): ``(row, column, reason)``."""
        order = {c: i for i, c in enumerate(self.columns)}
        cand = []
        for k, c in enumerate(self.checks):
            for r in c.rows[:count]:
                cand.append((int(r), order.get(c.column, len(order)), k))
        cand.sort()
        return [(r, self.checks[k].column, self.checks[k].reason(r)) for r, _, k in cand[:count]]


def _fmt(x: float) -> str:
    return repr(float(x))


def _q(x) -> str:
    return repr(str(x))


_KIND_NAME = {"radar": "radar", "adsb": "ADS-B", "wam": "WAM"}
_A_KIND = {"radar": "a radar", "adsb": "an ADS-B", "wam": "a WAM"}


# --------------------------------------------------------------------------------------------
# Header checks
# --------------------------------------------------------------------------------------------


def _check_header_names(names: list[str], name: str, line: int | None) -> None:
    errors = []
    seen = set()
    for i, c in enumerate(names):
        if c == "":
            errors.append(
                RecordingError(
                    name,
                    f"column {i + 1} of the header has no name" + (" (trailing comma?)" if i == len(names) - 1 else ""),
                    line=line,
                )
            )
        elif c in seen:
            errors.append(RecordingError(name, f"column name {c!r} appears twice in the header", line=line, column=c))
        seen.add(c)
    if errors:
        raise errors[0] if len(errors) == 1 else RecordingErrors(errors)


# --------------------------------------------------------------------------------------------
# Table kind
# --------------------------------------------------------------------------------------------


_ALL_COLUMNS = frozenset(c for cols in TABLE_COLUMNS.values() for c in cols)


def _header_family(names: list[str]) -> Literal["radar", "latlon"] | None:
    s = set(names)
    if s & {"range_m", "azimuth_deg"}:
        return "radar"
    if s & {"lat_deg", "lon_deg"}:
        return "latlon"
    return None


def _check_columns_known(names: list[str], name: str, line: int | None) -> None:
    family = _header_family(names)
    if family is None:
        hint = ""
        if len(names) == 1 and any(sep in names[0] for sep in ";\t|"):
            hint = " The header seems to use another separator than ','; CSV files must be comma separated."
        raise RecordingError(
            name,
            "cannot tell the table kind: a radar table needs range_m and azimuth_deg columns, an ADS-B or WAM "
            f"table lat_deg and lon_deg columns; the header has {', '.join(names)}.{hint}",
            line=line,
        )
    allowed = (
        TABLE_COLUMNS["radar"]
        if family == "radar"
        else TABLE_COLUMNS["adsb"] + tuple(c for c in TABLE_COLUMNS["wam"] if c not in TABLE_COLUMNS["adsb"])
    )
    what = "a radar table" if family == "radar" else "an ADS-B or WAM table"
    errors = []
    for c in names:
        if c not in allowed:
            close = difflib.get_close_matches(c, allowed, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            errors.append(
                RecordingError(
                    name,
                    f"unknown column {c!r}{hint} for {what}; its columns are {', '.join(allowed)}; unknown "
                    "columns are rejected so that a misspelt column is not silently ignored",
                    line=line,
                    column=c,
                )
            )
    if family == "latlon" and "nacp" in names and "mode3a" in names:
        errors.append(
            RecordingError(
                name,
                "the table has both nacp (ADS-B only) and mode3a (WAM only) columns; ADS-B and WAM reports go "
                "in separate files",
                line=line,
                column="mode3a",
            )
        )
    if errors:
        raise errors[0] if len(errors) == 1 else RecordingErrors(errors)


def _sensor_kinds(setup: SensorSetup) -> dict[str, str]:
    out = {r.id: "radar" for r in setup.radars}
    out.update({a.id: "adsb" for a in setup.adsb})
    out.update({w.id: "wam" for w in setup.wam})
    return out


# --------------------------------------------------------------------------------------------
# Column conversion
# --------------------------------------------------------------------------------------------


@dataclass
class _Num:
    values: np.ndarray  # float64, nan where missing or bad
    missing: np.ndarray  # bool, empty cell
    bad_text: np.ndarray  # bool, not a number
    nonfinite: np.ndarray  # bool, nan/inf written in the file
    text: Callable[[int], str]  # original cell text, for messages


@dataclass
class _Str:
    uniq: np.ndarray  # <U, distinct stripped values
    codes: np.ndarray  # int64 index into uniq, -1 where missing

    _column: np.ndarray | None = None

    def set_uniq(self, uniq: np.ndarray) -> None:
        """Replace the distinct values (e.g. normalised case); the rows keep their codes."""
        self.uniq = uniq
        self._column = None

    def column(self) -> np.ndarray:
        """The full column (n,) with "" where missing (computed once)."""
        if self._column is None:
            vals = np.append(self.uniq, np.array([""], dtype=self.uniq.dtype if self.uniq.size else "<U1"))
            self._column = vals[self.codes]
        return self._column

    @property
    def missing(self) -> np.ndarray:
        return self.codes < 0

    def rows_where(self, bad_uniq: np.ndarray) -> np.ndarray:
        """Rows whose value is one of the distinct values flagged in ``bad_uniq`` (bool per uniq)."""
        ext = np.append(np.asarray(bad_uniq, dtype=bool), False)
        return ext[self.codes]


def _dictionary(v: _Str) -> pa.DictionaryArray:
    """The column of ``v`` as a pyarrow dictionary array of its distinct values, null where missing."""
    missing = v.codes < 0
    indices = pa.array(v.codes.astype(np.int32), mask=missing if missing.any() else None)
    values = pa.array(v.uniq.tolist() if v.uniq.size else [], type=pa.string())
    return pa.DictionaryArray.from_arrays(indices, values)


def _to_numeric(col: pa.ChunkedArray, name: str, column: str) -> _Num:
    n = len(col)
    t = col.type
    if pa.types.is_floating(t) or pa.types.is_integer(t) or pa.types.is_null(t):
        arr = col.cast(pa.float64()) if not pa.types.is_float64(t) else col
        missing = arr.is_null().to_numpy(zero_copy_only=False) if arr.null_count else np.zeros(n, dtype=bool)
        values = pc.fill_null(arr, np.nan).to_numpy() if arr.null_count else arr.to_numpy()
        values = np.ascontiguousarray(values, dtype=np.float64)
        nonfinite = ~np.isfinite(values) & ~missing
        if nonfinite.any():
            values = values.copy()
            values[nonfinite] = np.nan
        return _Num(values, missing, np.zeros(n, dtype=bool), nonfinite, lambda i: _fmt(col[i].as_py()))
    if pa.types.is_string(t) or pa.types.is_large_string(t) or pa.types.is_dictionary(t):
        s = col.cast(pa.string()) if not pa.types.is_string(t) else col
        s = pc.utf8_trim_whitespace(s)
        missing = pc.fill_null(pc.equal(s, ""), True).to_numpy(zero_copy_only=False)
        ok = pc.fill_null(pc.match_substring_regex(s, _FLOAT_RE, ignore_case=True), False)
        ok_np = ok.to_numpy(zero_copy_only=False)
        bad_text = ~ok_np & ~missing
        vals = pc.cast(pc.if_else(ok, s, pa.scalar(None, pa.string())), pa.float64())
        values = np.array(pc.fill_null(vals, np.nan).to_numpy(), dtype=np.float64)  # a writable copy
        nonfinite = ~np.isfinite(values) & ok_np
        values[nonfinite] = np.nan
        return _Num(values, missing, bad_text, nonfinite, lambda i: str(col[i].as_py()))
    raise RecordingError(name, f"column {column} must hold numbers, its type is {t}", column=column)


def _to_strings(col: pa.ChunkedArray, name: str, column: str, *, allow_integers: bool = False) -> _Str:
    t = col.type
    if pa.types.is_null(t):
        return _Str(np.zeros(0, dtype="<U1"), np.full(len(col), -1, dtype=np.int64))
    if pa.types.is_dictionary(t) or pa.types.is_large_string(t) or (allow_integers and pa.types.is_integer(t)):
        col = col.cast(pa.string())
    elif not pa.types.is_string(t):
        raise RecordingError(name, f"column {column} must hold text, its type is {t}", column=column)
    uniq = pc.unique(col).drop_null()
    codes = pc.fill_null(pc.index_in(col, value_set=uniq), -1).to_numpy()
    codes = np.asarray(codes, dtype=np.int64)
    stripped = pc.utf8_trim_whitespace(uniq).to_numpy(zero_copy_only=False)
    vals = np.asarray(stripped, dtype=str) if len(stripped) else np.zeros(0, dtype="<U1")
    empty = vals == ""
    if empty.any():
        codes = np.where(np.append(empty, True)[codes], -1, codes)
    return _Str(vals, codes)


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------

Emit = Callable[[str, dict[str, np.ndarray]], None]
"""Receives the checked rows of a table chunk by chunk: ``(kind, columns)``, the columns of the table kind
(:data:`TABLE_COLUMNS`) as numpy arrays (``nan`` / ``""`` where missing), in file order."""


def read_table(
    path: str | Path, setup: SensorSetup, *, limits: Limits = DEFAULT_LIMITS, chunk_rows: int = DEFAULT_CHUNK_ROWS
) -> Table:
    """Read and check one measurement table (CSV, CSV.gz or Parquet, detected by content).

    Returns the table of the kind given by its columns (module docstring). Raises :class:`RecordingError`
    or :class:`RecordingErrors` naming the file (base name), row, line and column of each problem, and
    :class:`~recording.errors.LimitExceeded` for a file past ``limits`` (:mod:`recording.limits`; checked while
    the file is read, see :mod:`recording.tablefiles`). The file is read and checked ``chunk_rows`` rows at a
    time (:func:`stream_table`); the table is the same whatever ``chunk_rows``.
    """
    parts: list[dict[str, np.ndarray]] = []
    kind = stream_table(path, setup, lambda kind, cols: parts.append(cols), limits=limits, chunk_rows=chunk_rows)
    cols = parts[0] if len(parts) == 1 else {c: np.concatenate([p[c] for p in parts]) for c in parts[0]}
    return TABLE_TYPES[kind](**cols)


def open_raw(path: str | Path, *, limits: Limits = DEFAULT_LIMITS, chunk_rows: int = DEFAULT_CHUNK_ROWS) -> Raw:
    """The file at ``path`` opened for reading by chunks, its header checked (names, known columns)."""
    path = Path(path)
    name = path.name
    try:
        head = read_head(path)
    except FileNotFoundError:
        raise RecordingError(name, "file not found") from None
    except IsADirectoryError:
        raise RecordingError(name, "is a directory, not a table file") from None
    fmt = sniff_format(head)

    def check_names(names: list[str], line: int | None) -> None:
        _check_header_names(names, name, line)
        _check_columns_known(names, name, line)

    if fmt == "parquet":
        return read_parquet_raw(path, name, limits, check_names, chunk_rows)
    if fmt in ("gzip", "text"):
        return read_csv_raw(path, fmt == "gzip", name, limits, check_names, NUMERIC_COLUMNS, chunk_rows)
    if fmt == "empty":
        raise RecordingError(name, "the file is empty; expected a header row and data rows")
    raise RecordingError(name, "not a CSV, CSV.gz or Parquet file (binary content that is neither gzip nor Parquet)")


def stream_table(
    path: str | Path,
    setup: SensorSetup,
    emit: Emit,
    *,
    limits: Limits = DEFAULT_LIMITS,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    restart: Callable[[], None] | None = None,
    arrow_text: bool = False,
) -> TableKind:
    """Read and check one measurement table ``chunk_rows`` rows at a time and hand its rows to ``emit``, chunk
    by chunk; returns the table kind. With ``arrow_text`` the text columns are given as pyarrow dictionary
    arrays (null where missing) instead of numpy arrays: no numpy text column is made (what storing needs).

    The checks are those of :func:`read_table` (the module docstring), with whatever spans the whole file (the
    table kind, the time order within each sensor, the errors kept and counted) carried from chunk to chunk:
    the errors name the row in the whole file. Once a problem is found nothing more is emitted, and the
    problems of the whole file are raised at its end; the caller drops what it was given. ``restart`` (if
    given) is called when the file must be read again from its start (a CSV cell that is no number: the file
    is then read as text); whatever was emitted before is to be dropped.
    """
    if chunk_rows < 1:
        raise ValueError(f"chunk_rows must be a positive integer, got {chunk_rows!r}")
    path = Path(path)
    raw = open_raw(path, limits=limits, chunk_rows=chunk_rows)
    try:
        return _TableCheck(raw, setup, path.name, arrow_text).run(False, emit)
    except NotNumbers:
        if restart is not None:
            restart()
        return _TableCheck(raw, setup, path.name, arrow_text).run(True, emit)


class _TableCheck:
    """The checks of one file, chunk after chunk (:func:`stream_table`)."""

    def __init__(self, raw: Raw, setup: SensorSetup, name: str, arrow_text: bool = False) -> None:
        self.raw, self.setup, self.name, self.arrow_text = raw, setup, name, arrow_text
        self.names = raw.names
        self.kinds_by_id = _sensor_kinds(setup)
        self.family = _header_family(self.names)
        self.kept: list[tuple[int, str, str]] = []  # (0-based row in the file, column, reason)
        self.total = 0
        self.runmax: dict[str, tuple[float, int]] = {}  # sensor -> (latest time so far, first row with it)
        self.t_lo, self.t_hi, self.window = time_window(setup)
        self.kind: str = ""
        self.decided_by = ""

    # --- the table kind, from the header or the first row that names an ADS-B or WAM sensor
    def _first_latlon_row(self, sensor: _Str, offset: int) -> tuple[int, str, str] | None:
        if not len(sensor.codes):
            return None
        kinds_u = np.array([self.kinds_by_id.get(s, "") for s in sensor.uniq.tolist()], dtype="<U5")
        row_kind = np.append(kinds_u, "")[sensor.codes]
        hit = np.flatnonzero((row_kind == "adsb") | (row_kind == "wam"))
        if not hit.size:
            return None
        r = int(hit[0])
        return offset + r, str(row_kind[r]), str(sensor.uniq[sensor.codes[r]])

    def _decide_kind(self, first: pa.Table, more: bool, text: bool) -> None:
        names, setup, name = self.names, self.setup, self.name
        label: str | None = None
        if self.family == "radar":
            kind = "radar"
        elif "nacp" in names:
            kind, self.decided_by = "adsb", "it has a nacp column"
        elif "mode3a" in names:
            kind, self.decided_by = "wam", "it has a mode3a column"
        elif "sensor" not in names:
            # undecidable without sensors: report the columns required of both kinds (wam's are a subset of adsb's)
            kind, label = "wam", "an ADS-B or WAM"
        else:
            sensor = _to_strings(first["sensor"], name, "sensor")
            named = sensor.uniq[:10].tolist()
            hit = self._first_latlon_row(sensor, 0)
            if hit is None and more:  # look further into the file (read again)
                offset = first.num_rows
                chunks = self.raw.chunks(text=text)
                next(chunks)
                for chunk in chunks:
                    sensor = _to_strings(chunk["sensor"], name, "sensor")
                    hit = self._first_latlon_row(sensor, offset)
                    if hit is not None:
                        break
                    named += [s for s in sensor.uniq.tolist() if s not in named][: 10 - len(named)]
                    offset += chunk.num_rows
            if hit is not None:
                r, kind, sid = hit
                self.decided_by = f"row {r + 1} names {_KIND_NAME[kind]} sensor {_q(sid)}"
            else:
                have = [k for k in ("adsb", "wam") if getattr(setup, k)]
                if len(have) == 1:
                    other = "wam" if have[0] == "adsb" else "adsb"
                    kind = have[0]
                    self.decided_by = f"sensors.json has {_KIND_NAME[kind]} but no {_KIND_NAME[other]} sensors"
                else:
                    raise RecordingError(
                        name,
                        "cannot tell whether this is an ADS-B or a WAM table: no row names a known ADS-B or WAM "
                        f"sensor (sensors named: {', '.join(repr(str(v)) for v in named) or 'none'}; add a nacp column for ADS-B or a mode3a column for WAM)",
                        line=self.raw.header_line,
                    )
        self.kind = kind
        label = label or _A_KIND[kind]
        missing_cols = [c for c in REQUIRED_COLUMNS[kind] if c not in names]
        if missing_cols:
            header_errors = [
                RecordingError(
                    name,
                    f"required column {c!r} of {label} table is missing; the required "
                    f"columns are {', '.join(REQUIRED_COLUMNS[kind])}",
                    line=self.raw.header_line,
                    column=c,
                )
                for c in missing_cols
            ]
            raise header_errors[0] if len(header_errors) == 1 else RecordingErrors(header_errors)

    def run(self, text: bool, emit: Emit) -> TableKind:
        chunks = self.raw.chunks(text=text)
        offset = 0
        chunk = next(chunks)
        upcoming: pa.Table | None = next(chunks, None)
        self._decide_kind(chunk, upcoming is not None, text)
        while True:
            cols = self._check(chunk, offset)
            if cols is not None and not self.total:
                emit(self.kind, cols)
            offset += chunk.num_rows
            if upcoming is None:
                break
            chunk, upcoming = upcoming, next(chunks, None)
        self._raise_if_any()
        return self.kind  # type: ignore[return-value]

    def _raise_if_any(self) -> None:
        if not self.total:
            return
        rows = np.array([r for r, _, _ in self.kept], dtype=np.int64)
        lines = self.raw.line_of(rows) if rows.size else None
        errors = [
            RecordingError(self.name, reason, row=r + 1, line=None if lines is None else int(lines[j]), column=c)
            for j, (r, c, reason) in enumerate(self.kept)
        ]
        if self.total == 1:
            raise errors[0]
        raise RecordingErrors(errors, total=self.total)

    def _check(self, tbl: pa.Table, offset: int) -> dict[str, np.ndarray] | None:
        """The checks of one chunk (rows ``offset`` on of the file); its columns, None if it has problems."""
        names, setup, name, kind = self.names, self.setup, self.name, self.kind
        kinds_by_id = self.kinds_by_id
        n = tbl.num_rows
        errs = _Errors(name, names)
        sensor = _to_strings(tbl["sensor"], name, "sensor")
        sensor_kind_u = np.array([kinds_by_id.get(s, "") for s in sensor.uniq.tolist()], dtype="<U5")
        decided_by = self.decided_by

        # --- convert columns
        nums: dict[str, _Num] = {}
        strs: dict[str, _Str] = {"sensor": sensor}
        for c in names:
            if c in NUMERIC_COLUMNS:
                nums[c] = _to_numeric(tbl[c], name, c)
            elif c != "sensor":
                strs[c] = _to_strings(tbl[c], name, c, allow_integers=(c == "track"))

        required = set(REQUIRED_COLUMNS[kind])
        for c, v in nums.items():
            if c in required:
                errs.add(v.missing, c, lambda i, c=c: f"empty cell; {c} is required")
            errs.add(v.bad_text, c, lambda i, v=v: f"{v.text(i)!r} is not a number")
            errs.add(
                v.nonfinite,
                c,
                lambda i, v=v: (
                    f"{v.text(i)} is not a finite number (a missing value is an empty cell, in Parquet a null)"
                ),
            )
        for c, v in strs.items():
            if c in required:
                if c == "address" and kind == "adsb":
                    errs.add(v.missing, c, lambda i: "empty cell; every ADS-B report needs its 24-bit ICAO address")
                else:
                    errs.add(v.missing, c, lambda i, c=c: f"empty cell; {c} is required")

        # --- sensors
        known_ids = ", ".join(setup.sensor_ids)
        unknown_u = sensor_kind_u == ""
        errs.add(
            sensor.rows_where(unknown_u),
            "sensor",
            lambda i: f"sensor {_q(sensor.column()[i])} is not in sensors.json (its sensors: {known_ids})",
        )
        wrong_u = (sensor_kind_u != kind) & ~unknown_u

        def wrong_kind(i: int) -> str:
            sid = str(sensor.column()[i])
            return (
                f"sensor {sid!r} is {_A_KIND[kinds_by_id[sid]]} sensor, but this is {_A_KIND[kind]} table"
                + (f" ({decided_by})" if decided_by else "")
                + ("; ADS-B and WAM reports go in separate files" if kind != "radar" else "")
            )

        errs.add(sensor.rows_where(wrong_u), "sensor", wrong_kind)
        good_sensor_u = sensor_kind_u == kind

        # --- channel
        if kind == "radar":
            ch = strs["channel"]
            if ch.uniq.size:
                ch.set_uniq(np.char.lower(ch.uniq))
            invalid_u = ~np.isin(ch.uniq, RADAR_CHANNELS)
            errs.add(
                ch.rows_where(invalid_u),
                "channel",
                lambda i: f"channel {_q(ch.column()[i])} is not one of {', '.join(RADAR_CHANNELS)}",
            )
            # allowed[sensor_u, channel_u]
            allowed = np.zeros((sensor.uniq.size + 1, ch.uniq.size + 1), dtype=bool)
            allowed[-1, :] = True
            allowed[:, -1] = True
            for k, sid in enumerate(sensor.uniq):
                if good_sensor_u[k]:
                    allowed[k, :-1] = np.isin(ch.uniq, setup.radar(str(sid)).channels) | invalid_u
                else:
                    allowed[k, :] = True
            not_allowed = ~allowed[sensor.codes, ch.codes]

            def not_a_channel(i: int) -> str:
                sid = str(sensor.column()[i])
                return (
                    f"channel {_q(ch.column()[i])} is not a channel of radar {sid!r} in sensors.json (its channels: "
                    f"{', '.join(setup.radar(sid).channels)})"
                )

            errs.add(not_allowed, "channel", not_a_channel)

        # --- ranges of numeric values
        def out_of(column: str, bad: Callable[[np.ndarray], np.ndarray], text: str) -> None:
            if column in nums:
                v = nums[column].values
                with np.errstate(invalid="ignore"):
                    mask = bad(v) & np.isfinite(v)
                errs.add(mask, column, lambda i: f"{_fmt(v[i])} {text}")

        out_of("azimuth_deg", lambda v: (v < 0.0) | (v >= 360.0), "is outside [0, 360)")
        out_of("range_m", lambda v: v <= 0.0, "is not positive; a slant range is > 0")
        out_of(
            "range_m",
            lambda v: v > RANGE_M_MAX,
            f"is beyond {RANGE_M_MAX / 1000:.0f} km; a slant range in metres is at most a few hundred km",
        )
        out_of("lat_deg", lambda v: (v < -90.0) | (v > 90.0), "is outside [-90, 90]")
        out_of("lon_deg", lambda v: (v < -180.0) | (v > 180.0), "is outside [-180, 180]")
        lo, hi = FLIGHT_LEVEL_RANGE
        out_of("flight_level", lambda v: (v < lo) | (v > hi), f"is outside [{lo:g}, {hi:g}] (flight levels, 100 ft)")
        out_of(
            "nacp",
            lambda v: (v < NACP_RANGE[0]) | (v > NACP_RANGE[1]) | (v != np.round(v)),
            f"is not an integer {NACP_RANGE[0]}..{NACP_RANGE[1]}",
        )
        lo, hi = GEOMETRIC_HEIGHT_RANGE_M
        out_of(
            "geometric_height_m",
            lambda v: (v < lo) | (v > hi),
            f"is outside [{lo:g}, {hi:g}] (metres above the WGS-84 ellipsoid)",
        )
        t_lo, t_hi = self.t_lo, self.t_hi
        out_of("time", lambda v: (v < t_lo) | (v >= t_hi), f"is outside {self.window}")

        # --- codes
        if "mode3a" in strs:
            m = strs["mode3a"]
            bad_u = np.array([_MODE3A_RE.fullmatch(s) is None for s in m.uniq.tolist()], dtype=bool)
            errs.add(
                m.rows_where(bad_u), "mode3a", lambda i: f"{_q(m.column()[i])} is not a Mode 3/A code (4 octal digits)"
            )
        if "address" in strs:
            a = strs["address"]
            if a.uniq.size:
                a.set_uniq(np.char.upper(a.uniq))
            bad_u = np.array([_ADDRESS_RE.fullmatch(s) is None for s in a.uniq.tolist()], dtype=bool)
            errs.add(
                a.rows_where(bad_u),
                "address",
                lambda i: f"{_q(a.column()[i])} is not an ICAO 24-bit address (6 hex digits)",
            )

        # --- time order within each sensor (file order), carried over from the chunks before
        t = nums["time"].values
        with np.errstate(invalid="ignore"):
            t_ok = (t >= t_lo) & (t < t_hi)  # implausible times are reported above, not compared with others
        for k, sid in enumerate(sensor.uniq.tolist()):
            if not good_sensor_u[k]:
                continue
            rows = np.flatnonzero((sensor.codes == k) & t_ok)
            carried = self.runmax.get(sid)
            if not rows.size:
                continue
            # the latest time of the chunks before stands first, as row -1 - offset + its row in the file
            ts = t[rows] if carried is None else np.concatenate([[carried[0]], t[rows]])
            at = rows if carried is None else np.concatenate([[carried[1] - offset], rows])
            runmax = np.maximum.accumulate(ts)
            last = int(np.argmax(ts == runmax[-1]))
            self.runmax[sid] = (float(runmax[-1]), int(at[last]) + offset)
            if ts.size < 2:
                continue
            tol = setup.radar(sid).rotation_period_s if kind == "radar" else TIME_TOLERANCE_NON_RADAR_S
            back = np.flatnonzero(runmax - ts > tol)
            if back.size:
                errs.add(at[back], "time", _time_reason(at, ts, runmax, sid, tol, kind, offset))

        self._keep(errs, offset)
        if errs:
            return None

        # --- build
        out: dict[str, np.ndarray] = {}
        for c in TABLE_COLUMNS[kind]:
            if c in nums:
                out[c] = nums[c].values
            elif c in strs and self.arrow_text:
                out[c] = _dictionary(strs[c])  # type: ignore[assignment]
            elif c in strs:
                out[c] = strs[c].column()
            elif c in NUMERIC_COLUMNS:
                out[c] = np.full(n, np.nan)
            else:
                out[c] = np.full(n, "", dtype="<U1")
        return out

    def _keep(self, errs: _Errors, offset: int) -> None:
        """Count the problems of a chunk and keep the first of the file (MAX_ERRORS by row, column order)."""
        self.total += errs.total()
        room = MAX_ERRORS - len(self.kept)
        if room > 0 and errs:
            self.kept += [(r + offset, c, reason) for r, c, reason in errs.first(room)]


def time_window(setup: SensorSetup) -> tuple[float, float, str]:
    """Accepted measurement times ``[lo, hi)`` (UTC epoch seconds) and their description (module docstring)."""
    import datetime as dt

    def iso(t: float) -> str:
        return dt.datetime.fromtimestamp(t, dt.timezone.utc).strftime("%Y-%m-%d")

    if setup.date is None:
        lo, hi = TIME_RANGE_NO_DATE_S
        return (
            lo,
            hi,
            (
                f"[{iso(lo)}, {iso(hi)}) UTC (seconds since 1970-01-01; give the date in sensors.json "
                "for a tighter check)"
            ),
        )
    d = dt.date.fromisoformat(setup.date)
    midnight = dt.datetime(d.year, d.month, d.day, tzinfo=dt.timezone.utc).timestamp()
    lo, hi = midnight - DATE_MARGIN_S, midnight + 86400.0 * setup.days + DATE_MARGIN_S
    span = f"date {setup.date}" if setup.days == 1 else f"date {setup.date} and the {setup.days} days from it"
    return (lo, hi, f"[{iso(lo)}, {iso(hi)}) UTC: the sensors.json {span} +- 2 days (UTC seconds since 1970-01-01)")


def _time_reason(
    rows: np.ndarray, ts: np.ndarray, runmax: np.ndarray, sid: str, tol: float, kind: str, offset: int = 0
) -> Callable[[int], str]:
    what = "one rotation period" if kind == "radar" else "1 s"

    def reason(i: int) -> str:
        j = int(np.searchsorted(rows, i))
        earlier = int(rows[int(np.argmax(ts[: j + 1] == runmax[j]))]) + offset
        return (
            f"time {_fmt(ts[j])} is {runmax[j] - ts[j]:.6g} s earlier than row {earlier + 1} of sensor {sid!r} "
            f"(time {_fmt(runmax[j])}); within one sensor, rows may go back in time by at most {what} "
            f"({tol:g} s)"
        )

    return reason

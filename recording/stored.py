"""The stored form of a checked recording: its tables as Parquet, written chunk by chunk while the upload is read.

The upload parser (``api/parse_upload.py``, through :func:`recording.load.ingest_recording`) writes what it
has checked, one chunk at a time, to one Parquet file per measurement file and table kind (a *part*; a row
group per chunk), so that its memory is that of a chunk, not of the recording. A part holds every column of
its table kind (:data:`recording.tables.TABLE_COLUMNS`; numbers as float64, text as strings, a missing value
as a null), the values as the parser returns them (text stripped, channels lower case, addresses upper case).
The parts are listed in order in a manifest (:data:`MANIFEST`)::

    {"format": "atcbias-tables/1", "parts": [{"kind": "radar", "file": "000-radar.parquet", "rows": 123,
     "source": "radar.csv"}, ...]}

:func:`read_stored` puts the parts back together into the tables :func:`recording.load_recording` gives for
the original files (the parts of a kind concatenated in order, as the files of a kind are); the values are
not checked again (they were checked when written), so that the rows of one kind from several files need
not be in time order across the files.

:func:`read_stored_window` reads only the rows of a time interval (an association window's), with their
indices into the tables :func:`read_stored` gives: a row group whose ``time`` statistics lie outside the
interval is not read at all, and of the others only the rows inside are kept, so that its memory is that of
the interval, not of the recording.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from estimator.types import Recording, SensorSetup

from .tables import NUMERIC_COLUMNS, TABLE_COLUMNS, TABLE_TYPES

__all__ = ["FORMAT", "MANIFEST", "TableParts", "read_manifest", "read_stored", "read_stored_rows", "read_stored_window"]

FORMAT = "atcbias-tables/1"
MANIFEST = "manifest.json"


def part_schema(kind: str) -> pa.Schema:
    """Columns of a stored part of table kind ``kind``."""
    return pa.schema([(c, pa.float64() if c in NUMERIC_COLUMNS else pa.string()) for c in TABLE_COLUMNS[kind]])


def _arrow(kind: str, cols: dict[str, Any]) -> pa.Table:
    arrays = []
    for c in TABLE_COLUMNS[kind]:
        if isinstance(cols[c], pa.Array):  # text as a dictionary array (stream_table's arrow_text)
            arrays.append(cols[c].cast(pa.string()))
            continue
        v = np.asarray(cols[c])
        if c in NUMERIC_COLUMNS:
            v = v.astype(np.float64, copy=False)
            missing = np.isnan(v)
            arrays.append(pa.array(v, type=pa.float64(), mask=missing if missing.any() else None))
        else:
            v = v.astype(str, copy=False)
            missing = v == ""
            arrays.append(pa.array(v, type=pa.string(), mask=missing if missing.any() else None))
    return pa.Table.from_arrays(arrays, schema=part_schema(kind))


def _distinct(col: Any) -> tuple[list[str], np.ndarray]:
    """Distinct values of a text column (numpy or pyarrow dictionary array) and each row's index among them."""
    if isinstance(col, pa.DictionaryArray):
        values = col.dictionary.to_pylist()
        codes = np.asarray(pa.compute.fill_null(col.indices, len(values)).to_numpy(zero_copy_only=False), np.int64)
        used = np.unique(codes)
        names = [values[i] if i < len(values) else "" for i in used.tolist()]
        # the same text may stand twice in a dictionary (e.g. 'PSR' and 'psr' both made 'psr')
        distinct = sorted(set(names))
        remap = np.array([distinct.index(x) for x in names], dtype=np.int64)
        return distinct, remap[np.searchsorted(used, codes)]
    u, inverse = np.unique(np.asarray(col), return_inverse=True)
    return [str(x) for x in u.tolist()], inverse


class TableParts:
    """Writes the parts of one recording into ``directory`` (created), a row group per chunk.

    Per measurement file: :meth:`begin`, then :meth:`emit` per chunk (the ``emit`` of
    :func:`recording.tables.stream_table`; a file may give several kinds, e.g. ASTERIX), :meth:`restart` to drop
    what the file gave so far, :meth:`end` (keep) or :meth:`drop` (a file with problems); :meth:`write_manifest`
    once all are read, or :meth:`clear` if some file had problems.
    """

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.parts: list[dict[str, Any]] = []
        self._open: dict[str, tuple[pq.ParquetWriter, dict[str, Any]]] = {}
        self._source = ""
        self.sensors: dict[str, set[str]] = {k: set() for k in TABLE_TYPES}
        """Sensors with rows, per table kind (of the files kept)."""
        self.channels: dict[str, set[str]] = {}
        """Radar -> channels with rows (of the files kept)."""
        self._seen: dict[str, set[str]] = {}
        self._seen_channels: dict[str, set[str]] = {}

    def begin(self, source: str) -> None:
        self._source = source
        self._seen = {k: set() for k in TABLE_TYPES}
        self._seen_channels = {}

    def emit(self, kind: str, cols: dict[str, np.ndarray]) -> None:
        if kind not in self._open:
            file = f"{len(self.parts) + len(self._open):03d}-{kind}.parquet"
            info: dict[str, Any] = {"kind": kind, "file": file, "rows": 0, "source": self._source}
            writer = pq.ParquetWriter(self.directory / file, part_schema(kind))
            self._open[kind] = (writer, info)
        writer, info = self._open[kind]
        table = _arrow(kind, cols)
        writer.write_table(table, row_group_size=max(table.num_rows, 1))
        info["rows"] += table.num_rows
        if not table.num_rows:
            return
        sids, si = _distinct(cols["sensor"])
        self._seen[kind].update(sids)
        if kind == "radar":
            chs, ci = _distinct(cols["channel"])
            for code in np.unique(si * len(chs) + ci).tolist():
                self._seen_channels.setdefault(sids[code // len(chs)], set()).add(chs[code % len(chs)])

    def _close(self, keep: bool) -> None:
        for writer, info in self._open.values():
            writer.close()
            if keep:
                self.parts.append(info)
            else:
                (self.directory / info["file"]).unlink(missing_ok=True)
        self._open = {}

    def restart(self) -> None:
        """Drop what the current file gave so far (it is read again from its start)."""
        self._close(keep=False)
        self.begin(self._source)

    def end(self) -> None:
        self._close(keep=True)
        for kind, ids in self._seen.items():
            self.sensors[kind] |= ids
        for sid, chs in self._seen_channels.items():
            self.channels.setdefault(sid, set()).update(chs)

    def drop(self) -> None:
        self._close(keep=False)

    def clear(self) -> None:
        """Remove every part written (the recording has problems)."""
        self._close(keep=False)
        for part in self.parts:
            (self.directory / part["file"]).unlink(missing_ok=True)
        self.parts = []

    def counts(self) -> dict[str, int]:
        """Rows per table kind with rows (as :meth:`estimator.types.Recording.table_counts`)."""
        out: dict[str, int] = {}
        for kind in TABLE_TYPES:
            n = sum(p["rows"] for p in self.parts if p["kind"] == kind)
            if n:
                out[kind] = n
        return out

    def write_manifest(self) -> Path:
        path = self.directory / MANIFEST
        path.write_text(json.dumps({"format": FORMAT, "parts": self.parts}, indent=1))
        return path


def read_manifest(path: str | Path) -> list[dict[str, Any]]:
    """The parts listed in a manifest (:data:`MANIFEST`); ValueError for another format."""
    doc = json.loads(Path(path).read_text())
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"{path}: not a manifest of stored tables ({FORMAT})")
    return list(doc["parts"])


def _column(col: pa.ChunkedArray, numeric: bool) -> np.ndarray:
    if numeric:
        if col.null_count:
            col = pa.compute.fill_null(col, np.nan)
        return np.ascontiguousarray(col.to_numpy(), dtype=np.float64)
    out = []
    for chunk in col.chunks:
        if pa.types.is_dictionary(chunk.type):
            values = chunk.dictionary.to_pylist()
            vals = np.asarray(values + [""], dtype=str) if values else np.array([""], dtype="<U1")
            idx = np.asarray(pa.compute.fill_null(chunk.indices, -1).to_numpy(zero_copy_only=False), dtype=np.int64)
            out.append(vals[idx])
        else:
            out.append(np.asarray(pa.compute.fill_null(chunk, "").to_pylist(), dtype=str))
    if not out:
        return np.zeros(0, dtype="<U1")
    return out[0] if len(out) == 1 else np.concatenate(out)


def read_part(path: str | Path, kind: str, columns: list[str] | None = None) -> Any:
    """One stored part as its table type (RadarPlots, AdsbReports or WamReports); ``columns``: only those
    are read, the others are missing (:func:`read_stored`)."""
    texts = [c for c in _texts(kind) if columns is None or c in columns]
    return _table_of(kind, pq.read_table(path, columns=columns, read_dictionary=texts), columns)


def _table_of(kind: str, table: pa.Table, columns: list[str] | None = None) -> Any:
    """The stored Arrow ``table`` of kind ``kind`` as its table type (numbers float64, text numpy unicode);
    with ``columns``, the table holds only those and the others are :func:`_missing`."""
    n = table.num_rows
    return TABLE_TYPES[kind](
        **{
            c: _column(table[c], c in NUMERIC_COLUMNS) if columns is None or c in columns else _missing(c, n)
            for c in TABLE_COLUMNS[kind]
        }
    )


def _missing(column: str, n: int) -> np.ndarray:
    """A column of ``n`` missing values (nan, or "" for text) that takes no memory: a read-only broadcast
    of one value, so that a step which writes to it fails instead of using it."""
    return np.broadcast_to(np.array(np.nan if column in NUMERIC_COLUMNS else ""), (n,))


def _checked_columns(columns: Mapping[str, Iterable[str]] | None, kind: str) -> list[str] | None:
    if columns is None or kind not in columns:
        return None
    wanted = list(dict.fromkeys(columns[kind]))
    unknown = [c for c in wanted if c not in TABLE_COLUMNS[kind]]
    if unknown:
        raise ValueError(f"the {kind} table has no column {unknown[0]!r}")
    return wanted


def read_stored(
    setup: SensorSetup, parts: list[tuple[str, Path]], *, columns: Mapping[str, Iterable[str]] | None = None
) -> Recording:
    """The recording of ``setup`` and the stored parts ``(kind, path)``, in order (module docstring).

    ``columns`` (per table kind, the columns to read; a kind it does not name: every column) reads only those:
    the others are missing values (nan, "") in arrays that take no memory, as if the files had not carried
    them, for a step that needs a few columns of a long recording (the plan of a job's preparation: the stamps,
    the labels and the ADS-B/WAM heights)."""
    wanted = {kind: _checked_columns(columns, kind) for kind in TABLE_TYPES}
    found: dict[str, list[Any]] = {k: [] for k in TABLE_TYPES}
    for kind, path in parts:
        if kind not in TABLE_TYPES:
            raise ValueError(f"{path}: unknown table kind {kind!r}")
        found[kind].append(read_part(path, kind, wanted[kind]))
    out: dict[str, Any] = {}
    for kind, tables in found.items():
        out[kind] = None if not tables else tables[0] if len(tables) == 1 else _joined(kind, tables, wanted[kind])
    return Recording(setup=setup, **out)


def _joined(kind: str, tables: list[Any], wanted: list[str] | None) -> Any:
    """The parts' tables of one kind in order; the columns not ``wanted`` (None: all are) stay missing without
    taking memory."""
    if wanted is None:
        return TABLE_TYPES[kind].concat(tables)
    n = sum(len(t) for t in tables)
    return TABLE_TYPES[kind](
        **{
            c: np.concatenate([getattr(t, c) for t in tables]) if c in wanted else _missing(c, n)
            for c in TABLE_COLUMNS[kind]
        }
    )


def _texts(kind: str) -> list[str]:
    return [c for c in TABLE_COLUMNS[kind] if c not in NUMERIC_COLUMNS]


def _group_may_hold(meta: Any, time_column: int, lo: float, hi: float, nonfinite: bool) -> bool:
    """False when row group ``meta``'s ``time`` statistics show no stamp in ``[lo, hi)`` (and, with
    ``nonfinite``, no missing stamp); True when they do or are absent."""
    stats = meta.column(time_column).statistics
    if stats is None or not stats.has_min_max:
        return True
    if nonfinite and (stats.null_count is None or stats.null_count > 0):
        return True
    lo_t, hi_t = float(stats.min), float(stats.max)
    if nonfinite and not (np.isfinite(lo_t) and np.isfinite(hi_t)):
        return True
    return hi_t >= lo and lo_t < hi


def read_stored_window(
    setup: SensorSetup, parts: list[tuple[str, Path]], lo: float, hi: float, *, nonfinite: bool = False
) -> tuple[Recording, dict[str, np.ndarray]]:
    """``(recording, rows)``: the rows of the stored parts ``(kind, path)`` whose ``time`` is in ``[lo, hi)``
    (with ``nonfinite``, also those without a finite time), and per table kind with parts ``rows[kind]``
    (m,) int64, ascending, their indices into :func:`read_stored`'s table of that kind, whose rows
    ``rows[kind]`` the returned table equals value for value (a kind with parts and no row in the interval
    gives a table of 0 rows; a kind without parts gives None and no entry)."""

    def in_interval(kind: str, pf: Any, g: int, offset: int) -> np.ndarray:
        if not _group_may_hold(pf.metadata.row_group(g), pf.schema_arrow.get_field_index("time"), lo, hi, nonfinite):
            return np.zeros(0, np.int64)
        t = _column(pf.read_row_group(g, columns=["time"])["time"], True)
        sel = (t >= lo) & (t < hi)
        if nonfinite:
            sel |= ~np.isfinite(t)
        return np.flatnonzero(sel)

    return _selected(setup, parts, in_interval)


def read_stored_rows(setup: SensorSetup, parts: list[tuple[str, Path]], rows: Mapping[str, np.ndarray]) -> Recording:
    """The rows ``rows[kind]`` ((m,) ascending indices into :func:`read_stored`'s table of that kind) of the
    stored parts ``(kind, path)``, every column, equal value for value to those rows of the whole read; a row
    group holding none of them is not read. A kind ``rows`` does not name gives a table of 0 rows (None
    without parts). IndexError for an index outside its table."""
    wanted = {k: np.asarray(v, dtype=np.int64) for k, v in rows.items()}
    for kind, idx in wanted.items():
        if idx.size and (np.any(np.diff(idx) <= 0) or idx[0] < 0):
            raise ValueError(f"rows of the {kind} table must be ascending and distinct")

    def named(kind: str, pf: Any, g: int, offset: int) -> np.ndarray:
        idx = wanted.get(kind)
        if idx is None:
            return np.zeros(0, np.int64)
        n = pf.metadata.row_group(g).num_rows
        a, b = np.searchsorted(idx, [offset, offset + n])
        return idx[a:b] - offset

    out, index = _selected(setup, parts, named)
    for kind, idx in wanted.items():
        got = index.get(kind, np.zeros(0, np.int64))
        if got.size != idx.size:
            raise IndexError(f"the {kind} table has no row {int(np.setdiff1d(idx, got)[0])}")
    return out


def _selected(
    setup: SensorSetup, parts: list[tuple[str, Path]], select: Callable[[str, Any, int, int], np.ndarray]
) -> tuple[Recording, dict[str, np.ndarray]]:
    """``(recording, rows)`` of the rows ``select(kind, parquet_file, row_group, offset)`` chooses, as local
    indices (ascending) into that row group, whose first row is row ``offset`` of the kind's whole table; a
    group it chooses nothing of is not read beyond what ``select`` reads itself."""
    found: dict[str, list[Any]] = {k: [] for k in TABLE_TYPES}
    rows: dict[str, list[np.ndarray]] = {}
    start = dict.fromkeys(TABLE_TYPES, 0)  # rows of a kind in the parts before this one
    for kind, path in parts:
        if kind not in TABLE_TYPES:
            raise ValueError(f"{path}: unknown table kind {kind!r}")
        rows.setdefault(kind, [])
        pf = pq.ParquetFile(path, read_dictionary=_texts(kind))
        offset = start[kind]
        for g in range(pf.metadata.num_row_groups):
            n = pf.metadata.row_group(g).num_rows
            local = select(kind, pf, g, offset) if n else np.zeros(0, np.int64)
            if local.size:
                found[kind].append(_table_of(kind, pf.read_row_group(g).take(pa.array(local))))
                rows[kind].append(offset + local.astype(np.int64))
            offset += n
        start[kind] = offset
    out: dict[str, Any] = {}
    index: dict[str, np.ndarray] = {}
    for kind in TABLE_TYPES:
        if kind not in rows:
            out[kind] = None
            continue
        tables = found[kind]
        if not tables:
            empty = {c: np.zeros(0, np.float64 if c in NUMERIC_COLUMNS else "<U1") for c in TABLE_COLUMNS[kind]}
            tables = [TABLE_TYPES[kind](**empty)]
        out[kind] = tables[0] if len(tables) == 1 else TABLE_TYPES[kind].concat(tables)
        index[kind] = np.concatenate(rows[kind]) if rows[kind] else np.zeros(0, np.int64)
    return Recording(setup=setup, **out), index

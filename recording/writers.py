"""Writing measurement tables and whole recordings in the contract formats (shared/contract/recording.md).

Floats are written at round-trip precision (the shortest decimal that reads back to the same float64), so
``read_table(write_table(t))`` reproduces every array exactly. Missing values (``nan`` in numeric columns, ``""``
in text columns) are written as empty CSV cells or Parquet nulls. Optional columns (``geometric_height_m``) are
written only when some row has a value (reading a table without them gives ``nan``).
"""

from __future__ import annotations

import gzip
from pathlib import Path
from typing import Literal

import numpy as np
import pyarrow as pa
import pyarrow.csv as pv
import pyarrow.parquet as pq

from estimator.types import Recording

from .sensors import SENSORS_FILENAME, write_sensors_json
from .tables import NUMERIC_COLUMNS, OPTIONAL_COLUMNS, TABLE_COLUMNS, Table, table_kind_of

__all__ = ["write_table", "write_recording", "parquet_to_csv", "FORMAT_SUFFIX"]

Format = Literal["csv", "csv.gz", "parquet"]
FORMAT_SUFFIX: dict[str, str] = {"csv": ".csv", "csv.gz": ".csv.gz", "parquet": ".parquet"}
GZIP_LEVEL = 1


def _arrow_column(values: np.ndarray, name: str, numeric: bool | None = None) -> pa.Array:
    values = np.asarray(values)
    if values.ndim != 1:
        raise ValueError(f"column {name} must be 1-D, got shape {values.shape}")
    if numeric is None:
        numeric = values.dtype.kind in "fiub"
    if numeric:
        if values.dtype.kind not in "fiub":
            raise TypeError(f"column {name} must be numeric, got dtype {values.dtype}")
        v = values.astype(np.float64, copy=False)
        missing = np.isnan(v)
        return pa.array(v, type=pa.float64(), mask=missing if missing.any() else None)
    if values.dtype.kind not in "UO":
        raise TypeError(f"column {name} must hold text (numpy unicode or object), got dtype {values.dtype}")
    v = values.astype(str, copy=False)
    missing = v == ""
    return pa.array(v, type=pa.string(), mask=missing if missing.any() else None)


def _arrow_table(table: Table, extra_columns: dict[str, np.ndarray] | None) -> pa.Table:
    kind = table_kind_of(table)
    cols = TABLE_COLUMNS[kind]
    n = len(table)
    optional = OPTIONAL_COLUMNS[kind]
    arrays = {
        c: _arrow_column(getattr(table, c), c, c in NUMERIC_COLUMNS)
        for c in cols
        if c not in optional or not np.isnan(getattr(table, c)).all()
    }
    for name, values in (extra_columns or {}).items():
        if name in cols:
            raise ValueError(f"extra column {name!r} has the name of a {kind} table column")
        if not name or any(ch in name for ch in ',"\r\n'):
            raise ValueError(f"extra column name {name!r} is empty or holds a CSV special character")
        a = _arrow_column(values, name)
        if len(a) != n:
            raise ValueError(f"extra column {name!r} has {len(a)} rows, the table has {n}")
        arrays[name] = a
    return pa.table(arrays)


def write_table(
    table: Table, path: str | Path, fmt: Format = "csv", extra_columns: dict[str, np.ndarray] | None = None
) -> Path:
    """Write ``table`` (RadarPlots, AdsbReports or WamReports) to ``path`` as CSV, gzip CSV or Parquet.

    The contract columns come first, in the order of recording.md, then ``extra_columns`` (name -> 1-D array of
    the table's length; numeric arrays with ``nan`` for missing, text arrays with ``""``), e.g.
    ``{"range_m_corrected": ...}``. Returns ``path``.
    """
    path = Path(path)
    if fmt not in FORMAT_SUFFIX:
        raise ValueError(f"fmt must be one of {', '.join(FORMAT_SUFFIX)}, got {fmt!r}")
    tbl = _arrow_table(table, extra_columns)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "parquet":
        pq.write_table(tbl, path)
        return path
    _write_csv(tbl.column_names, lambda: tbl.to_batches(), path, gzipped=fmt == "csv.gz")
    return path


def parquet_to_csv(source: str | Path, path: str | Path, batch_rows: int = 65536) -> Path:
    """The Parquet table at ``source`` as CSV at ``path``, written exactly as :func:`write_table` writes it,
    ``batch_rows`` rows at a time (memory bounded by a batch, whatever the table's length). Returns ``path``."""
    path = Path(path)
    with pq.ParquetFile(source) as pf:
        names = pf.schema_arrow.names
        _write_csv(names, lambda: pf.iter_batches(batch_size=batch_rows), path, gzipped=False)
    return path


def _write_csv(names: list[str], batches, path: Path, gzipped: bool) -> None:
    """Header line, then the record batches that ``batches()`` yields (called again for a second attempt)."""
    header = (",".join(names) + "\n").encode()
    for quoting in ("none", "needed"):
        # "none": plain cells, possible when no value holds a comma, quote or line break (the common case);
        # "needed" quotes every text cell and is used only when some value requires it
        options = pv.WriteOptions(include_header=False, quoting_style=quoting)
        try:
            with open(path, "wb") as raw:
                if gzipped:
                    # level 1: about 5x faster than the default level 6 for files ~13 % larger
                    with gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=GZIP_LEVEL, mtime=0) as gz:
                        _write_batches(gz, header, batches(), options)
                else:
                    _write_batches(raw, header, batches(), options)
        except pa.ArrowInvalid:
            if quoting == "needed":
                raise
            continue
        break


def _write_batches(sink, header: bytes, batches, options: pv.WriteOptions) -> None:
    sink.write(header)
    writer = None
    for batch in batches:
        if writer is None:
            writer = pv.CSVWriter(sink, batch.schema, write_options=options)
        writer.write_batch(batch)
    if writer is not None:
        writer.close()


def write_recording(recording: Recording, directory: str | Path, fmt: Format = "csv") -> list[Path]:
    """Write ``sensors.json`` and one file per present table (``radar.csv``, ``adsb.csv``, ``wam.csv``; the
    suffix follows ``fmt``) into ``directory`` (created if needed). Returns the paths written, sensors.json
    first."""
    if fmt not in FORMAT_SUFFIX:
        raise ValueError(f"fmt must be one of {', '.join(FORMAT_SUFFIX)}, got {fmt!r}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = [write_sensors_json(recording.setup, directory / SENSORS_FILENAME)]
    for kind in ("radar", "adsb", "wam"):
        table = getattr(recording, kind)
        if table is not None:
            paths.append(write_table(table, directory / f"{kind}{FORMAT_SUFFIX[fmt]}", fmt))
    return paths

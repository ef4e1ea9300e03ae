"""Corrected tables -> ASTERIX: the ``asterix`` format of ``GET /jobs/{id}/corrected/{table}`` and of
``atcbias estimate --corrected DIR --format asterix``.

A corrected table is a recording's table with the bias-corrected values beside the measured ones
(:data:`CORRECTED`: ``range_m_corrected``, ``azimuth_deg_corrected``, ``time_corrected`` of radar plots,
``time_corrected`` of ADS-B reports, ``lat_deg_corrected``, ``lon_deg_corrected``, ``time_corrected`` of WAM
reports). :func:`write_corrected_asterix` writes it as :mod:`recording.asterix.encode` writes a table, with the
corrected values in the place of the measured ones: radar -> CAT048 plots and CAT034 north markers (phased on
the corrected azimuths and times), ADS-B -> CAT021, WAM -> CAT020, records sorted by corrected time, fast
engine (octets identical to libasterix's). Each value is rounded to the nearest LSB (half to even):

* time of day (I048/140, I034/030, I021/071, I020/140): 1/128 s, counted from 00:00 UTC of the day: the
  ``date`` of sensors.json or, without one, the UTC day of the earliest corrected time (whoever reads the file
  back then needs that ``date`` in sensors.json);
* I048/040 RHO (range): 1/256 NM (1 NM = 1852 m), below 256 NM; THETA (azimuth): 360/2^16 deg;
* I021/131 latitude, longitude: 180/2^30 deg; I020/041: 180/2^25 deg;
* the uncorrected columns (flight level, Mode 3/A, address, track numbers, NACp, geometric height) as the
  encoder writes them.

Memory: the encoder's (:class:`~recording.asterix.encode.TableEncoder`: ~90 bytes a record at its peak, while
sorting) and one slice of the table at a time (:class:`ParquetSource` reads a stored Parquet file
:data:`BATCH_ROWS` rows at a time, :class:`TableSource` slices a table held in memory); the file's octets are
written a chunk at a time, never held whole.

What ASTERIX cannot carry raises :class:`NotEncodable` before the file exists, naming the table, sensor, column,
row (0-based, in the order of the table's CSV/Parquet rows) and reason: a sensor without sac/sic in
sensors.json (ASTERIX names a sensor by its SAC/SIC alone), a rotation period beyond I034/041's 512 s, a
corrected range outside [0, 256) NM, a corrected time that is not finite or lies before 00:00 UTC of the day,
a latitude or longitude outside [-180, 180) deg, consecutive times 12 h or more apart, or any other value the
encoder refuses (its message).
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from estimator.types import AdsbReports, RadarPlots, SensorSetup, WamReports
from recording.asterix.encode import TableEncoder, midnight_of

__all__ = [
    "BATCH_ROWS",
    "CORRECTED",
    "NotEncodable",
    "ParquetSource",
    "TableSource",
    "check_sensors",
    "write_corrected_asterix",
]

Table = RadarPlots | AdsbReports | WamReports

CORRECTED: dict[str, dict[str, str]] = {
    "radar": {"range_m": "range_m_corrected", "azimuth_deg": "azimuth_deg_corrected", "time": "time_corrected"},
    "adsb": {"time": "time_corrected"},
    "wam": {"lat_deg": "lat_deg_corrected", "lon_deg": "lon_deg_corrected", "time": "time_corrected"},
}
"""Per table kind: the contract column -> the corrected column written in its place (the measured column where
a table has no corrected one)."""

BATCH_ROWS = 65536
"""Rows of a stored table read at a time."""

NM_M = 1852.0
RHO_LSB_NM = 1 / 256
MAX_RHO = 0xFFFF
"""I048/040 RHO: 16 bits of 1/256 NM."""
MAX_ROTATION_S = 0xFFFF / 128
"""I034/041 antenna rotation period: 16 bits of 1/128 s (511.99 s)."""
LATLON_RANGE_DEG = (-180.0, 180.0)
DAY_S = 86400.0
ITEM = {"radar": "I048", "adsb": "I021", "wam": "I020"}
SENSOR_KINDS = {"radar": "radars", "adsb": "adsb", "wam": "wam"}
_TYPES: dict[str, type] = {"radar": RadarPlots, "adsb": AdsbReports, "wam": WamReports}
_ROW = re.compile(r"\brow (\d+)")
_COLUMN = re.compile(r"\bcolumn (\w+)")


class NotEncodable(ValueError):
    """A corrected table that ASTERIX cannot carry: ``reason``, and where (sensor, column, row, value)."""

    def __init__(
        self,
        table: str,
        reason: str,
        *,
        sensor: str | None = None,
        column: str | None = None,
        row: int | None = None,
        value: Any = None,
    ) -> None:
        self.table, self.reason = table, reason
        self.sensor, self.column, self.row, self.value = sensor, column, row, value
        where = [
            f"sensor {sensor}" if sensor else "",
            f"row {row}" if row is not None else "",
            f"column {column}" if column else "",
        ]
        place = ", ".join(w for w in where if w)
        super().__init__(
            f"the corrected {table} table cannot be written as ASTERIX: " + (f"{place}: " if place else "") + reason
        )

    def details(self) -> dict[str, Any]:
        """``table``, ``sensor``, ``column``, ``row``, ``value`` (None where not known) and ``reason``."""
        return {
            "table": self.table,
            "sensor": self.sensor,
            "column": self.column,
            "row": self.row,
            "value": self.value,
            "reason": self.reason,
        }


# ------------------------------------------------------------------------------------------------
# sources: slices of a corrected table, the corrected values in place
# ------------------------------------------------------------------------------------------------


class Source(Protocol):
    kind: str

    def times(self) -> Iterator[np.ndarray]:
        """The (corrected) times of the table, slice by slice."""
        ...

    def slices(self) -> Iterator[Table]:
        """The table in consecutive slices, each a table with the corrected values in place."""
        ...


def _source_column(kind: str, column: str, present: Callable[[str], bool]) -> str:
    corrected = CORRECTED[kind].get(column)
    return corrected if corrected is not None and present(corrected) else column


class TableSource:
    """A table held in memory and its corrected columns (``{"range_m_corrected": array, ...}``), in slices of
    ``batch_rows`` rows."""

    def __init__(self, kind: str, table: Table, corrected: dict[str, np.ndarray], batch_rows: int = BATCH_ROWS) -> None:
        self.kind, self.table, self.corrected, self.batch_rows = kind, table, corrected, max(int(batch_rows), 1)

    def _whole(self) -> Table:
        names = CORRECTED[self.kind]
        return self.table.replace(**{c: self.corrected[k] for c, k in names.items() if k in self.corrected})

    def times(self) -> Iterator[np.ndarray]:
        yield self._whole().time

    def slices(self) -> Iterator[Table]:
        whole = self._whole()
        for start in range(0, len(whole), self.batch_rows):
            yield whole.take(slice(start, start + self.batch_rows))


class ParquetSource:
    """A corrected table stored as Parquet (the workers' form), read ``batch_rows`` rows at a time."""

    def __init__(self, kind: str, path: str | Path, batch_rows: int = BATCH_ROWS) -> None:
        import pyarrow.parquet as pq

        self.kind, self.path, self.batch_rows = kind, Path(path), max(int(batch_rows), 1)
        with pq.ParquetFile(self.path) as pf:
            names = set(pf.schema_arrow.names)
        columns = [c for c in _TYPES[kind].columns() if c in names]
        self._read = {c: _source_column(kind, c, names.__contains__) for c in columns}

    def _batches(self, columns: list[str]) -> Iterator[Any]:
        import pyarrow.parquet as pq

        with pq.ParquetFile(self.path) as pf:
            yield from pf.iter_batches(batch_size=self.batch_rows, columns=columns)

    def times(self) -> Iterator[np.ndarray]:
        for batch in self._batches([self._read["time"]]):
            yield _numbers(batch.column(0))

    def slices(self) -> Iterator[Table]:
        from recording.tables import STRING_COLUMNS

        sources = list(dict.fromkeys(self._read.values()))
        for batch in self._batches(sources):
            arrays = {name: batch.column(i) for i, name in enumerate(sources)}
            yield _TYPES[self.kind](
                **{c: _texts(arrays[s]) if c in STRING_COLUMNS else _numbers(arrays[s]) for c, s in self._read.items()}
            )


def _numbers(a: Any) -> np.ndarray:
    """A numeric Arrow array as float64, nan where null."""
    import pyarrow as pa
    import pyarrow.compute as pc

    return np.asarray(pc.fill_null(a.cast(pa.float64()), np.nan).to_numpy(zero_copy_only=False), dtype=np.float64)


def _texts(a: Any) -> np.ndarray:
    """A text Arrow array as a numpy unicode array, ``""`` where null."""
    import pyarrow as pa
    import pyarrow.compute as pc

    return np.asarray(pc.fill_null(a.cast(pa.string()), "").to_numpy(zero_copy_only=False), dtype=str)


# ------------------------------------------------------------------------------------------------
# checks: what the corrected values and sensors.json must satisfy
# ------------------------------------------------------------------------------------------------


def _sensors(setup: SensorSetup, kind: str) -> dict[str, Any]:
    return {s.id: s for s in getattr(setup, SENSOR_KINDS[kind])}


def check_sensors(setup: SensorSetup, kind: str, ids: list[str]) -> None:
    """Raise :class:`NotEncodable` for the first of the sensors ``ids`` (of ``kind``) that ASTERIX cannot name:
    unknown, without sac/sic, or a radar whose rotation period I034/041 cannot hold."""
    known = _sensors(setup, kind)
    for sid in ids:
        s = known.get(sid)
        if s is None:
            raise NotEncodable(kind, f"{sid!r} is not a {kind} sensor of sensors.json", sensor=sid)
        if s.sac is None or s.sic is None:
            raise NotEncodable(
                kind,
                f"no sac/sic in sensors.json; ASTERIX names a sensor by its SAC/SIC ({ITEM[kind]}/010) alone, "
                "so give it its sac and sic there",
                sensor=sid,
            )
        if kind == "radar" and round(float(s.rotation_period_s) * 128) > 0xFFFF:
            raise NotEncodable(
                kind,
                f"rotation_period_s {s.rotation_period_s:g} s is beyond the {MAX_ROTATION_S:.2f} s that "
                "I034/041 (north markers) can carry",
                sensor=sid,
                column="rotation_period_s",
                value=float(s.rotation_period_s),
            )


def _refuse(kind: str, t: Table, row0: int, bad: np.ndarray, column: str, reason: Callable[[float], str]) -> None:
    """NotEncodable for the first row of ``t`` where ``bad`` holds, with ``reason(value)``."""
    if not bad.any():
        return
    i = int(np.flatnonzero(bad)[0])
    source = {v: k for k, v in CORRECTED[kind].items()}.get(column, column)
    value = float(getattr(t, source)[i])
    raise NotEncodable(kind, reason(value), sensor=str(t.sensor[i]), column=column, row=row0 + i, value=value)


def _utc(t: float) -> str:
    """Epoch seconds as an ISO 8601 UTC time to the millisecond."""
    return _dt.datetime.fromtimestamp(t, _dt.timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _check_values(kind: str, t: Table, row0: int, columns: dict[str, str], midnight: float, date: str) -> None:
    """The corrected values of one slice (first row ``row0``) against what the encoder can carry."""
    time = t.time
    _refuse(kind, t, row0, ~np.isfinite(time), columns["time"], lambda v: f"{v} is not a finite time")
    _refuse(
        kind,
        t,
        row0,
        time < midnight,
        columns["time"],
        lambda v: f"{_utc(v)} is before 00:00 UTC of {date}, the day the ASTERIX times of day count from",
    )
    if isinstance(t, RadarPlots):
        nm = t.range_m / NM_M
        bad = ~np.isfinite(nm) | (nm < 0) | (np.round(np.nan_to_num(nm) / RHO_LSB_NM) > MAX_RHO)
        _refuse(
            kind,
            t,
            row0,
            bad,
            columns["range_m"],
            lambda v: f"{v:.1f} m ({v / NM_M:.3f} NM) is outside [0, 256) NM, what I048/040 (RHO, 1/256 NM) can carry",
        )
        _refuse(kind, t, row0, ~np.isfinite(t.azimuth_deg), columns["azimuth_deg"], lambda v: f"{v} is not finite")
        return
    lo, hi = LATLON_RANGE_DEG
    for c in ("lat_deg", "lon_deg"):
        v = getattr(t, c)
        bad = ~np.isfinite(v) | (v < lo) | (v >= hi)
        _refuse(kind, t, row0, bad, columns[c], lambda x: f"{x} deg is outside [{lo:g}, {hi:g}) deg ({ITEM[kind]})")


def _check_slice(
    kind: str,
    t: Table,
    row0: int,
    columns: dict[str, str],
    setup: SensorSetup,
    day: tuple[float, str],
    seen: set[str],
) -> None:
    """The sensors (those not ``seen`` in earlier slices) and the corrected values of one slice."""
    ids = [sid for sid in np.unique(t.sensor).tolist() if sid not in seen]
    check_sensors(setup, kind, ids)
    seen.update(ids)
    _check_values(kind, t, row0, columns, *day)


def _from_encoder(kind: str, exc: ValueError, columns: dict[str, str]) -> NotEncodable:
    """The encoder's refusal as a NotEncodable (its row and column, the column named as the corrected one)."""
    text = str(exc)
    row, column = _ROW.search(text), _COLUMN.search(text)
    name = columns.get(column.group(1), column.group(1)) if column else None
    reason = text.split(": ", 1)[1] if (row or column) and ": " in text else text  # "<table> row i, column c: "
    return NotEncodable(kind, reason, column=name, row=int(row.group(1)) if row else None)


# ------------------------------------------------------------------------------------------------
# writing
# ------------------------------------------------------------------------------------------------


def _day(source: Source, setup: SensorSetup) -> tuple[float, str]:
    """Midnight (epoch s) and date of the day the times of day count from: ``setup.date`` or the UTC day of the
    earliest finite corrected time."""
    if setup.date is not None:
        return midnight_of(setup.date), setup.date
    first = math.inf
    for t in source.times():
        finite = t[np.isfinite(t)]
        if len(finite):
            first = min(first, float(finite.min()))
    midnight = math.floor(first / DAY_S) * DAY_S if math.isfinite(first) else 0.0
    date = _dt.datetime.fromtimestamp(midnight, _dt.timezone.utc).date().isoformat()
    return midnight, date


def write_corrected_asterix(
    source: Source, setup: SensorSetup, path: str | Path, *, records_per_block: int = 64
) -> Path:
    """Write the corrected table of ``source`` as one ASTERIX file at ``path`` (module docstring: categories,
    quantisation, day); ``setup``: the recording's sensors.json. Raises :class:`NotEncodable` (and writes nothing)
    when ASTERIX cannot carry it. Returns ``path``."""
    kind = source.kind
    columns = {c: CORRECTED[kind].get(c, c) for c in ("time", "range_m", "azimuth_deg", "lat_deg", "lon_deg")}
    day = _day(source, setup)
    encoder = TableEncoder(kind, setup, day[0])
    seen: set[str] = set()
    for t in source.slices():
        _check_slice(kind, t, encoder.rows, columns, setup, day, seen)
        try:
            encoder.add(t)
        except ValueError as exc:
            raise _from_encoder(kind, exc, columns) from exc
    path = Path(path)
    part = path.with_name(path.name + ".part")
    try:
        with open(part, "wb") as fh:
            encoder.write(fh, engine="fast", records_per_block=records_per_block)
        os.replace(part, path)
    except ValueError as exc:  # the 12-hour rule, checked before the first octet
        raise NotEncodable(kind, str(exc), column=columns["time"]) from exc
    finally:
        part.unlink(missing_ok=True)
    return path

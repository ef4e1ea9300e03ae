"""The stored tables read for one time interval (issue 13: an association window's task reads only its rows):
the rows of ``[lo, hi)`` and their indices into the whole stored tables, equal to the whole read's rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from recording import ingest_recording, read_manifest, read_stored, read_stored_window, write_sensors_json, write_table
from recording.stored import MANIFEST, TableParts

from .test_tables import assert_tables_equal, make_adsb, make_radar, make_setup

KINDS = ("radar", "adsb", "wam")


def _parts(directory: Path) -> list[tuple[str, Path]]:
    return [(p["kind"], directory / p["file"]) for p in read_manifest(directory / MANIFEST)]


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> tuple[object, list[tuple[str, Path]]]:
    """Two radar files (the second's stamps overlap the first's), an ADS-B file; no WAM; chunks of 700 rows."""
    tmp = tmp_path_factory.mktemp("stored")
    rng = np.random.default_rng(5)
    sensors = write_sensors_json(make_setup(), tmp / "sensors.json")
    files = [
        write_table(make_radar(rng, n=4_000), tmp / "radar1.parquet", "parquet"),
        write_table(make_adsb(rng, n=2_100), tmp / "adsb.parquet", "parquet"),
        write_table(make_radar(rng, n=1_500), tmp / "radar2.csv", "csv"),
    ]
    result = ingest_recording(sensors, files, tmp / "tables", chunk_rows=700)
    parts = _parts(tmp / "tables")
    assert pq.ParquetFile(parts[0][1]).metadata.num_row_groups == 6  # several row groups per part
    return result.setup, parts


def _expected(whole, lo: float, hi: float, nonfinite: bool) -> dict[str, np.ndarray]:
    out = {}
    for kind in KINDS:
        tbl = getattr(whole, kind)
        if tbl is not None:
            t = tbl.time
            out[kind] = np.flatnonzero(((t >= lo) & (t < hi)) | (~np.isfinite(t) if nonfinite else False))
    return out


@pytest.mark.parametrize(
    "lo, hi",
    [
        (1.7e9 + 600.0, 1.7e9 + 1500.0),  # inside: some row groups skipped, some read in part
        (-np.inf, np.inf),  # everything
        (1.7e9 + 3599.0, 1.7e9 + 5000.0),  # the last seconds
        (1.6e9, 1.6e9 + 10.0),  # before every stamp: tables of 0 rows
    ],
)
def test_window_rows_are_the_whole_reads_rows(stored, lo, hi):
    setup, parts = stored
    whole = read_stored(setup, parts)
    part, rows = read_stored_window(setup, parts, lo, hi)
    expected = _expected(whole, lo, hi, False)
    assert set(rows) == set(expected) == {"radar", "adsb"}
    assert part.wam is None
    for kind, idx in expected.items():
        assert rows[kind].dtype == np.int64
        np.testing.assert_array_equal(rows[kind], idx)
        assert_tables_equal(getattr(whole, kind).take(idx), getattr(part, kind))
    if hi < 1.7e9:
        assert len(part.radar) == 0 == len(part.adsb)


def test_rows_without_a_time_are_read_when_asked(tmp_path):
    """Missing stamps (stored as nulls) are read with ``nonfinite``; a row group of stamps outside the interval
    and no missing one is not read at all."""
    rng = np.random.default_rng(7)
    radar = make_radar(rng, n=300)
    time = radar.time.copy()
    time[[5, 250]] = np.nan
    parts = TableParts(tmp_path)
    parts.begin("radar.parquet")
    cols = {c: getattr(radar, c) for c in radar.columns()}
    for lo in range(0, 300, 100):  # three row groups
        parts.emit("radar", {c: (time if c == "time" else v)[lo : lo + 100] for c, v in cols.items()})
    parts.end()
    parts.write_manifest()
    stored = _parts(tmp_path)
    whole = read_stored(make_setup(), stored)
    lo, hi = float(np.nanmin(time)), float(time[20])
    for nonfinite in (False, True):
        part, rows = read_stored_window(make_setup(), stored, lo, hi, nonfinite=nonfinite)
        idx = _expected(whole, lo, hi, nonfinite)["radar"]
        np.testing.assert_array_equal(rows["radar"], idx)
        assert_tables_equal(whole.radar.take(idx), part.radar)
    assert set(rows["radar"]) >= {5, 250}
    assert 5 in _expected(whole, lo, hi, True)["radar"] and 5 not in _expected(whole, lo, hi, False)["radar"]


def test_row_groups_outside_the_interval_are_not_read(stored, monkeypatch):
    """The ``time`` statistics of a row group outside the interval spare reading it (time-ordered files)."""
    setup, parts = stored
    calls: list[tuple[int, object]] = []
    real = pq.ParquetFile.read_row_group

    def counted(self, i, columns=None, **kw):
        calls.append((i, columns))
        return real(self, i, columns=columns, **kw)

    monkeypatch.setattr(pq.ParquetFile, "read_row_group", counted)
    groups = sum(pq.ParquetFile(p).metadata.num_row_groups for _, p in parts)
    read_stored_window(setup, parts, 1.7e9 + 600.0, 1.7e9 + 1100.0)
    whole_reads = [c for c in calls if c[1] is None]
    assert 0 < len(whole_reads) < groups / 2, (len(whole_reads), groups)


def test_a_column_read_holds_the_columns_asked_and_the_rest_missing_without_memory(stored):
    """``read_stored(..., columns=)``: the columns asked equal the whole read's, value for value, across the
    parts of a kind; every other column reads as missing (nan, "") in a read-only array of no memory; a kind
    not named is read whole; a column a table does not have is refused."""
    from recording.tables import NUMERIC_COLUMNS, TABLE_COLUMNS

    setup, parts = stored
    whole = read_stored(setup, parts)
    asked = {"radar": ("time", "track", "flight_level")}
    got = read_stored(setup, parts, columns=asked)
    assert_tables_equal(whole.adsb, got.adsb)  # not named: whole
    assert len(got.radar) == len(whole.radar) == 5_500  # two parts joined
    for c in TABLE_COLUMNS["radar"]:
        value, want = getattr(got.radar, c), getattr(whole.radar, c)
        if c in asked["radar"]:
            np.testing.assert_array_equal(value, want)
            assert value.flags.writeable
        else:
            assert value.strides == (0,) and not value.flags.writeable  # one value broadcast: no memory
            assert np.isnan(value).all() if c in NUMERIC_COLUMNS else (value == "").all()
            with pytest.raises(ValueError):
                value[0] = value[0]
    single = read_stored(setup, [p for p in parts if p[0] == "adsb"], columns={"adsb": ["time"]})
    np.testing.assert_array_equal(single.adsb.time, whole.adsb.time)
    assert single.adsb.address.strides == (0,)
    with pytest.raises(ValueError, match="no column 'range_m'"):
        read_stored(setup, parts, columns={"adsb": ["time", "range_m"]})


def test_rows_read_by_index_are_the_whole_reads_rows(stored):
    """``read_stored_rows``: the rows named (across both radar parts, the ADS-B part's first and last) equal
    the whole read's, every column; a kind not named gives 0 rows; indices not ascending, or past the end,
    are refused."""
    from recording import read_stored_rows

    setup, parts = stored
    whole = read_stored(setup, parts)
    rng = np.random.default_rng(3)
    radar_rows = np.sort(rng.choice(len(whole.radar), size=900, replace=False))
    adsb_rows = np.array([0, len(whole.adsb) - 1])
    got = read_stored_rows(setup, parts, {"radar": radar_rows, "adsb": adsb_rows})
    assert_tables_equal(whole.radar.take(radar_rows), got.radar)
    assert_tables_equal(whole.adsb.take(adsb_rows), got.adsb)
    assert got.wam is None
    assert len(read_stored_rows(setup, parts, {"radar": radar_rows[:3]}).adsb) == 0
    with pytest.raises(ValueError, match="ascending"):
        read_stored_rows(setup, parts, {"radar": radar_rows[::-1]})
    with pytest.raises(IndexError, match=f"no row {len(whole.radar)}"):
        read_stored_rows(setup, parts, {"radar": np.array([5, len(whole.radar)])})

"""The encoder fed in slices (:class:`recording.asterix.encode.TableEncoder`) and corrected tables as ASTERIX
(:mod:`recording.asterix.corrected`).

- Slices and chunks change nothing: a table added in slices and written a few records at a time gives the
  octets of :func:`write_asterix` (both engines), and errors count rows over all slices.
- The corrected values take the place of the measured ones, within half an LSB (time 1/256 s, range
  1852/512 m, azimuth 360/2^17 deg, I021/131 90/2^30 deg, I020/041 90/2^25 deg); read from Parquet in
  batches or sliced in memory, the same octets.
- Without a date the day is the UTC day of the earliest corrected time.
- What ASTERIX cannot carry is a NotEncodable naming sensor, column, row and reason, and no file is left.
"""

from __future__ import annotations

import io
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from recording import write_table
from recording.asterix import decode_asterix, write_asterix
from recording.asterix.corrected import NotEncodable, ParquetSource, TableSource, write_corrected_asterix
from recording.asterix.encode import TableEncoder, midnight_of
from tests.recording.test_asterix_decode import _recording

HALF_T = 1 / 256
HALF_RANGE = 1852 / 512
HALF_AZ = 360 / 2**17
HALF_LATLON = {"adsb": 90 / 2**30, "wam": 90 / 2**25}
KINDS = ("radar", "adsb", "wam")


@pytest.fixture(scope="module")
def rec():
    return _recording(n=400, seed=3)


def _corrections(kind: str, table) -> dict[str, np.ndarray]:
    """Made-up corrections, each larger than the quantisation."""
    n = len(table)
    shift = np.linspace(-0.3, 0.3, n)
    if kind == "radar":
        return {
            "range_m_corrected": table.range_m - 120.0,
            "azimuth_deg_corrected": np.mod(table.azimuth_deg + 0.07, 360.0),
            "time_corrected": table.time + shift,
        }
    if kind == "adsb":
        return {"time_corrected": table.time - 0.2}
    return {
        "lat_deg_corrected": table.lat_deg + 1e-3,
        "lon_deg_corrected": table.lon_deg - 2e-3,
        "time_corrected": table.time + shift,
    }


@pytest.mark.parametrize("engine", ["fast", "libasterix"])
def test_slices_and_chunks_give_the_octets_of_write_asterix(rec, tmp_path, engine):
    whole = {p.name: p.read_bytes() for p in write_asterix(rec, tmp_path, engine=engine, records_per_block=7)}
    midnight = midnight_of(rec.setup.date)
    for kind in KINDS:
        table = getattr(rec, kind)
        enc = TableEncoder(kind, rec.setup, midnight)
        for start in range(0, len(table), 37):
            enc.add(table.take(slice(start, start + 37)))
        buf = io.BytesIO()
        n = enc.write(buf, engine=engine, records_per_block=7, chunk_records=5)
        assert buf.getvalue() == whole[f"{kind}.ast"] and n == len(buf.getvalue()), kind


def test_errors_count_rows_over_all_slices(rec):
    secondary = np.flatnonzero(rec.radar.channel != "psr")
    row = int(secondary[secondary > 200][0])
    bad = rec.radar.replace(mode3a=np.where(np.arange(len(rec.radar)) == row, "1289", rec.radar.mode3a))
    enc = TableEncoder("radar", rec.setup, midnight_of(rec.setup.date))
    with pytest.raises(ValueError, match=f"radar table row {row}, column mode3a"):
        for start in range(0, len(bad), 100):
            enc.add(bad.take(slice(start, start + 100)))


def _decode(path: Path, setup, kind: str):
    result = decode_asterix(path.read_bytes(), setup, path.name)
    assert result.summary.skipped_total == 0 and not result.summary.unmatched and not result.summary.dropped
    return getattr(result, kind)


@pytest.mark.parametrize("kind", KINDS)
def test_the_corrected_values_are_written_within_half_an_lsb(rec, tmp_path, kind):
    table = getattr(rec, kind)
    corrected = _corrections(kind, table)
    parquet = write_table(table, tmp_path / f"{kind}.parquet", fmt="parquet", extra_columns=corrected)
    a = write_corrected_asterix(ParquetSource(kind, parquet, batch_rows=53), rec.setup, tmp_path / "a.ast")
    b = write_corrected_asterix(TableSource(kind, table, corrected), rec.setup, tmp_path / "b.ast")
    assert a.read_bytes() == b.read_bytes()
    assert {p.name for p in tmp_path.iterdir()} == {"a.ast", "b.ast", f"{kind}.parquet"}
    got = _decode(a, rec.setup, kind)
    order = np.argsort(corrected["time_corrected"], kind="stable")
    want = {c: v[order] for c, v in corrected.items()}
    assert len(got) == len(table)
    assert np.max(np.abs(got.time - want["time_corrected"])) <= HALF_T + 1e-9
    assert np.array_equal(got.sensor, table.sensor[order])
    if kind == "radar":
        assert np.max(np.abs(got.range_m - want["range_m_corrected"])) <= HALF_RANGE + 1e-9
        d_az = np.abs((got.azimuth_deg - want["azimuth_deg_corrected"] + 180.0) % 360.0 - 180.0)
        assert np.max(d_az) <= HALF_AZ + 1e-12
        assert np.array_equal(got.mode3a, table.mode3a[order]) and np.array_equal(got.channel, table.channel[order])
    else:
        lat = want.get("lat_deg_corrected", table.lat_deg[order])
        lon = want.get("lon_deg_corrected", table.lon_deg[order])
        assert np.max(np.abs(got.lat_deg - lat)) <= HALF_LATLON[kind] + 1e-12
        assert np.max(np.abs(got.lon_deg - lon)) <= HALF_LATLON[kind] + 1e-12
        assert np.array_equal(got.address, table.address[order])


def test_without_a_date_the_day_is_that_of_the_earliest_corrected_time(rec, tmp_path):
    table = rec.radar
    corrected = _corrections("radar", table)
    undated = replace(rec.setup, date=None)
    path = write_corrected_asterix(TableSource("radar", table, corrected, batch_rows=64), undated, tmp_path / "r.ast")
    day = replace(rec.setup, date="2026-12-04")  # the records are of 2026-12-04, 01:00-01:10 UTC
    got = _decode(path, day, "radar")
    assert np.max(np.abs(got.time - np.sort(corrected["time_corrected"]))) <= HALF_T + 1e-9


def _no_sac_sic(setup):
    return replace(setup, radars=(setup.radars[0], replace(setup.radars[1], sac=None, sic=None)))


def _slow_antenna(setup):
    return replace(setup, radars=(replace(setup.radars[0], rotation_period_s=600.0), setup.radars[1]))


REFUSALS = (
    "no-sac-sic",
    "slow-antenna",
    "range-256-nm",
    "negative-range",
    "before-midnight",
    "nan-time",
    "12-h-gap",
    "lon-180",
)


def _refusal(rec, case: str) -> tuple:
    """``(kind, setup, corrected columns changed, sensor, column, row, fragment of the reason)`` of a case."""
    t, setup = rec.radar, rec.setup
    rows = np.arange(len(t))
    base = _corrections("radar", t)
    ra = np.flatnonzero(t.sensor == "RA")
    far = int(ra[ra > 150][0])
    rb = replace(setup.radars[1], sac=None, sic=None)
    slow = replace(setup.radars[0], rotation_period_s=600.0)
    cases = {
        "no-sac-sic": ("radar", replace(setup, radars=(setup.radars[0], rb)), {}, "RB", None, None, "no sac/sic"),
        "slow-antenna": (
            "radar",
            replace(setup, radars=(slow, setup.radars[1])),
            {},
            "RA",
            "rotation_period_s",
            None,
            "I034/041",
        ),
        "range-256-nm": (
            "radar",
            setup,
            {"range_m_corrected": np.where(rows == far, 256 * 1852.0, base["range_m_corrected"])},
            "RA",
            "range_m_corrected",
            far,
            "outside [0, 256) NM",
        ),
        "negative-range": (
            "radar",
            setup,
            {"range_m_corrected": np.where(rows == 9, -5.0, base["range_m_corrected"])},
            str(t.sensor[9]),
            "range_m_corrected",
            9,
            "outside [0, 256) NM",
        ),
        "before-midnight": (
            "radar",
            setup,
            {"time_corrected": np.where(rows == 321, t.time - 86400.0, base["time_corrected"])},
            str(t.sensor[321]),
            "time_corrected",
            321,
            "before 00:00 UTC of 2026-12-04",
        ),
        "nan-time": (
            "radar",
            setup,
            {"time_corrected": np.where(rows == 17, np.nan, base["time_corrected"])},
            str(t.sensor[17]),
            "time_corrected",
            17,
            "not a finite time",
        ),
        "12-h-gap": (  # ADS-B: no north markers bridge the gap
            "adsb",
            setup,
            {
                "time_corrected": np.where(
                    np.arange(len(rec.adsb)) == len(rec.adsb) - 1, rec.adsb.time + 13 * 3600.0, rec.adsb.time
                )
            },
            None,
            "time_corrected",
            None,
            "12 h apart",
        ),
        "lon-180": (
            "wam",
            setup,
            {"lon_deg_corrected": np.where(np.arange(len(rec.wam)) == 4, 180.0, rec.wam.lon_deg)},
            "WAM",
            "lon_deg_corrected",
            4,
            "outside [-180, 180) deg",
        ),
    }
    return cases[case]


@pytest.mark.parametrize("case", REFUSALS)
def test_what_asterix_cannot_carry_is_named_and_nothing_is_written(rec, tmp_path, case):
    kind, setup, change, sensor, column, row, fragment = _refusal(rec, case)
    table = getattr(rec, kind)
    corrected = {**_corrections(kind, table), **change}
    path = tmp_path / "out.ast"
    with pytest.raises(NotEncodable) as info:
        write_corrected_asterix(TableSource(kind, table, corrected, batch_rows=100), setup, path)
    err = info.value
    assert fragment in str(err) and str(err).startswith(f"the corrected {kind} table cannot be written as ASTERIX")
    details = err.details()
    assert (details["table"], details["sensor"], details["column"], details["row"]) == (kind, sensor, column, row)
    assert fragment in details["reason"]
    if sensor:
        assert f"sensor {sensor}" in str(err)
    assert list(tmp_path.iterdir()) == []


def test_other_refusals_of_the_encoder_keep_its_row_and_column(rec, tmp_path):
    """A value the encoder refuses that the corrected values do not cause (a Mode 3/A code that is not octal,
    which an upload never lets through) still comes out as NotEncodable, rows counted over the slices."""
    secondary = np.flatnonzero(rec.radar.channel != "psr")
    row = int(secondary[secondary > 150][0])
    table = rec.radar.replace(mode3a=np.where(np.arange(len(rec.radar)) == row, "1289", rec.radar.mode3a))
    source = TableSource("radar", table, _corrections("radar", table), batch_rows=50)
    with pytest.raises(NotEncodable) as info:
        write_corrected_asterix(source, rec.setup, tmp_path / "out.ast")
    assert (info.value.row, info.value.column) == (row, "mode3a")
    assert str(info.value).endswith(f"row {row}, column mode3a: '1289' is not 4 octal digits")
    assert list(tmp_path.iterdir()) == []

"""Measurement tables: exact write/read round trips in every format, and every validation rule with the
file, row, line and column it must name."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from estimator.types import (
    AdsbReports,
    AdsbSensor,
    ChannelNoise,
    RadarPlots,
    RadarSite,
    SensorSetup,
    WamReports,
    WamSensor,
)
from recording import RecordingError, parquet_to_csv, read_table, write_table
from recording.errors import MAX_ERRORS, RecordingErrors
from recording.tables import sniff_format

FORMATS = ("csv", "csv.gz", "parquet")
RADAR_HEADER = "time,sensor,channel,range_m,azimuth_deg,flight_level,mode3a,address,track\n"
ADSB_HEADER = "time,sensor,address,lat_deg,lon_deg,flight_level,nacp,track\n"
WAM_HEADER = "time,sensor,address,mode3a,lat_deg,lon_deg,flight_level,track\n"


# --------------------------------------------------------------------------------------------
# Test data (also used by test_load.py)
# --------------------------------------------------------------------------------------------


def make_setup(date: str | None = None) -> SensorSetup:
    """Two radars, one ADS-B, two WAM sensors; no date by default (times of the test tables are anywhere
    from 1970 on)."""
    return SensorSetup(
        projection_center=(46.6, 7.9),
        radars=(
            RadarSite(
                id="RA",
                lat_deg=46.9,
                lon_deg=6.5,
                alt_m=420.0,
                rotation_period_s=4.0,
                channels=("psr", "ssr"),
                noise={"psr": ChannelNoise(90.0, 0.09)},
                sac=20,
                sic=1,
            ),
            RadarSite(
                id="RB",
                lat_deg=47.4,
                lon_deg=8.5,
                alt_m=510.0,
                rotation_period_s=12.0,
                channels=("ssr", "modes"),
                sac=20,
                sic=2,
            ),
        ),
        adsb=(AdsbSensor(id="ADSB", sac=20, sic=200),),
        wam=(WamSensor(id="WAM", sac=20, sic=100), WamSensor(id="WAM2", cell_size_m=10_000.0)),
        date=date,
    )


def _codes(rng, n, fmt, top, p_missing=0.3):
    values = np.array([fmt.format(v) for v in rng.integers(0, top, n)])
    return np.where(rng.random(n) < p_missing, "", values)


def _floats(rng, n, lo, hi, p_missing=0.0):
    v = rng.uniform(lo, hi, n)
    if p_missing:
        v[rng.random(n) < p_missing] = np.nan
    return v


def make_radar(rng, n=200, tracks=("", "T1", "T2", "0042")) -> RadarPlots:
    time = np.sort(1.7e9 + rng.uniform(0.0, 3600.0, n))
    sensor = np.array(["RA", "RB"])[rng.integers(0, 2, n)]
    channel = np.where(
        sensor == "RA",
        np.array(["psr", "ssr"])[rng.integers(0, 2, n)],
        np.array(["ssr", "modes"])[rng.integers(0, 2, n)],
    )
    plots = RadarPlots(
        time=time,
        sensor=sensor,
        channel=channel,
        range_m=_floats(rng, n, 0.0, 250_000.0),
        azimuth_deg=_floats(rng, n, 0.0, 360.0),
        flight_level=_floats(rng, n, -15.0, 1000.0, 0.3),
        mode3a=_codes(rng, n, "{:04o}", 4096),
        address=_codes(rng, n, "{:06X}", 1 << 24),
        track=np.array(tracks)[rng.integers(0, len(tracks), n)],
    )
    # boundary values and floats that need all 17 significant digits
    plots.range_m[:3] = [3e6, 1 / 3, 5e-324]
    plots.azimuth_deg[:3] = [0.0, np.nextafter(360.0, 0.0), 0.1 + 0.2]
    plots.flight_level[:3] = [-15.0, 1000.0, np.nan]
    plots.time[0] = np.nextafter(plots.time[0], -np.inf)
    return plots


def make_adsb(rng, n=150) -> AdsbReports:
    nacp = rng.integers(0, 12, n).astype(float)
    nacp[rng.random(n) < 0.2] = np.nan
    r = AdsbReports(
        time=np.sort(1.7e9 + rng.uniform(0.0, 3600.0, n)),
        sensor=np.full(n, "ADSB"),
        address=_codes(rng, n, "{:06X}", 1 << 24, p_missing=0.0),
        lat_deg=_floats(rng, n, -90.0, 90.0),
        lon_deg=_floats(rng, n, -180.0, 180.0),
        flight_level=_floats(rng, n, 0.0, 450.0, 0.1),
        nacp=nacp,
        track=np.array(["", "A7"])[rng.integers(0, 2, n)],
    )
    r.lat_deg[:2] = [-90.0, 90.0]
    r.lon_deg[:2] = [180.0, -180.0]
    return r


def make_wam(rng, n=150) -> WamReports:
    return WamReports(
        time=np.sort(1.7e9 + rng.uniform(0.0, 3600.0, n)),
        sensor=np.array(["WAM", "WAM2"])[rng.integers(0, 2, n)],
        address=_codes(rng, n, "{:06X}", 1 << 24),
        mode3a=_codes(rng, n, "{:04o}", 4096),
        lat_deg=_floats(rng, n, 45.0, 48.0),
        lon_deg=_floats(rng, n, 6.0, 10.0),
        flight_level=_floats(rng, n, 0.0, 450.0, 0.2),
        track=np.full(n, ""),
    )


def assert_tables_equal(a, b) -> None:
    assert type(a) is type(b)
    for c in type(a).columns():
        x, y = getattr(a, c), getattr(b, c)
        assert x.shape == y.shape, c
        if x.dtype.kind == "f":
            assert y.dtype == np.float64, c
            assert np.array_equal(x, y, equal_nan=True), c
        else:
            assert y.dtype.kind == "U", c
            assert np.array_equal(x, y), c


# --------------------------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------------------------


MAKERS = {"radar": make_radar, "adsb": make_adsb, "wam": make_wam}


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("kind", ["radar", "adsb", "wam"])
def test_round_trip_is_exact(tmp_path, kind, fmt):
    table = MAKERS[kind](np.random.default_rng(7))
    path = write_table(table, tmp_path / f"{kind}.{fmt}", fmt)
    assert_tables_equal(table, read_table(path, make_setup()))


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_with_cells_that_need_quotes(tmp_path, fmt):
    table = make_radar(np.random.default_rng(3), tracks=("a,b", 'say "hi"', "", " padded"))
    path = write_table(table, tmp_path / f"radar.{fmt}", fmt)
    back = read_table(path, make_setup())
    # white space around a cell is not part of the value
    assert_tables_equal(table.replace(track=np.char.strip(table.track)), back)


def test_csv_cells_are_plain_when_no_quotes_are_needed(tmp_path):
    table = make_radar(np.random.default_rng(4), n=5)
    path = write_table(table, tmp_path / "radar.csv")
    lines = path.read_text().splitlines()
    assert lines[0] + "\n" == RADAR_HEADER
    assert '"' not in path.read_text()
    first = lines[1].split(",")
    assert float(first[0]) == table.time[0] and first[1] == table.sensor[0]
    assert float(first[5]) == -15.0


def test_empty_tables_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    for kind, make in MAKERS.items():
        table = make(rng).take(np.zeros(0, dtype=int))
        for fmt in FORMATS:
            back = read_table(write_table(table, tmp_path / f"{kind}.{fmt}", fmt), make_setup())
            assert type(back) is type(table) and len(back) == 0


def test_extra_columns_are_written(tmp_path):
    table = make_radar(np.random.default_rng(5), n=20)
    corrected = table.range_m - 12.5
    flag = np.where(np.arange(20) % 2 == 0, "ok", "")
    for fmt in FORMATS:
        path = write_table(
            table, tmp_path / f"c.{fmt}", fmt, extra_columns={"range_m_corrected": corrected, "flag": flag}
        )
        if fmt == "parquet":
            got = pq.read_table(path)
        else:
            import pyarrow.csv as pv

            src = pa.CompressedInputStream(pa.OSFile(str(path)), "gzip") if fmt == "csv.gz" else str(path)
            got = pv.read_csv(
                src,
                convert_options=pv.ConvertOptions(
                    column_types={"range_m_corrected": pa.float64(), "flag": pa.string()}, strings_can_be_null=True
                ),
            )
        assert got.column_names[-2:] == ["range_m_corrected", "flag"]
        assert np.array_equal(got["range_m_corrected"].to_numpy(), corrected)
        assert got["flag"].to_pylist() == [v or None for v in flag]
        # read back as a measurement table, the extra columns are rejected (not silently dropped)
        with pytest.raises(RecordingError) as info:
            read_table(path, make_setup())
        assert {e.column for e in _errors(info.value)} == {"range_m_corrected", "flag"}
    with pytest.raises(ValueError):
        write_table(table, tmp_path / "x.csv", extra_columns={"range_m": corrected})
    with pytest.raises(ValueError):
        write_table(table, tmp_path / "x.csv", extra_columns={"short": corrected[:3]})
    adsb = make_adsb(np.random.default_rng(5), n=20)  # no heights: the optional column is not written, but
    with pytest.raises(ValueError, match="has the name of a adsb table column"):  # its name stays taken
        write_table(adsb, tmp_path / "x.csv", extra_columns={"geometric_height_m": adsb.lat_deg})


@pytest.mark.parametrize("batch_rows", [1, 7, 65536])
@pytest.mark.parametrize("tracks", [("T1", "T2", ""), ("a,b", 'say "hi"', "")])
def test_parquet_to_csv_writes_what_write_table_writes(tmp_path, batch_rows, tracks):
    """Corrected tables are stored as Parquet and served as CSV converted batch by batch: the bytes equal the
    CSV written directly, with and without cells that need quotes, whatever the batch size."""
    table = make_radar(np.random.default_rng(9), n=40, tracks=tracks)
    extra = {"range_m_corrected": table.range_m - 3.25, "note": np.where(np.arange(40) % 3 == 0, "x", "")}
    direct = write_table(table, tmp_path / "direct.csv", "csv", extra_columns=extra)
    stored = write_table(table, tmp_path / "stored.parquet", "parquet", extra_columns=extra)
    converted = parquet_to_csv(stored, tmp_path / "converted.csv", batch_rows=batch_rows)
    assert converted.read_bytes() == direct.read_bytes()
    empty = table.take(np.zeros(0, dtype=int))
    converted = parquet_to_csv(write_table(empty, tmp_path / "e.parquet", "parquet"), tmp_path / "e.csv")
    assert converted.read_bytes() == write_table(empty, tmp_path / "e_direct.csv", "csv").read_bytes()


# --------------------------------------------------------------------------------------------
# Format detection by content
# --------------------------------------------------------------------------------------------


def test_gzip_detected_by_content_not_suffix(tmp_path):
    table = make_radar(np.random.default_rng(1), n=30)
    gz = write_table(table, tmp_path / "a.csv.gz", "csv.gz")
    disguised = tmp_path / "radar.csv"
    disguised.write_bytes(gz.read_bytes())
    assert_tables_equal(table, read_table(disguised, make_setup()))
    plain = write_table(table, tmp_path / "b.csv", "csv")
    misnamed = tmp_path / "radar.csv.gz"
    misnamed.write_bytes(plain.read_bytes())
    assert_tables_equal(table, read_table(misnamed, make_setup()))
    pqf = write_table(table, tmp_path / "c.parquet", "parquet")
    as_csv = tmp_path / "parquet_named.csv"
    as_csv.write_bytes(pqf.read_bytes())
    assert_tables_equal(table, read_table(as_csv, make_setup()))


def test_sniff_format():
    assert sniff_format(b"") == "empty"
    assert sniff_format(b"PAR1\x15\x04") == "parquet"
    assert sniff_format(gzip.compress(b"x")) == "gzip"
    assert sniff_format("time,sensor\r\n1,Zürich\n".encode()) == "text"
    assert sniff_format("time,sensor\n1,Z\xfcrich\n".encode("latin-1")) == "text"  # not UTF-8, still text
    assert sniff_format(bytes([48, 0, 40, 0xFD, 0xF7, 2, 20])) == "binary"  # an ASTERIX CAT048 block
    assert sniff_format(bytes.fromhex("d4c3b2a102000400")) == "binary"  # pcap


def test_binary_file_is_not_a_table(tmp_path):
    p = tmp_path / "x.csv"
    p.write_bytes(bytes([48, 0, 12, 0xFD, 0xF7, 2, 20, 1, 0, 0, 0, 0]))
    err = _one(p)
    assert err.file == "x.csv" and "not a CSV" in err.reason


# --------------------------------------------------------------------------------------------
# Validation: one rule at a time
# --------------------------------------------------------------------------------------------


def _write(tmp_path, text: str, name: str = "radar.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _errors(err: RecordingError) -> list[RecordingError]:
    return err.errors if isinstance(err, RecordingErrors) else [err]


def _one(path, setup=None) -> RecordingError:
    with pytest.raises(RecordingError) as info:
        read_table(path, setup or make_setup())
    err = info.value
    assert not isinstance(err, RecordingErrors), str(err)
    assert err.file == path.name
    return err


def _all(path, setup=None) -> list[RecordingError]:
    with pytest.raises(RecordingError) as info:
        read_table(path, setup or make_setup())
    return _errors(info.value)


GOOD = "100,RA,psr,1000,10,,,,\n"


def _radar_row(**cells) -> str:
    row = dict(
        time="101",
        sensor="RA",
        channel="ssr",
        range_m="2000",
        azimuth_deg="20",
        flight_level="300",
        mode3a="1234",
        address="3C6586",
        track="",
    )
    row.update(cells)
    return ",".join(row[c] for c in RADAR_HEADER.strip().split(",")) + "\n"


# (cells of row 2, column, text in reason)
RADAR_CASES = [
    (dict(range_m="abc"), "range_m", "'abc' is not a number"),
    (dict(range_m="1.2.3"), "range_m", "'1.2.3' is not a number"),
    (dict(time="12:00:00"), "time", "not a number"),
    (dict(azimuth_deg="nan"), "azimuth_deg", "nan is not a finite number"),
    (dict(time="inf"), "time", "inf is not a finite number"),
    (dict(flight_level="-Infinity"), "flight_level", "-inf is not a finite number"),
    (dict(time=""), "time", "empty cell; time is required"),
    (dict(sensor=""), "sensor", "empty cell; sensor is required"),
    (dict(channel="  "), "channel", "empty cell; channel is required"),
    (dict(range_m=""), "range_m", "empty cell"),
    (dict(azimuth_deg=""), "azimuth_deg", "empty cell"),
    (dict(sensor="RX"), "sensor", "sensor 'RX' is not in sensors.json (its sensors: RA, RB, ADSB, WAM, WAM2)"),
    (dict(sensor="ra"), "sensor", "not in sensors.json"),
    (dict(sensor="ADSB"), "sensor", "sensor 'ADSB' is an ADS-B sensor, but this is a radar table"),
    (dict(sensor="WAM"), "sensor", "is a WAM sensor"),
    (
        dict(channel="modes"),
        "channel",
        "channel 'modes' is not a channel of radar 'RA' in sensors.json (its channels: psr, ssr)",
    ),
    (dict(channel="mode-s"), "channel", "channel 'mode-s' is not one of psr, ssr, modes"),
    (dict(azimuth_deg="360"), "azimuth_deg", "360.0 is outside [0, 360)"),
    (dict(azimuth_deg="361.2"), "azimuth_deg", "361.2 is outside [0, 360)"),
    (dict(azimuth_deg="-0.001"), "azimuth_deg", "-0.001 is outside [0, 360)"),
    (dict(range_m="-0.5"), "range_m", "-0.5 is not positive"),
    (dict(range_m="0"), "range_m", "0.0 is not positive"),
    (dict(range_m="1e12"), "range_m", "1000000000000.0 is beyond 3000 km"),
    (dict(range_m="1e308"), "range_m", "1e+308 is beyond 3000 km"),
    (dict(range_m="inf"), "range_m", "inf is not a finite number"),
    (dict(flight_level="1000.5"), "flight_level", "1000.5 is outside [-15, 1000]"),
    (dict(flight_level="-15.01"), "flight_level", "-15.01 is outside [-15, 1000]"),
    (dict(flight_level="1e308"), "flight_level", "1e+308 is outside [-15, 1000]"),
    (dict(time="1e300"), "time", "1e+300 is outside [1970-01-01, 2100-01-01) UTC"),
    (dict(time="-1"), "time", "-1.0 is outside [1970-01-01, 2100-01-01) UTC"),
    (dict(mode3a="7778"), "mode3a", "'7778' is not a Mode 3/A code (4 octal digits)"),
    (dict(mode3a="123"), "mode3a", "'123' is not a Mode 3/A code"),
    (dict(mode3a="12345"), "mode3a", "not a Mode 3/A code"),
    (dict(address="3C658"), "address", "'3C658' is not an ICAO 24-bit address (6 hex digits)"),
    (dict(address="3C658G"), "address", "not an ICAO 24-bit address"),
    (dict(address="0x3C6586"), "address", "not an ICAO 24-bit address"),
    (dict(time="95.9"), "time", "time 95.9 is 4.1 s earlier than row 1 of sensor 'RA' (time 100.0)"),
]


@pytest.mark.parametrize("cells, column, text", RADAR_CASES, ids=[c for _, c, _ in RADAR_CASES])
def test_radar_row_error_names_row_line_and_column(tmp_path, cells, column, text):
    p = _write(tmp_path, RADAR_HEADER + GOOD + _radar_row(**cells) + _radar_row(time="102"))
    err = _one(p)
    assert (err.row, err.line, err.column) == (2, 3, column)
    assert text in err.reason, err.reason
    assert str(err).startswith(f"radar.csv, row 2 (line 3), column {column}: ")


def test_valid_values_at_the_limits_are_accepted(tmp_path):
    rows = [
        GOOD,
        _radar_row(
            time="96", azimuth_deg="359.9999999", flight_level="-15", range_m="1e-3", mode3a="0000", address="abcdef"
        ),  # 4 s back = one rotation period: allowed
        _radar_row(time="97", sensor=" RB ", channel="MODES", flight_level="1000", mode3a="7777", address="  "),
        _radar_row(time="85", sensor="RB", channel="Ssr"),  # RB turns in 12 s
        _radar_row(time=" 1.5e2 ", azimuth_deg="+.5", flight_level=""),
    ]
    t = read_table(_write(tmp_path, RADAR_HEADER + "".join(rows)), make_setup())
    assert t.address.tolist() == ["", "ABCDEF", "", "3C6586", "3C6586"]
    assert t.sensor.tolist() == ["RA", "RA", "RB", "RB", "RA"]
    assert t.channel.tolist() == ["psr", "ssr", "modes", "ssr", "ssr"]
    assert t.time.tolist() == [100.0, 96.0, 97.0, 85.0, 150.0]
    assert np.isnan(t.flight_level[[0, 4]]).all() and t.flight_level[1] == -15.0
    assert t.azimuth_deg[4] == 0.5 and t.mode3a[1] == "0000"


def test_time_order_is_checked_per_sensor_against_the_latest_earlier_row(tmp_path):
    rows = [
        _radar_row(time="100"),
        _radar_row(time="200", sensor="RB", channel="modes"),
        _radar_row(time="103"),
        _radar_row(time="101"),
        _radar_row(time="98.9"),
        _radar_row(time="190", sensor="RB", channel="ssr"),
        _radar_row(time="187.9", sensor="RB"),
    ]
    errors = _all(_write(tmp_path, RADAR_HEADER + "".join(rows)))
    assert [(e.row, e.column) for e in errors] == [(5, "time"), (7, "time")]
    assert "4.1 s earlier than row 3 of sensor 'RA' (time 103.0)" in errors[0].reason
    assert "12.1 s earlier than row 2 of sensor 'RB'" in errors[1].reason
    assert "(12 s)" in errors[1].reason


def test_missing_required_column(tmp_path):
    p = _write(tmp_path, "time,sensor,range_m,azimuth_deg\n100,RA,1000,10\n")
    err = _one(p)
    assert (err.row, err.line, err.column) == (None, 1, "channel")
    assert "required column 'channel' of a radar table is missing" in err.reason
    errors = _all(_write(tmp_path, "sensor,azimuth_deg\n", "b.csv"))
    assert [e.column for e in errors] == ["time", "channel", "range_m"]


def test_unknown_and_duplicate_columns(tmp_path):
    err = _one(_write(tmp_path, RADAR_HEADER.strip() + ",flightlevel\n"))
    assert (err.line, err.column) == (1, "flightlevel")
    assert "unknown column 'flightlevel' (did you mean 'flight_level'?)" in err.reason
    err = _one(_write(tmp_path, "time,sensor,channel,range_m,azimuth_deg,lat_deg\n"))
    assert err.column == "lat_deg" and "for a radar table" in err.reason
    err = _one(_write(tmp_path, "time,sensor,channel,range_m,azimuth_deg,time\n"))
    assert err.column == "time" and "appears twice" in err.reason
    err = _one(_write(tmp_path, "time,sensor,channel,range_m,azimuth_deg,\n"))
    assert "column 6 of the header has no name" in err.reason


def test_undecidable_kind_and_other_separator(tmp_path):
    err = _one(_write(tmp_path, "time,sensor,address\n1,ADSB,ABCDEF\n"))
    assert err.line == 1 and "cannot tell the table kind" in err.reason
    err = _one(_write(tmp_path, "time;sensor;channel;range_m;azimuth_deg\n1;RA;psr;1;1\n"))
    assert "separator" in err.reason


def test_wrong_number_of_cells(tmp_path):
    p = _write(tmp_path, RADAR_HEADER + GOOD + "101,RA,psr,1000\n\n" + GOOD + "102,RA,psr,1000,10,,,,,,\n")
    errors = _all(p)
    assert [(e.row, e.line) for e in errors] == [(2, 3), (4, 6)]
    assert errors[0].reason == "has 4 cells, the header has 9"


def test_line_numbers_skip_empty_lines_and_follow_crlf(tmp_path):
    p = tmp_path / "radar.csv"
    lines = [RADAR_HEADER, "\n", GOOD, "\n", "\n", GOOD, "\n", _radar_row(range_m="x")]
    p.write_bytes("".join(lines).replace("\n", "\r\n").encode())
    err = _one(p)
    assert (err.row, err.line, err.column) == (3, 8, "range_m")
    p.write_bytes("".join(lines[:-1]).encode() + b"\r\n" + _radar_row(range_m="x").encode())
    err = _one(p)
    assert (err.row, err.line, err.column) == (3, 9, "range_m")


def test_not_utf8(tmp_path):
    p = tmp_path / "radar.csv"
    p.write_bytes(RADAR_HEADER.encode() + GOOD.encode() + "101,RA,psr,1000,10,,,,Zürich\n".encode("latin-1"))
    err = _one(p)
    assert (err.row, err.line) == (2, 3) and "not UTF-8" in err.reason


def test_bom_quoted_header_and_blank_numeric_cells(tmp_path):
    p = tmp_path / "radar.csv"
    header = ",".join(f'"{c}"' for c in RADAR_HEADER.strip().split(",")) + "\n"
    p.write_bytes(b"\xef\xbb\xbf" + (header + GOOD + _radar_row(flight_level="   ")).encode())
    t = read_table(p, make_setup())
    assert t.time.tolist() == [100.0, 101.0] and np.isnan(t.flight_level).all()
    err = _one(_write(tmp_path, RADAR_HEADER + GOOD + _radar_row(time="  "), "blank.csv"))
    assert (err.row, err.column, err.reason) == (2, "time", "empty cell; time is required")


def test_empty_file_and_header_only(tmp_path):
    assert "empty" in _one(_write(tmp_path, "")).reason
    assert "line 1 must be the header" in _one(_write(tmp_path, "\n" + RADAR_HEADER)).reason
    t = read_table(_write(tmp_path, RADAR_HEADER), make_setup())
    assert isinstance(t, RadarPlots) and len(t) == 0


def test_many_errors_keep_the_first_twenty_by_row_and_count_all(tmp_path):
    rows = [_radar_row(time=str(100 + i), azimuth_deg="400") for i in range(25)]
    rows[3] = _radar_row(time="103", sensor="RX", azimuth_deg="400")
    rows += [_radar_row(time="200", range_m="-1")] * 10
    with pytest.raises(RecordingErrors) as info:
        read_table(_write(tmp_path, RADAR_HEADER + "".join(rows)), make_setup())
    err = info.value
    assert err.total == 36 and len(err.errors) == MAX_ERRORS
    keys = [(e.row, e.column) for e in err.errors]
    assert keys[:5] == [(1, "azimuth_deg"), (2, "azimuth_deg"), (3, "azimuth_deg"), (4, "sensor"), (4, "azimuth_deg")]
    assert keys == sorted(keys, key=lambda k: (k[0], RADAR_HEADER.split(",").index(k[1])))
    assert all(e.line == e.row + 1 for e in err.errors)
    assert str(err).startswith("36 problems in radar.csv (first 20 shown):\n  radar.csv, row 1 (line 2)")
    d = err.to_details()
    json.dumps(d)
    assert d["error_count"] == 36 and d["errors"][3]["column"] == "sensor" and d["row"] == 1


def test_errors_in_gzip_files_name_lines_too(tmp_path):
    p = tmp_path / "radar.csv.gz"
    p.write_bytes(gzip.compress((RADAR_HEADER + GOOD + "\n" + _radar_row(azimuth_deg="360")).encode()))
    err = _one(p)
    assert (err.row, err.line, err.column) == (2, 4, "azimuth_deg")


# --------------------------------------------------------------------------------------------
# ADS-B and WAM tables
# --------------------------------------------------------------------------------------------


def test_adsb_and_wam_kind_from_sensors_and_columns(tmp_path):
    base = "time,sensor,address,lat_deg,lon_deg\n"
    t = read_table(_write(tmp_path, base + "1,ADSB,abc123,46,7\n", "a.csv"), make_setup())
    assert isinstance(t, AdsbReports) and t.address.tolist() == ["ABC123"] and np.isnan(t.nacp[0])
    t = read_table(_write(tmp_path, base + "1,WAM2,,46,7\n2,WAM,,46,7\n", "w.csv"), make_setup())
    assert isinstance(t, WamReports) and t.mode3a.tolist() == ["", ""]
    # the column nacp makes it ADS-B, mode3a makes it WAM, whatever the rows say
    t = read_table(_write(tmp_path, base.strip() + ",nacp\n", "n.csv"), make_setup())
    assert isinstance(t, AdsbReports)
    t = read_table(_write(tmp_path, base.strip() + ",mode3a\n", "m.csv"), make_setup())
    assert isinstance(t, WamReports)
    err = _one(_write(tmp_path, "time,sensor,lat_deg,lon_deg,nacp,mode3a\n", "x.csv"))
    assert "both nacp (ADS-B only) and mode3a (WAM only)" in err.reason
    # header only and both kinds configured: undecidable
    err = _one(_write(tmp_path, base, "e.csv"))
    assert "cannot tell whether this is an ADS-B or a WAM table" in err.reason
    err = _one(_write(tmp_path, base + "1,RX,ABCDEF,1,1\n", "u.csv"))
    assert err.line == 1 and "sensors named: 'RX'" in err.reason
    only_adsb = SensorSetup(projection_center=(0.0, 0.0), adsb=(AdsbSensor("ADSB"),))
    assert isinstance(read_table(tmp_path / "e.csv", only_adsb), AdsbReports)


def test_table_mixing_adsb_and_wam_is_rejected(tmp_path):
    p = _write(
        tmp_path,
        "time,sensor,address,lat_deg,lon_deg\n1,RX,ABCDEF,1,1\n2,WAM,ABCDEF,1,1\n3,ADSB,ABCDEF,1,1\n4,RA,ABCDEF,1,1\n",
        "mixed.csv",
    )
    errors = _all(p)
    assert [(e.row, e.column) for e in errors] == [(1, "sensor"), (3, "sensor"), (4, "sensor")]
    assert (
        "sensor 'ADSB' is an ADS-B sensor, but this is a WAM table (row 2 names WAM sensor 'WAM'); ADS-B "
        "and WAM reports go in separate files" == errors[1].reason
    )
    assert "is a radar sensor" in errors[2].reason
    err = _one(_write(tmp_path, ADSB_HEADER + "1,WAM,ABCDEF,1,1,,,\n", "n.csv"))
    assert "(it has a nacp column)" in err.reason


ADSB_CASES = [
    (dict(address=""), "address", "empty cell; every ADS-B report needs its 24-bit ICAO address"),
    (dict(address="ABCDE"), "address", "not an ICAO 24-bit address"),
    (dict(lat_deg="90.5"), "lat_deg", "90.5 is outside [-90, 90]"),
    (dict(lat_deg="-91"), "lat_deg", "-91.0 is outside [-90, 90]"),
    (dict(lon_deg="180.5"), "lon_deg", "180.5 is outside [-180, 180]"),
    (dict(lon_deg="-181"), "lon_deg", "-181.0 is outside [-180, 180]"),
    (dict(lon_deg=""), "lon_deg", "empty cell; lon_deg is required"),
    (dict(flight_level="1001"), "flight_level", "outside [-15, 1000]"),
    (dict(nacp="12"), "nacp", "12.0 is not an integer 0..11"),
    (dict(nacp="7.5"), "nacp", "7.5 is not an integer 0..11"),
    (dict(nacp="x"), "nacp", "'x' is not a number"),
    (dict(time="98.9"), "time", "time 98.9 is 1.1 s earlier than row 1 of sensor 'ADSB'"),
    (dict(sensor="WAM"), "sensor", "is a WAM sensor, but this is an ADS-B table (it has a nacp column)"),
]


@pytest.mark.parametrize("cells, column, text", ADSB_CASES, ids=[c for _, c, _ in ADSB_CASES])
def test_adsb_row_errors(tmp_path, cells, column, text):
    row = dict(
        time="100", sensor="ADSB", address="ABCDEF", lat_deg="46", lon_deg="7", flight_level="300", nacp="8", track=""
    )
    good = ",".join(row.values()) + "\n"
    row.update(cells)
    bad = ",".join(row[c] for c in ADSB_HEADER.strip().split(",")) + "\n"
    err = _one(_write(tmp_path, ADSB_HEADER + good + bad, "adsb.csv"))
    assert (err.file, err.row, err.line, err.column) == ("adsb.csv", 2, 3, column)
    assert text in err.reason, err.reason


def test_adsb_time_within_one_second_is_fine_and_wam_address_optional(tmp_path):
    t = read_table(
        _write(tmp_path, ADSB_HEADER + "100,ADSB,ABCDEF,46,7,,,\n99.0,ADSB,ABCDEF,46,7,,,\n", "a.csv"), make_setup()
    )
    assert t.time.tolist() == [100.0, 99.0]
    t = read_table(_write(tmp_path, WAM_HEADER + "100,WAM,,,46,7,,\n99.5,WAM,,7000,46,7,,\n", "w.csv"), make_setup())
    assert t.address.tolist() == ["", ""] and t.mode3a.tolist() == ["", "7000"]
    err = _one(_write(tmp_path, WAM_HEADER + "100,WAM,,,46,7,,\n98,WAM,,,46,7,,\n", "w2.csv"))
    assert (err.row, err.column) == (2, "time") and "at most 1 s" in err.reason
    err = _one(_write(tmp_path, WAM_HEADER + "100,WAM,,,46,7,,\n101,WAM,,8000,46,7,,\n", "w3.csv"))
    assert (err.row, err.column) == (2, "mode3a")


def test_wam_missing_required_column(tmp_path):
    err = _one(_write(tmp_path, "time,sensor,lat_deg,mode3a\n", "w.csv"))
    assert (err.line, err.column) == (1, "lon_deg") and "of a WAM table" in err.reason
    err = _one(_write(tmp_path, "time,lat_deg,lon_deg\n1,2,3\n", "w.csv"))
    assert err.column == "sensor" and "ADS-B or WAM table" in err.reason


# --------------------------------------------------------------------------------------------
# Parquet specifics
# --------------------------------------------------------------------------------------------


def test_parquet_errors_name_rows_without_lines(tmp_path):
    table = make_radar(np.random.default_rng(2), n=10)
    bad = table.replace(
        azimuth_deg=np.where(np.arange(10) == 6, 400.0, table.azimuth_deg),
        time=np.where(np.arange(10) == 3, np.nan, table.time),
    )
    p = write_table(bad, tmp_path / "radar.parquet", "parquet")
    errors = _all(p)
    assert [(e.row, e.line, e.column) for e in errors] == [(4, None, "time"), (7, None, "azimuth_deg")]
    assert str(errors[1]).startswith("radar.parquet, row 7, column azimuth_deg: 400.0 is outside")


def test_parquet_with_other_column_types(tmp_path):
    n = 4
    tbl = pa.table(
        {
            "time": pa.array([1, 2, 3, 4], pa.int64()),
            "sensor": pa.array(["RA"] * n).dictionary_encode(),
            "channel": pa.array(["psr", "ssr", "psr", "ssr"], pa.large_string()),
            "range_m": pa.array([1.0, 2.0, 3.0, 4.0], pa.float32()),
            "azimuth_deg": pa.array(["1.5", "2", None, "3"]),
            "track": pa.array([7, None, 7, 8], pa.int32()),
        }
    )
    p = tmp_path / "r.parquet"
    pq.write_table(tbl, p)
    errors = _all(p)
    assert [(e.row, e.column, e.reason) for e in errors] == [(3, "azimuth_deg", "empty cell; azimuth_deg is required")]
    tbl = tbl.set_column(4, "azimuth_deg", pa.array(["1.5", "2", "2.5", "3"]))
    pq.write_table(tbl, p)
    t = read_table(p, make_setup())
    assert t.time.dtype == np.float64 and t.time.tolist() == [1.0, 2.0, 3.0, 4.0]
    assert t.track.tolist() == ["7", "", "7", "8"] and t.sensor.tolist() == ["RA"] * 4
    assert t.azimuth_deg.tolist() == [1.5, 2.0, 2.5, 3.0]
    pq.write_table(tbl.append_column("mode3a", pa.array([1234, 1234, 1234, 1234])), p)
    err = _one(p)
    assert err.column == "mode3a" and "must hold text" in err.reason


# --------------------------------------------------------------------------------------------
# Plausible ranges (hostile or mixed-up values) and the optional geometric height
# --------------------------------------------------------------------------------------------


def test_times_must_lie_within_two_days_of_the_sensors_json_date(tmp_path):
    setup = make_setup(date="2026-12-04")
    midnight = 1796342400.0  # 2026-12-04T00:00:00Z
    ok = [midnight - 2 * 86400, midnight + 3 * 86400 - 1e-3]
    bad = [midnight - 2 * 86400 - 1e-3, midnight + 3 * 86400, 1e300, 1.7e9]
    rows = "".join(f"{t!r},ADSB,ABCDEF,46,7,,,\n" for t in ok + bad)
    errors = _all(_write(tmp_path, ADSB_HEADER + rows, "a.csv"), setup)
    assert [(e.row, e.column) for e in errors] == [(3, "time"), (4, "time"), (5, "time"), (6, "time")]
    assert all(
        "outside [2026-12-02, 2026-12-07) UTC: the sensors.json date 2026-12-04 +- 2 days" in e.reason for e in errors
    ), errors[0].reason
    assert errors[2].reason.startswith("1e+300 is outside")
    # implausible times are not also reported as going back in time against each other
    assert not any("earlier than" in e.reason for e in errors)
    t = read_table(_write(tmp_path, ADSB_HEADER + "".join(f"{x!r},ADSB,ABCDEF,46,7,,,\n" for x in ok), "b.csv"), setup)
    assert t.time.tolist() == ok


def test_huge_values_in_parquet_are_rejected_like_in_csv(tmp_path):
    n = 4
    tbl = pa.table(
        {
            "time": [100.0, 1e300, 101.0, np.inf],
            "sensor": ["RA"] * n,
            "channel": ["ssr"] * n,
            "range_m": [1e12, 1000.0, 1e308, 1000.0],
            "azimuth_deg": [1.0] * n,
        }
    )
    p = tmp_path / "radar.parquet"
    pq.write_table(tbl, p)
    errors = _all(p)
    got = [(e.row, e.column) for e in errors]
    assert got == [(1, "range_m"), (2, "time"), (3, "range_m"), (4, "time")]
    assert "beyond 3000 km" in errors[0].reason and "inf is not a finite number" in errors[3].reason


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("kind", ["adsb", "wam"])
def test_geometric_height_round_trips_and_is_optional(tmp_path, kind, fmt):
    rng = np.random.default_rng(11)
    table = MAKERS[kind](rng)
    assert np.isnan(table.geometric_height_m).all() and table.geometric_height_m.shape == (len(table),)
    path = write_table(table, tmp_path / f"plain.{fmt}", fmt)
    back = read_table(path, make_setup())
    assert "geometric_height_m" not in _header_of(path, fmt)  # absent values: the column is not written
    assert_tables_equal(table, back)
    h = rng.uniform(-1000.0, 30000.0, len(table))
    h[:3] = [-1000.0, 30000.0, np.nan]
    with_h = table.replace(geometric_height_m=h)
    path = write_table(with_h, tmp_path / f"h.{fmt}", fmt)
    assert "geometric_height_m" in _header_of(path, fmt)
    assert_tables_equal(with_h, read_table(path, make_setup()))


def _header_of(path, fmt) -> list[str]:
    if fmt == "parquet":
        return pq.read_schema(path).names
    opener = gzip.open if fmt == "csv.gz" else open
    with opener(path, "rt") as f:
        return f.readline().strip().split(",")


def test_geometric_height_range(tmp_path):
    header = "time,sensor,address,lat_deg,lon_deg,nacp,geometric_height_m\n"
    rows = "100,ADSB,ABCDEF,46,7,,-1000.5\n101,ADSB,ABCDEF,46,7,,30000.5\n102,ADSB,ABCDEF,46,7,,\n"
    errors = _all(_write(tmp_path, header + rows, "a.csv"))
    assert [(e.row, e.column) for e in errors] == [(1, "geometric_height_m"), (2, "geometric_height_m")]
    assert "-1000.5 is outside [-1000, 30000] (metres above the WGS-84 ellipsoid)" == errors[0].reason
    err = _one(_write(tmp_path, RADAR_HEADER.strip() + ",geometric_height_m\n" + GOOD.strip() + ",1\n"))
    assert err.column == "geometric_height_m" and "unknown column" in err.reason


def test_a_week_of_stamps_is_accepted_with_days_in_sensors_json(tmp_path):
    """With ``"days": 7`` the stamps of the sixth day pass the time check that a one-day ``date`` refuses, and
    the check still ends 2 days past the last day."""
    import dataclasses

    setup = dataclasses.replace(make_setup(date="2026-12-04"), days=7)
    midnight = 1796342400.0  # 2026-12-04T00:00:00Z
    ok = [midnight + 5.5 * 86400, midnight + 9 * 86400 - 1e-3]
    bad = [midnight + 9 * 86400]
    rows = "".join(f"{t!r},ADSB,ABCDEF,46,7,,,\n" for t in ok + bad)
    errors = _all(_write(tmp_path, ADSB_HEADER + rows, "a.csv"), setup)
    assert [(e.row, e.column) for e in errors] == [(3, "time")]
    assert "outside [2026-12-02, 2026-12-13) UTC" in errors[0].reason
    one_day = _all(_write(tmp_path, ADSB_HEADER + rows, "b.csv"), make_setup(date="2026-12-04"))
    assert [e.row for e in one_day] == [1, 2, 3]

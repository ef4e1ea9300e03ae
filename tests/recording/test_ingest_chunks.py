"""Ingest in chunks of rows (issue 13, bounded memory): the same stored tables, summary and errors whatever the
chunk size, and the parser child's memory bounded by the chunk, not the file."""

from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pv
import pyarrow.parquet as pq
import pytest

from recording import (
    RecordingError,
    ingest_recording,
    load_recording_with_summary,
    read_manifest,
    read_stored,
    read_table,
    write_sensors_json,
    write_table,
)
from recording.stored import MANIFEST

from .test_tables import RADAR_HEADER, assert_tables_equal, make_adsb, make_radar, make_setup, make_wam

ROOT = Path(__file__).resolve().parents[2]
SMALL = 1000  # rows of a chunk: many chunks per file
WHOLE = 10**9  # one chunk per file


def _recording(tmp_path: Path, fmt: str) -> tuple[Path, list[Path]]:
    """sensors.json, two radar files, an ADS-B and a WAM file (thousands of rows each)."""
    rng = np.random.default_rng(13)
    sensors = write_sensors_json(make_setup(), tmp_path / "sensors.json")
    suffix = {"csv": ".csv", "csv.gz": ".csv.gz", "parquet": ".parquet"}[fmt]
    files = [
        write_table(make_radar(rng, n=5_500), tmp_path / f"radar1{suffix}", fmt),  # type: ignore[arg-type]
        write_table(make_adsb(rng, n=2_300), tmp_path / f"adsb{suffix}", fmt),  # type: ignore[arg-type]
        write_table(make_radar(rng, n=3_001), tmp_path / f"radar2{suffix}", fmt),  # type: ignore[arg-type]
        write_table(make_wam(rng, n=1_000), tmp_path / f"wam{suffix}", fmt),  # type: ignore[arg-type]
    ]
    return sensors, files


def _stored(directory: Path) -> list[tuple[dict, pa.Table]]:
    return [(p, pq.read_table(directory / p["file"])) for p in read_manifest(directory / MANIFEST)]


@pytest.mark.parametrize("fmt", ["csv", "csv.gz", "parquet"])
def test_small_chunks_store_what_one_chunk_stores(tmp_path, fmt):
    sensors, files = _recording(tmp_path, fmt)
    small = ingest_recording(sensors, files, tmp_path / "small", chunk_rows=SMALL)
    whole = ingest_recording(sensors, files, tmp_path / "whole", chunk_rows=WHOLE)
    assert small.tables == whole.tables == {"radar": 8_501, "adsb": 2_300, "wam": 1_000}
    assert small.summary.to_dict() == whole.summary.to_dict()
    a, b = _stored(tmp_path / "small"), _stored(tmp_path / "whole")
    assert [p for p, _ in a] == [p for p, _ in b]
    for (part, x), (_, y) in zip(a, b):
        assert x.schema == y.schema, part
        for c in x.column_names:  # every column, value by value (nulls included)
            assert x[c].combine_chunks().equals(y[c].combine_chunks()), (part, c)
    # a row group per chunk
    first = tmp_path / "small" / a[0][0]["file"]
    assert pq.ParquetFile(first).metadata.num_row_groups == 6
    assert pq.ParquetFile(tmp_path / "whole" / b[0][0]["file"]).metadata.num_row_groups == 1

    # the stored tables are the recording the contract parser reads from the uploaded files
    rec, summary = load_recording_with_summary(sensors, files)
    stored = read_stored(small.setup, [(p["kind"], tmp_path / "small" / p["file"]) for p, _ in a])
    for kind in ("radar", "adsb", "wam"):
        assert_tables_equal(getattr(rec, kind), getattr(stored, kind))
    assert summary.to_dict() == small.summary.to_dict()
    assert rec.table_counts() == small.tables
    chunked, _ = load_recording_with_summary(sensors, files, chunk_rows=SMALL)
    for kind in ("radar", "adsb", "wam"):
        assert_tables_equal(getattr(rec, kind), getattr(chunked, kind))


def test_warnings_come_from_every_chunk(tmp_path):
    """A radar channel seen only in a late chunk counts as seen; one never seen is reported."""
    rng = np.random.default_rng(3)
    plots = make_radar(rng, n=4_000)
    ra = plots.sensor == "RA"
    plots.channel[ra] = "psr"
    last_ra = np.flatnonzero(ra)[-1]
    plots.channel[last_ra] = "ssr"  # in the last chunk only
    sensors = write_sensors_json(make_setup(), tmp_path / "sensors.json")
    f = write_table(plots, tmp_path / "radar.csv")
    small = ingest_recording(sensors, [f], tmp_path / "small", chunk_rows=SMALL)
    whole = ingest_recording(sensors, [f], tmp_path / "whole", chunk_rows=WHOLE)
    assert small.summary.to_dict() == whole.summary.to_dict()
    kinds = [(w["kind"], w.get("sensor"), w.get("channel")) for w in small.summary.warnings]
    assert ("channel_without_data", "RA", "ssr") not in kinds
    assert ("sensor_without_data", "ADSB", None) in kinds


def _rows(n: int, t0: float = 1.7e9) -> list[str]:
    return [f"{t0 + i:.1f},RA,psr,{1000 + i},10.0,,,," for i in range(n)]


def _error_list(exc: RecordingError) -> list[tuple]:
    errs = getattr(exc, "errors", [exc])
    return [(e.file, e.row, e.line, e.column, e.reason) for e in errs]


def _both(path: Path) -> tuple[RecordingError, RecordingError]:
    out = []
    for rows in (SMALL, WHOLE):
        with pytest.raises(RecordingError) as info:
            read_table(path, make_setup(), chunk_rows=rows)
        out.append(info.value)
    return out[0], out[1]


def test_errors_in_later_chunks_name_the_row_of_the_file(tmp_path):
    rows = _rows(5_000)
    rows[3_499] = rows[3_499].replace(",10.0,", ",400.0,")  # row 3500: azimuth out of range
    rows[2_000] = f"{1.7e9 + 1990:.1f},RA,psr,3001,10.0,,,,"  # row 2001 goes back 10 s behind row 2000 (chunk 2)
    rows[4_200] = rows[4_200].replace("RA,psr", "RX,psr")  # row 4201: unknown sensor
    p = tmp_path / "radar.csv"
    p.write_text(RADAR_HEADER + "\n" + "\n".join(rows[:2500]) + "\n\n" + "\n".join(rows[2500:]) + "\n")
    small, whole = _both(p)
    assert _error_list(small) == _error_list(whole)
    assert str(small) == str(whole)
    errors = {e[1]: e for e in _error_list(small)}
    assert sorted(errors) == [2001, 3500, 4201]
    assert errors[3500][2:4] == (3503, "azimuth_deg")  # lines: the header, an empty line after it, the gap
    assert errors[2001][2:4] == (2003, "time") and "earlier than row 2000 of sensor 'RA'" in errors[2001][4]
    assert errors[4201][2:4] == (4204, "sensor")


def test_time_order_is_carried_across_chunks(tmp_path):
    """A sensor's latest time is carried from chunk to chunk, with the row that had it."""
    rows = _rows(3_000)
    rows[500] = f"{1.7e9 + 2_500:.1f},RA,psr,1000,10.0,,,,"  # row 501 jumps ahead: the rows up to 2,496 go back
    p = tmp_path / "radar.csv"
    p.write_text(RADAR_HEADER + "\n".join(rows) + "\n")
    small, whole = _both(p)
    assert _error_list(small) == _error_list(whole)
    assert small.total == whole.total == 2_496 - 501
    assert all("earlier than row 501 of sensor 'RA'" in e[4] for e in _error_list(small))


def test_bad_number_in_a_later_chunk_reads_the_file_again_as_text(tmp_path):
    rows = _rows(4_000)
    rows[2_700] = rows[2_700].replace(",10.0,", ",ten,")
    rows[10] = rows[10].replace(",10.0,", ", 10.0 ,")  # white space around a number is fine
    p = tmp_path / "radar.csv.gz"
    with gzip.open(p, "wt") as g:
        g.write(RADAR_HEADER + "\n".join(rows) + "\n")
    small, whole = _both(p)
    assert (
        _error_list(small)
        == _error_list(whole)
        == [("radar.csv.gz", 2701, 2702, "azimuth_deg", "'ten' is not a number")]
    )
    # without the bad cell the text read stores what a plain read stores, chunk by chunk
    rows[2_700] = rows[2_701]
    q = tmp_path / "ok.csv"
    q.write_text(RADAR_HEADER + "\n".join(rows[:2_700] + rows[2_701:]) + "\n")
    sensors = write_sensors_json(make_setup(), tmp_path / "sensors.json")
    small_ok = ingest_recording(sensors, [q], tmp_path / "small", chunk_rows=SMALL)
    assert small_ok.tables == {"radar": 3_999}
    assert_tables_equal(read_table(q, make_setup(), chunk_rows=WHOLE), read_table(q, make_setup(), chunk_rows=7))


def test_rows_with_the_wrong_number_of_cells_in_later_chunks(tmp_path):
    rows = _rows(4_000)
    rows[3_100] += ",extra"
    rows[1_500] = "1.0,RA"
    p = tmp_path / "radar.csv"
    p.write_text(RADAR_HEADER + "\n".join(rows[:1_000]) + "\n\n\n" + "\n".join(rows[1_000:]) + "\n")
    small, whole = _both(p)
    assert _error_list(small) == _error_list(whole)
    assert [(e[1], e[2]) for e in _error_list(small)] == [(1501, 1504), (3101, 3104)]
    assert "has 10 cells, the header has 9" in _error_list(small)[1][4]


def test_table_kind_from_a_row_of_a_later_chunk(tmp_path):
    """An ADS-B/WAM table without nacp or mode3a takes its kind from the first row naming such a sensor, even
    when that row is in a later chunk."""
    n = 2_500
    rows = [f"{1.7e9 + i},{'NOPE' if i < 1_600 else 'WAM'},,46.0,7.0,," for i in range(n)]
    p = tmp_path / "latlon.csv"
    p.write_text("time,sensor,address,lat_deg,lon_deg,flight_level,track\n" + "\n".join(rows) + "\n")
    small, whole = _both(p)
    assert _error_list(small) == _error_list(whole)
    assert small.total == 1_600


def test_parquet_in_row_groups_and_errors_in_later_ones(tmp_path):
    plots = make_radar(np.random.default_rng(5), n=4_000)
    plots.range_m[3_333] = -1.0
    p = tmp_path / "radar.parquet"
    table = pa.table({c: getattr(plots, c) for c in ("time", "sensor", "channel", "range_m", "azimuth_deg")})
    pq.write_table(table, p, row_group_size=700)
    small, whole = _both(p)
    assert (
        _error_list(small)
        == _error_list(whole)
        == [("radar.parquet", 3334, None, "range_m", "-1.0 is not positive; a slant range is > 0")]
    )


def test_a_failing_file_leaves_no_part(tmp_path):
    sensors, files = _recording(tmp_path, "csv")
    bad = tmp_path / "bad.csv"
    bad.write_text(RADAR_HEADER + "\n".join(_rows(1_500)[:1_499] + ["1.0,RA,psr,1,1,,,,"]) + "\n")
    with pytest.raises(RecordingError):
        ingest_recording(sensors, [*files, bad], tmp_path / "out", chunk_rows=SMALL)
    assert not (tmp_path / "out" / MANIFEST).exists()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == []


# --------------------------------------------------------------------------------------------
# Memory: the parser child under an address-space limit whole-file parsing does not fit in
# --------------------------------------------------------------------------------------------


def write_big_radar_csv(path: Path, n: int) -> None:
    """``n`` valid radar plots of two radars, written in pieces (the test's own memory stays small)."""
    piece = 500_000
    with open(path, "wb") as out:
        out.write(RADAR_HEADER.encode())
        for start in range(0, n, piece):
            k = min(piece, n - start)
            i = np.arange(start, start + k)
            table = pa.table(
                {
                    "time": 1.7e9 + i * 0.01,
                    "sensor": np.where(i % 2 == 0, "RA", "RB"),
                    "channel": np.where(i % 2 == 0, "psr", "ssr"),
                    "range_m": 1000.0 + (i % 200_000),
                    "azimuth_deg": (i % 3600) / 10.0,
                    "flight_level": (i % 400).astype(float),
                    "mode3a": np.char.mod("%04o", i % 4096),
                    "address": np.char.mod("%06X", i % (1 << 24)),
                    "track": np.char.mod("T%d", i % 5000),
                }
            )
            pv.write_csv(table, out, write_options=pv.WriteOptions(include_header=False, quoting_style="none"))


def _child(tmp_path: Path, files: list[Path], chunk_rows: int, memory: int) -> dict:
    sensors = write_sensors_json(make_setup(), tmp_path / "sensors.json")
    request = {
        "sensors": str(sensors),
        "files": [str(f) for f in files],
        "settings": {"ingest_chunk_rows": chunk_rows},
        "max_memory_bytes": memory,
        "out_dir": str(tmp_path / f"out-{chunk_rows}"),
    }
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(
        [sys.executable, "-m", "api.parse_upload"], input=json.dumps(request).encode(), capture_output=True, env=env
    )
    lines = [json.loads(x) for x in proc.stdout.decode().splitlines() if x.startswith("{")]
    results = [x for x in lines if "parsing" not in x]
    return results[-1] if results else {"died": proc.returncode, "stderr": proc.stderr.decode()[-2000:]}


MEMORY_LIMIT = 1536 << 20
"""Address space of the parser child in the test: enough for a chunked parse of any length, far less than
parsing 4 M rows whole takes (about 1.2 GiB plus 310 octets a row, some 2.4 GiB)."""


@pytest.mark.slow
def test_parser_child_memory_is_bounded_by_the_chunk(tmp_path):
    n = 4_000_000
    big = tmp_path / "radar.csv"
    write_big_radar_csv(big, n)
    chunked = _child(tmp_path, [big], 100_000, MEMORY_LIMIT)
    assert "ok" in chunked, chunked
    assert chunked["ok"]["tables"] == {"radar": n}
    parts = read_manifest(tmp_path / "out-100000" / MANIFEST)
    assert [p["rows"] for p in parts] == [n]
    assert pq.ParquetFile(tmp_path / "out-100000" / parts[0]["file"]).metadata.num_row_groups == n // 100_000
    # the whole file in one chunk (what the parser did before) does not fit in the same address space
    whole = _child(tmp_path, [big], WHOLE, MEMORY_LIMIT)
    assert "memory_error" in whole or "died" in whole, whole

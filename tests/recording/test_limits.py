"""Per-file limits on tables (decompressed octets, rows), enforced while reading; LimitExceeded errors."""

from __future__ import annotations

import gzip
import pickle

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from recording import read_table
from recording.errors import LimitExceeded, RecordingError
from recording.limits import DEFAULT_LIMITS, Limits

from .test_tables import ADSB_HEADER, RADAR_HEADER, make_setup

ROW = "100,RA,psr,1000,10,,,,\n"


def _bomb(tmp_path, n_rows: int, name="radar.csv.gz"):
    """A gzip CSV far smaller than its text: a header and ``n_rows`` identical rows."""
    p = tmp_path / name
    with gzip.open(p, "wb", compresslevel=9) as g:
        g.write(RADAR_HEADER.encode())
        chunk = (ROW * 10_000).encode()
        for _ in range(n_rows // 10_000):
            g.write(chunk)
        g.write((ROW * (n_rows % 10_000)).encode())
    return p


def test_defaults_are_a_day_of_a_national_network():
    assert DEFAULT_LIMITS == Limits(max_decompressed_bytes=8 << 30, max_rows=200_000_000)
    with pytest.raises(ValueError, match="max_rows must be a positive integer"):
        Limits(max_rows=0)
    with pytest.raises(ValueError, match="max_decompressed_bytes"):
        Limits(max_decompressed_bytes=1.5)


def test_gzip_csv_bomb_stops_at_the_decompressed_limit(tmp_path):
    p = _bomb(tmp_path, 2_000_000)  # 46 MB of text in ~100 kB
    assert p.stat().st_size < 300_000
    limits = Limits(max_decompressed_bytes=4 << 20)
    with pytest.raises(LimitExceeded) as info:
        read_table(p, make_setup(), limits=limits)
    err = info.value
    assert (err.file, err.code, err.limit, err.value) == (
        "radar.csv.gz",
        "limit_exceeded",
        "max_decompressed_bytes",
        4 << 20,
    )
    assert str(err) == (
        "radar.csv.gz: the file decompresses to more than 4194304 octets (4 MiB), the limit "
        "max_decompressed_bytes; split the recording into several files"
    )
    assert err.to_details()["code"] == "limit_exceeded"
    again = pickle.loads(pickle.dumps(err))
    assert isinstance(again, LimitExceeded) and again.limit == "max_decompressed_bytes" and str(again) == str(err)
    assert len(read_table(p, make_setup())) == 2_000_000  # within the default limits it is a valid table


def test_limits_hold_on_the_error_paths_too(tmp_path):
    """A bad cell makes the reader parse the file again as text and scan it for line numbers: those passes
    are limited as well."""
    p = tmp_path / "radar.csv.gz"
    with gzip.open(p, "wb") as g:
        g.write((RADAR_HEADER + "100,RA,psr,abc,10,,,,\n").encode() + ROW.encode() * 300_000)
    with pytest.raises(LimitExceeded):
        read_table(p, make_setup(), limits=Limits(max_decompressed_bytes=1 << 20))
    with pytest.raises(RecordingError) as info:
        read_table(p, make_setup())
    assert (info.value.row, info.value.column) == (1, "range_m")


def test_row_limit_counts_lines(tmp_path):
    p = tmp_path / "radar.csv"
    p.write_text(RADAR_HEADER + ROW * 10)
    assert len(read_table(p, make_setup(), limits=Limits(max_rows=10))) == 10
    with pytest.raises(LimitExceeded) as info:
        read_table(p, make_setup(), limits=Limits(max_rows=9))
    assert info.value.limit == "max_rows" and "more than 9 rows (line breaks after the header)" in info.value.reason
    g = _bomb(tmp_path, 50_000)
    with pytest.raises(LimitExceeded, match="more than 20000 rows"):
        read_table(g, make_setup(), limits=Limits(max_rows=20_000))


def test_plain_csv_larger_than_the_limit_is_refused_before_reading(tmp_path):
    p = tmp_path / "adsb.csv"
    p.write_text(ADSB_HEADER + "100,ADSB,ABCDEF,46,7,,,\n" * 100)
    with pytest.raises(LimitExceeded, match="adsb.csv: the file has more than 1000 octets"):
        read_table(p, make_setup(), limits=Limits(max_decompressed_bytes=1000))


def test_parquet_row_limit_is_checked_from_the_footer(tmp_path):
    n = 1000
    p = tmp_path / "radar.parquet"
    pq.write_table(
        pa.table(
            {
                "time": np.full(n, 100.0),
                "sensor": ["RA"] * n,
                "channel": ["psr"] * n,
                "range_m": np.full(n, 1000.0),
                "azimuth_deg": np.full(n, 10.0),
            }
        ),
        p,
    )
    assert len(read_table(p, make_setup(), limits=Limits(max_rows=n))) == n
    with pytest.raises(LimitExceeded, match="more than 999 rows \\(it declares 1000\\)"):
        read_table(p, make_setup(), limits=Limits(max_rows=n - 1))
    with pytest.raises(LimitExceeded, match="the table decodes to more than 10000 octets"):
        read_table(p, make_setup(), limits=Limits(max_decompressed_bytes=10_000))


def test_parquet_string_bomb_is_measured_before_it_is_expanded(tmp_path):
    """A 100 kB label repeated 2,000 times is one dictionary entry in the file but 200 MB once expanded."""
    n = 2000
    label = "T" * 100_000
    p = tmp_path / "radar.parquet"
    pq.write_table(
        pa.table(
            {
                "time": np.full(n, 100.0),
                "sensor": ["RA"] * n,
                "channel": ["psr"] * n,
                "range_m": np.full(n, 1000.0),
                "azimuth_deg": np.full(n, 10.0),
                "track": pa.array([label] * n).dictionary_encode(),
            }
        ),
        p,
    )
    assert p.stat().st_size < 1 << 20
    with pytest.raises(LimitExceeded) as info:
        read_table(p, make_setup(), limits=Limits(max_decompressed_bytes=50 << 20))
    assert "the table decodes to more than 52428800 octets (50 MiB) (200" in info.value.reason
    t = read_table(p, make_setup(), limits=Limits(max_decompressed_bytes=300 << 20))
    assert t.track[0] == label and len(t) == n


def test_parquet_nested_column_is_refused_before_reading(tmp_path):
    p = tmp_path / "radar.parquet"
    pq.write_table(
        pa.table(
            {"time": [100.0], "sensor": ["RA"], "channel": ["psr"], "range_m": [[1.0, 2.0]], "azimuth_deg": [1.0]}
        ),
        p,
    )
    with pytest.raises(RecordingError) as info:
        read_table(p, make_setup())
    assert info.value.column == "range_m" and "must hold numbers or text" in info.value.reason

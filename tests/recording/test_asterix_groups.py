"""ASTERIX decoded group of data blocks by group (``stream_asterix``, what the upload parser uses): the tables
and the summary of the whole file, whatever the group size, on damaged streams, captures of redundant LANs,
gzip, midnight roll-overs, captures without a date and CAT021 editions chosen over the whole file; and the
upload parser's stored tables the same as the file read whole."""

from __future__ import annotations

import dataclasses
import gzip
from pathlib import Path

import numpy as np
import pytest

from estimator.types import Recording
from recording.asterix import decode, read_asterix_result, stream_asterix, write_asterix
from recording.errors import RecordingError
from tests.recording.test_asterix_decode import MIDNIGHT, _datagrams, _plots, _recording, cat021_records
from tests.recording.test_asterix_stream import _blocks, _damaged_raw
from tests.recording.test_asterix_support import demo_setup, make_pcap, udp_ipv4_frame

GROUPS = [40, 997, 20_000, 1 << 24]
"""Group sizes in octets: below one block (every block a group of its own), a few blocks, many, the file."""


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    rec = _recording(n=600, seed=21)
    d = tmp_path_factory.mktemp("ast")
    return rec, {p.name: p.read_bytes() for p in write_asterix(rec, d, engine="fast", records_per_block=5)}


def _streamed(path: Path, setup, group_octets: int):
    """The tables given to ``emit`` joined per kind, how many were given, and the summary."""
    given: dict[str, list] = {}
    calls = []

    def emit(table) -> None:
        calls.append(len(table))
        given.setdefault(type(table).__name__, []).append(table)

    summary = stream_asterix(path, setup, emit, group_octets=group_octets)
    joined = {k: v[0] if len(v) == 1 else type(v[0]).concat(v) for k, v in given.items()}
    return joined, calls, summary


def _assert_like_the_whole_file(path: Path, setup, group_octets: int) -> int:
    whole = read_asterix_result(path, setup)
    joined, calls, summary = _streamed(path, setup, group_octets)
    assert all(n > 0 for n in calls)  # empty group tables are not given
    expect = {type(t).__name__: t for t in whole.tables()}
    assert joined.keys() == expect.keys()
    for kind, table in expect.items():
        for c in table.columns():
            u, v = getattr(joined[kind], c), getattr(table, c)
            assert u.dtype == v.dtype and np.array_equal(u, v, equal_nan=u.dtype.kind == "f"), (kind, c)
    for f in dataclasses.fields(whole.summary):
        a, b = getattr(summary, f.name), getattr(whole.summary, f.name)
        assert a == b or repr(a) == repr(b), f.name  # repr: nan fields (a period without sector crossings)
    return len(calls)


@pytest.mark.parametrize("group_octets", GROUPS)
def test_a_damaged_stream_of_every_category_decodes_like_the_whole_file(files, tmp_path, group_octets):
    rec, f = files
    path = tmp_path / "x.ast"
    path.write_bytes(_damaged_raw(f))
    calls = _assert_like_the_whole_file(path, rec.setup, group_octets)
    s = read_asterix_result(path, rec.setup).summary
    assert s.skipped_total > 10 and len(s.rotation) >= 1 and {20, 34, 48} <= set(s.records)
    assert calls > {40: 50, 997: 5}.get(group_octets, 0)  # many groups were decoded, not one
    gz = tmp_path / "x.ast.gz"
    gz.write_bytes(gzip.compress(path.read_bytes(), compresslevel=1))
    _assert_like_the_whole_file(gz, rec.setup, group_octets)


@pytest.mark.parametrize("group_octets", GROUPS[:3])
@pytest.mark.parametrize("dated", [True, False])
def test_a_capture_of_redundant_lans_decodes_like_the_whole_file(files, tmp_path, group_octets, dated):
    """Duplicates dropped, capture problems listed, the capture clock's offset (a median over every record)
    and, without a date in sensors.json, the day from the capture's time stamps: the same in groups."""
    rec, f = files
    frames = []
    for k, b in enumerate(_blocks(f["radar.ast"]) + _blocks(f["adsb.ast"]) + _blocks(f["wam.ast"])):
        t = 1796342400.0 + 3600 + 0.01 * k
        frames.append((t, udp_ipv4_frame(b)))
        if k % 9 == 0:
            frames.append((t + 0.001, udp_ipv4_frame(b, src="10.0.0.2")))
        if k % 13 == 0:
            frames.append((t, b"\x00" * 10))
    path = tmp_path / "c.pcap"
    path.write_bytes(make_pcap(frames))
    setup = rec.setup if dated else dataclasses.replace(rec.setup, date=None)
    _assert_like_the_whole_file(path, setup, group_octets)
    s = read_asterix_result(path, setup).summary
    assert s.duplicate_datagrams > 10 and s.capture_clock_offset_s is not None and set(s.records) == {20, 21, 34, 48}


@pytest.mark.parametrize("group_octets", [40, 997, 5000])
def test_midnight_roll_overs_are_resolved_across_groups(tmp_path, group_octets):
    """Two midnights in one file, each inside a group or at a group's border: the day count runs on from
    group to group, and a late record from before midnight keeps its day."""
    setup = demo_setup()
    times = MIDNIGHT + 86400.0 - 30.0 + np.arange(0, 86400.0 + 120, 97.5)  # 23:59:30 on past the next midnight
    rec = Recording(setup=setup, radar=_plots(times))
    path = write_asterix(rec, tmp_path, engine="fast", records_per_block=16, north_markers=False)[0]
    _assert_like_the_whole_file(path, setup, group_octets)
    joined, calls, summary = _streamed(path, setup, group_octets)
    np.testing.assert_allclose(joined["RadarPlots"].time, times, atol=1 / 256)
    assert summary.day_rollovers == 2 and len(calls) > 1

    def rec048(tod_s: float) -> bytes:
        raw = int(round(tod_s * 128))
        return bytes([0xF0, 20, 2]) + raw.to_bytes(3, "big") + bytes([5 << 5]) + (1000).to_bytes(2, "big") + b"\x00\x10"

    tods = [86399.5, 0.2, 86399.9, 0.5, 1.0]
    late = tmp_path / "late.ast"
    late.write_bytes(b"".join(bytes([48]) + (len(r) + 3).to_bytes(2, "big") + r for r in map(rec048, tods)))
    joined, calls, _ = _streamed(late, setup, 1)  # a block, and a group, per record
    assert len(calls) == len(tods)
    np.testing.assert_allclose(
        joined["RadarPlots"].time, MIDNIGHT + np.array([86399.5, 86400.2, 86399.9, 86400.5, 86401.0]), atol=1e-9
    )


def test_the_cat021_edition_is_chosen_over_the_whole_file(tmp_path):
    """Reports in CAT021 0.26, one per block: the edition is chosen on every block together (not on the first
    group), so groups of one block each decode as the file does."""
    from recording.asterix.specs import spec_class

    setup = demo_setup()
    spec, lsb = spec_class(21, "0.26"), 180 / 2**25
    recs = cat021_records(spec, lsb)
    path = tmp_path / "a.ast"
    path.write_bytes(b"".join(spec.create([r]).unparse().to_bytes() for r in recs))
    _assert_like_the_whole_file(path, setup, 1)
    joined, calls, summary = _streamed(path, setup, 1)
    assert summary.editions == {21: "0.26"} and len(calls) == 30 and len(joined["AdsbReports"]) == 30


def test_a_raw_file_without_date_is_an_error_in_groups_too(files, tmp_path):
    rec, f = files
    path = tmp_path / "radar.ast"
    path.write_bytes(f["radar.ast"])
    with pytest.raises(RecordingError) as e:
        stream_asterix(path, dataclasses.replace(rec.setup, date=None), lambda t: None, group_octets=500)
    assert e.value.column == "date" and e.value.file == "radar.ast"
    empty = tmp_path / "empty.ast"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match="no ASTERIX data block"):
        stream_asterix(empty, rec.setup, lambda t: None)
    with pytest.raises(ValueError, match="group_octets"):
        stream_asterix(path, rec.setup, lambda t: None, group_octets=0)


def test_the_upload_parser_stores_the_tables_of_the_whole_file_in_groups(files, tmp_path, monkeypatch):
    """``recording.ingest_recording`` (the upload parser) decodes ASTERIX in groups and stores each group's
    rows as they come: the stored recording equals the files read whole, and its summary the same."""
    from recording import load_recording_with_summary
    from recording.load import ingest_recording
    from recording.sensors import write_sensors_json
    from recording.stored import read_manifest, read_stored

    rec, f = files
    d = tmp_path / "in"
    d.mkdir()
    for name, data in f.items():
        (d / name).write_bytes(data)
    frames = [(MIDNIGHT + 3600.0 + 0.01 * k, udp_ipv4_frame(dg)) for k, dg in enumerate(_datagrams(f["wam.ast"]))]
    (d / "wam.ast").unlink()
    (d / "wam.pcap").write_bytes(make_pcap(frames))
    sensors = write_sensors_json(rec.setup, d / "sensors.json")
    measurements = sorted(p for p in d.iterdir() if p != sensors)
    monkeypatch.setattr(decode, "GROUP_OCTETS", 300)
    out = tmp_path / "stored"
    ingested = ingest_recording(sensors, measurements, out, chunk_rows=7)
    stored = read_stored(rec.setup, [(p["kind"], out / p["file"]) for p in read_manifest(out / "manifest.json")])
    whole, summary = load_recording_with_summary(sensors, measurements)
    assert ingested.tables == whole.table_counts() and set(ingested.tables) == {"radar", "adsb", "wam"}
    for kind in ingested.tables:
        a, b = getattr(stored, kind), getattr(whole, kind)
        for c in b.columns():
            u, v = getattr(a, c), getattr(b, c)
            assert np.array_equal(u, v, equal_nan=v.dtype.kind == "f"), (kind, c)
    assert ingested.summary.to_dict() == summary.to_dict()

"""Whole recordings: load_recording / load_recording_dir, all-or-nothing, routing of binary files."""

from __future__ import annotations

import gzip
import json
import pickle
import sys
import types

import numpy as np
import pytest

from estimator.types import AdsbReports, RadarPlots, Recording, WamReports
from recording import RecordingError, load_recording, load_recording_dir, write_recording, write_table
from recording.errors import MAX_ERRORS, RecordingErrors
from recording.sensors import write_sensors_json

from recording.asterix.summary import AsterixResult, AsterixSummary

from .test_tables import RADAR_HEADER, assert_tables_equal, make_adsb, make_radar, make_setup, make_wam


def _result(path, radar=None, adsb=None, wam=None) -> AsterixResult:
    """What an ASTERIX reader returns for ``path``: the tables and an empty summary."""
    return AsterixResult(
        radar=radar,
        adsb=adsb,
        wam=wam,
        summary=AsterixSummary(file=path.name, container="raw", size=0),
        diagnostics={},
        fields={},
    )


def make_recording(seed: int = 0) -> Recording:
    rng = np.random.default_rng(seed)
    return Recording(setup=make_setup(), radar=make_radar(rng), adsb=make_adsb(rng), wam=make_wam(rng))


def assert_recordings_equal(a: Recording, b: Recording) -> None:
    assert a.setup == b.setup
    for kind in ("radar", "adsb", "wam"):
        x, y = getattr(a, kind), getattr(b, kind)
        assert (x is None) == (y is None), kind
        if x is not None:
            assert_tables_equal(x, y)


@pytest.mark.parametrize("fmt", ["csv", "csv.gz", "parquet"])
def test_write_recording_then_load_dir_round_trip(tmp_path, fmt):
    rec = make_recording()
    paths = write_recording(rec, tmp_path / "rec", fmt)
    suffix = {"csv": ".csv", "csv.gz": ".csv.gz", "parquet": ".parquet"}[fmt]
    assert [p.name for p in paths] == ["sensors.json", f"radar{suffix}", f"adsb{suffix}", f"wam{suffix}"]
    (tmp_path / "rec" / "truth.json").write_text("{}")  # a simulator's extra file is left alone
    (tmp_path / "rec" / ".hidden.csv").write_text("junk")
    back = load_recording_dir(tmp_path / "rec")
    assert_recordings_equal(rec, back)
    assert back.table_counts() == {"radar": 200, "adsb": 150, "wam": 150}


def test_write_recording_skips_absent_tables(tmp_path):
    rec = Recording(setup=make_setup(), adsb=make_adsb(np.random.default_rng(1)))
    paths = write_recording(rec, tmp_path)
    assert [p.name for p in paths] == ["sensors.json", "adsb.csv"]
    back = load_recording(paths[0], paths[1:])
    assert back.radar is None and back.wam is None
    assert_tables_equal(rec.adsb, back.adsb)


def test_mixed_formats_and_concatenation_in_the_given_order(tmp_path):
    rng = np.random.default_rng(2)
    setup = make_setup()
    sensors = write_sensors_json(setup, tmp_path / "sensors.json")
    r1, r2 = make_radar(rng, 50), make_radar(rng, 70)
    a = make_adsb(rng)
    w = make_wam(rng)
    files = [
        write_table(r1, tmp_path / "r1.csv"),
        write_table(a, tmp_path / "a.parquet", "parquet"),
        write_table(r2, tmp_path / "r2.csv.gz", "csv.gz"),
        write_table(w, tmp_path / "w.csv"),
    ]
    rec = load_recording(sensors, files)
    assert_tables_equal(RadarPlots.concat([r1, r2]), rec.radar)
    assert_tables_equal(a, rec.adsb)
    assert_tables_equal(w, rec.wam)
    rec = load_recording(str(sensors), [str(files[2]), str(files[0])])  # str paths work too
    assert_tables_equal(RadarPlots.concat([r2, r1]), rec.radar)
    assert rec.adsb is None and rec.wam is None


def test_all_or_nothing_one_good_one_bad(tmp_path):
    rec = make_recording(3)
    paths = write_recording(rec, tmp_path)
    bad = tmp_path / "more_radar.csv"
    bad.write_text(RADAR_HEADER + "100,RA,psr,1000,10,,,,\n101,RA,psr,1000,400,,,,\n")
    with pytest.raises(RecordingError) as info:
        load_recording(paths[0], paths[1:] + [bad])
    err = info.value
    assert not isinstance(err, RecordingErrors)
    assert (err.file, err.row, err.line, err.column) == ("more_radar.csv", 2, 3, "azimuth_deg")


def test_errors_of_several_files_are_reported_together(tmp_path):
    paths = write_recording(make_recording(4), tmp_path)
    bad1 = tmp_path / "bad1.csv"
    bad1.write_text(RADAR_HEADER + "".join(f"{100 + i},RA,psr,-1,10,,,,\n" for i in range(30)))
    bad2 = tmp_path / "bad2.csv"
    bad2.write_text("time,sensor,address,lat_deg,lon_deg,nacp\n1,ADSB,,1,1,\n")
    with pytest.raises(RecordingErrors) as info:
        load_recording(paths[0], [bad1, paths[1], bad2])
    err = info.value
    assert err.total == 31
    assert len(err.errors) == MAX_ERRORS
    assert {e.file for e in err.errors} == {"bad1.csv", "bad2.csv"}  # each failing file is represented
    assert err.errors[-1].file == "bad2.csv" and err.errors[-1].column == "address"
    assert "31 problems in bad1.csv, bad2.csv" in str(err)
    again = pickle.loads(pickle.dumps(err))  # errors cross process boundaries (Celery)
    assert isinstance(again, RecordingErrors) and again.to_details() == err.to_details() and str(again) == str(err)


def test_bad_sensors_json_stops_before_the_tables(tmp_path):
    paths = write_recording(make_recording(5), tmp_path)
    doc = json.loads(paths[0].read_text())
    doc["sensors"][0]["rotaton_period_s"] = 4
    paths[0].write_text(json.dumps(doc))
    with pytest.raises(RecordingError) as info:
        load_recording(paths[0], paths[1:])
    assert info.value.file == "sensors.json" and info.value.column == "sensors[0].rotaton_period_s"


def test_missing_files(tmp_path):
    paths = write_recording(make_recording(6), tmp_path / "r")
    with pytest.raises(RecordingError) as info:
        load_recording(paths[0], [tmp_path / "nope.csv"])
    assert info.value.file == "nope.csv" and "not found" in info.value.reason
    with pytest.raises(RecordingError, match="no measurement files"):
        load_recording(paths[0], [])
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecordingError) as info:
        load_recording_dir(tmp_path / "empty")
    assert info.value.file == "sensors.json"
    write_sensors_json(make_setup(), tmp_path / "empty" / "sensors.json")
    with pytest.raises(RecordingError, match="no measurement files"):
        load_recording_dir(tmp_path / "empty")


# --------------------------------------------------------------------------------------------
# Binary surveillance files go to recording.asterix.read_asterix
# --------------------------------------------------------------------------------------------


def test_asterix_files_unavailable_reader_is_a_recording_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "recording.asterix", None)  # as if the package were not installed
    sensors = write_sensors_json(make_setup(), tmp_path / "sensors.json")
    f = tmp_path / "capture.pcap"
    f.write_bytes(bytes.fromhex("d4c3b2a1020004000000000000000000"))
    with pytest.raises(RecordingError) as info:
        load_recording(sensors, [f])
    assert info.value.file == "capture.pcap" and "ASTERIX input is not available" in info.value.reason


def test_asterix_routing_by_suffix_and_by_content(tmp_path, monkeypatch):
    """Binary files reach the ASTERIX reader (replaced here by one that records its calls); tables do not."""
    rng = np.random.default_rng(8)
    radar, wam = make_radar(rng, 20), make_wam(rng, 10)
    calls = []

    def read_asterix_result(path, setup, limits):
        calls.append(path.name)
        return _result(path, radar=radar, wam=wam)

    module = types.ModuleType("recording.asterix")
    module.read_asterix_result = read_asterix_result
    monkeypatch.setitem(sys.modules, "recording.asterix", module)
    sensors = write_sensors_json(make_setup(), tmp_path / "sensors.json")
    named = tmp_path / "feed.ast"
    named.write_text("time,sensor\n")  # the suffix decides, even for text
    unnamed = tmp_path / "feed.dat"
    unnamed.write_bytes(bytes([48, 0, 12, 0xFD, 0xF7, 2, 20, 1, 0, 0, 0, 0]))  # CAT048 block, no known suffix
    gz_pcap = tmp_path / "cap.pcap.gz"
    gz_pcap.write_bytes(gzip.compress(b"\xd4\xc3\xb2\xa1"))
    table = write_table(make_radar(rng, 5), tmp_path / "plots.csv")
    rec = load_recording(sensors, [named, table, unnamed, gz_pcap])
    assert calls == ["feed.ast", "feed.dat", "cap.pcap.gz"]
    assert len(rec.radar) == 20 + 5 + 20 + 20 and len(rec.wam) == 30 and rec.adsb is None
    assert isinstance(rec.wam, WamReports) and isinstance(rec.radar, RadarPlots)
    assert np.array_equal(rec.radar.time[:20], radar.time)

    module.read_asterix_result = lambda path, setup, limits: (_ for _ in ()).throw(
        RecordingError(path.name, "unknown category 99", offset=40)
    )
    with pytest.raises(RecordingError) as info:
        load_recording(sensors, [named])
    assert (info.value.file, info.value.offset) == ("feed.ast", 40)
    assert str(info.value) == "feed.ast, offset 40: unknown category 99"


def test_load_dir_picks_up_asterix_files(tmp_path, monkeypatch):
    module = types.ModuleType("recording.asterix")
    seen = []
    module.read_asterix_result = lambda path, setup, limits: (
        seen.append(path.name) or _result(path, adsb=make_adsb(np.random.default_rng(0), 3))
    )
    monkeypatch.setitem(sys.modules, "recording.asterix", module)
    write_sensors_json(make_setup(), tmp_path / "sensors.json")
    (tmp_path / "b.raw").write_bytes(b"\x15\x00\x03")
    (tmp_path / "a.pcapng").write_bytes(b"\x0a\x0d\x0d\x0a")
    (tmp_path / "notes.txt").write_text("not a table")
    rec = load_recording_dir(tmp_path)
    assert seen == ["a.pcapng", "b.raw"] and isinstance(rec.adsb, AdsbReports) and len(rec.adsb) == 6


# --------------------------------------------------------------------------------------------
# Ingest summary: what was read, kept and dropped, and warnings that point at sensors.json
# --------------------------------------------------------------------------------------------


def test_wrong_sic_of_one_radar_is_named_in_the_summary(tmp_path):
    """RB's plots carry SAC/SIC 20/2; sensors.json says 20/9. They are dropped, and the summary says so: RB
    has no data, and 20/2 is a SAC/SIC no sensor claims, with its record counts."""
    from dataclasses import replace

    from recording import load_recording_with_summary, write_sensors_json
    from recording.asterix import read_asterix_result, write_asterix
    from tests.recording.test_asterix_decode import _recording

    rec = _recording(n=300, seed=4)
    paths = {p.name: p for p in write_asterix(rec, tmp_path / "ast", engine="fast")}
    csv = write_table(rec.wam, tmp_path / "wam.csv")
    rb = rec.setup.radars[1]
    n_rb = int(np.count_nonzero(rec.radar.sensor == "RB"))
    wrong = replace(rec.setup, radars=(rec.setup.radars[0], replace(rb, sic=9)))
    sensors = write_sensors_json(wrong, tmp_path / "sensors.json")
    loaded, summary = load_recording_with_summary(sensors, [paths["radar.ast"], paths["adsb.ast"], csv])
    assert set(loaded.radar.sensor.tolist()) == {"RA"} and len(loaded.radar) == len(rec.radar) - n_rb > 0

    doc = json.loads(json.dumps(summary.to_dict()))  # JSON-serialisable
    radar_file, adsb_file, wam_file = doc["files"]
    assert radar_file["file"] == "radar.ast" and radar_file["format"] == "asterix raw"
    assert radar_file["rows_kept"] == len(loaded.radar)
    assert radar_file["skipped"]["records dropped: CAT048 SAC/SIC 20/2 names no sensor of sensors.json"] == n_rb
    markers = radar_file["skipped"]["records dropped: CAT034 SAC/SIC 20/2 names no sensor of sensors.json"]
    assert markers > 0
    decoded = read_asterix_result(paths["radar.ast"], rec.setup).summary.records  # with the right SIC
    assert decoded[48] == len(rec.radar) and radar_file["records_read"] == decoded[48] + decoded[34]
    assert adsb_file == {
        "file": "adsb.ast",
        "format": "asterix raw",
        "records_read": len(rec.adsb),
        "rows_kept": len(rec.adsb),
        "skipped": {},
    }
    assert wam_file == {
        "file": "wam.csv",
        "format": "csv",
        "records_read": len(rec.wam),
        "rows_kept": len(rec.wam),
        "skipped": {},
    }

    by_kind = {}
    for w in doc["warnings"]:
        by_kind.setdefault(w["kind"], []).append(w)
    (silent,) = by_kind["sensor_without_data"]
    assert (silent["sensor"], silent["sensor_kind"], silent["sac"], silent["sic"]) == ("RB", "radar", 20, 9)
    assert "radar sensor 'RB', SAC/SIC 20/9 has no data in any file" in silent["message"]
    assert (
        f"records of SAC/SIC that no sensor claims: 20/2 ({n_rb} CAT048 and {markers} CAT034 records)"
        in silent["message"]
    )
    stray = {(w["category"], w["sac"], w["sic"]): w for w in by_kind["unmatched_sac_sic"]}
    assert set(stray) == {(48, 20, 2), (34, 20, 2)}
    assert stray[(48, 20, 2)]["records"] == n_rb and stray[(48, 20, 2)]["files"] == ["radar.ast"]
    assert stray[(34, 20, 2)]["records"] == markers
    assert 'add a radar sensor with "sac": 20, "sic": 2' in stray[(48, 20, 2)]["message"]
    assert set(by_kind) == {"sensor_without_data", "unmatched_sac_sic"}
    text = summary.describe()
    assert "radar.ast (asterix raw)" in text and "warning: radar sensor 'RB'" in text


def test_summary_of_a_clean_recording_has_no_warnings_but_names_missing_channels(tmp_path):
    from recording import load_recording_dir_with_summary

    rec = make_recording(9)
    write_recording(rec, tmp_path, "csv.gz")
    loaded, summary = load_recording_dir_with_summary(tmp_path)
    assert [f.to_dict() for f in summary.files] == [
        {"file": f"{k}.csv.gz", "format": "csv.gz", "records_read": n, "rows_kept": n, "skipped": {}}
        for k, n in sorted(rec.table_counts().items())
    ]
    assert summary.warnings == []
    # drop every PSR plot of RA and the WAM2 reports: the summary names the channel and the sensor
    keep = ~((rec.radar.sensor == "RA") & (rec.radar.channel == "psr"))
    write_table(rec.radar.take(keep), tmp_path / "radar.csv.gz", "csv.gz")
    write_table(rec.wam.take(rec.wam.sensor == "WAM"), tmp_path / "wam.csv.gz", "csv.gz")
    _, summary = load_recording_dir_with_summary(tmp_path)
    assert [(w["kind"], w["sensor"], w.get("channel")) for w in summary.warnings] == [
        ("sensor_without_data", "WAM2", None),
        ("channel_without_data", "RA", "psr"),
    ]
    assert summary.warnings[0]["message"] == "WAM sensor 'WAM2' has no data in any file"


def test_heights_and_atmosphere_round_trip_through_a_recording(tmp_path):
    from dataclasses import replace

    from estimator.types import Atmosphere

    rec = make_recording(10)
    rng = np.random.default_rng(10)
    rec = replace(
        rec,
        setup=replace(
            rec.setup, atmosphere=Atmosphere(qnh_hpa=998.5, temperature_deviation_k=7.0), geoid_undulation_m=48.25
        ),
        adsb=rec.adsb.replace(geometric_height_m=rng.uniform(0, 12000, len(rec.adsb))),
        wam=rec.wam.replace(geometric_height_m=np.where(rng.random(len(rec.wam)) < 0.5, 900.0, np.nan)),
    )
    for fmt in ("csv", "parquet"):
        write_recording(rec, tmp_path / fmt, fmt)
        back = load_recording_dir(tmp_path / fmt)
        assert_recordings_equal(rec, back)
        assert back.setup.geoid_undulation_m == 48.25 and back.setup.atmosphere.qnh_hpa == 998.5


@pytest.mark.parametrize("name", ["Łódź", "Zürich–Kloten 雷达", "plots \u202e"])
def test_file_names_beyond_latin_1(tmp_path, name):
    rec = make_recording(11)
    d = tmp_path / name
    d.mkdir()
    write_sensors_json(rec.setup, d / "sensors.json")
    files = [
        write_table(rec.radar, d / f"{name}.csv"),
        write_table(rec.adsb, d / f"{name}.parquet", "parquet"),
        write_table(rec.wam, d / f"{name}.csv.gz", "csv.gz"),
    ]
    back = load_recording(d / "sensors.json", files)
    assert_recordings_equal(rec, back)
    assert_recordings_equal(rec, load_recording_dir(d))
    bad = d / f"{name}-bad.csv"
    bad.write_text(RADAR_HEADER + "100,RA,psr,1000,400,,,,\n")
    with pytest.raises(RecordingError) as info:
        load_recording(d / "sensors.json", [bad])
    assert info.value.file == f"{name}-bad.csv" and str(info.value).startswith(f"{name}-bad.csv, row 1")


def test_asterix_and_non_utf8_file_names(tmp_path):
    import os

    from recording.asterix import write_asterix
    from tests.recording.test_asterix_decode import _recording

    rec = _recording(n=50, seed=2)
    (src,) = [p for p in write_asterix(rec, tmp_path / "w", engine="fast") if p.name == "adsb.ast"]
    sensors = write_sensors_json(rec.setup, tmp_path / "sensors.json")
    ast = tmp_path / "Łódź.ast.gz"
    ast.write_bytes(gzip.compress(src.read_bytes()))
    assert len(load_recording(sensors, [ast]).adsb) == len(rec.adsb)
    raw = tmp_path / os.fsdecode(b"radar-\xff\xfe.csv")  # not valid UTF-8: the OS takes it, so must we
    write_table(make_radar(np.random.default_rng(1), 20), tmp_path / "plain.csv")
    raw.write_bytes((tmp_path / "plain.csv").read_bytes())
    setup = make_setup()
    s2 = write_sensors_json(setup, tmp_path / "s2" / "sensors.json")
    assert len(load_recording(s2, [raw]).radar) == 20
    pq_path = tmp_path / os.fsdecode(b"adsb-\xff.parquet")
    write_table(make_adsb(np.random.default_rng(1), 20), tmp_path / "plain.parquet", "parquet")
    pq_path.write_bytes((tmp_path / "plain.parquet").read_bytes())
    assert len(load_recording(s2, [pq_path]).adsb) == 20

"""An upload is checked and stored chunk by chunk (``ATCBIAS_INGEST_CHUNK_ROWS``): the stored tables are what
the contract parser reads from the uploaded files, the worker reads them (and the uploaded files of a
recording stored before them), and an error in a later chunk names the row of the file."""

from __future__ import annotations

import numpy as np

from tests.recording.test_tables import assert_tables_equal
from tests.service.conftest import multipart, recording_files


def test_upload_stores_checked_tables_the_worker_reads(make_service, full_dir):
    import recording
    from atcbias.storage import open_storage
    from worker.jobs import load_recording
    from worker.runtime import Runtime

    svc = make_service(ingest_chunk_rows="1000")
    svc.serve()
    sensors, files = recording_files(full_dir)
    expected = recording.load_recording(sensors, files)
    with svc.client(svc.key()) as c:
        up = c.post("/recordings", files=multipart(sensors, files))
        assert up.status_code == 201, up.text
        rid = up.json()["id"]
        assert up.json()["tables"] == expected.table_counts()
    settings = svc.settings
    rt = Runtime(settings=settings, storage=open_storage(settings))
    prefix = f"recordings/{rid}"
    manifest = f"{prefix}/tables/manifest.json"
    assert rt.storage.exists(manifest)
    parts = recording.read_manifest(rt.storage.local_path(manifest, rt.cache_dir))
    assert [p["source"] for p in parts] == [f.name for f in files]
    assert sum(p["rows"] for p in parts) == sum(expected.table_counts().values())

    stored = load_recording(rt, recording_id=rid)
    for kind in ("radar", "adsb", "wam"):
        assert_tables_equal(getattr(expected, kind), getattr(stored, kind))
    assert stored.setup == expected.setup

    # a recording stored before the tables were (no manifest): the uploaded files are parsed again
    rt.storage.delete_prefix(f"{prefix}/tables")
    assert not rt.storage.exists(manifest)
    again = load_recording(rt, recording_id=rid)
    for kind in ("radar", "adsb", "wam"):
        assert_tables_equal(getattr(expected, kind), getattr(again, kind))


def test_error_in_a_later_chunk_names_the_row_of_the_file(make_service, small_dir, tmp_path):
    svc = make_service(ingest_chunk_rows="1000")
    svc.serve()
    sensors, files = recording_files(small_dir)
    radar = next(f for f in files if f.name.startswith("radar"))
    lines = radar.read_text().splitlines()
    assert len(lines) > 3000
    header = lines[0].split(",")
    cells = lines[2500].split(",")
    cells[header.index("azimuth_deg")] = "361"
    lines[2500] = ",".join(cells)
    bad = tmp_path / "radar.csv"
    bad.write_text("\n".join(lines) + "\n")
    with svc.client(svc.key()) as c:
        up = c.post("/recordings", files=multipart(sensors, [bad]))
    assert up.status_code == 422, up.text
    body = up.json()["error"]
    assert "radar.csv" in body["message"] and "row 2500" in body["message"], body
    details = body["details"]
    assert (details.get("row"), details.get("line"), details.get("column")) == (2500, 2501, "azimuth_deg"), details
    assert np.isfinite(float(cells[header.index("range_m")]))

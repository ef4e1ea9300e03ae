"""Hostile and unlucky input against the API in-process (embedded default, no worker): every probe of the
"hostile input and faults" review answers as the contract says — a 4xx or 503 in the error shape, never a 500,
nothing stored for a refused upload, memory bounded whatever an upload expands to."""

from __future__ import annotations

import gzip
import io
import json
import os
import time
import tracemalloc
import zlib
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, update

from api.app import create_app
from api.errors import json_safe_details
from api.upload_check import measure_file
from api.uploads import extended_filename, sweep_staging
from atcbias.db import access
from atcbias.db.engine import session_scope
from atcbias.db.models import Job
from tests.service.conftest import multipart, recording_files
from tests.service.test_api import (
    _assert_nothing_stored,
    assert_error,
    auth,
    make_settings,
    new_key,
    stored_files,
    upload,
)


@pytest.fixture
def settings(tmp_path):
    return make_settings(tmp_path)


@pytest.fixture
def client(settings):
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


def job_count(settings) -> int:
    with session_scope(settings.effective_database_url) as s:
        return s.scalar(select(func.count()).select_from(Job))


# --------------------------------------------------------------------------------------------------
# Request bodies and query parameters


@pytest.mark.parametrize(
    "raw",
    [
        '{"gate": NaN}',
        '{"gate": Infinity}',
        '{"gate": -Infinity}',
        '{"gate": 1e400}',
        '{"iterations": 1e400}',
        '{"nested": {"deep": [1, NaN]}}',
    ],
)
def test_non_finite_option_values_are_422_with_an_encodable_body(client, settings, small_dir, raw):
    key = new_key(settings)
    rec = upload(client, key, small_dir).json()
    body = f'{{"recording_id": "{rec["id"]}", "options": {raw}}}'
    r = client.post("/jobs", content=body, headers={**auth(key), "Content-Type": "application/json"})
    err = assert_error(r, 422, "invalid_request")  # r.json() parsed: the body is valid JSON
    assert "body.options." in err["message"] and "finite" in err["message"], err
    json.loads(r.text, parse_constant=lambda c: pytest.fail(f"{c} in the response body"))  # strict JSON
    without_type = client.post("/jobs", content=body, headers=auth(key))  # FastAPI reads such a body as JSON too
    assert_error(without_type, 422, "invalid_request")
    assert job_count(settings) == 0


def test_huge_integers_and_deep_nesting_are_422(client, settings):
    key = new_key(settings)
    headers = {**auth(key), "Content-Type": "application/json"}
    big = '{"recording_id": "x", "options": {"iterations": %s}}' % ("9" * 5000)
    assert_error(client.post("/jobs", content=big, headers=headers), 422, "invalid_request")
    deep = '{"recording_id": "x", "options": {"a": ' + "[" * 200_000 + "]" * 200_000 + "}}"
    err = assert_error(client.post("/jobs", content=deep, headers=headers), 422, "invalid_request")
    assert "nested deeper" in err["message"]
    huge = b'{"recording_id": "' + b"x" * (2 * 1024 * 1024) + b'"}'
    assert_error(client.post("/jobs", content=huge, headers=headers), 413, "upload_too_large")


def test_error_details_are_always_encodable():
    details = json_safe_details(
        {"a": float("nan"), "b": [float("inf"), -float("inf")], "c": 10**400, "d": "x" * 10_000, "e": {"f": object()}}
    )
    text = json.dumps(details, allow_nan=False)
    assert details["a"] == "nan" and details["b"] == ["inf", "-inf"]
    assert "digits" in details["c"] and len(details["d"]) < 1000 and len(text) < 2000


@pytest.mark.parametrize("path", ["/recordings", "/jobs"])
@pytest.mark.parametrize("offset,status", [(2**63, 422), (2**64, 422), (10**30, 422), (1_000_000_000, 200)])
def test_offsets_are_bounded(client, settings, path, offset, status):
    key = new_key(settings)
    r = client.get(path, params={"offset": offset}, headers=auth(key))
    if status == 200:
        assert r.status_code == 200 and r.json() == [], r.text
    else:
        assert_error(r, 422, "invalid_request")


# --------------------------------------------------------------------------------------------------
# The database away: 503, never 500


def closed_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # nothing listens there once the socket is closed


def test_every_keyed_call_is_503_while_the_database_is_down(tmp_path, small_dir):
    port = closed_port()
    settings = make_settings(
        tmp_path, database_url=f"postgresql+psycopg://nobody@127.0.0.1:{port}/gone", auto_migrate=False
    )
    key = "atc_" + "0" * 32 + "_secret"
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        calls = [
            c.get("/recordings", headers=auth(key)),
            c.get("/jobs", headers=auth(key)),
            c.get("/jobs/abc", headers=auth(key)),
            c.get("/jobs/abc/report", headers=auth(key)),
            c.post("/jobs", json={"recording_id": "x"}, headers=auth(key)),
            c.delete("/recordings/abc", headers=auth(key)),
            c.post("/recordings", files=multipart(*recording_files(small_dir)), headers=auth(key)),
        ]
        from api.openapi import ROUTE_ERRORS

        for (method, template), errors in ROUTE_ERRORS.items():  # every keyed route, as its document says
            if 401 not in errors or (method, template) == ("post", "/recordings"):
                continue
            assert "database_unavailable" in errors[503], (method, template)
            path = template.format(recording_id="0" * 32, job_id="1" * 32, table="radar", sensor="RA")
            body = {"json": {"recording_id": "0" * 32}} if method == "post" else {}
            calls.append(c.request(method.upper(), path, headers=auth(key), **body))
        assert len(calls) >= 18
        for r in calls:
            assert_error(r, 503, "database_unavailable")
            assert r.headers["Retry-After"]
        health = c.get("/healthz")
    err = assert_error(health, 503, "service_unavailable")
    assert err["details"]["database"] == "down" and err["details"]["storage"] == "ok"
    assert str(port) not in health.text and "127.0.0.1" not in health.text and "psycopg" not in health.text


def test_healthz_gives_status_words_only(tmp_path):
    settings = make_settings(tmp_path, broker_url="redis://127.0.0.1:9/0", result_backend="redis://127.0.0.1:9/0")
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        r = c.get("/healthz")
    err = assert_error(r, 503, "service_unavailable")
    assert err["details"] == {
        "database": "ok",
        "broker": "down",
        "storage": "ok",
        "workers": "idle",
        "workers_alive": 0,
        "oldest_queued_s": None,
    }
    assert "127.0.0.1" not in r.text and ":9" not in r.text and "Error" not in r.text


def test_healthz_reports_workers_and_the_oldest_queued_job(tmp_path, small_dir):
    settings = make_settings(tmp_path, stale_after_s=30)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        key = new_key(settings)
        assert c.get("/healthz").json()["workers"] == "idle"
        rec = upload(c, key, small_dir).json()
        job = c.post("/jobs", json={"recording_id": rec["id"]}, headers=auth(key)).json()
        fresh = c.get("/healthz").json()
        assert fresh["workers"] == "ok" and 0 <= fresh["oldest_queued_s"] < 30
        from datetime import timedelta

        from atcbias.db.models import utcnow

        with session_scope(settings.effective_database_url) as s:  # nobody took it for two minutes
            past = utcnow() - timedelta(seconds=120)
            s.execute(update(Job).where(Job.id == job["id"]).values(created_at=past, heartbeat_at=past))
        err = assert_error(c.get("/healthz"), 503, "service_unavailable")
        assert err["details"]["workers"] == "down" and err["details"]["oldest_queued_s"] >= 119
        assert "workers" in err["message"]


def test_healthz_tells_a_dead_worker_from_an_idle_one(tmp_path):
    from datetime import timedelta

    from atcbias.db.models import WorkerBeat, utcnow

    settings = make_settings(tmp_path, stale_after_s=30, sweep_interval_s=1)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        with session_scope(settings.effective_database_url) as s:
            access.beat_worker(s, name="host-a:101")
        alive = c.get("/healthz")
        assert alive.status_code == 200 and alive.json()["workers"] == "idle" and alive.json()["workers_alive"] == 1
        with session_scope(settings.effective_database_url) as s:  # killed: its sign of life stopped a minute ago
            s.execute(update(WorkerBeat).values(seen_at=utcnow() - timedelta(seconds=60)))
        dead = c.get("/healthz")
        assert dead.status_code == 200 and dead.json()["workers"] == "none" and dead.json()["workers_alive"] == 0
        with session_scope(settings.effective_database_url) as s:  # a worker that stops cleanly unregisters
            access.forget_worker(s, name="host-a:101")
        assert c.get("/healthz").json()["workers"] == "idle"


# --------------------------------------------------------------------------------------------------
# File names


def _raw_upload(sensors: bytes, radar: bytes, disposition: bytes) -> tuple[bytes, str]:
    boundary = "rawb0undary"
    body = (
        (
            f'--{boundary}\r\nContent-Disposition: form-data; name="sensors"; filename="sensors.json"\r\n'
            "Content-Type: application/json\r\n\r\n"
        ).encode()
        + sensors
        + b"\r\n"
    )
    body += f"--{boundary}\r\n".encode() + b"Content-Disposition: " + disposition + b"\r\n"
    body += b"Content-Type: text/csv\r\n\r\n" + radar + f"\r\n--{boundary}--\r\n".encode()
    return body, f"multipart/form-data; boundary={boundary}"


@pytest.mark.parametrize(
    "disposition",
    [
        'form-data; name="files"; filename="Łódź.csv"'.encode(),  # raw UTF-8, as browsers and httpx send it
        b'form-data; name="files"; filename="lodz.csv"; filename*=UTF-8\'\'%C5%81%C3%B3d%C5%BA.csv',  # RFC 5987
    ],
)
def test_non_latin1_file_names(client, settings, small_dir, disposition):
    key = new_key(settings)
    body, ctype = _raw_upload(
        (small_dir / "sensors.json").read_bytes(), (small_dir / "radar.csv").read_bytes(), disposition
    )
    r = client.post("/recordings", content=body, headers={**auth(key), "Content-Type": ctype})
    assert r.status_code == 201, r.text
    assert [f["name"] for f in r.json()["files"]] == ["Łódź.csv"]
    assert [p.name for p in stored_files(settings) if p.suffix == ".csv"] == ["__d_.csv"]


def test_httpx_upload_with_a_polish_name(client, settings, small_dir):
    key = new_key(settings)
    parts = [
        ("sensors", ("sensors.json", (small_dir / "sensors.json").read_bytes(), "application/json")),
        ("files", ("Łódź.csv", (small_dir / "radar.csv").read_bytes(), "text/csv")),
    ]
    r = client.post("/recordings", files=parts, headers=auth(key))
    assert r.status_code == 201, r.text
    assert r.json()["files"][0]["name"] == "Łódź.csv"


def test_extended_filename_parsing():
    assert extended_filename("form-data; name=\"f\"; filename*=UTF-8''%C5%81%C3%B3d%C5%BA.csv") == "Łódź.csv"
    assert extended_filename("form-data; name=\"f\"; filename*=iso-8859-1'en'%E9t%E9.csv") == "été.csv"
    assert extended_filename('form-data; name="f"; filename="a.csv"') is None
    from api.errors import ApiError

    for bad in (
        "form-data; filename*=%C5.csv",
        "form-data; filename*=UTF-8''%C5.csv",
        "form-data; filename*=nonsense-charset''a.csv",
    ):
        with pytest.raises(ApiError):
            extended_filename(bad)


# --------------------------------------------------------------------------------------------------
# Decompressed size: a gzip bomb never grows the API process by its expansion


def gzip_bomb(path: Path, expanded: int, line: bytes = b"") -> Path:
    """A gzip file of identical 1 MiB members expanding to ``expanded`` octets (``line`` first, e.g. a CSV
    header): a few kB on disk, made in milliseconds."""
    member = gzip.compress(b"0" * (1 << 20), compresslevel=9)
    with open(path, "wb") as fh:
        if line:
            fh.write(gzip.compress(line))
        for _ in range(expanded >> 20):
            fh.write(member)
    return path


def test_precheck_memory_is_bounded_on_a_1_gb_expansion(tmp_path):
    bomb = gzip_bomb(tmp_path / "radar.csv.gz", 1 << 30)
    assert bomb.stat().st_size < 3 << 20
    tracemalloc.start()
    try:
        from api.errors import ApiError

        with pytest.raises(ApiError) as exc:
            measure_file(bomb, "radar.csv.gz", max_bytes=900 << 20, max_rows=10**9)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert exc.value.status == 413 and exc.value.details["file"] == "radar.csv.gz"
    assert peak < 24 << 20, f"{peak / 2**20:.1f} MiB while inflating 1 GiB"
    m = measure_file(bomb, "radar.csv.gz", max_bytes=2 << 30, max_rows=10**9)
    assert m.bytes == 1 << 30


def test_gzip_bomb_upload_is_413_naming_file_and_limit(tmp_path, small_dir):
    settings = make_settings(tmp_path, max_decompressed_bytes=64 << 20)
    header = (small_dir / "radar.csv").read_bytes().split(b"\n", 1)[0] + b"\n"
    bomb = gzip_bomb(tmp_path / "radar.csv.gz", 1 << 30, header)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        key = new_key(settings)
        parts = [
            ("sensors", ("sensors.json", (small_dir / "sensors.json").read_bytes(), "application/json")),
            ("files", ("radar.csv.gz", bomb.read_bytes(), "application/gzip")),
        ]
        t0 = time.monotonic()
        err = assert_error(c.post("/recordings", files=parts, headers=auth(key)), 413, "upload_too_large")
        assert time.monotonic() - t0 < 30
    assert err["details"] == {"file": "radar.csv.gz", "limit": "ATCBIAS_MAX_DECOMPRESSED_BYTES", "max": 64 << 20}
    assert "radar.csv.gz" in err["message"]
    _assert_nothing_stored(settings)


def test_row_and_upload_total_limits(tmp_path, small_dir):
    radar = (small_dir / "radar.csv").read_bytes()
    rows = radar.count(b"\n")
    sensors = ("sensors", ("sensors.json", (small_dir / "sensors.json").read_bytes(), "application/json"))
    settings = make_settings(tmp_path, max_rows_per_file=rows - 10, max_upload_decompressed_bytes=len(radar) * 3 // 4)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        key = new_key(settings)
        err = assert_error(
            c.post("/recordings", files=[sensors, ("files", ("radar.csv", radar, "text/csv"))], headers=auth(key)),
            413,
            "upload_too_large",
        )
        assert err["details"]["limit"] == "ATCBIAS_MAX_ROWS_PER_FILE"
        lines = radar.split(b"\n")
        first, second = b"\n".join(lines[: rows // 2]) + b"\n", b"\n".join(lines[:1] + lines[rows // 2 :])
        two = [
            sensors,
            ("files", ("a.csv", first, "text/csv")),
            ("files", ("b.csv.gz", gzip.compress(second), "application/gzip")),
        ]
        err = assert_error(c.post("/recordings", files=two, headers=auth(key)), 413, "upload_too_large")
        assert err["details"]["limit"] == "ATCBIAS_MAX_UPLOAD_DECOMPRESSED_BYTES" and "the upload" in err["message"]
    _assert_nothing_stored(settings)


def test_a_parse_beyond_the_memory_limit_is_413_and_the_api_does_not_grow(tmp_path, small_dir):
    """A valid-looking 300 MB CSV (2 MB gzip) read in one chunk of rows: the child parser runs out of its 700 MB
    and the upload is refused; the API process itself holds none of it. (In chunks of the default 250,000 rows
    only the list of its row errors grows, which ends near the limit on one machine and beyond it on another.)"""
    lines = (small_dir / "radar.csv").read_bytes().splitlines(keepends=True)
    block = b"".join(lines[1:201]) * 128
    c = zlib.compressobj(6, zlib.DEFLATED, 31)
    path = tmp_path / "radar.csv.gz"
    with open(path, "wb") as fh:
        fh.write(c.compress(lines[0]))
        for _ in range((300 << 20) // len(block)):
            fh.write(c.compress(block))
        fh.write(c.flush())
    settings = make_settings(tmp_path, validation_max_memory_bytes=700 << 20, ingest_chunk_rows=10_000_000)
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        key = new_key(settings)
        parts = [
            ("sensors", ("sensors.json", (small_dir / "sensors.json").read_bytes(), "application/json")),
            ("files", ("radar.csv.gz", path.read_bytes(), "application/gzip")),
        ]
        before = rss_kb()
        err = assert_error(client.post("/recordings", files=parts, headers=auth(key)), 413, "upload_too_large")
        grew = rss_kb() - before
    assert err["details"] == {
        "file": "radar.csv.gz",
        "limit": "ATCBIAS_VALIDATION_MAX_MEMORY_BYTES",
        "max": 700 << 20,
    }
    assert err["message"].startswith("radar.csv.gz: ")
    assert grew < 100_000, f"the API process grew by {grew} kB"
    _assert_nothing_stored(settings)


def rss_kb() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


# --------------------------------------------------------------------------------------------------
# Quotas


def test_per_key_quotas(tmp_path, small_dir):
    size = sum(p.stat().st_size for p in recording_files(small_dir)[1]) + (small_dir / "sensors.json").stat().st_size
    settings = make_settings(tmp_path, max_recordings_per_key=2, max_stored_bytes_per_key=size + size // 2)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        a, b = new_key(settings, "a"), new_key(settings, "b")
        first = upload(c, a, small_dir)
        assert first.status_code == 201
        err = assert_error(upload(c, a, small_dir), 413, "storage_quota_exceeded")
        assert err["details"]["max"] == size + size // 2 and "ATCBIAS_MAX_STORED_BYTES_PER_KEY" in err["message"]
        assert upload(c, b, small_dir).status_code == 201  # another key has its own quota
        assert c.delete(f"/recordings/{first.json()['id']}", headers=auth(a)).status_code == 204
        assert upload(c, a, small_dir).status_code == 201  # room again
    settings2 = make_settings(tmp_path / "2", max_recordings_per_key=1)
    with TestClient(create_app(settings2), raise_server_exceptions=False) as c:
        key = new_key(settings2)
        assert upload(c, key, small_dir).status_code == 201
        err = assert_error(upload(c, key, small_dir), 429, "too_many_recordings")
        assert err["details"] == {"recordings": 1, "max": 1}
        assert len([p for p in stored_files(settings2) if p.name == "sensors.json"]) == 1


# --------------------------------------------------------------------------------------------------
# Staging folders of interrupted uploads


def test_stale_staging_folders_are_swept_at_start_up(tmp_path):
    settings = make_settings(tmp_path, staging_max_age_s=3600)
    root = settings.data_path / "staging"
    old, fresh = root / "a", root / "b"
    for folder in (old, fresh):
        (folder / "files").mkdir(parents=True)
        (folder / "files" / "radar.csv").write_bytes(b"x" * 1000)
    past = time.time() - 2 * 3600
    for p in (old, old / "files", old / "files" / "radar.csv"):
        os.utime(p, (past, past))
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        assert c.get("/healthz").status_code == 200
        assert not old.exists() and (fresh / "files" / "radar.csv").exists()
    os.utime(fresh / "files" / "radar.csv", (past, past))  # only the file is old: its folder was touched lately
    assert sweep_staging(root, 3600) == 0
    assert sweep_staging(root, 3600, now=time.time() + 7200) == 1 and not fresh.exists()


# --------------------------------------------------------------------------------------------------
# CSV downloads: formula cells neutralised


def test_safe_cell():
    from atcbias.csv_safety import safe_cell

    for cell in ("=1+2", "+A1", "-A1", "@SUM(A1)", "\tx", "\rx", '=HYPERLINK("http://x")', "-1+2", "+"):
        assert safe_cell(cell) == "'" + cell
    for cell in ("T012", "-12.5", "+3", "1e-3", "-inf", "", "'=1+2", "a=b", "4CA1F2"):
        assert safe_cell(cell) == cell


def test_neutraliser_gives_the_same_bytes_however_the_stream_is_cut():
    import csv
    import io

    from hypothesis import given, settings
    from hypothesis import strategies as st

    from atcbias.csv_safety import CsvNeutraliser, neutralise_records

    rows = [
        ["track", "range_m", "note"],
        ["=1+2", "-12.5", "plain"],
        ["T1", "3", 'multi\nline "=x"'],
        ["@x", "+1", "-y"],
        ["ok", "-0.5", "\t tab"],
    ]
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    data = buf.getvalue().encode()
    whole = neutralise_records(data)
    got = list(csv.reader(io.StringIO(whole.decode(), newline="")))
    assert got == [
        ["track", "range_m", "note"],
        ["'=1+2", "-12.5", "plain"],
        ["T1", "3", 'multi\nline "=x"'],
        ["'@x", "+1", "'-y"],
        ["ok", "-0.5", "'\t tab"],
    ]

    @settings(max_examples=200, deadline=None, derandomize=True)
    @given(st.lists(st.integers(min_value=0, max_value=len(data)), max_size=8))
    def cut_anywhere(cuts):
        rewriter, out, last = CsvNeutraliser(), b"", 0
        for c in sorted(cuts):
            out += rewriter.feed(data[last:c])
            last = c
        out += rewriter.feed(data[last:]) + rewriter.close()
        assert out == whole

    cut_anywhere()


def test_result_and_corrected_csv_downloads_are_neutralised(settings, client, small_dir, tmp_path):
    """A recording whose track labels are formulas: the JSON report keeps them as they are, every CSV the API
    serves (targets, corrected radar table) has them neutralised, numbers untouched."""
    from atcbias.storage import LocalStorage
    from worker import jobs
    from worker.runtime import Runtime

    text = (small_dir / "radar.csv").read_text()
    header = text.split("\n", 1)[0].split(",")
    col = header.index("track")
    lines = text.splitlines()
    label = next(ln.split(",")[col] for ln in lines[1:] if ln.split(",")[col])
    hostile = "=1+2"
    out = [lines[0]]
    for ln in lines[1:]:
        cells = ln.split(",")
        if cells[col] == label:
            cells[col] = hostile
        out.append(",".join(cells))
    rec_dir = tmp_path / "rec"
    rec_dir.mkdir()
    (rec_dir / "sensors.json").write_bytes((small_dir / "sensors.json").read_bytes())
    (rec_dir / "radar.csv").write_text("\n".join(out) + "\n")
    key = new_key(settings)
    rec = upload(client, key, rec_dir).json()
    job = client.post("/jobs", json={"recording_id": rec["id"], "options": {"iterations": 1}}, headers=auth(key)).json()
    jobs.clear_caches()
    jobs.run_inline(
        Runtime(settings=settings, storage=LocalStorage(settings.data_path / "storage"), worker="test"), job["id"]
    )
    assert client.get(f"/jobs/{job['id']}", headers=auth(key)).json()["status"] == "succeeded"
    targets = client.get(f"/jobs/{job['id']}/targets", headers=auth(key)).json()
    assert hostile in [t["target"] for t in targets]  # JSON: the label as it is
    csv_targets = client.get(f"/jobs/{job['id']}/targets?format=csv", headers=auth(key)).text
    assert "\n'=1+2," in csv_targets and "\n=1+2" not in csv_targets
    corrected = client.get(f"/jobs/{job['id']}/corrected/radar", headers=auth(key))
    assert corrected.status_code == 200
    import csv
    import io

    table = list(csv.DictReader(io.StringIO(corrected.text)))
    assert {r["track"] for r in table} >= {"'=1+2"} and hostile not in {r["track"] for r in table}
    assert all(not r[c].startswith(("=", "@")) for r in table for c in r)
    assert len(table) == len(out) - 1 and float(table[0]["range_m"]) > 0


# --------------------------------------------------------------------------------------------------
# Artifacts between workers: plain data, versioned, nothing executable


@pytest.fixture(scope="module")
def small_state_and_part(small_sim):
    import estimator

    problem = estimator.prepare(small_sim.recording, estimator.EstimationOptions.from_dict({"iterations": 2}))
    state = estimator.initial_state(problem)
    descriptors = estimator.track_chunks(problem, 2)
    part = estimator.track_pass(problem, state, descriptors[0])
    return problem, state, part, descriptors


def assert_same_tree(a, b, path="value"):
    import dataclasses

    import numpy as np

    assert type(a) is type(b), path
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            assert_same_tree(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, path
        np.testing.assert_array_equal(a, b, err_msg=path)
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same_tree(x, y, f"{path}[{i}]")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            assert_same_tree(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, float) and a != a:
        assert b != b, path
    else:
        assert a == b, path


def test_states_and_parts_round_trip_exactly(small_state_and_part):
    from worker import artifacts

    _problem, state, part, _ = small_state_and_part
    for value in (state, part):
        blob = artifacts.dumps(value)
        assert blob[:2] == b"PK"  # a zip of .npy members
        assert_same_tree(artifacts.loads(blob, type(value)), value)
    odd = {"nan": float("nan"), 3: (1, "x", None), "arr": __import__("numpy").array(["RA", "RB", ""])}
    assert_same_tree(artifacts.loads(artifacts.dumps(odd)), odd)


def test_fields_omitted_from_a_read_are_none_and_their_members_are_not_read(monkeypatch):
    """``omit``: the value's fields named are None and not one of their members is read from the archive (a
    conclusion part reading one table of a job's recording); the others read back exactly."""
    import numpy as np

    from estimator.types import Recording
    from simulator import simulate
    from worker import artifacts

    rec = simulate("small_full", 2).recording
    blob = artifacts.dumps(rec)
    header = json.loads(np.load(io.BytesIO(blob))["header"].tobytes())

    def members(tree) -> set[str]:
        if isinstance(tree, dict):
            found = {f"a{tree['a']}"} if tree.get("t") in ("array", "scalar") else set()
            return found.union(*(members(v) for v in tree.values()))
        if isinstance(tree, list):
            return set().union(*(members(v) for v in tree))
        return set()

    omitted = members(header["value"]["f"]["adsb"]) | members(header["value"]["f"]["wam"])
    assert len(omitted) >= 16
    read: list[str] = []
    real_getitem = np.lib.npyio.NpzFile.__getitem__
    monkeypatch.setattr(
        np.lib.npyio.NpzFile, "__getitem__", lambda self, key: read.append(key) or real_getitem(self, key)
    )
    part = artifacts.loads(blob, Recording, omit=("adsb", "wam"))
    assert part.adsb is None and part.wam is None
    assert_same_tree(part.radar, rec.radar)
    assert_same_tree(part.setup, rec.setup)
    assert read and not set(read) & omitted
    read.clear()
    assert_same_tree(artifacts.loads(blob, Recording), rec)
    assert omitted <= set(read)


def test_lists_of_one_dataclass_are_stored_by_column():
    """A list of instances of one dataclass is stored one member per field (its arrays end to end, their shapes
    beside), and reads back item by item exactly; a list that is not of one dataclass, or whose arrays differ in
    dtype or rank, is stored item by item and reads back the same."""
    import dataclasses

    import numpy as np

    from estimator.track_stage import TrackBlock
    from worker import artifacts
    from worker.artifacts import ArtifactFormatError

    rng = np.random.default_rng(4)

    def block(j: int, p: int, m: int, with_beta: bool) -> TrackBlock:
        return TrackBlock(
            track=j,
            index=rng.integers(0, 100, p),
            info=rng.normal(size=(p, p)),
            vector=rng.normal(size=p),
            channels=np.arange(m),
            beta_info=rng.normal(size=(6 * m, 6 * m)) if with_beta else None,
            beta_vector=rng.normal(size=6 * m) if with_beta else None,
        )

    blocks = [block(j, p, m, False) for j, (p, m) in enumerate([(7, 1), (0, 0), (12, 3), (1, 1)])]
    columnar = [block(j, 5, 2, True) for j in range(3)]
    mixed = [blocks[0], block(9, 3, 1, True)]  # beta None in one item, an array in the other: item by item
    odd_dtype = [blocks[0], dataclasses.replace(blocks[1], vector=np.zeros(0, dtype=np.float32))]
    for value in (blocks, tuple(blocks), columnar, mixed, odd_dtype, blocks[:1], []):
        blob = artifacts.dumps(value)
        assert_same_tree(artifacts.loads(blob), value)
    members = np.load(io.BytesIO(artifacts.dumps(blocks))).files
    assert len(members) == 1 + 2 * 4  # header; data and shapes of index, info, vector, channels
    header = json.loads(np.load(io.BytesIO(artifacts.dumps(blocks)))["header"].tobytes())
    assert header["value"]["t"] == "records" and header["value"]["n"] == 4
    assert json.loads(np.load(io.BytesIO(artifacts.dumps(mixed)))["header"].tobytes())["value"]["t"] == "list"

    def tampered(change) -> bytes:
        arrays = dict(np.load(io.BytesIO(artifacts.dumps(blocks))))
        head = json.loads(arrays.pop("header").tobytes())
        change(head["value"], arrays)
        buf = io.BytesIO()
        np.savez(buf, header=np.frombuffer(json.dumps(head).encode(), dtype=np.uint8), **arrays)
        return buf.getvalue()

    def short_data(v, arrays):
        key = f"a{v['f']['info']['a']}"
        arrays[key] = arrays[key][:-1]

    def negative_shape(v, arrays):
        key = f"a{v['f']['info']['s']}"
        arrays[key] = -arrays[key]

    def wrong_count(v, arrays):
        v["n"] = 5

    for change in (short_data, negative_shape, wrong_count):
        with pytest.raises(ArtifactFormatError):
            artifacts.loads(tampered(change))


def test_a_prepared_problem_round_trips_through_a_file(small_state_and_part, tmp_path):
    """The prepared problem (geodesy objects rebuilt from their constructor arguments) round-trips exactly, and
    a track pass on the loaded problem gives the same part."""
    import dataclasses

    import estimator
    from estimator.problem import Problem
    from worker import artifacts

    problem, state, part, _ = small_state_and_part
    loaded = artifacts.load_file(artifacts.dump_file(problem, tmp_path / "p.npz"), Problem)
    assert loaded.plane.artifact_args() == problem.plane.artifact_args()
    assert [g.artifact_args()[:3] for g in loaded.geometries] == [g.artifact_args()[:3] for g in problem.geometries]
    assert_same_tree(
        {f.name: getattr(loaded, f.name) for f in dataclasses.fields(Problem) if f.name not in ("plane", "geometries")},
        {
            f.name: getattr(problem, f.name)
            for f in dataclasses.fields(Problem)
            if f.name not in ("plane", "geometries")
        },
    )
    chunk = estimator.track_chunks(problem, 1)[0]
    assert_same_tree(estimator.track_pass(loaded, state, chunk), estimator.track_pass(problem, state, chunk))


def test_foreign_or_old_artifacts_are_refused(small_state_and_part):
    import io
    import pickle

    import numpy as np

    from worker import artifacts
    from worker.artifacts import ArtifactFormatError

    _problem, state, _part, _ = small_state_and_part

    def with_header(header: dict) -> bytes:
        buf = io.BytesIO()
        np.savez(buf, header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8))
        return buf.getvalue()

    good = json.loads(np.load(io.BytesIO(artifacts.dumps(state)))["header"].tobytes())
    cases = {
        "pickle": pickle.dumps(state),
        "garbage": b"\x00" * 100,
        "newer version": with_header({**good, "version": artifacts.VERSION + 1}),
        "older version": with_header({**good, "version": artifacts.VERSION - 1}),
        "format": with_header({**good, "format": "something-else"}),
        "foreign type": with_header({**good, "value": {"t": "dataclass", "type": "os:system", "f": {}}}),
        "not a dataclass": with_header({**good, "value": {"t": "dataclass", "type": "estimator:prepare", "f": {}}}),
        "not constructible": with_header(
            {**good, "value": {"t": "constructed", "type": "estimator.pipeline:Outcome", "args": []}}
        ),
        "foreign constructible": with_header(
            {**good, "value": {"t": "constructed", "type": "subprocess:Popen", "args": ["true"]}}
        ),
        "bad arguments": with_header(
            {**good, "value": {"t": "constructed", "type": "estimator.geodesy:StereographicPlane", "args": [95.0, 0]}}
        ),
        "unknown field": with_header({**good, "value": {**good["value"], "f": {**good["value"]["f"], "evil": 1}}}),
        "missing array": with_header(good),
    }
    for name, blob in cases.items():
        with pytest.raises(ArtifactFormatError):
            artifacts.loads(blob)
            pytest.fail(name)
    with pytest.raises(ArtifactFormatError):
        artifacts.loads(artifacts.dumps(state), dict)
    with pytest.raises(TypeError):
        artifacts.dumps({"f": lambda: 0})
    with pytest.raises(TypeError):
        artifacts.dumps(np.array([object()]))


def test_a_state_in_another_format_is_recomputed_not_misread(tmp_path, small_dir):
    """A stored state the workers cannot read (an older format) is recomputed from the recording; the job then
    ends with the same report as a job whose states were read."""
    from atcbias.db import access
    from atcbias.db.models import STATE_CHUNK
    from atcbias.settings import Settings
    from atcbias.storage import LocalStorage
    from tests.service.test_worker_steps import assert_same_report, finish_job, new_job, stored_report
    from worker import jobs
    from worker.runtime import Runtime

    settings = Settings(_env_file=None, data_dir=tmp_path / "data")
    from atcbias.db.migrate import upgrade

    upgrade(settings.effective_database_url)
    rt = Runtime(settings=settings, storage=LocalStorage(tmp_path / "storage"), worker="w")
    jobs.clear_caches()
    reference = new_job(rt, small_dir, {"iterations": 3}, 2)
    jobs.run_inline(rt, reference)
    jobs.clear_caches()
    job_id = new_job(rt, small_dir, {"iterations": 3}, 2)
    nxt = jobs.advance(rt, job_id, None)
    for k in nxt.chunks:
        jobs.run_chunk(rt, job_id, 0, k)
    nxt = jobs.fuse_iteration(rt, job_id, 0)
    with rt.session() as s:  # what an older version stored
        access.replace_artifact(s, job_id=job_id, iteration=1, chunk=STATE_CHUNK, data=b"\x80\x05old pickle")
    jobs.clear_caches()  # another process: nothing cached
    assert finish_job(rt, job_id, nxt)
    got, want = stored_report(rt, job_id), stored_report(rt, reference)
    for section in ("sensors", "targets", "cells"):
        assert_same_report(got[section], want[section])


# --------------------------------------------------------------------------------------------------
# The SQL broker: declaring a queue from several processes at once


def test_queue_declaration_is_idempotent_under_a_race(tmp_path):
    import threading

    from kombu import Connection
    from sqlalchemy import create_engine, text

    from atcbias.db.broker import Transport, ensure_broker_tables

    for round_ in range(5):  # threads sharing no lock stand for processes (kombu's own lock is per process)
        url = f"sqlite:///{tmp_path / f'broker{round_}.sqlite'}"
        ensure_broker_tables("sqla+" + url)
        barrier, errors = threading.Barrier(6), []

        def declare(url: str = url, barrier: threading.Barrier = barrier, errors: list = errors) -> None:
            with Connection(url, transport=Transport) as conn:
                channel = conn.default_channel
                barrier.wait()
                try:
                    channel._get_or_create("q")  # what kombu runs when a queue is declared or published to
                except Exception as exc:  # the failure of the stock transport: IntegrityError on kombu_queue.name
                    errors.append(exc)

        threads = [threading.Thread(target=declare) for _ in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert errors == []
        with create_engine(url).connect() as conn:
            assert conn.execute(text("SELECT count(*) FROM kombu_queue WHERE name = 'q'")).scalar() == 1


def test_queue_created_by_another_process_between_lookup_and_insert(tmp_path, monkeypatch):
    """The exact interleaving of the start-up crash: our lookup misses, the other process inserts, our insert
    violates the unique name; the row of the other process is taken."""
    from kombu import Connection

    from atcbias.db.broker import Channel, Transport, ensure_broker_tables

    url = f"sqlite:///{tmp_path / 'broker.sqlite'}"
    ensure_broker_tables("sqla+" + url, ("q",))  # the other process
    real = Channel._lookup_queue
    misses = iter([None])
    monkeypatch.setattr(Channel, "_lookup_queue", lambda self, q: next(misses, None) or real(self, q))
    with Connection(url, transport=Transport) as conn:
        row = conn.default_channel._get_or_create("q")
    assert row.name == "q" and row.id is not None


# --------------------------------------------------------------------------------------------------
# The parser child: a date at the calendar's end, crashes, memory, how many at once


def _sensors_with(small_dir: Path, **changes) -> bytes:
    doc = json.loads((small_dir / "sensors.json").read_text())
    doc.update(changes)
    return json.dumps(doc).encode()


@pytest.mark.parametrize("date", ["9999-12-29", "9999-12-31", "0001-01-01"])
def test_a_date_at_the_end_of_the_calendar_is_422_naming_sensors_json(client, settings, small_dir, date):
    """The time check's window (date +- 2 days) overflowed there: the child crashed and the API answered 500."""
    key = new_key(settings)
    parts = [
        ("sensors", ("sensors.json", _sensors_with(small_dir, date=date), "application/json")),
        ("files", ("radar.csv", (small_dir / "radar.csv").read_bytes(), "text/csv")),
    ]
    err = assert_error(client.post("/recordings", files=parts, headers=auth(key)), 422, "invalid_recording")
    assert err["details"]["file"] == "sensors.json" and err["details"]["column"] == "date", err
    assert "between 1970-01-01 and 2099-12-31" in err["message"] and date in err["message"]
    _assert_nothing_stored(settings)


PARSER_HOOK = '''
"""Test hook of the upload parser child (tests/service/test_hostile.py), loaded as sitecustomize."""
import os, signal, time

mode = os.environ.get("ATCBIAS_TEST_PARSER", "")
if mode:
    import atcbias.limits
    import recording.load

    real = recording.load.read_table
    real_stream = recording.load.stream_table

    def stream_table(path, setup, emit, **kw):  # how the upload parser reads a table (in chunks)
        read_table(path, setup, hook_only=True)
        return real_stream(path, setup, emit, **kw)

    def read_table(path, setup, hook_only=False, **kw):
        if mode == "raise":
            [][1]  # IndexError, as a parser bug on odd input would raise
        if mode == "segv":
            os.kill(os.getpid(), signal.SIGSEGV)
        if mode == "oom-kill":  # what the kernel's OOM killer does
            os.kill(os.getpid(), signal.SIGKILL)
        if mode == "alloc":
            bytearray(4 << 30)  # MemoryError under the address-space limit
        if mode.startswith("sleep:"):
            _, seconds, log = mode.split(":", 2)
            with open(log, "a") as fh:
                fh.write(f"start {time.monotonic()}\\n")
            time.sleep(float(seconds))
            with open(log, "a") as fh:
                fh.write(f"end {time.monotonic()}\\n")
        if hook_only:
            return None
        return real(path, setup, **kw)

    def loader_kwargs(settings):
        raise ImportError("cannot import name 'Limits' (a broken installation)")

    recording.load.read_table = read_table
    recording.load.stream_table = stream_table
    if mode == "setup":
        atcbias.limits.loader_kwargs = loader_kwargs
'''


@pytest.fixture
def parser_hook(tmp_path, monkeypatch):
    """``hook(mode)``: the parser children started from now on misbehave as ``mode`` says (``raise``, ``segv``,
    ``setup``, ``sleep:<s>:<log>``), through a ``sitecustomize`` on their PYTHONPATH (the child is a fresh
    ``python -m api.parse_upload`` that inherits the API's environment)."""
    hook_dir = tmp_path / "parser-hook"
    hook_dir.mkdir()
    (hook_dir / "sitecustomize.py").write_text(PARSER_HOOK)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(hook_dir), os.environ.get("PYTHONPATH")) if p))

    def hook(mode: str) -> None:
        monkeypatch.setenv("ATCBIAS_TEST_PARSER", mode)

    return hook


def _radar_upload(small_dir: Path, name: str = "radar.csv") -> list:
    return [
        ("sensors", ("sensors.json", (small_dir / "sensors.json").read_bytes(), "application/json")),
        ("files", (name, (small_dir / "radar.csv").read_bytes(), "text/csv")),
    ]


@pytest.mark.parametrize(
    "mode,fragment",
    [("raise", "could not be parsed: IndexError: list index out of range"), ("segv", "crashed (SIGSEGV)")],
)
def test_a_parser_crash_is_422_naming_the_file_and_logged(
    client, settings, small_dir, parser_hook, caplog, mode, fragment
):
    parser_hook(mode)
    key = new_key(settings)
    with caplog.at_level("ERROR", logger="atcbias.api"):
        r = client.post("/recordings", files=_radar_upload(small_dir, "Łódź radar.csv"), headers=auth(key))
    err = assert_error(r, 422, "invalid_recording")
    assert err["message"].startswith("Łódź radar.csv: the file could not be parsed: "), err
    assert fragment in err["message"] and err["details"]["file"] == "Łódź radar.csv"
    assert str(settings.data_path) not in r.text  # no staging path leaks
    logged = "\n".join(rec.getMessage() for rec in caplog.records)
    assert "Łódź radar.csv" in logged
    if mode == "raise":
        assert err["details"]["exception"] == "IndexError"
        assert "Traceback" in logged and "read_table" in logged  # the traceback is in the server log
    _assert_nothing_stored(settings)


def test_a_parser_that_cannot_be_set_up_is_503(client, settings, small_dir, parser_hook, caplog):
    parser_hook("setup")
    key = new_key(settings)
    with caplog.at_level("ERROR", logger="atcbias.api"):
        r = client.post("/recordings", files=_radar_upload(small_dir), headers=auth(key))
    err = assert_error(r, 503, "service_unavailable")
    assert r.headers["Retry-After"] and "could not be set up (ImportError)" in err["message"]
    assert "a broken installation" in caplog.text
    _assert_nothing_stored(settings)


@pytest.mark.parametrize("mode", ["alloc", "oom-kill"])
def test_the_memory_limit_413_names_the_file(tmp_path, small_dir, parser_hook, mode):
    """Python's MemoryError under the address-space limit, or the OOM killer's SIGKILL: either way the 413 names
    the file the child was reading (the other test of the limit parses a real 300 MB CSV)."""
    parser_hook(mode)
    settings = make_settings(tmp_path, validation_max_memory_bytes=3 << 30)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        key = new_key(settings)
        err = assert_error(
            c.post("/recordings", files=_radar_upload(small_dir, "big radar.csv"), headers=auth(key)),
            413,
            "upload_too_large",
        )
    assert err["details"] == {"file": "big radar.csv", "limit": "ATCBIAS_VALIDATION_MAX_MEMORY_BYTES", "max": 3 << 30}
    assert err["message"].startswith("big radar.csv: parsing it needs more than "), err
    _assert_nothing_stored(settings)


def _post_together(client, key, small_dir, n: int) -> list:
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(n) as pool:
        futures = [
            pool.submit(client.post, "/recordings", files=_radar_upload(small_dir), headers=auth(key)) for _ in range(n)
        ]
        return [f.result() for f in futures]


@pytest.mark.parametrize("slots", [1, 2])
def test_with_one_parse_slot_a_second_upload_waits_its_turn(tmp_path, small_dir, parser_hook, slots):
    """Two uploads at once: with one slot the parses run one after the other (and /metrics shows one waiting),
    with two they overlap (the control: the test client does send them at once)."""
    from concurrent.futures import ThreadPoolExecutor

    log = tmp_path / "parses.log"
    parser_hook(f"sleep:2:{log}")
    settings = make_settings(tmp_path, max_concurrent_parses=slots, parse_queue_timeout_s=60)
    expected = [
        f'atcbias_upload_parses{{state="running"}} {float(slots)}',
        f'atcbias_upload_parses{{state="waiting"}} {float(2 - slots)}',
    ]
    seen = False
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        key = new_key(settings)
        with ThreadPoolExecutor(1) as pool:
            together = pool.submit(_post_together, c, key, small_dir, 2)
            deadline = time.monotonic() + 10
            while not seen and time.monotonic() < deadline and not together.done():
                gauges = c.get("/metrics").text
                seen = all(line in gauges for line in expected)
                time.sleep(0.05)
            responses = together.result()
    assert [r.status_code for r in responses] == [201, 201], [r.text for r in responses]
    assert seen, f"/metrics never showed {expected} while both uploads were in"
    events = [line.split() for line in log.read_text().splitlines()]
    order = ["start", "end", "start", "end"] if slots == 1 else ["start", "start", "end", "end"]
    assert [e[0] for e in events] == order, events


def test_an_upload_that_waits_too_long_for_a_parse_slot_is_503(tmp_path, small_dir, parser_hook):
    log = tmp_path / "parses.log"
    parser_hook(f"sleep:4:{log}")
    settings = make_settings(tmp_path, max_concurrent_parses=1, parse_queue_timeout_s=1)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        key = new_key(settings)
        responses = sorted(_post_together(c, key, small_dir, 2), key=lambda r: r.status_code)
        assert c.app.state.parse_slots.busy == 0 and c.app.state.parse_slots.waiting == 0
    assert responses[0].status_code == 201, responses[0].text
    err = assert_error(responses[1], 503, "service_unavailable")
    assert responses[1].headers["Retry-After"]
    assert err["details"] == {"limit": "ATCBIAS_MAX_CONCURRENT_PARSES", "max": 1}
    assert "ATCBIAS_PARSE_QUEUE_TIMEOUT_S" in err["message"]
    assert log.read_text().count("start") == 1  # the refused upload never started a parser
    assert recording_count(settings) == 1


def recording_count(settings) -> int:
    from atcbias.db.models import RecordingRow

    with session_scope(settings.effective_database_url) as s:
        return s.scalar(select(func.count()).select_from(RecordingRow))


def test_the_upload_row_limit_counts_every_format(tmp_path, small_dir, small_sim):
    """Text tables are counted by their content whatever their name (``.dat``), ASTERIX records on what the
    parser read: ATCBIAS_MAX_UPLOAD_ROWS holds for both."""
    from recording.asterix import write_asterix

    radar = (small_dir / "radar.csv").read_bytes()
    lines = radar.split(b"\n")
    rows = len(lines) - 2  # header, final line break
    half = rows // 2
    first, second = b"\n".join(lines[: half + 1]) + b"\n", b"\n".join(lines[:1] + lines[half + 1 :])
    ast = write_asterix(small_sim.recording, tmp_path / "ast", north_markers=False)
    settings = make_settings(tmp_path, max_upload_rows=rows - 10)
    sensors = ("sensors", ("sensors.json", (small_dir / "sensors.json").read_bytes(), "application/json"))
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        key = new_key(settings)
        two = [sensors, ("files", ("a.dat", first, "text/plain")), ("files", ("b.dat", second, "text/plain"))]
        err = assert_error(c.post("/recordings", files=two, headers=auth(key)), 413, "upload_too_large")
        assert err["details"] == {"file": "the upload", "limit": "ATCBIAS_MAX_UPLOAD_ROWS", "max": rows - 10}
        asterix = [sensors, *(("files", (p.name, p.read_bytes(), "application/octet-stream")) for p in ast)]
        err = assert_error(c.post("/recordings", files=asterix, headers=auth(key)), 413, "upload_too_large")
        assert err["details"]["limit"] == "ATCBIAS_MAX_UPLOAD_ROWS" and "the upload" in err["message"]
    _assert_nothing_stored(settings)


# --------------------------------------------------------------------------------------------------
# Ids that the service never makes (a NUL octet: PostgreSQL refuses it outright)

NOT_IDS = ["a\x00b", "\x00" * 32, "0" * 31 + "\x00", "nope", "A" * 32, "0" * 33]


@pytest.fixture
def db_client(tmp_path, db_url):
    """A client of the API on each database backend (the PostgreSQL one is marked ``service``)."""
    settings = make_settings(tmp_path, database_url=db_url)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c, auth(new_key(settings))


@pytest.mark.parametrize("ident", NOT_IDS, ids=repr)
def test_malformed_ids_are_404_in_paths_and_422_in_bodies_and_queries(db_client, ident):
    c, h = db_client
    quoted = ident.replace("\x00", "%00")
    for method, path in [
        ("GET", "/recordings/{}"),
        ("DELETE", "/recordings/{}"),
        ("GET", "/jobs/{}"),
        ("POST", "/jobs/{}/cancel"),
        ("GET", "/jobs/{}/report"),
        ("GET", "/jobs/{}/report.html"),
        ("GET", "/jobs/{}/targets"),
        ("GET", "/jobs/{}/corrected/radar"),
    ]:
        r = c.request(method, path.format(quoted), headers=h)
        err = assert_error(r, 404, "not_found")
        assert list(err["details"].values()) == [ident], (method, path, err)
    err = assert_error(c.post("/jobs", json={"recording_id": ident}, headers=h), 422, "invalid_request")
    assert err["details"]["errors"][0]["location"] == "body.recording_id"
    err = assert_error(c.get("/jobs", params={"recording_id": ident}, headers=h), 422, "invalid_request")
    assert err["details"]["errors"][0]["location"] == "query.recording_id"
    assert_error(c.post("/jobs", json={"recording_id": "0" * 32}, headers=h), 404, "not_found")
    assert c.get("/jobs", params={"recording_id": "0" * 32}, headers=h).json() == []
    bad_key = {"Authorization": f"Bearer atc_{'0' * 31}\x00_secret"}
    assert_error(c.get("/recordings", headers=bad_key), 401, "invalid_api_key")


def test_a_value_the_database_refuses_is_422_not_500(db_client, db_url, monkeypatch):
    """The safety net behind the id checks: with them switched off, PostgreSQL's DataError on a NUL is a 422
    (SQLite takes the NUL and finds nothing)."""
    import api.deps

    monkeypatch.setattr(api.deps, "is_id", lambda value: True)
    c, h = db_client
    r = c.get("/recordings/a%00b", headers=h)
    if db_url.startswith("postgresql"):
        err = assert_error(r, 422, "invalid_request")
        assert "NUL" in err["message"] and "NUL" in err["details"]["reason"]
    else:
        assert_error(r, 404, "not_found")

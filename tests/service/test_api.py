"""The HTTP API in-process (FastAPI TestClient) on the embedded default: SQLite database, SQL broker transport,
local storage in a temporary directory. No worker runs here: jobs stay queued (their messages wait in the
broker); the worker side is tested in test_embedded.py and test_production.py."""

from __future__ import annotations

import gzip
import io
import json
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from api.app import create_app
from atcbias.db import access
from atcbias.db.engine import session_scope
from atcbias.db.models import Job, RecordingRow
from atcbias.settings import Settings
from tests.service.conftest import multipart, recording_files


def make_settings(tmp_path: Path, **kw) -> Settings:
    return Settings(_env_file=None, data_dir=tmp_path / "data", **kw)


@pytest.fixture
def settings(tmp_path) -> Settings:
    return make_settings(tmp_path)


@pytest.fixture
def client(settings) -> TestClient:
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


def new_key(settings: Settings, name: str = "k") -> str:
    with session_scope(settings.effective_database_url) as s:
        return access.create_api_key(s, name=name)[1]


def auth(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


def assert_error(r, status: int, code: str) -> dict:
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"} and set(body["error"]) == {"code", "message", "details"}, body
    assert body["error"]["code"] == code, body
    assert body["error"]["message"]
    return body["error"]


def stored_files(settings: Settings) -> list[Path]:
    root = settings.data_path / "storage"
    return sorted(p for p in root.rglob("*") if p.is_file()) if root.exists() else []


def staged_files(settings: Settings) -> list[Path]:
    root = settings.data_path / "staging"
    return sorted(p for p in root.rglob("*") if p.is_file()) if root.exists() else []


def recording_rows(settings: Settings) -> int:
    with session_scope(settings.effective_database_url) as s:
        return s.scalar(select(func.count()).select_from(RecordingRow))


def upload(client, key, directory: Path):
    sensors, files = recording_files(directory)
    return client.post("/recordings", files=multipart(sensors, files), headers=auth(key))


# --------------------------------------------------------------------------------------------------


def test_healthz_and_openapi(client):
    r = client.get("/healthz")
    assert r.status_code == 200, r.text
    assert r.json()["database"] == "ok" and r.json()["broker"] == "ok"
    doc = client.get("/openapi.json").json()
    for path in (
        "/recordings",
        "/recordings/{recording_id}",
        "/jobs",
        "/jobs/{job_id}",
        "/jobs/{job_id}/cancel",
        "/jobs/{job_id}/report",
        "/jobs/{job_id}/sensors",
        "/jobs/{job_id}/targets",
        "/jobs/{job_id}/cells",
        "/jobs/{job_id}/corrected/{table}",
        "/healthz",
    ):
        assert path in doc["paths"], path
    upload_body = doc["paths"]["/recordings"]["post"]["requestBody"]["content"]["multipart/form-data"]
    assert set(upload_body["schema"]["required"]) == {"sensors", "files"}


def test_healthz_names_the_broker_when_it_is_down(tmp_path):
    settings = make_settings(tmp_path, broker_url="redis://127.0.0.1:9/0", result_backend="redis://127.0.0.1:9/0")
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        err = assert_error(c.get("/healthz"), 503, "service_unavailable")
    assert err["details"]["database"] == "ok"
    assert err["details"]["broker"].startswith("down")
    assert "broker" in err["message"]


def test_auth_missing_unknown_revoked(client, settings):
    assert_error(client.get("/recordings"), 401, "missing_api_key")
    assert_error(client.get("/recordings", headers={"Authorization": "Basic abc"}), 401, "invalid_api_key")
    key = new_key(settings)
    key_id, secret = key.split("_")[1], key.split("_", 2)[2]
    forged = f"atc_{key_id}_{'x' * len(secret)}"
    assert_error(client.get("/recordings", headers=auth(forged)), 401, "invalid_api_key")
    assert client.get("/recordings", headers=auth(key)).status_code == 200
    with session_scope(settings.effective_database_url) as s:
        access.revoke_api_key(s, key_id=key_id)
    assert_error(client.get("/recordings", headers=auth(key)), 403, "revoked_api_key")
    assert client.get("/healthz").status_code == 200  # no key needed


def test_upload_get_list_delete(client, settings, small_dir, small_sim):
    key = new_key(settings)
    r = upload(client, key, small_dir)
    assert r.status_code == 201, r.text
    rec = r.json()
    assert rec["tables"] == small_sim.recording.table_counts()
    assert rec["sensors"] == list(small_sim.recording.setup.sensor_ids)
    assert rec["created_at"].endswith("Z") or "+00:00" in rec["created_at"]
    sizes = {p.name: p.stat().st_size for p in recording_files(small_dir)[1]}
    assert {f["name"]: f["bytes"] for f in rec["files"]} == sizes
    assert client.get(f"/recordings/{rec['id']}", headers=auth(key)).json() == rec
    # the stored files are byte-identical to the upload
    stored = {p.name: p.read_bytes() for p in stored_files(settings)}
    assert stored["sensors.json"] == (small_dir / "sensors.json").read_bytes()
    for name in sizes:
        assert stored[name] == (small_dir / name).read_bytes()
    assert staged_files(settings) == []

    second = upload(client, key, small_dir).json()
    r = client.get("/recordings", headers=auth(key), params={"limit": 1})
    assert [x["id"] for x in r.json()] == [second["id"]]  # newest first
    assert r.headers["X-Total-Count"] == "2" and 'rel="next"' in r.headers["Link"]
    r = client.get("/recordings", headers=auth(key), params={"limit": 1, "offset": 1})
    assert [x["id"] for x in r.json()] == [rec["id"]] and "Link" not in r.headers

    job = client.post("/jobs", json={"recording_id": rec["id"]}, headers=auth(key)).json()
    assert client.delete(f"/recordings/{rec['id']}", headers=auth(key)).status_code == 204
    assert_error(client.get(f"/recordings/{rec['id']}", headers=auth(key)), 404, "not_found")
    assert_error(client.get(f"/jobs/{job['id']}", headers=auth(key)), 404, "not_found")  # its jobs went with it
    assert not any(rec["id"] in str(p) for p in stored_files(settings))
    assert_error(client.delete(f"/recordings/{rec['id']}", headers=auth(key)), 404, "not_found")


def test_keys_see_only_their_own(client, settings, small_dir):
    a, b = new_key(settings, "a"), new_key(settings, "b")
    rec = upload(client, a, small_dir).json()
    job = client.post("/jobs", json={"recording_id": rec["id"]}, headers=auth(a)).json()
    assert client.get("/recordings", headers=auth(b)).json() == []
    assert client.get("/jobs", headers=auth(b)).json() == []
    assert_error(client.get(f"/recordings/{rec['id']}", headers=auth(b)), 404, "not_found")
    assert_error(client.delete(f"/recordings/{rec['id']}", headers=auth(b)), 404, "not_found")
    assert_error(client.post("/jobs", json={"recording_id": rec["id"]}, headers=auth(b)), 404, "not_found")
    for path in ("", "/report", "/sensors", "/targets", "/cells", "/corrected/radar"):
        assert_error(client.get(f"/jobs/{job['id']}{path}", headers=auth(b)), 404, "not_found")
    assert_error(client.post(f"/jobs/{job['id']}/cancel", headers=auth(b)), 404, "not_found")
    assert client.get(f"/jobs/{job['id']}", headers=auth(a)).json()["status"] == "queued"


# --------------------------------------------------------------------------------------------------
# Bad uploads: each a clear 4xx, nothing stored


def _assert_nothing_stored(settings: Settings) -> None:
    assert stored_files(settings) == []
    assert staged_files(settings) == []
    assert recording_rows(settings) == 0


def _bad_radar_csv(small_dir: Path, row: int, column: str, value: str) -> bytes:
    lines = (small_dir / "radar.csv").read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[row].split(",")
    cells[header.index(column)] = value
    lines[row] = ",".join(cells)
    return ("\n".join(lines) + "\n").encode()


def test_bad_cell_names_file_row_column(client, settings, small_dir):
    key = new_key(settings)
    bad = _bad_radar_csv(small_dir, 5, "range_m", "fast")
    parts = [
        ("sensors", ("sensors.json", (small_dir / "sensors.json").read_bytes(), "application/json")),
        ("files", ("radar.csv", bad, "text/csv")),
    ]
    err = assert_error(client.post("/recordings", files=parts, headers=auth(key)), 422, "invalid_recording")
    d = err["details"]
    assert d["file"] == "radar.csv" and d["column"] == "range_m" and d["row"] == 5, d
    assert "radar.csv" in err["message"] and str(settings.data_path) not in json.dumps(err)
    _assert_nothing_stored(settings)


def test_one_bad_file_rejects_the_whole_upload(client, settings, small_dir):
    """A valid radar.csv plus an invalid gzip CSV: nothing of the upload is kept."""
    key = new_key(settings)
    bad = gzip.compress(b"time,sensor,address,lat_deg,lon_deg,flight_level,nacp,track\n1,ADSB,4CA1F2,north,7.0,300,,\n")
    parts = multipart(*recording_files(small_dir)) + [("files", ("adsb.csv.gz", bad, "application/gzip"))]
    err = assert_error(client.post("/recordings", files=parts, headers=auth(key)), 422, "invalid_recording")
    assert "adsb.csv.gz" in json.dumps(err), err
    _assert_nothing_stored(settings)


def test_bad_sensors_json(client, settings, small_dir):
    key = new_key(settings)
    sensors = json.loads((small_dir / "sensors.json").read_text())
    sensors["sensors"][0]["rotation_periode_s"] = 4.0  # a typo must not be dropped silently
    parts = [
        ("sensors", ("sensors.json", json.dumps(sensors).encode(), "application/json")),
        ("files", ("radar.csv", (small_dir / "radar.csv").read_bytes(), "text/csv")),
    ]
    err = assert_error(client.post("/recordings", files=parts, headers=auth(key)), 422, "invalid_recording")
    assert err["details"]["file"] == "sensors.json" and "rotation_periode_s" in err["message"], err
    _assert_nothing_stored(settings)


@pytest.mark.parametrize("case", ["no_sensors", "no_files", "two_sensors", "duplicate", "extra_field", "not_a_file"])
def test_malformed_form(client, settings, small_dir, case):
    key = new_key(settings)
    sensors = ("sensors.json", (small_dir / "sensors.json").read_bytes(), "application/json")
    radar = ("radar.csv", (small_dir / "radar.csv").read_bytes(), "text/csv")
    data = None
    parts = {
        "no_sensors": [("files", radar)],
        "no_files": [("sensors", sensors)],
        "two_sensors": [("sensors", sensors), ("sensors", sensors), ("files", radar)],
        "duplicate": [("sensors", sensors), ("files", radar), ("files", radar)],
        "extra_field": [("sensors", sensors), ("files", radar), ("notes", ("n.txt", b"x", "text/plain"))],
        "not_a_file": [("sensors", sensors), ("files", radar)],
    }[case]
    if case == "not_a_file":
        data = {"files": "radar.csv"}
    r = client.post("/recordings", files=parts, data=data, headers=auth(key))
    assert_error(r, 400, "invalid_upload")
    _assert_nothing_stored(settings)


def test_not_multipart_is_415(client, settings, small_dir):
    key = new_key(settings)
    r = client.post(
        "/recordings", content=(small_dir / "radar.csv").read_bytes(), headers={**auth(key), "Content-Type": "text/csv"}
    )
    assert_error(r, 415, "unsupported_media_type")
    _assert_nothing_stored(settings)


def test_upload_beyond_the_limit_is_413(tmp_path, small_dir):
    size = (small_dir / "radar.csv").stat().st_size
    settings = make_settings(tmp_path, max_upload_bytes=size // 2)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        key = new_key(settings)
        err = assert_error(upload(c, key, small_dir), 413, "upload_too_large")
        assert err["details"]["max_bytes"] == size // 2

        # without Content-Length (chunked body) the limit is enforced while streaming
        def chunks():
            body = io.BytesIO()
            boundary = "b0undary"
            body.write(
                f'--{boundary}\r\nContent-Disposition: form-data; name="files"; filename="radar.csv"\r\n'
                "Content-Type: text/csv\r\n\r\n".encode()
            )
            body.write((small_dir / "radar.csv").read_bytes())
            body.write(f"\r\n--{boundary}--\r\n".encode())
            data = body.getvalue()
            for i in range(0, len(data), 4096):
                yield data[i : i + 4096]

        r = c.post(
            "/recordings",
            content=chunks(),
            headers={**auth(key), "Content-Type": "multipart/form-data; boundary=b0undary"},
        )
        assert_error(r, 413, "upload_too_large")
    _assert_nothing_stored(settings)


# --------------------------------------------------------------------------------------------------
# Jobs


def test_jobs_create_get_list_cancel(client, settings, small_dir):
    key = new_key(settings)
    rec = upload(client, key, small_dir).json()
    r = client.post("/jobs", json={"recording_id": rec["id"], "options": {"iterations": 2}}, headers=auth(key))
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["Location"] == f"/jobs/{job['id']}"
    assert {
        "id",
        "recording_id",
        "status",
        "stage",
        "progress",
        "error",
        "created_at",
        "started_at",
        "finished_at",
    } <= set(job)
    assert job["status"] == "queued" and job["progress"] == 0.0 and job["error"] is None
    assert job["options"]["iterations"] == 2 and job["chunks"] == settings.chunks
    assert client.get(f"/jobs/{job['id']}", headers=auth(key)).json() == job

    second = client.post("/jobs", json={"recording_id": rec["id"]}, headers=auth(key)).json()
    listed = client.get("/jobs", headers=auth(key)).json()
    assert [j["id"] for j in listed] == [second["id"], job["id"]]
    assert [
        j["id"]
        for j in client.get("/jobs", params={"status": "queued", "limit": 1, "offset": 1}, headers=auth(key)).json()
    ] == [job["id"]]

    for path in ("/report", "/sensors", "/targets", "/cells", "/corrected/radar"):
        err = assert_error(client.get(f"/jobs/{job['id']}{path}", headers=auth(key)), 409, "job_not_finished")
        assert err["details"]["status"] == "queued"

    cancelled = client.post(f"/jobs/{job['id']}/cancel", headers=auth(key))
    assert cancelled.status_code == 200 and cancelled.json()["status"] == "cancelled"
    assert cancelled.json()["finished_at"] is not None
    again = client.post(f"/jobs/{job['id']}/cancel", headers=auth(key))
    assert again.json() == cancelled.json()  # idempotent
    assert_error(client.get(f"/jobs/{job['id']}/report", headers=auth(key)), 409, "job_not_finished")
    assert_error(client.get("/jobs/nope", headers=auth(key)), 404, "not_found")
    assert_error(client.post("/jobs/nope/cancel", headers=auth(key)), 404, "not_found")


@pytest.mark.parametrize(
    "options,fragment",
    [
        ({"iteratons": 3}, "unknown option"),
        ({"iterations": 0}, "iterations"),
        ({"mode": "fast"}, "mode"),
        ({"iterations": "three"}, "iterations"),
    ],
)
def test_invalid_options_are_422(client, settings, small_dir, options, fragment):
    key = new_key(settings)
    rec = upload(client, key, small_dir).json()
    err = assert_error(
        client.post("/jobs", json={"recording_id": rec["id"], "options": options}, headers=auth(key)),
        422,
        "invalid_options",
    )
    assert fragment in err["message"]
    with session_scope(settings.effective_database_url) as s:
        assert s.scalar(select(func.count()).select_from(Job)) == 0


def test_request_validation_and_unknown_routes_use_the_error_shape(client, settings):
    key = new_key(settings)
    assert_error(client.post("/jobs", json={"recording": "x"}, headers=auth(key)), 422, "invalid_request")
    assert_error(
        client.post("/jobs", content=b"{not json", headers={**auth(key), "Content-Type": "application/json"}),
        422,
        "invalid_request",
    )
    assert_error(client.get("/recordings", params={"limit": 0}, headers=auth(key)), 422, "invalid_request")
    assert_error(client.get("/jobs/x/corrected/radars", headers=auth(key)), 422, "invalid_request")
    assert_error(client.get("/nowhere", headers=auth(key)), 404, "not_found")
    assert_error(client.put("/jobs", headers=auth(key)), 405, "method_not_allowed")


def test_too_many_active_jobs_is_429(tmp_path, small_dir):
    settings = make_settings(tmp_path, max_active_jobs_per_key=1)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        key = new_key(settings)
        rec = upload(c, key, small_dir).json()
        first = c.post("/jobs", json={"recording_id": rec["id"]}, headers=auth(key))
        assert first.status_code == 202
        r = c.post("/jobs", json={"recording_id": rec["id"]}, headers=auth(key))
        assert_error(r, 429, "too_many_active_jobs")
        assert r.headers["Retry-After"]
        c.post(f"/jobs/{first.json()['id']}/cancel", headers=auth(key))
        assert c.post("/jobs", json={"recording_id": rec["id"]}, headers=auth(key)).status_code == 202


def test_broker_down_at_job_creation_is_503_and_creates_nothing(tmp_path, small_dir):
    settings = make_settings(tmp_path, broker_url="redis://127.0.0.1:9/0", result_backend="redis://127.0.0.1:9/0")
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        key = new_key(settings)
        rec = upload(c, key, small_dir).json()
        assert_error(c.post("/jobs", json={"recording_id": rec["id"]}, headers=auth(key)), 503, "broker_unavailable")
        assert c.get("/jobs", headers=auth(key)).json() == []

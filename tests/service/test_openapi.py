"""The OpenAPI document against the API's behaviour: every route is exercised (success and each error it can
produce) on the embedded default and every response must carry a status, content type and body that the
document declares for that route (bodies validated with jsonschema against the document's own schemas). Also:
the bearer security scheme, the error model, the typed options (their ranges agree with the estimator's own
checks), the report models against the estimator's output, /docs without a CDN, metrics, gzip, CORS, logs,
Parquet downloads and the 422 for a recording without radar plots.

The succeeded job is made without a worker: the estimator runs in the test process on the ``small_full``
recording (``joint`` mode) and its report and corrected tables are stored as the worker stores them.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import re
import tempfile
from dataclasses import fields
from pathlib import Path
from typing import Any

import jsonschema
import pyarrow.parquet as pq
import pytest
from fastapi.testclient import TestClient

from api.app import create_app
from api.errors import HTTP_STATUS
from api.logs import JsonFormatter, configure_logging
from api.openapi import ANONYMOUS, ROUTE_ERRORS
from api.options import BOUNDS, OptionsError, validate_options
from api.schemas import REPORT_SECTIONS, ReportOut, Term
from atcbias.db import access
from atcbias.db.engine import session_scope
from atcbias.enums import ErrorCode, JobStatus
from atcbias.settings import Settings
from estimator.options import EstimationOptions
from tests.service.conftest import multipart, recording_files

METHODS = ("get", "post", "put", "delete", "patch")


def auth(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


def new_key(settings: Settings, name: str = "k") -> str:
    with session_scope(settings.effective_database_url) as s:
        return access.create_api_key(s, name=name)[1]


# --------------------------------------------------------------------------------------------------
# A service with one succeeded job
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def outcome(full_sim):
    """The estimator's outcome on the small_full recording (joint mode: every section of the report)."""
    import estimator

    return estimator.run(full_sim.recording, {"mode": "joint"}, corrected=True)


def finish_job(settings: Settings, storage, job_id: str, outcome) -> None:
    """Store ``outcome`` as job ``job_id``'s results, as the worker does, and mark the job succeeded."""
    from recording import write_table
    from worker.jobs import json_safe

    keys: dict[str, Any] = {"corrected": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for table, columns in (outcome.corrected or {}).items():
            path = write_table(
                getattr(outcome.recording, table), Path(tmp) / f"{table}.csv", fmt="csv", extra_columns=columns
            )
            key = f"jobs/{job_id}/corrected/{table}.csv"
            storage.put_file(key, path, move=True)
            keys["corrected"][table] = key
    with session_scope(settings.effective_database_url) as s:
        job = access.lock_job(s, job_id=job_id)
        access.transition_job(job, to=JobStatus.running)
        access.store_report(s, job_id=job_id, report=json_safe(outcome.report.to_json()))
        access.transition_job(job, to=JobStatus.succeeded, stage=None, progress=1.0, result_keys=keys)


class Checked:
    """A client whose every response is validated against the app's OpenAPI document."""

    def __init__(self, client: TestClient) -> None:
        self.client = client
        self.doc = client.get("/openapi.json").json()
        self.seen: set[tuple[str, str, int]] = set()

    def operation(self, method: str, url: str) -> tuple[str, dict[str, Any]]:
        path = url.split("?")[0]
        for template, item in self.doc["paths"].items():
            pattern = "^" + re.sub(r"\{[^}]+\}", "[^/]+", template) + "$"
            if re.match(pattern, path) and method in item:
                return template, item[method]
        raise AssertionError(f"{method.upper()} {path} is not in the OpenAPI document")

    def __call__(self, method: str, url: str, **kw: Any):
        r = self.client.request(method.upper(), url, **kw)
        template, op = self.operation(method, url)
        where = f"{method.upper()} {template} -> {r.status_code}"
        assert str(r.status_code) in op["responses"], f"{where} is not documented: {r.text[:300]}"
        self.seen.add((method, template, r.status_code))
        spec = op["responses"][str(r.status_code)]
        if r.status_code == 204:
            assert not r.content
            return r
        ctype = r.headers.get("content-type", "").split(";")[0].strip()
        content = spec.get("content", {})
        assert ctype in content, f"{where}: content type {ctype!r} not documented ({sorted(content)})"
        schema = content[ctype].get("schema")
        if ctype == "application/json" and schema:
            try:
                jsonschema.validate(
                    r.json(), {**schema, "components": self.doc["components"]}, cls=jsonschema.Draft202012Validator
                )
            except jsonschema.ValidationError as exc:
                raise AssertionError(
                    f"{where}: body does not match the documented schema: {exc.message} at {list(exc.absolute_path)}"
                ) from None
        if r.status_code >= 400:
            body = r.json()
            assert set(body["error"]) == {"code", "message", "details"}, body
            assert body["error"]["code"] in json.dumps(spec), f"{where}: code {body['error']['code']} undocumented"
        return r


@pytest.fixture(scope="module")
def service(tmp_path_factory, full_dir, outcome):
    settings = Settings(_env_file=None, data_dir=tmp_path_factory.mktemp("openapi") / "data")
    app = create_app(settings)
    with TestClient(app, raise_server_exceptions=False) as client:
        api = Checked(client)
        key = new_key(settings)
        sensors, files = recording_files(full_dir)
        rec = api("post", "/recordings", files=multipart(sensors, files), headers=auth(key)).json()
        job = api(
            "post", "/jobs", json={"recording_id": rec["id"], "options": {"mode": "joint"}}, headers=auth(key)
        ).json()
        finish_job(settings, app.state.storage, job["id"], outcome)
        queued = api("post", "/jobs", json={"recording_id": rec["id"]}, headers=auth(key)).json()
        yield {
            "api": api,
            "key": key,
            "settings": settings,
            "recording": rec,
            "job": job,
            "queued": queued,
            "full_dir": full_dir,
            "app": app,
        }


# --------------------------------------------------------------------------------------------------
# Every route, every documented outcome
# --------------------------------------------------------------------------------------------------


def test_every_response_matches_its_documented_schema(service):
    api, key, settings = service["api"], service["key"], service["settings"]
    rec, job, queued = service["recording"], service["job"], service["queued"]
    h = auth(key)
    full_dir = service["full_dir"]
    sensors, files = recording_files(full_dir)

    api("get", "/healthz")
    api("get", "/metrics")

    # recordings
    assert api("get", "/recordings", headers=h).status_code == 200
    assert api("get", f"/recordings/{rec['id']}", headers=h).status_code == 200
    assert api("get", "/recordings", params={"limit": 0}, headers=h).status_code == 422
    assert api("get", "/recordings/nope", headers=h).status_code == 404
    assert api("get", "/recordings").status_code == 401
    assert api("get", "/recordings", headers={"Authorization": "Bearer atc_x_y"}).status_code == 401
    revoked = new_key(settings, "gone")
    with session_scope(settings.effective_database_url) as s:
        access.revoke_api_key(s, key_id=revoked.split("_")[1])
    assert api("get", "/recordings", headers=auth(revoked)).status_code == 403
    assert (
        api("post", "/recordings", files=[("sensors", ("sensors.json", sensors.read_bytes()))], headers=h).status_code
        == 400
    )
    assert api("post", "/recordings", content=b"x", headers={**h, "Content-Type": "text/csv"}).status_code == 415
    bad = [("sensors", ("sensors.json", sensors.read_bytes())), ("files", ("radar.csv", b"time,sensor\n1,RA\n"))]
    assert api("post", "/recordings", files=bad, headers=h).status_code == 422
    adsb_only = [p for p in files if not p.name.startswith("radar")]
    other = api("post", "/recordings", files=multipart(sensors, adsb_only), headers=h).json()

    # jobs
    assert api("get", "/jobs", headers=h).status_code == 200
    assert api("get", "/jobs", params={"status": "bogus"}, headers=h).status_code == 422
    assert api("get", f"/jobs/{job['id']}", headers=h).json()["status"] == "succeeded"
    assert api("get", "/jobs/nope", headers=h).status_code == 404
    assert api("post", "/jobs", json={"recording_id": "0" * 32}, headers=h).status_code == 404
    assert api("post", "/jobs", json={"recording_id": "nope"}, headers=h).status_code == 422  # not an id at all
    assert api("post", "/jobs", json={"recording": "x"}, headers=h).status_code == 422
    not_utf8 = api(
        "post", "/jobs", content=b'{"recording_id": "\xff\xfe"}', headers={**h, "Content-Type": "application/json"}
    )
    assert not_utf8.status_code == 400 and not_utf8.json()["error"]["code"] == "bad_request", not_utf8.text
    err = api("post", "/jobs", json={"recording_id": other["id"]}, headers=h)
    assert err.status_code == 422 and err.json()["error"]["code"] == "invalid_recording"
    assert err.json()["error"]["details"]["missing"] == ["radar"] and "no radar plots" in err.json()["error"]["message"]
    err = api(
        "post",
        "/jobs",
        content=b'{"recording_id": "%s", "options": {"transponder_delay_sigma_m": NaN}}' % rec["id"].encode(),
        headers={**h, "Content-Type": "application/json"},
    )
    # refused by the strict JSON reader before the options model (api/guards.py), naming where
    assert err.status_code == 422 and err.json()["error"]["code"] == "invalid_request", err.text
    assert err.json()["error"]["details"]["errors"][0]["location"] == "body.options.transponder_delay_sigma_m"
    assert api("post", f"/jobs/{job['id']}/cancel", headers=h).json()["status"] == "succeeded"  # unchanged
    assert api("post", "/jobs/nope/cancel", headers=h).status_code == 404

    # results
    report = api("get", f"/jobs/{job['id']}/report", headers=h).json()
    assert report["job"]["id"] == job["id"] and report["sensors"] and report["targets"] and report["cells"]
    assert api("get", f"/jobs/{queued['id']}/report", headers=h).status_code == 409
    assert api("get", "/jobs/nope/report", headers=h).status_code == 404
    page = api("get", f"/jobs/{job['id']}/report.html", headers=h)
    assert page.status_code == 200 and "<svg" in page.text
    assert api("get", f"/jobs/{queued['id']}/report.html", headers=h).status_code == 409
    assert api("get", "/jobs/nope/report.html", headers=h).status_code == 404
    for section in REPORT_SECTIONS:
        for fmt in ("json", "csv", "parquet"):
            assert api("get", f"/jobs/{job['id']}/{section}", params={"format": fmt}, headers=h).status_code == 200
        assert api("get", f"/jobs/{job['id']}/{section}", params={"format": "xml"}, headers=h).status_code == 422
        assert api("get", f"/jobs/{queued['id']}/{section}", headers=h).status_code == 409
        assert api("get", f"/jobs/nope/{section}", headers=h).status_code == 404
    for table in ("radar", "adsb", "wam"):
        for fmt in ("csv", "parquet", "asterix"):  # asterix: made from the stored CSV (via Parquet) of an older job
            assert (
                api("get", f"/jobs/{job['id']}/corrected/{table}", params={"format": fmt}, headers=h).status_code == 200
            )
    assert api("get", f"/jobs/{job['id']}/corrected/radars", headers=h).status_code == 422
    assert api("get", f"/jobs/{queued['id']}/corrected/radar", headers=h).status_code == 409
    assert api("get", "/jobs/nope/corrected/radar", headers=h).status_code == 404

    # history of a sensor across recordings (one succeeded job here: one point, no comparison)
    hist = api("get", "/sensors/RA/history", headers=h).json()
    assert {p["job_id"] for p in hist["points"]} == {job["id"]} and hist["alerts"] == []
    assert [p["channel"] for p in hist["points"]] == ["psr", "ssr"]
    csv_page = api("get", "/sensors/RA/history", params={"format": "csv"}, headers=h)
    assert csv_page.status_code == 200 and csv_page.text.startswith("job_id,")
    assert api("get", "/sensors/RA/history", params={"limit": 0}, headers=h).status_code == 422
    assert api("get", "/sensors/nope/history", headers=h).status_code == 404
    page = api("get", "/sensors/RA/history.html", headers=h)
    assert page.status_code == 200 and "<svg" in page.text
    assert api("get", "/sensors/RA/history.html", params={"from": "yesterday"}, headers=h).status_code == 422
    assert api("get", "/sensors/nope/history.html", headers=h).status_code == 404

    # every route that needs a key: without one 401, with a revoked one 403
    ids = {"recording_id": rec["id"], "job_id": job["id"], "table": "radar", "sensor": "RA"}
    for template, item in api.doc["paths"].items():
        for method in (m for m in item if m in METHODS and template not in ANONYMOUS):
            url = template.format(**ids)
            body = {"json": {"recording_id": rec["id"]}} if (method, template) == ("post", "/jobs") else {}
            assert api(method, url, **body).status_code == 401, (method, url)
            assert api(method, url, headers=auth(revoked), **body).status_code == 403, (method, url)

    # deleting last
    assert api("delete", f"/recordings/{other['id']}", headers=h).status_code == 204
    assert api("delete", f"/recordings/{other['id']}", headers=h).status_code == 404

    operations = {(m, p) for p, item in api.doc["paths"].items() for m in item if m in METHODS}
    exercised = {(m, p) for m, p, _ in api.seen}
    assert operations == exercised, operations ^ exercised
    documented_errors = {
        (m, p, int(s))
        for p, item in api.doc["paths"].items()
        for m, op in item.items()
        if m in METHODS
        for s in op["responses"]
        if int(s) >= 400
    }
    missing = {e for e in documented_errors - api.seen if e[2] not in (413, 429, 503)}
    assert not missing, f"documented but not exercised: {sorted(missing)}"  # 413/429/503: test_api.py


def test_document_security_error_model_and_route_table(service):
    doc = service["api"].doc
    assert doc["components"]["securitySchemes"]["bearerAuth"] == {
        "type": "http",
        "scheme": "bearer",
        "description": doc["components"]["securitySchemes"]["bearerAuth"]["description"],
    }
    assert "HTTPValidationError" not in doc["components"]["schemas"]
    error = doc["components"]["schemas"]["ErrorResponse"]
    assert error["required"] == ["error"]
    routes = set()
    for path, item in doc["paths"].items():
        for method, op in item.items():
            routes.add((method, path))
            assert ("security" in op) == (path not in ANONYMOUS), (method, path)
            for status, response in op["responses"].items():
                if int(status) >= 400:
                    assert response["content"]["application/json"]["schema"] == {
                        "$ref": "#/components/schemas/ErrorResponse"
                    }, (method, path, status)
    assert routes == set(ROUTE_ERRORS), routes ^ set(ROUTE_ERRORS)
    for (method, path), statuses in ROUTE_ERRORS.items():
        for status, codes in statuses.items():
            assert all(HTTP_STATUS[ErrorCode(c)] == status for c in codes), (method, path, status, codes)
            assert str(status) in doc["paths"][path][method]["responses"]
    import tomllib

    pyproject = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())
    assert doc["info"]["version"] == pyproject["project"]["version"]
    options = doc["components"]["schemas"]["EstimationOptions"]
    assert options["additionalProperties"] is False
    assert options["properties"]["mode"]["enum"] == ["staged", "joint"]
    assert options["properties"]["iterations"]["minimum"] == 1 and options["properties"]["iterations"]["maximum"] == 20


# --------------------------------------------------------------------------------------------------
# Options: the typed model agrees with the estimator's own checks
# --------------------------------------------------------------------------------------------------


def _accepted_by_estimator(name: str, value: Any) -> bool:
    try:
        EstimationOptions(**{name: value})
        return True
    except ValueError:
        return False


def _accepted_by_api(name: str, value: Any) -> bool:
    try:
        validate_options({name: value})
        return True
    except OptionsError:
        return False


@pytest.mark.parametrize("name", sorted(BOUNDS))
def test_option_ranges_match_the_estimator(name):
    kind = {f.name: f.type for f in fields(EstimationOptions)}[name]
    step = 1 if kind == "int" else 1e-9
    probes = []
    for bound in BOUNDS[name].values():
        bound = int(bound) if kind == "int" else float(bound)
        probes += [bound, bound - step, bound + step]
    for value in probes:
        assert _accepted_by_api(name, value) == _accepted_by_estimator(name, value), (name, value)
    assert any(_accepted_by_api(name, v) for v in probes) and not all(_accepted_by_api(name, v) for v in probes)


@pytest.mark.parametrize(
    "options,fragment",
    [
        ({"iterations": 2.5}, "iterations"),
        ({"iterations": True}, "iterations"),
        ({"min_segment_duration_s": math.inf}, "finite"),
        ({"min_segment_duration_s": "60"}, "number"),
        ({"mode": "fast", "kinematic": "plane"}, "unknown option(s): kinematic"),
    ],
)
def test_invalid_options_are_named(options, fragment):
    with pytest.raises(OptionsError) as info:
        validate_options(options)
    assert fragment in info.value.message
    assert validate_options({"iterations": 2})["iterations"] == 2
    assert validate_options(None) == EstimationOptions().to_dict()


# --------------------------------------------------------------------------------------------------
# The report models describe what the estimator writes
# --------------------------------------------------------------------------------------------------


def _undeclared(value: Any, model, where: str) -> list[str]:
    out = [f"{where}.{k}" for k in value if k not in model.model_fields]
    for name, field in model.model_fields.items():
        sub = value.get(name)
        ann = field.annotation
        for candidate in getattr(ann, "__args__", (ann,)):
            if isinstance(candidate, type) and hasattr(candidate, "model_fields") and isinstance(sub, dict):
                out += _undeclared(sub, candidate, f"{where}.{name}")
    return out


def test_estimator_report_validates_and_every_field_is_declared(outcome):
    report = json.loads(json.dumps(outcome.report.to_json(), default=float))
    job = {
        "id": "j",
        "recording_id": "r",
        "status": "succeeded",
        "stage": None,
        "progress": 1.0,
        "error": None,
        "created_at": "2026-12-04T08:00:00Z",
        "started_at": None,
        "finished_at": None,
        "options": {},
        "iteration": 3,
        "chunks": 1,
    }
    ReportOut.model_validate({"job": job, **report})
    undeclared = [k for k in report if k not in ReportOut.model_fields]
    for section, model in REPORT_SECTIONS.items():
        for i, row in enumerate(report[section]):
            undeclared += _undeclared(row, model, f"{section}[{i}]")
            for name, value in row.items():
                if isinstance(value, dict) and "estimate" in value:
                    assert set(value) == set(Term.model_fields), (section, name, value)
    assert not undeclared, sorted(set(re.sub(r"\[\d+\]", "[]", u) for u in undeclared))
    adsb = [s for s in report["sensors"] if s["channel"] == "adsb"]
    assert adsb and all(s["time_bias_s"]["reference"] for s in adsb)


# --------------------------------------------------------------------------------------------------
# Operations: docs without CDN, metrics, gzip, CORS, logs, Parquet
# --------------------------------------------------------------------------------------------------


def test_docs_pages_load_their_assets_from_the_api(service):
    client = service["api"].client
    for page in ("/docs", "/redoc"):
        r = client.get(page)
        assert r.status_code == 200 and "text/html" in r.headers["content-type"]
        urls = re.findall(r"""(?:src|href)=["']([^"']+)""", r.text) + re.findall(r"""url: ?["']([^"']+)""", r.text)
        assert urls, r.text
        assert not [u for u in urls if u.startswith(("http:", "https:", "//"))], urls
        for url in urls:
            assert client.get(url).status_code == 200, url


def test_metrics_count_jobs_uploads_requests_and_stages(service):
    api = service["api"]
    text = api.client.get("/metrics").text
    values = {
        line.rsplit(" ", 1)[0]: float(line.rsplit(" ", 1)[1])
        for line in text.splitlines()
        if line and not line.startswith("#")
    }
    assert values['atcbias_jobs{status="succeeded"}'] >= 1
    assert values["atcbias_queue_depth"] == values['atcbias_jobs{status="queued"}'] >= 1
    assert values["atcbias_upload_bytes_total"] > sum(p.stat().st_size for p in recording_files(service["full_dir"])[1])
    assert values["atcbias_recordings"] >= 1 and values["atcbias_recording_bytes"] > 0
    assert values['atcbias_http_requests_total{method="POST",route="/recordings",status="201"}'] >= 1
    assert not any('route="/jobs/' in k and "{" not in k.split('route="')[1] for k in values)  # templates, not ids
    stages = {k for k in values if k.startswith("atcbias_stage_duration_seconds_count")}
    assert stages, "the succeeded job's stage timings"
    assert any(k.startswith('atcbias_job_duration_seconds_count{phase="run",status="succeeded"') for k in values)


def test_large_json_is_gzipped(service):
    api, job = service["api"], service["job"]
    r = api.client.get(f"/jobs/{job['id']}/report", headers={**auth(service["key"]), "Accept-Encoding": "gzip"})
    assert r.status_code == 200 and r.headers.get("content-encoding") == "gzip"
    assert r.json()["job"]["id"] == job["id"]  # httpx decompresses


def test_parquet_downloads_have_the_csv_columns_and_keep_codes_as_text(service):
    client, job, h = service["api"].client, service["job"], auth(service["key"])
    for section in REPORT_SECTIONS:
        csv_text = client.get(f"/jobs/{job['id']}/{section}", params={"format": "csv"}, headers=h).text
        table = pq.read_table(
            io.BytesIO(client.get(f"/jobs/{job['id']}/{section}", params={"format": "parquet"}, headers=h).content)
        )
        assert table.column_names == csv_text.splitlines()[0].split(",")
        assert table.num_rows == len(csv_text.splitlines()) - 1
    csv_text = client.get(f"/jobs/{job['id']}/corrected/radar", headers=h).text
    table = pq.read_table(
        io.BytesIO(client.get(f"/jobs/{job['id']}/corrected/radar", params={"format": "parquet"}, headers=h).content)
    )
    assert table.num_rows == len(csv_text.splitlines()) - 1
    assert table.column_names == csv_text.splitlines()[0].split(",")
    assert str(table.schema.field("mode3a").type) == "string" and str(table.schema.field("range_m").type) == "double"
    header = csv_text.splitlines()[0].split(",")
    first = csv_text.splitlines()[1].split(",")
    column = header.index("range_m_corrected")
    assert table.column("range_m_corrected")[0].as_py() == pytest.approx(float(first[column]))


def test_sensor_tables_carry_the_accuracy_against_adsb(service, outcome):
    """The sensors CSV has the accuracy blocks as flat columns, ADS-B ones included, with the report's numbers; a
    channel without ADS-B plots has plots 0 and empty cells, and no column is named after a null block."""
    client, job, h = service["api"].client, service["job"], auth(service["key"])
    text = client.get(f"/jobs/{job['id']}/sensors", params={"format": "csv"}, headers=h).text
    columns = text.splitlines()[0].split(",")
    assert "accuracy_adsb_reference_before_correction" not in columns
    base = "accuracy_adsb_reference"
    wanted = [f"{base}_plots"] + [
        f"{base}_{phase}_{key}_{stat}"
        for phase in ("before_correction", "after_correction")
        for key in ("range_m", "azimuth_deg", "along_track_m", "across_track_m")
        for stat in ("mean", "rms")
    ]
    assert set(wanted) <= set(columns)
    report = json.loads(json.dumps(outcome.report.to_json(), default=float))
    cells = list(csv.DictReader(io.StringIO(text)))
    radar = [s for s in report["sensors"] if s["channel"] in ("psr", "ssr", "modes")]
    without = 0
    for s in radar:
        row = next(c for c in cells if (c["sensor"], c["channel"]) == (s["sensor"], s["channel"]))
        block = s["accuracy"]["adsb_reference"]
        assert int(row[f"{base}_plots"]) == block["plots"]
        if block["plots"]:
            after = block["after_correction"]["range_m"]["rms"]
            assert float(row[f"{base}_after_correction_range_m_rms"]) == pytest.approx(after, rel=1e-12)
        else:
            without += 1
            assert all(row[c] == "" for c in wanted[1:])
    assert without >= 1 and without < len(radar)


def test_cors_only_for_the_listed_origins(tmp_path):
    settings = Settings(_env_file=None, data_dir=tmp_path / "data", cors_origins="https://dash.example.org")
    with TestClient(create_app(settings)) as client:
        pre = {"Access-Control-Request-Method": "GET", "Access-Control-Request-Headers": "authorization"}
        ok = client.options("/recordings", headers={"Origin": "https://dash.example.org", **pre})
        assert ok.headers.get("access-control-allow-origin") == "https://dash.example.org"
        other = client.options("/recordings", headers={"Origin": "https://elsewhere.example.org", **pre})
        assert "access-control-allow-origin" not in other.headers
    with TestClient(create_app(Settings(_env_file=None, data_dir=tmp_path / "d2"))) as client:
        r = client.get("/healthz", headers={"Origin": "https://dash.example.org"})
        assert "access-control-allow-origin" not in r.headers


def test_access_log_and_json_log_lines(service, caplog):
    with caplog.at_level(logging.INFO, logger="atcbias.access"):
        service["api"].client.get("/jobs/nope", headers=auth(service["key"]))
    records = [r for r in caplog.records if r.name == "atcbias.access"]
    assert records and records[-1].status == 404 and records[-1].route == "/jobs/{job_id}"
    line = json.loads(JsonFormatter().format(records[-1]))
    assert line["level"] == "info" and line["logger"] == "atcbias.access" and line["status"] == 404
    assert line["path"] == "/jobs/nope" and line["duration_ms"] >= 0 and line["time"].endswith("+00:00")
    root = logging.getLogger()
    others = logging.StreamHandler(io.StringIO())
    root.addHandler(others)
    before = list(root.handlers)
    try:
        handler = configure_logging("info", "json")
        again = configure_logging("info", "json")
        assert handler not in root.handlers and again in root.handlers  # replaced, not added twice
        assert others in root.handlers  # others' handlers untouched
        assert sum(getattr(h, "_atcbias", False) for h in root.handlers) == 1
    finally:
        for h in list(root.handlers):
            if h not in before or h is others:
                root.removeHandler(h)

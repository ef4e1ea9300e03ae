"""Nothing read is dropped silently: a wrong SIC in sensors.json for one radar of an ASTERIX recording is
reported in the upload response, on the recording, in the job's report and by the CLI."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from tests.service.conftest import multipart, recording_files, wait_job


@pytest.fixture(scope="module")
def wrong_sic(tmp_path_factory):
    """The ``small`` preset as ASTERIX, with radar RB's SIC in sensors.json changed (12 -> 99)."""
    import simulator
    from simulator.cli import write_simulation

    out = tmp_path_factory.mktemp("wrong_sic")
    write_simulation(simulator.simulate("small", 5), out, "asterix")
    (out / "truth.json").unlink(missing_ok=True)
    config = json.loads((out / "sensors.json").read_text())
    rb = next(s for s in config["sensors"] if s["id"] == "RB")
    rb["sic"] = 99
    (out / "sensors.json").write_text(json.dumps(config))
    return out


def _warned(ingest: dict) -> str:
    text = json.dumps(ingest["warnings"])
    assert "RB" in text, text  # the sensor of sensors.json without data
    assert "12" in text, text  # the SAC/SIC found in the data without a sensor
    return text


def test_upload_recording_and_report_name_the_dropped_radar(make_service, wrong_sic):
    svc = make_service()
    svc.serve()
    with svc.client(svc.key()) as c:
        sensors, files = recording_files(wrong_sic)
        up = c.post("/recordings", files=multipart(sensors, files))
        assert up.status_code == 201, up.text
        rec = up.json()
        _warned(rec["ingest"])
        assert rec["ingest"]["files"] and all("records_read" in f for f in rec["ingest"]["files"])
        assert c.get(f"/recordings/{rec['id']}").json()["ingest"] == rec["ingest"]
        job = c.post("/jobs", json={"recording_id": rec["id"], "options": {"iterations": 2}}).json()
        done = wait_job(c, job["id"], service=svc, timeout=300)
        assert done["status"] == "succeeded", done
        report = c.get(f"/jobs/{job['id']}/report").json()
    assert report["ingest"] == rec["ingest"]


def test_cli_reports_the_dropped_radar(wrong_sic, tmp_path):
    from cli.main import app

    out = tmp_path / "r.json"
    result = CliRunner().invoke(app, ["estimate", str(wrong_sic), "--out", str(out), "--options", '{"iterations": 2}'])
    assert result.exit_code == 0, result.output
    assert "RB" in result.output
    _warned(json.loads(out.read_text())["ingest"])

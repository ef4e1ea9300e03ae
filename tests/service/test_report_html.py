"""The HTML report through the service and the CLI: served per job with the job's auth, linked from the job,
self-contained (no URL to fetch), the same page the CLI writes from the same recording."""

from __future__ import annotations

import json
import re

from typer.testing import CliRunner

from tests.service.conftest import multipart, recording_files, wait_job

EXTERNAL = re.compile(r"(src|href)\s*=\s*[\"']?(https?:)?//", re.I)


def test_report_html_is_served_linked_and_self_contained(make_service, small_dir):
    svc = make_service()
    svc.serve()
    with svc.client(svc.key()) as c:
        sensors, files = recording_files(small_dir)
        rec = c.post("/recordings", files=multipart(sensors, files)).raise_for_status().json()
        job = c.post("/jobs", json={"recording_id": rec["id"], "options": {"iterations": 2}}).json()
        assert c.get(f"/jobs/{job['id']}/report.html").status_code in (409, 200)
        done = wait_job(c, job["id"], service=svc, timeout=300)
        assert done["status"] == "succeeded", done
        assert done["links"]["report_html"] == f"/jobs/{job['id']}/report.html"
        page = c.get(done["links"]["report_html"])
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        html = page.text
        report = c.get(f"/jobs/{job['id']}/report").json()
        with svc.client(svc.key("other")) as other:
            assert other.get(done["links"]["report_html"]).status_code == 404  # same tenancy as the JSON
    assert "<svg" in html and not EXTERNAL.search(html)
    for s in report["sensors"]:
        assert s["sensor"] in html
    assert "Residuals" in html or "residuals" in html  # figure data stored by the worker was used


def test_cli_writes_the_page_and_renders_a_saved_report(small_dir, tmp_path):
    from cli.main import app

    runner = CliRunner()
    out, page, figures = tmp_path / "r.json", tmp_path / "r.html", tmp_path / "f.json"
    result = runner.invoke(
        app,
        [
            "estimate",
            str(small_dir),
            "--out",
            str(out),
            "--html",
            str(page),
            "--figures",
            str(figures),
            "--options",
            '{"iterations": 2}',
        ],
    )
    assert result.exit_code == 0, result.output
    assert page.exists() and json.loads(figures.read_text())
    again = tmp_path / "again.html"
    result = runner.invoke(app, ["report", str(out), "--html", str(again), "--figures", str(figures)])
    assert result.exit_code == 0, result.output
    assert again.read_text(encoding="utf-8") == page.read_text(encoding="utf-8")
    result = runner.invoke(app, ["report", str(figures.parent / "missing.json"), "--html", str(again)])
    assert result.exit_code == 2

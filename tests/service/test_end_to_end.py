"""The service as processes: API and real Celery worker processes over HTTP.

``embedded``: the default settings (SQLite database, SQL broker transport, database result backend, local storage),
started as ``atcbias serve`` or as ``atcbias api`` + ``atcbias worker``. ``production`` (``service``): PostgreSQL and
Redis (broker and result backend) with ``atcbias api`` + ``atcbias worker`` processes.
"""

from __future__ import annotations

import csv
import io
import time

import pytest
from sqlalchemy import func, select

import estimator
from atcbias.db import access
from atcbias.db.models import STATE_CHUNK, JobArtifact
from tests.service.conftest import multipart, recording_files, wait_job
from tests.service.test_worker_steps import assert_same_report
from worker.jobs import json_safe

BACKENDS = ["embedded", pytest.param("production", marks=pytest.mark.service)]


@pytest.fixture(params=BACKENDS)
def deployment(request, make_service):
    """``make(**settings)`` of a deployment on the parametrised backend."""

    def make(**settings):
        if request.param == "production":
            pg, redis = request.getfixturevalue("pg_url"), request.getfixturevalue("redis_url")
            settings = {"database_url": pg, "broker_url": redis, "result_backend": redis, **settings}
        return make_service(**settings)

    make.backend = request.param
    return make


def upload(client, directory) -> dict:
    r = client.post("/recordings", files=multipart(*recording_files(directory)))
    assert r.status_code == 201, r.text
    return r.json()


def start_job(client, recording_id: str, options: dict | None = None) -> dict:
    r = client.post("/jobs", json={"recording_id": recording_id, "options": options or {}})
    assert r.status_code == 202, r.text
    return r.json()


def direct_estimate(sim, options: dict, chunks: int) -> dict:
    return json_safe(
        estimator.estimate(sim.recording, estimator.EstimationOptions.from_dict(options), n_chunks=chunks).to_json()
    )


def assert_results_once(svc, job_id: str, report: dict) -> None:
    """The job's one stored report (primary key job_id) is the one the API served."""
    with svc.db() as s:
        stored = access.get_report(s, job_id=job_id)
    assert stored is not None
    for section in ("sensors", "targets", "cells"):
        assert stored[section] == report[section]


def chunk_workers(svc, job_id: str) -> dict[str, int]:
    """Track-pass chunks stored per worker."""
    with svc.db() as s:
        rows = s.execute(
            select(JobArtifact.worker, func.count())
            .where(JobArtifact.job_id == job_id, JobArtifact.chunk != STATE_CHUNK)
            .group_by(JobArtifact.worker)
        )
        return {w: n for w, n in rows}


def test_upload_job_report(deployment, full_dir, full_sim):
    svc = deployment(chunks="3")
    if deployment.backend == "embedded":
        svc.serve()  # API and worker in one command
    else:
        svc.api()
        svc.worker()
    with svc.client(svc.key()) as c:
        rec = upload(c, full_dir)
        assert rec["tables"] == full_sim.recording.table_counts()
        job = start_job(c, rec["id"], {"iterations": 2})
        seen = []
        done = wait_job(
            c,
            job["id"],
            service=svc,
            until=lambda j: seen.append((j["iteration"], j["progress"])) or j["status"] in ("succeeded", "failed"),
        )
        assert done["status"] == "succeeded", (done, svc.logs())
        assert done["progress"] == 1.0 and done["error"] is None and done["started_at"] and done["finished_at"]
        assert done["iteration"] >= 2 and seen == sorted(seen)  # iterations and progress only go forward
        report = c.get(f"/jobs/{job['id']}/report").json()
        assert set(report) >= {"job", "sensors", "targets", "cells"} and report["job"]["id"] == job["id"]
        want = direct_estimate(full_sim, {"iterations": 2}, 3)
        for section in ("sensors", "targets", "cells"):
            assert report[section], section
            assert_same_report(report[section], want[section])
            assert c.get(f"/jobs/{job['id']}/{section}").json() == report[section]
        r = c.get(f"/jobs/{job['id']}/sensors", params={"format": "csv"})
        assert r.headers["content-type"].startswith("text/csv")
        rows = list(csv.DictReader(io.StringIO(r.text)))
        assert [(x["sensor"], x["channel"]) for x in rows] == [(s["sensor"], s["channel"]) for s in report["sensors"]]
        first = report["sensors"][0]["range_bias_m"]
        assert float(rows[0]["range_bias_m"]) == first["estimate"]
        assert float(rows[0]["range_bias_m_sigma"]) == first["sigma"]
        assert [float(rows[0]["range_bias_m_ci95_low"]), float(rows[0]["range_bias_m_ci95_high"])] == first["ci95"]
        targets = list(csv.DictReader(io.StringIO(c.get(f"/jobs/{job['id']}/targets?format=csv").text)))
        assert [t["target"] for t in targets] == [t["target"] for t in report["targets"]]
        cells = list(csv.DictReader(io.StringIO(c.get(f"/jobs/{job['id']}/cells?format=csv").text)))
        assert [(int(x["cell_x"]), int(x["cell_y"])) for x in cells] == [tuple(x["cell"]) for x in report["cells"]]
        assert float(cells[0]["x_bias_m"]) == report["cells"][0]["x_bias_m"]["estimate"]
        for table, extra in (
            ("radar", {"range_m_corrected", "azimuth_deg_corrected", "time_corrected"}),
            ("adsb", {"time_corrected"}),
            ("wam", {"lat_deg_corrected", "lon_deg_corrected"}),
        ):
            r = c.get(f"/jobs/{job['id']}/corrected/{table}")
            assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv"), (table, r.text[:300])
            corrected = list(csv.DictReader(io.StringIO(r.text)))
            assert len(corrected) == len(getattr(full_sim.recording, table)), table
            assert extra <= set(corrected[0]), (table, list(corrected[0]))
    assert_results_once(svc, job["id"], report)


def test_two_workers_share_one_jobs_chunks(deployment, small_dir):
    svc = deployment(chunks="8")
    svc.api()
    svc.worker("worker-a")
    svc.worker("worker-b")
    with svc.client(svc.key()) as c:
        rec = upload(c, small_dir)
        job = start_job(c, rec["id"], {"iterations": 3})
        done = wait_job(c, job["id"], service=svc)
        assert done["status"] == "succeeded", (done, svc.logs())
        report = c.get(f"/jobs/{job['id']}/report").json()
    per_worker = chunk_workers(svc, job["id"])
    assert len(per_worker) == 2, per_worker  # both worker processes computed chunks of this one job
    assert sum(per_worker.values()) == 3 * len(
        estimator.track_chunks(estimator.prepare(estimator_recording(small_dir), {"iterations": 3}), 8)
    )
    assert_results_once(svc, job["id"], report)


def estimator_recording(directory):
    import recording

    return recording.load_recording(*recording_files(directory))


@pytest.mark.slow
def test_worker_killed_mid_job_is_recovered(deployment, small_dir, small_sim):
    options = {"iterations": 20}
    svc = deployment(chunks="4")  # Redis would redeliver the lost messages only after an hour: the sweep recovers
    svc.api()
    first = svc.worker("worker-1")
    with svc.client(svc.key()) as c:
        rec = upload(c, small_dir)
        job = start_job(c, rec["id"], options)
        mid = wait_job(
            c,
            job["id"],
            until=lambda j: j["iteration"] >= 3 or j["status"] != "queued" and j["status"] != "running",
            timeout=120,
            service=svc,
        )
        first.kill()  # SIGKILL, main process and pool together
        assert mid["status"] == "running", mid
        killed = c.get(f"/jobs/{job['id']}").json()
        assert killed["status"] == "running" and killed["iteration"] < 20
        time.sleep(1.0)
        assert c.get(f"/jobs/{job['id']}").json()["iteration"] == killed["iteration"]  # nobody works on it now
        svc.worker("worker-2")
        done = wait_job(c, job["id"], timeout=180, service=svc)
        assert done["status"] == "succeeded", (done, svc.logs())
        report = c.get(f"/jobs/{job['id']}/report").json()
    assert_same_report(report["sensors"], direct_estimate(small_sim, options, 4)["sensors"])
    assert_results_once(svc, job["id"], report)
    workers = chunk_workers(svc, job["id"])
    assert len(workers) == 2, workers  # the killed worker's chunks were kept, the new one did the rest
    # (whether messages died with the worker depends on the instant of the kill: if so, the sweep dispatched
    # the job again, test_lost_messages_are_dispatched_again below makes sure of that path)


def test_lost_messages_are_dispatched_again(deployment, small_dir):
    """The job's message is lost before any worker saw it (broker data lost); the sweep of a worker started
    later finds the silent job and dispatches it again."""
    from api.queue import make_client

    svc = deployment()
    svc.api()
    with svc.client(svc.key()) as c:
        rec = upload(c, small_dir)
        job = start_job(c, rec["id"], {"iterations": 2})
        assert make_client(svc.settings).control.purge() >= 1
        svc.worker()
        done = wait_job(c, job["id"], timeout=120, service=svc)
        assert done["status"] == "succeeded", (done, svc.logs())
        report = c.get(f"/jobs/{job['id']}/report").json()
    with svc.db() as s:
        row = access.get_job(s, job_id=job["id"], api_key_id=None)
    assert row.dispatches >= 3, row.dispatches  # created (1), dispatched again by the sweep (2), started (3)
    assert_results_once(svc, job["id"], report)


def test_cancel_stops_a_running_job(make_service, small_dir):
    svc = make_service(chunks="4")
    svc.serve()
    with svc.client(svc.key()) as c:
        rec = upload(c, small_dir)
        job = start_job(c, rec["id"], {"iterations": 20})
        wait_job(c, job["id"], until=lambda j: j["iteration"] >= 2, service=svc)
        cancelled = c.post(f"/jobs/{job['id']}/cancel").json()
        assert cancelled["status"] == "cancelled"
        with svc.db() as s:
            n_at_cancel = len(access.list_artifacts(s, job_id=job["id"]))
        time.sleep(2.0)
        after = c.get(f"/jobs/{job['id']}").json()
        assert after["status"] == "cancelled" and after["iteration"] <= cancelled["iteration"] + 1
        assert c.get(f"/jobs/{job['id']}/report").status_code == 409
        assert c.post(f"/jobs/{job['id']}/cancel").json() == after
    with svc.db() as s:
        artifacts = access.list_artifacts(s, job_id=job["id"])
        assert access.get_report(s, job_id=job["id"]) is None
    assert len(artifacts) <= n_at_cancel + 1  # at most the chunk that was running when it was cancelled
    assert all(a.data is None for a in artifacts)


def test_a_failing_job_records_why(make_service, small_dir):
    svc = make_service()
    svc.serve()
    with svc.client(svc.key()) as c:
        rec = upload(c, small_dir)
        with svc.db() as s:
            row = access.get_recording(s, recording_id=rec["id"], api_key_id=None)
            files_key = row.file_keys[0]["key"]
        (svc.settings.data_path / "storage" / files_key).unlink()  # the stored recording is damaged
        job = start_job(c, rec["id"])
        done = wait_job(c, job["id"], service=svc)
        assert done["status"] == "failed", done
        assert done["error"]["code"] == "storage_error" and "radar.csv" in done["error"]["message"]
        err = c.get(f"/jobs/{job['id']}/report").json()["error"]
        assert err["code"] == "job_not_finished" and err["details"]["error"] == done["error"]

"""The preparation of a recording of several association windows spread over workers (``worker.preparation``):
window by window on SQLite and PostgreSQL, the steps called directly as workers on other hosts would, and through
two real Celery worker processes. The report equals the one-process estimate (``estimator.estimate``, which runs
the same rounds in one process) to 1e-9."""

from __future__ import annotations

import dataclasses
import io
import re
from pathlib import Path

import numpy as np
import pytest

import estimator
from estimator.association.windows import WindowLabels
from estimator.preparation import PREPARING_SHARE
from tests.service.conftest import recording_files, wait_job
from tests.service.test_end_to_end import deployment, start_job, upload  # noqa: F401  (fixture)
from tests.service.test_worker_steps import (
    assert_same_results,
    finish_job,
    get_job,
    new_job,
    one_process_report,
    rt,  # noqa: F401  (fixture)
    s3_hosts,
    stored_report,
)
from worker import artifacts, jobs, preparation

WINDOW_S = 1800.0
OPTIONS = {"iterations": 2, "association_window_s": WINDOW_S}


@pytest.fixture(scope="module")
def long_dir(tmp_path_factory) -> Path:
    """An unlabelled recording of the paper's radars over 1.5 h, 16 aircraft: three association windows."""
    import simulator
    from simulator.cli import write_simulation

    scenario = simulator.preset("paper")
    scenario = dataclasses.replace(scenario, fleet=dataclasses.replace(scenario.fleet, n_aircraft=16))
    out = tmp_path_factory.mktemp("long_unlabelled")
    write_simulation(simulator.simulate(scenario, 3, labels=False), out, "csv")
    return out


def long_recording(directory: Path):
    import recording

    return recording.load_recording(*recording_files(directory))


def test_the_recording_has_several_windows(long_dir):
    rec = long_recording(long_dir)
    options = estimator.EstimationOptions.from_dict(OPTIONS)
    from estimator.preparation import association_windows

    assert len(association_windows(rec, options)) == 3
    assert (
        association_windows(rec, estimator.EstimationOptions())
        and len(association_windows(rec, estimator.EstimationOptions())) == 1
    )  # the default 2 h windows hold it whole


def test_windows_are_associated_by_other_workers_and_the_report_is_the_one_process_one(rt, long_dir):  # noqa: F811
    job_id = new_job(rt, long_dir, options=OPTIONS)
    step = jobs.advance(rt, job_id, None)
    assert (step.kind, step.round, step.chunks) == ("associate", 1, (0, 1, 2))
    assert get_job(rt, job_id).stage == "preparing"
    for round_ in (1, 2):
        for k in step.chunks:
            jobs.clear_caches()  # each window on a worker of its own
            assert preparation.associate_window(rt, job_id, round_, k)
            assert not preparation.associate_window(rt, job_id, round_, k)  # run twice: stored once
        # the labels travel as a worker.artifacts archive (npz, read without pickle)
        blob = b"".join(rt.storage.read_chunks(preparation.window_key(job_id, round_, 0)))
        with np.load(io.BytesIO(blob), allow_pickle=False) as archive:
            assert "header" in archive.files
        assert artifacts.loads(blob, WindowLabels).window.index == 0
        jobs.clear_caches()
        step = preparation.prepare_round(rt, job_id, round_)
        if round_ == 1:
            assert (step.kind, step.round, step.chunks) == ("associate", 2, (0, 1, 2))
            assert rt.storage.exists(preparation.offsets_key(job_id))
    assert step.kind == "iterate" and step.iteration == 0
    assert rt.storage.exists(jobs.problem_key(job_id))
    job = get_job(rt, job_id)
    assert job.stage == "radar_track" and job.progress >= PREPARING_SHARE - 1e-12
    jobs.clear_caches()
    assert finish_job(rt, job_id, step)
    report, want = stored_report(rt, job_id), one_process_report(long_recording(long_dir), OPTIONS)
    assert_same_results(report, want)
    got_assoc, want_assoc = (dict(r["diagnostics"]["association"]) for r in (report, want))
    assert got_assoc.pop("timings", None) is not None and want_assoc.pop("timings", None) is not None
    assert got_assoc == want_assoc  # the same rows associated, the same aircraft, the same reasons
    changes = report["diagnostics"]["reassociation_changed_rows"]
    assert changes == want["diagnostics"]["reassociation_changed_rows"]
    assert not list((rt.storage.root / "jobs" / job_id).rglob("window-*.npz"))  # gone with the job's end


def test_a_lost_window_is_associated_by_the_round_and_a_resumed_job_goes_on(rt, long_dir):  # noqa: F811
    job_id = new_job(rt, long_dir, options=OPTIONS)
    step = jobs.advance(rt, job_id, None)
    assert preparation.associate_window(rt, job_id, 1, 0)  # windows 1 and 2: their tasks are lost
    token = get_job(rt, job_id).dispatches
    jobs.clear_caches()
    resumed = jobs.advance(rt, job_id, token)  # the sweep's resume message
    assert (resumed.kind, resumed.round, resumed.chunks) == ("associate", 1, (1, 2))
    step = preparation.prepare_round(rt, job_id, 1)  # associates the two missing windows itself
    assert all(rt.storage.exists(preparation.window_key(job_id, 1, k)) for k in range(3))
    assert step.kind == "associate" and step.round == 2
    token = get_job(rt, job_id).dispatches
    assert jobs.advance(rt, job_id, token).kind == "associate"  # round 2 still to do
    step = preparation.prepare_round(rt, job_id, 2)
    assert step.kind == "iterate"
    assert finish_job(rt, job_id, step)
    assert_same_results(stored_report(rt, job_id), one_process_report(long_recording(long_dir), OPTIONS))


@pytest.mark.parametrize("damage", [b"not an archive", "bare npz"])
def test_an_unreadable_window_is_associated_again_by_the_round(rt, long_dir, damage):  # noqa: F811
    """A stored window that is not an artifact of this version (damaged, or the bare ``np.savez`` of an earlier
    worker version) is associated again by the round's serial step; the report is the one-process one."""
    job_id = new_job(rt, long_dir, options=OPTIONS)
    step = jobs.advance(rt, job_id, None)
    for k in step.chunks:
        assert preparation.associate_window(rt, job_id, 1, k)
    key = preparation.window_key(job_id, 1, 1)
    if damage == "bare npz":
        buffer = io.BytesIO()
        np.savez(buffer, window=np.array([1.0, 0.0, 1.0, 0.0, 1.0]))
        damage = buffer.getvalue()
    rt.storage.delete_prefix(key)
    with rt.storage.writer(key) as fh:
        fh.write(damage)
    assert preparation._stored_window(rt, job_id, 1, 1) is None
    step = preparation.prepare_round(rt, job_id, 1)
    assert step.kind == "associate" and step.round == 2
    assert artifacts.loads(b"".join(rt.storage.read_chunks(key)), WindowLabels).window.index == 1  # stored again
    for k in step.chunks:
        assert preparation.associate_window(rt, job_id, 2, k)
    step = preparation.prepare_round(rt, job_id, 2)
    assert finish_job(rt, job_id, step)
    assert_same_results(stored_report(rt, job_id), one_process_report(long_recording(long_dir), OPTIONS))


def test_a_cancelled_job_stores_no_window(rt, long_dir):  # noqa: F811
    from atcbias.db import access

    job_id = new_job(rt, long_dir, options=OPTIONS)
    jobs.advance(rt, job_id, None)
    with rt.session() as s:
        job = access.get_job(s, job_id=job_id, api_key_id=None)
        access.cancel_job(s, job_id=job_id, api_key_id=job.api_key_id)
    assert not preparation.associate_window(rt, job_id, 1, 0)
    assert preparation.prepare_round(rt, job_id, 1) is None
    assert not rt.storage.exists(preparation.window_key(job_id, 1, 0))


def test_two_celery_workers_share_the_windows(deployment, long_dir):  # noqa: F811
    svc = deployment(chunks="4")
    svc.api()
    svc.worker("worker-a")
    svc.worker("worker-b")
    with svc.client(svc.key()) as c:
        rec = upload(c, long_dir)
        job = start_job(c, rec["id"], OPTIONS)
        done = wait_job(c, job["id"], service=svc, timeout=300)
        assert done["status"] == "succeeded", (done, svc.logs())
        report = c.get(f"/jobs/{job['id']}/report").json()
    windows = re.findall(rf"job {job['id']}: window (\d) of round (\d) associated", svc.logs())
    assert set(windows) == {(str(k), str(r)) for r in (1, 2) for k in range(3)}
    parts = re.findall(rf"job {job['id']}: conclusion part (\w+) made", svc.logs())
    assert sorted(parts) == ["radar", "report"]  # the conclusion's parts, each a task of the workers
    assert_same_results(report, one_process_report(long_recording(long_dir), OPTIONS))


def test_without_reassociation_the_first_round_ends_the_preparation(rt, long_dir):  # noqa: F811
    options = {**OPTIONS, "reassociate": False}
    job_id = new_job(rt, long_dir, options=options)
    step = jobs.advance(rt, job_id, None)
    assert (step.kind, step.round) == ("associate", 1)
    for k in step.chunks:
        assert preparation.associate_window(rt, job_id, 1, k)
    step = preparation.prepare_round(rt, job_id, 1)
    assert step.kind == "iterate" and not rt.storage.exists(preparation.offsets_key(job_id))
    assert finish_job(rt, job_id, step)
    assert_same_results(stored_report(rt, job_id), one_process_report(long_recording(long_dir), options))


def test_the_plan_is_made_once_and_the_windows_read_only_their_rows(rt, long_dir, monkeypatch):  # noqa: F811
    """The job's first step makes the plan (windows, height model) from the plan's columns of the recording
    alone and stores it; each window's task, on a worker of its own, reads the plan and only its window's rows,
    never the whole recording; the first round's serial step reads the first round's columns and then the
    first estimate's plots whole, the second's stitches on the stamps and labels and then reads the whole
    recording. The report is the one-process one."""
    import estimator.preparation
    import recording

    plans, wholes, windows, column_reads = [], [], [], []
    plan_of, load_recording = estimator.preparation.plan_of, jobs.load_recording
    read_window = recording.read_stored_window

    def counted_load(*a, **kw):
        (wholes if kw.get("columns") is None else column_reads).append(kw.get("columns"))
        return load_recording(*a, **kw)

    row_reads: list[dict] = []
    load_rows = jobs.load_rows
    monkeypatch.setattr(estimator.preparation, "plan_of", lambda *a, **kw: plans.append(1) or plan_of(*a, **kw))
    monkeypatch.setattr(jobs, "load_recording", counted_load)
    monkeypatch.setattr(jobs, "load_rows", lambda *a, **kw: row_reads.append(kw["rows"]) or load_rows(*a, **kw))
    monkeypatch.setattr(
        recording, "read_stored_window", lambda *a, **kw: windows.append(a[2:4]) or read_window(*a, **kw)
    )
    job_id = new_job(rt, long_dir, options=OPTIONS)
    step = jobs.advance(rt, job_id, None)
    assert (len(plans), len(wholes)) == (1, 0) and rt.storage.exists(preparation.plan_key(job_id))
    assert column_reads == [estimator.preparation.PLAN_COLUMNS]  # the plan: its columns only
    for round_ in (1, 2):
        for k in step.chunks:
            jobs.clear_caches()  # each window on a worker of its own
            assert preparation.associate_window(rt, job_id, round_, k)
        assert (len(plans), len(wholes)) == (1, 0)  # the windows: the stored plan and their own rows
        jobs.clear_caches()
        step = preparation.prepare_round(rt, job_id, round_)
        assert (len(plans), len(wholes)) == (1, round_ - 1)  # round 2 read the recording whole, round 1 did not
    assert column_reads == [
        estimator.preparation.PLAN_COLUMNS,
        estimator.preparation.FIRST_ROUND_COLUMNS,
        estimator.preparation.STITCH_COLUMNS,  # round 2 stitches on the stamps and labels, then reads it whole
    ]
    assert len(row_reads) == 1 and set(row_reads[0]) == {"radar"}  # the first estimate's plots, whole
    sample = row_reads[0]["radar"]  # within the budget: every labelled plot
    assert 0.9 * len(long_recording(long_dir).radar) < len(sample) <= len(long_recording(long_dir).radar)
    assert np.all(np.diff(sample) > 0)
    plan = artifacts.loads(b"".join(rt.storage.read_chunks(preparation.plan_key(job_id))), estimator.preparation.Plan)
    assert windows == [(w.lo, w.hi) for w in plan.windows] * 2
    assert plan.atmosphere.used == one_process_atmosphere(long_dir)
    # an unreadable plan is made again
    with rt.storage.writer(preparation.plan_key(job_id)) as fh:
        fh.write(b"damaged")
    jobs.clear_caches()
    assert preparation.plan_for(rt, job_id)[2].windows == plan.windows and len(plans) == 2
    assert step.kind == "iterate"
    assert finish_job(rt, job_id, step)
    assert_same_results(stored_report(rt, job_id), one_process_report(long_recording(long_dir), OPTIONS))


def one_process_atmosphere(directory: Path) -> str:
    from estimator.atmosphere import height_model

    return height_model(long_recording(directory), estimator.EstimationOptions.from_dict(OPTIONS).atmosphere).used


def test_a_recording_stored_before_its_tables_is_read_whole_by_the_windows(rt, long_dir):  # noqa: F811
    job_id = new_job(rt, long_dir, options=OPTIONS, tables=False)
    step = jobs.advance(rt, job_id, None)
    for round_ in (1, 2):
        for k in step.chunks:
            jobs.clear_caches()
            assert preparation.associate_window(rt, job_id, round_, k)
        step = preparation.prepare_round(rt, job_id, round_)
    assert finish_job(rt, job_id, step)
    assert_same_results(stored_report(rt, job_id), one_process_report(long_recording(long_dir), OPTIONS))


def test_windows_on_two_hosts_read_their_rows_from_s3(db_url, tmp_path, long_dir, monkeypatch):
    """Two hosts (own data directories and caches; the database and moto's in-process S3 bucket shared): host a
    makes the plan and associates window 0 of each round, host b the others and every serial round; no window
    reads the recording whole and the report equals the one-process one."""
    with s3_hosts(db_url, tmp_path) as (a, b):
        jobs.clear_caches()
        job_id = new_job(a, long_dir, options=OPTIONS)
        step = jobs.advance(a, job_id, None)
        assert (step.kind, step.chunks) == ("associate", (0, 1, 2))
        wholes: list[str] = []
        load_recording = jobs.load_recording
        counted = lambda rt, **kw: (kw.get("columns") is None and wholes.append(rt.worker)) or load_recording(rt, **kw)  # noqa: E731
        monkeypatch.setattr(jobs, "load_recording", counted)
        for round_ in (1, 2):
            for k in step.chunks:
                jobs.clear_caches()  # nothing of the other host in memory
                assert preparation.associate_window(a if k == 0 else b, job_id, round_, k)
            assert wholes == []  # the windows read only their rows, the first round its columns
            jobs.clear_caches()
            step = preparation.prepare_round(b, job_id, round_)
        assert wholes == ["host-b:1"] and step.kind == "iterate"
        jobs.clear_caches()
        assert finish_job(b, job_id, step)
    assert_same_results(stored_report(b, job_id), one_process_report(long_recording(long_dir), OPTIONS))


def test_a_recording_of_one_window_is_read_once_by_the_worker_that_prepares_it(rt, long_dir, monkeypatch):  # noqa: F811
    """With the default 2 h windows the recording is one window: the job's first worker makes the plan (from
    the plan's columns) and prepares the problem in one step from one whole read of the recording."""
    reads: list[object] = []
    load_recording = jobs.load_recording
    monkeypatch.setattr(
        jobs, "load_recording", lambda *a, **kw: reads.append(kw.get("columns")) or load_recording(*a, **kw)
    )
    job_id = new_job(rt, long_dir, options={"iterations": 2})
    step = jobs.advance(rt, job_id, None)
    assert step.kind == "iterate" and rt.storage.exists(jobs.problem_key(job_id))
    from estimator.preparation import PLAN_COLUMNS

    assert reads == [PLAN_COLUMNS, None]

"""The job steps of ``worker.jobs`` called directly (no queue), on SQLite and PostgreSQL: the chunked run
reproduces the one-process estimate, every step is idempotent, cancel stops the work, a lost job resumes."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import timedelta
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from sqlalchemy import select

import estimator
from atcbias.db import access
from atcbias.db.models import STATE_CHUNK, Job
from atcbias.enums import JobStatus
from atcbias.settings import Settings
from atcbias.storage import LocalStorage, StorageError
from tests.service.conftest import blas_threads, recording_files
from worker import jobs
from worker.runtime import Runtime
from worker.tasks import error_code

OPTIONS = {"iterations": 2}
CHUNKS = 3


@pytest.fixture
def rt(db_url, tmp_path) -> Runtime:
    settings = Settings(_env_file=None, data_dir=tmp_path / "data", database_url=db_url)
    jobs.clear_caches()
    return Runtime(settings=settings, storage=LocalStorage(tmp_path / "storage"), worker="test-worker")


def store_recording(rt: Runtime, key_id: str, directory: Path, *, tables: bool = True) -> str:
    """Store the recording in ``directory`` for key ``key_id`` as the API does (the uploaded files and, with
    ``tables``, the checked tables of ``recording.ingest_recording`` under ``<prefix>/tables/``; without,
    a recording as an earlier version stored it); returns its id."""
    import tempfile

    import recording

    sensors, files = recording_files(directory)
    rid = access.new_id()
    prefix = f"recordings/{rid}"
    rt.storage.put_file(f"{prefix}/sensors.json", sensors)
    file_keys = []
    for f in files:
        rt.storage.put_file(f"{prefix}/files/{f.name}", f)
        file_keys.append({"name": f.name, "key": f"{prefix}/files/{f.name}", "bytes": f.stat().st_size})
    if tables:
        with tempfile.TemporaryDirectory() as tmp:
            recording.ingest_recording(sensors, files, Path(tmp), chunk_rows=2_000)  # row groups of 2,000 rows
            for part in sorted(Path(tmp).iterdir()):
                rt.storage.put_file(f"{prefix}/tables/{part.name}", part)
    with rt.session() as s:
        access.create_recording(
            s,
            recording_id=rid,
            api_key_id=key_id,
            storage_prefix=prefix,
            sensors_key=f"{prefix}/sensors.json",
            file_keys=file_keys,
            sensors=["RA", "RB"],
            tables={"radar": 1},
            total_bytes=1,
        )
    return rid


def new_job(rt: Runtime, directory: Path, options=OPTIONS, chunks=CHUNKS, *, tables: bool = True) -> str:
    """Store the recording in ``directory`` (as the API does; ``tables``: :func:`store_recording`) and create a
    queued job on it."""
    with rt.session() as s:
        key_id = access.create_api_key(s, name="steps")[0].id
    rid = store_recording(rt, key_id, directory, tables=tables)
    with rt.session() as s:
        return access.create_job(s, api_key_id=key_id, recording_id=rid, options=options, chunks=chunks).id


def get_job(rt: Runtime, job_id: str):
    with rt.session() as s:
        return access.get_job(s, job_id=job_id, api_key_id=None)


def finish_job(rt: Runtime, job_id: str, step) -> bool:
    """Run the chunk and fuse steps from ``step`` on, then finish; returns what ``finish`` returned."""
    while step.kind not in ("conclude", "finish"):
        for k in step.chunks:
            jobs.run_chunk(rt, job_id, step.iteration, k)
        step = jobs.fuse_iteration(rt, job_id, step.iteration)
    return jobs.finish(rt, job_id, step.iteration)


def stored_report(rt: Runtime, job_id: str) -> dict | None:
    with rt.session() as s:
        return access.get_report(s, job_id=job_id)


def one_process_report(rec, options_dict: dict = OPTIONS) -> dict:
    """The JSON report of the one-process estimate of ``rec`` with the jobs' options and chunks."""
    options = estimator.EstimationOptions.from_dict(options_dict)
    return jobs.json_safe(estimator.estimate(rec, options, n_chunks=CHUNKS).to_json())


def assert_same_results(got: dict, want: dict) -> None:
    """The sensor, target and cell rows of two reports agree (:func:`assert_same_report`)."""
    for section in ("sensors", "targets", "cells"):
        assert_same_report(got[section], want[section])


@pytest.fixture
def prepare_calls(monkeypatch) -> list[int]:
    """One entry per call of ``estimator.prepare`` (each a preparation of a job's problem)."""
    calls: list[int] = []
    real_prepare = estimator.prepare
    monkeypatch.setattr(estimator, "prepare", lambda *args, **kw: calls.append(1) or real_prepare(*args, **kw))
    return calls


def assert_same_report(got: dict, want: dict) -> None:
    """Equal structure; numbers equal to 1e-9 relative (the same arithmetic in the same order)."""
    assert type(got) is type(want)
    if isinstance(want, dict):
        assert got.keys() == want.keys()
        for k in want:
            assert_same_report(got[k], want[k])
    elif isinstance(want, list):
        assert len(got) == len(want)
        for a, b in zip(got, want, strict=True):
            assert_same_report(a, b)
    elif isinstance(want, float):
        assert got == pytest.approx(want, rel=1e-9, abs=1e-12)
    else:
        assert got == want


def test_chunked_run_reproduces_the_one_process_estimate(rt, small_dir, small_sim):
    job_id = new_job(rt, small_dir)
    jobs.run_inline(rt, job_id)
    job = get_job(rt, job_id)
    assert job.status == "succeeded" and job.progress == 1.0 and job.iteration == OPTIONS["iterations"]
    assert job.stage is None and job.error is None and job.finished_at >= job.started_at
    with rt.session() as s:
        report = access.get_report(s, job_id=job_id)
        artifacts = access.list_artifacts(s, job_id=job_id)
    assert_same_results(report, one_process_report(small_sim.recording))
    # one state per iteration (0..2) and CHUNKS parts per fused iteration; blobs dropped at the end
    n = len(estimator.track_chunks(estimator.prepare(small_sim.recording, OPTIONS), CHUNKS))
    assert sorted((a.iteration, a.chunk) for a in artifacts) == sorted(
        [(i, STATE_CHUNK) for i in range(3)] + [(i, k) for i in range(2) for k in range(n)]
    )
    assert all(a.data is None and a.worker == "test-worker" for a in artifacts)
    # corrected table, stored as Parquet: the recording's rows and columns plus the corrected ones
    key = job.result_keys["corrected"]["radar"]
    assert key.endswith(".parquet")
    table = pq.read_table(rt.storage.local_path(key, rt.cache_dir))
    assert table.num_rows == len(small_sim.recording.radar)
    assert {"range_m_corrected", "azimuth_deg_corrected", "time_corrected"} <= set(table.column_names)
    assert table.column_names[: len(small_sim.recording.radar.columns())] == list(small_sim.recording.radar.columns())


def test_a_day_estimated_from_the_radar_geometry_travels_between_workers(rt, small_dir, small_sim):
    """The day of ``atmosphere: radar`` lives in the stored state: chunks on any worker use its heights, and
    the job's report is the one-process report (day, sigmas, biases) to 1e-9."""
    options = {"iterations": 2, "atmosphere": "radar"}
    job_id = new_job(rt, small_dir, options=options)
    jobs.run_inline(rt, job_id)
    assert get_job(rt, job_id).status == "succeeded"
    report = stored_report(rt, job_id)
    want = one_process_report(small_sim.recording, options)
    assert_same_results(report, want)
    assert_same_report(report["atmosphere"], want["atmosphere"])
    assert report["atmosphere"]["used"] == "radar" and report["atmosphere"]["temperature_deviation_k"]["sigma"] > 0
    assert [h.get("day") for h in report["diagnostics"]["history"]] == [
        h.get("day") for h in want["diagnostics"]["history"]
    ]


def test_steps_are_idempotent(rt, small_dir):
    job_id = new_job(rt, small_dir)
    token = get_job(rt, job_id).dispatches
    nxt = jobs.advance(rt, job_id, token)
    assert nxt.kind == "iterate" and nxt.iteration == 0
    assert jobs.advance(rt, job_id, token) is None  # a duplicate start message changes nothing
    for k in nxt.chunks:
        assert jobs.run_chunk(rt, job_id, 0, k)
        assert not jobs.run_chunk(rt, job_id, 0, k)
    first = jobs.fuse_iteration(rt, job_id, 0)
    assert first.kind == "iterate" and first.iteration == 1
    assert jobs.fuse_iteration(rt, job_id, 0) is None  # iteration 0 is fused already
    assert not jobs.run_chunk(rt, job_id, 0, 0)  # a late chunk of a fused iteration
    for k in first.chunks:
        jobs.run_chunk(rt, job_id, 1, k)
    last = jobs.fuse_iteration(rt, job_id, 1)
    # the report, the radar table, the figures' residual pass in one chunk
    assert (last.kind, last.iteration, last.chunks) == ("conclude", 2, (0, 1, 4))
    assert jobs.finish(rt, job_id, 2)
    once = stored_report(rt, job_id)
    assert once is not None and once["sensors"]
    assert not jobs.finish(rt, job_id, 2)  # a second finish writes nothing
    assert stored_report(rt, job_id) == once
    assert get_job(rt, job_id).status == "succeeded"


def test_a_lost_job_resumes_with_what_is_stored(rt, small_dir):
    job_id = new_job(rt, small_dir)
    nxt = jobs.advance(rt, job_id, None)
    jobs.run_chunk(rt, job_id, 0, nxt.chunks[0])  # then the worker "dies"
    with rt.session() as s:
        job = access.lock_job(s, job_id=job_id)
        job.heartbeat_at = access.utcnow() - timedelta(minutes=10)
    with rt.session() as s:
        [(claimed, token)] = access.claim_stale_jobs(s, stale_after=timedelta(minutes=1))
    assert claimed == job_id
    assert jobs.advance(rt, job_id, token - 1) is None  # an older message does not resume it
    jobs.clear_caches()  # a fresh worker process
    resumed = jobs.advance(rt, job_id, token)
    assert resumed.kind == "iterate" and resumed.iteration == 0 and resumed.chunks == nxt.chunks[1:]
    assert jobs.advance(rt, job_id, token) is None  # the resume message is consumed
    for k in resumed.chunks:
        jobs.run_chunk(rt, job_id, 0, k)
    assert finish_job(rt, job_id, jobs.fuse_iteration(rt, job_id, 0))
    assert stored_report(rt, job_id) is not None


def test_cancel_stops_further_chunks(rt, small_dir):
    job_id = new_job(rt, small_dir)
    nxt = jobs.advance(rt, job_id, None)
    assert jobs.run_chunk(rt, job_id, 0, nxt.chunks[0])
    with rt.session() as s:
        job = access.get_job(s, job_id=job_id, api_key_id=None)
        access.cancel_job(s, job_id=job_id, api_key_id=job.api_key_id)
    assert not jobs.run_chunk(rt, job_id, 0, nxt.chunks[1])
    assert jobs.fuse_iteration(rt, job_id, 0) is None
    assert not jobs.finish(rt, job_id, 0)
    job = get_job(rt, job_id)
    assert job.status == "cancelled" and job.result_keys is None
    assert stored_report(rt, job_id) is None
    with rt.session() as s:
        assert access.get_parts(s, job_id=job_id, iteration=0) == {}  # blobs dropped


def test_a_recording_lost_from_storage_fails_with_a_reason(rt, small_dir):
    job_id = new_job(rt, small_dir)
    with rt.session() as s:
        rec = access.get_recording(s, recording_id=get_job(rt, job_id).recording_id, api_key_id=None)
    shutil.rmtree(rt.storage.root / rec.storage_prefix)
    with pytest.raises(StorageError) as exc:
        jobs.advance(rt, job_id, None)
    assert error_code(exc.value) == "storage_error"
    jobs.fail(rt, job_id, code=error_code(exc.value), message=str(exc.value))
    job = get_job(rt, job_id)
    assert job.status == "failed" and job.error["code"] == "storage_error" and "sensors.json" in job.error["message"]
    assert jobs.advance(rt, job_id, job.dispatches) is None
    assert job.status is JobStatus.failed


def test_the_problem_is_prepared_once_and_loaded_by_the_other_workers(rt, unlabelled_dir, prepare_calls, monkeypatch):
    """The job's first step prepares the problem (association included) and stores it as a plain-data artifact;
    another worker process loads it instead of preparing again, and the job's report equals the one-process
    estimate to 1e-9. Only plain-data artifacts (no pickles) go to the database and storage; the stored
    problem goes when the job ends."""
    from estimator.problem import Problem
    from estimator.state import State
    from estimator.track_stage import TrackPart
    from estimator.types import Recording
    from worker import artifacts

    job_id = new_job(rt, unlabelled_dir)
    nxt = jobs.advance(rt, job_id, None)
    assert len(prepare_calls) == 1
    stored = artifacts.load_file(rt.storage.root / jobs.problem_key(job_id), Problem)
    assert isinstance(stored, Problem) and stored.recording is None  # stored apart: the passes do not read it
    associated = artifacts.load_file(rt.storage.root / jobs.associated_key(job_id), Recording)
    assert (associated.radar.track != "").any()  # as associated: the rows carry the aircraft labels
    jobs.clear_caches()  # another worker process
    loaded = []
    real_load = artifacts.load_file
    monkeypatch.setattr(
        artifacts, "load_file", lambda path, kind, **kw: loaded.append(kind) or real_load(path, kind, **kw)
    )
    for k in nxt.chunks:
        assert jobs.run_chunk(rt, job_id, 0, k)
    assert len(prepare_calls) == 1  # loaded there, not prepared again
    assert loaded == [Problem]  # and a process that only runs passes never loads the recording
    monkeypatch.setattr(artifacts, "load_file", real_load)
    with rt.session() as s:
        rows = access.list_artifacts(s, job_id=job_id)
        blobs = {(a.iteration, a.chunk): a.data for a in rows}
    assert set(blobs) == {(0, STATE_CHUNK), *((0, k) for k in nxt.chunks)}
    assert isinstance(artifacts.loads(blobs[0, STATE_CHUNK]), State)
    assert all(isinstance(artifacts.loads(blobs[0, k]), TrackPart) for k in nxt.chunks)
    jobs.clear_caches()  # the fuse and the finish on yet other workers
    assert finish_job(rt, job_id, jobs.fuse_iteration(rt, job_id, 0))
    assert len(prepare_calls) == 1
    assert get_job(rt, job_id).status is JobStatus.succeeded
    import recording

    want = one_process_report(recording.load_recording(*recording_files(unlabelled_dir)))
    assert_same_results(stored_report(rt, job_id), want)
    # what stays of a finished job: the corrected table and the HTML report's figure data
    kept = sorted(p.name for p in (rt.storage.root / "jobs" / job_id).rglob("*") if p.is_file())
    assert kept == ["figures.json", "radar.parquet"]


@pytest.mark.parametrize("tables", [True, False], ids=["stored-tables", "earlier-storage"])
def test_the_last_fuse_names_the_conclusions_parts_without_loading_the_recording(
    rt, full_dir, prepare_calls, monkeypatch, tables
):
    """Every fuse runs on the problem alone, the last one included: it names the conclusion's parts (the
    report, each table with rows, the residual chunks) from the stored tables' manifest, not from the
    recording (0.8 GB on a day). A recording stored before its checked tables has no manifest: the recording
    as associated tells them then. Either way the parts are those of the recording's tables."""
    import recording
    from estimator.problem import Problem
    from estimator.types import Recording
    from worker import artifacts, conclusion

    job_id = new_job(rt, full_dir, tables=tables)
    step = jobs.advance(rt, job_id, None)
    loaded: list[type] = []
    real_load = artifacts.load_file
    monkeypatch.setattr(
        artifacts, "load_file", lambda path, kind, **kw: loaded.append(kind) or real_load(path, kind, **kw)
    )
    while step.kind not in ("conclude", "finish"):
        for k in step.chunks:
            jobs.run_chunk(rt, job_id, step.iteration, k)
        jobs.clear_caches()  # each fuse on a fresh worker process
        loaded.clear()
        step = jobs.fuse_iteration(rt, job_id, step.iteration)
        assert Problem in loaded
        assert (Recording in loaded) is (not tables and step.kind == "conclude")
    assert step.kind == "conclude"
    rec = recording.load_recording(*recording_files(full_dir))
    assert all(len(getattr(rec, t)) for t in ("radar", "adsb", "wam"))  # every table has rows
    problem = jobs.problem_for(rt, job_id)[0]
    residuals = len(estimator.figure_residual_spans(problem))
    assert step.chunks == (0, 1, 2, 3, *range(conclusion.RESIDUALS, conclusion.RESIDUALS + residuals))
    monkeypatch.setattr(artifacts, "load_file", real_load)
    assert jobs.finish(rt, job_id, step.iteration)
    assert len(prepare_calls) == 1
    assert set(get_job(rt, job_id).result_keys["corrected"]) == {"radar", "adsb", "wam"}


def test_a_damaged_stored_problem_is_prepared_again(rt, small_dir, prepare_calls):
    job_id = new_job(rt, small_dir)
    nxt = jobs.advance(rt, job_id, None)
    (rt.storage.root / jobs.problem_key(job_id)).write_bytes(b"PK\x03\x04 not an archive")
    jobs.clear_caches()
    assert all(jobs.run_chunk(rt, job_id, 0, k) for k in nxt.chunks)
    assert len(prepare_calls) == 2  # the worker that could not read it prepared it itself


def test_a_lost_or_damaged_stored_recording_is_prepared_again_for_the_conclusion(rt, small_dir, prepare_calls):
    """The passes never read the problem's recording; the conclusion that cannot read it prepares the problem
    again (deterministic) and gets the report of the one-process run."""
    import recording

    job_id = new_job(rt, small_dir)
    nxt = jobs.advance(rt, job_id, None)
    (rt.storage.root / jobs.associated_key(job_id)).write_bytes(b"PK\x03\x04 not an archive")
    jobs.clear_caches()
    assert all(jobs.run_chunk(rt, job_id, 0, k) for k in nxt.chunks)
    assert len(prepare_calls) == 1  # the passes did not need it
    jobs.clear_caches()
    assert finish_job(rt, job_id, jobs.fuse_iteration(rt, job_id, 0))
    assert len(prepare_calls) == 2  # the conclusion prepared it again
    want = one_process_report(recording.load_recording(*recording_files(small_dir)))
    assert_same_results(stored_report(rt, job_id), want)


def test_a_problem_stored_whole_by_an_earlier_version_is_used_as_it_is(rt, small_dir, prepare_calls):
    """A job in flight during an upgrade: its problem was stored with its recording, and no recording beside
    it. The workers of this version take both from it instead of preparing again."""
    import dataclasses

    import recording
    from estimator.problem import Problem
    from estimator.types import Recording
    from worker import artifacts

    job_id = new_job(rt, small_dir)
    nxt = jobs.advance(rt, job_id, None)
    root = rt.storage.root
    problem = artifacts.load_file(root / jobs.problem_key(job_id), Problem)
    associated = artifacts.load_file(root / jobs.associated_key(job_id), Recording)
    whole = dataclasses.replace(problem, recording=associated)
    (root / jobs.associated_key(job_id)).unlink()
    artifacts.dump_file(whole, root / jobs.problem_key(job_id))
    jobs.clear_caches()
    assert all(jobs.run_chunk(rt, job_id, 0, k) for k in nxt.chunks)
    jobs.clear_caches()
    assert finish_job(rt, job_id, jobs.fuse_iteration(rt, job_id, 0))
    assert len(prepare_calls) == 1
    want = one_process_report(recording.load_recording(*recording_files(small_dir)))
    assert_same_results(stored_report(rt, job_id), want)


@pytest.fixture(scope="module")
def unlabelled_dir(tmp_path_factory) -> Path:
    import simulator
    from simulator.cli import write_simulation

    out = tmp_path_factory.mktemp("small_unlabelled")
    write_simulation(simulator.simulate("small", 7, labels=False), out, "csv")
    return out


def watch_job_row(monkeypatch, job_id: str):
    """Record (stage, step, progress) of the job's row after every ``touch_job``; returns (the records, the
    real ``touch_job`` to put back)."""
    seen: list[tuple[str | None, str | None, float]] = []
    touch = access.touch_job

    def spy(session, **kw):
        wrote = touch(session, **kw)
        row = session.execute(select(Job.stage, Job.step, Job.progress).where(Job.id == job_id)).one()
        seen.append(tuple(row))
        return wrote

    monkeypatch.setattr(access, "touch_job", spy)
    return seen, touch


def test_the_job_row_follows_the_preparation_step_by_step(rt, unlabelled_dir, monkeypatch):
    """While the first worker prepares an unlabelled recording the job's row says which step runs (both
    associations, the first estimate, segmentation) and its progress moves from 0 to PREPARING_SHARE; the
    passes then carry their number, and the finished job has no step left."""
    from estimator.pipeline import PREPARING_SHARE

    job_id = new_job(rt, unlabelled_dir)
    seen, touch = watch_job_row(monkeypatch, job_id)
    step = jobs.advance(rt, job_id, None)
    preparing = [(st, p) for stage, st, p in seen if stage == "preparing"]
    steps = [st for k, (st, _) in enumerate(preparing) if k == 0 or st != preparing[k - 1][0]]  # as a poller sees
    assert steps[0] == "reading the recording" and "association: local_tracks" in steps
    assert "reassociation: plot_gates" in steps
    assert steps[-2:] == [
        "segmentation: projection and segmentation",
        "storing the prepared problem for the other workers",
    ]
    progress = [p for _, p in preparing]
    assert progress == sorted(progress) and 0.0 < progress[1] < PREPARING_SHARE
    assert progress[-1] == pytest.approx(PREPARING_SHARE)
    job = get_job(rt, job_id)
    assert job.stage == "radar_track" and job.step == "radar pass 1 of 2"
    assert job.progress == pytest.approx(PREPARING_SHARE)
    for k in step.chunks:
        jobs.run_chunk(rt, job_id, step.iteration, k)
    step = jobs.fuse_iteration(rt, job_id, step.iteration)
    job = get_job(rt, job_id)
    assert job.step == "radar pass 2 of 2" and job.progress > PREPARING_SHARE
    monkeypatch.setattr(access, "touch_job", touch)
    assert finish_job(rt, job_id, step)
    job = get_job(rt, job_id)
    assert job.status == "succeeded" and job.stage is None and job.step is None and job.progress == 1.0


def test_the_job_row_follows_the_concluding_step_part_by_part(rt, full_dir, monkeypatch):
    """While a worker concludes a job with radar, ADS-B and WAM the job's row names each part (the ADS-B
    comparison, the figures' residual chunks, correcting and storing each table, the figure data from the
    parts) and its progress moves from the end of the passes towards 1 without going back."""
    from estimator.pipeline import CONCLUDING_SHARE

    job_id = new_job(rt, full_dir)
    step = jobs.advance(rt, job_id, None)
    while step.kind not in ("conclude", "finish"):
        for k in step.chunks:
            jobs.run_chunk(rt, job_id, step.iteration, k)
        step = jobs.fuse_iteration(rt, job_id, step.iteration)
    seen, touch = watch_job_row(monkeypatch, job_id)
    assert jobs.finish(rt, job_id, step.iteration)
    steps = [(stage, st) for stage, st, _ in seen if st is not None]
    assert steps[:2] == [("report", "ADS-B comparison"), ("report", "bias tables")]
    assert ("figures", "residuals: chunk 1 of 1") in steps
    for table in ("radar", "adsb", "wam"):
        assert ("correcting", f"{table} table") in steps
        assert ("correcting", f"storing the {table} table") in steps
    assert ("correcting", "corrected wam table stored") in steps
    assert steps[-1] == ("figures", "figure data from the parts")
    progress = [p for _, _, p in seen]
    assert progress == sorted(progress)
    assert progress[0] >= 1.0 - CONCLUDING_SHARE - 1e-12 and progress[-1] < 1.0
    job = get_job(rt, job_id)
    assert job.status == "succeeded" and job.progress == 1.0
    assert set(job.result_keys["corrected"]) == {"radar", "adsb", "wam"}


@contextmanager
def s3_hosts(db_url: str, tmp_path: Path) -> Iterator[tuple[Runtime, Runtime]]:
    """Two hosts ``host-a`` and ``host-b``: their own data directories and caches under ``tmp_path``, the
    database ``db_url`` and one bucket of moto's in-process S3 shared."""
    import boto3
    from moto import mock_aws

    from atcbias.storage import S3Storage

    os.environ.setdefault("AWS_ACCESS_KEY_ID", "testing")
    os.environ.setdefault("AWS_SECRET_ACCESS_KEY", "testing")
    with mock_aws():
        client = boto3.client("s3", region_name="us-east-1")
        client.create_bucket(Bucket="atc")

        def host(name: str) -> Runtime:
            settings = Settings(_env_file=None, data_dir=tmp_path / name, database_url=db_url)
            return Runtime(settings=settings, storage=S3Storage("atc", "shared", client), worker=f"{name}:1")

        yield host("host-a"), host("host-b")


def test_workers_on_two_hosts_share_only_the_database_and_s3(db_url, tmp_path, unlabelled_dir, prepare_calls):
    """Two hosts (own data directories and caches, the same database and S3 bucket, moto's in-process S3): the
    first prepares the job and stores the problem in the bucket, the second loads it from there for its chunks
    and finishes the job; the report equals the one-process estimate to 1e-9."""
    import recording

    with s3_hosts(db_url, tmp_path) as (a, b):
        jobs.clear_caches()
        job_id = new_job(a, unlabelled_dir)
        step = jobs.advance(a, job_id, None)
        assert a.storage.exists(jobs.problem_key(job_id))
        jobs.clear_caches()  # host b has nothing of host a in memory, and no file of it on disk
        assert not (tmp_path / "host-b").exists()
        while step.kind not in ("conclude", "finish"):
            for k in step.chunks:
                assert jobs.run_chunk(b, job_id, step.iteration, k)
            step = jobs.fuse_iteration(b, job_id, step.iteration)
        assert jobs.finish(b, job_id, step.iteration)
        assert len(prepare_calls) == 1  # host b loaded the problem from the bucket
        assert not list((tmp_path / "host-b").rglob("problem.npz"))  # and kept no copy of it on its disk
        with b.session() as s:
            job = access.get_job(s, job_id=job_id, api_key_id=None)
            workers = {art.worker for art in access.list_artifacts(s, job_id=job_id)}
        assert job.status == "succeeded" and workers == {"host-a:1", "host-b:1"}
        assert not a.storage.exists(jobs.problem_key(job_id))  # gone with the job's end
        want = one_process_report(recording.load_recording(*recording_files(unlabelled_dir)))
        assert_same_results(stored_report(b, job_id), want)


def test_track_chunks_run_at_the_parallel_step_threads_and_the_fuse_at_every_core(rt, small_dir, monkeypatch):
    """A chunk task's track pass runs with the linear-algebra libraries at ``parallel_step_threads`` threads; the
    fuse (serial: it computes the parts it misses itself) keeps the libraries' own count."""
    import scipy.linalg  # noqa: F401  (its own BLAS loaded, as the estimator loads it)

    own = blas_threads()
    assert len(own) == 1, own
    limit = 2 if own == {1} else 1  # a count different from the libraries' own
    rt.settings.parallel_step_threads = limit
    seen: list[set[int]] = []
    pass_of = estimator.track_pass

    def recording_pass(*args, **kwargs):
        seen.append(blas_threads())
        return pass_of(*args, **kwargs)

    monkeypatch.setattr(estimator, "track_pass", recording_pass)
    job_id = new_job(rt, small_dir)
    assert jobs.advance(rt, job_id, 0).kind == "iterate"
    assert jobs.run_chunk(rt, job_id, 0, 0)
    assert seen == [{limit}]
    seen.clear()
    jobs.fuse_iteration(rt, job_id, 0)  # the other chunks are missing: the fuse computes them
    assert seen and all(threads == own for threads in seen)

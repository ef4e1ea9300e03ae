"""Data-access functions and migrations, on SQLite and on PostgreSQL (``service``), each test in a transaction
that is rolled back afterwards."""

from __future__ import annotations

from datetime import timedelta

import pytest
import sqlalchemy.exc
import sqlalchemy.orm
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import func, select, text

from atcbias.db import access
from atcbias.db.engine import get_engine
from atcbias.db.migrate import current_revision, downgrade, upgrade
from atcbias.db.models import STATE_CHUNK, Base, Job, JobArtifact, JobReport, RecordingRow, utcnow
from atcbias.enums import ErrorCode, JobStatus
from tests.service.conftest import migration_head
from worker.jobs import json_safe


@pytest.fixture(scope="module")
def small_report(full_sim) -> dict:
    """The report JSON of the estimator on the small_full preset (radar, ADS-B, WAM: every result section)."""
    import estimator

    return json_safe(estimator.estimate(full_sim.recording).to_json())


def make_recording(session, key_id: str, **kw) -> RecordingRow:
    rid = kw.pop("recording_id", None) or access.new_id()
    return access.create_recording(
        session,
        recording_id=rid,
        api_key_id=key_id,
        storage_prefix=f"recordings/{rid}",
        sensors_key=f"recordings/{rid}/sensors.json",
        file_keys=[{"name": "radar.csv", "key": f"recordings/{rid}/files/radar.csv", "bytes": 10}],
        sensors=["RA", "RB"],
        tables={"radar": 10},
        total_bytes=20,
        **kw,
    )


@pytest.fixture
def key(db_session):
    return access.create_api_key(db_session, name="test")[0]


@pytest.fixture
def job(db_session, key) -> Job:
    rec = make_recording(db_session, key.id)
    return access.create_job(db_session, api_key_id=key.id, recording_id=rec.id, options={"iterations": 2}, chunks=3)


HEAD = "0005"  # the newest migration; tests/service/conftest.migration_head reads the same from the scripts


def test_migrations_match_the_models(db_url):
    assert current_revision(db_url) == HEAD == migration_head()
    with get_engine(db_url).connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata)
    assert diff == []


def test_migrations_down_and_up(tmp_path):
    url = f"sqlite:///{tmp_path / 'm.sqlite'}"
    upgrade(url)
    upgrade(url)  # idempotent
    downgrade(url, "base")
    with get_engine(url).connect() as conn:
        tables = {r[0] for r in conn.execute(text("SELECT name FROM sqlite_master WHERE type='table'"))}
    assert tables <= {"alembic_version"}
    upgrade(url)
    assert current_revision(url) == HEAD


def test_dropping_the_row_counts_keeps_them_in_tables_and_the_downgrade_restores_them(tmp_path):
    url = f"sqlite:///{tmp_path / 'm.sqlite'}"
    upgrade(url, "0001")
    with get_engine(url).begin() as conn:
        conn.execute(
            text("INSERT INTO api_keys (id, name, secret_hash, created_at) VALUES ('k', 'k', 'h', '2026-01-01')")
        )
        conn.execute(
            text(
                "INSERT INTO recordings (id, api_key_id, created_at, storage_prefix, sensors_key, file_keys, "
                "sensors, tables, radar_rows, adsb_rows, wam_rows, total_bytes) VALUES ('r', 'k', "
                "'2026-01-01', 'p', 'p/s', '[]', '[]', '{\"radar\": 7, \"wam\": 3}', 7, 0, 3, 1)"
            )
        )
    upgrade(url)
    with get_engine(url).connect() as conn:
        assert conn.execute(text("SELECT tables FROM recordings")).scalar_one() == '{"radar": 7, "wam": 3}'
    downgrade(url, "0001")
    with get_engine(url).connect() as conn:
        assert conn.execute(text("SELECT radar_rows, adsb_rows, wam_rows FROM recordings")).one() == (7, 0, 3)


def test_api_keys_hash_and_compare(db_session):
    row, token = access.create_api_key(db_session, name="alice")
    assert token.startswith(f"atc_{row.id}_")
    secret = token.split("_", 2)[2]
    assert len(secret) >= 43 and secret not in row.secret_hash  # only the hash is kept
    assert access.authenticate_api_key(db_session, token=token).id == row.id
    assert access.authenticate_api_key(db_session, token=token[:-1] + ("A" if token[-1] != "A" else "B")) is None
    assert access.authenticate_api_key(db_session, token="atc_" + "0" * 32 + "_" + secret) is None
    assert access.authenticate_api_key(db_session, token="garbage") is None
    with pytest.raises(ValueError):
        access.create_api_key(db_session, name="  ")
    access.revoke_api_key(db_session, key_id=row.id)
    assert access.authenticate_api_key(db_session, token=token).revoked_at is not None


def test_recordings_are_per_key_newest_first(db_session, key):
    other = access.create_api_key(db_session, name="other")[0]
    base = utcnow()
    ids = []
    for i in range(3):
        rec = make_recording(db_session, key.id)
        rec.created_at = base + timedelta(seconds=i)
        ids.append(rec.id)
    make_recording(db_session, other.id)
    db_session.flush()
    rows, total = access.list_recordings(db_session, api_key_id=key.id, limit=2, offset=0)
    assert total == 3 and [r.id for r in rows] == ids[::-1][:2]
    rows, _ = access.list_recordings(db_session, api_key_id=key.id, limit=2, offset=2)
    assert [r.id for r in rows] == [ids[0]]
    assert access.get_recording(db_session, recording_id=ids[0], api_key_id=other.id) is None
    assert access.get_recording(db_session, recording_id=ids[0], api_key_id=key.id).tables == {"radar": 10}


def test_state_machine(db_session, job):
    assert job.status == "queued"
    with pytest.raises(access.InvalidTransition):
        access.transition_job(job, to=JobStatus.succeeded)
    access.transition_job(job, to=JobStatus.running)
    assert job.started_at is not None and job.finished_at is None
    with pytest.raises(access.InvalidTransition):
        access.transition_job(job, to=JobStatus.queued)
    access.transition_job(job, to=JobStatus.succeeded)
    assert job.finished_at is not None
    for to in JobStatus:
        with pytest.raises(access.InvalidTransition):
            access.transition_job(job, to=to)


def test_cancel_is_idempotent_and_fail_keeps_finished_jobs(db_session, job, key):
    first = access.cancel_job(db_session, job_id=job.id, api_key_id=key.id)
    finished = first.finished_at
    second = access.cancel_job(db_session, job_id=job.id, api_key_id=key.id)
    assert second.status == "cancelled" and second.finished_at == finished
    access.fail_job(db_session, job_id=job.id, code=ErrorCode.internal_error, message="y")
    assert access.get_job(db_session, job_id=job.id, api_key_id=None).status == "cancelled"
    assert access.cancel_job(db_session, job_id=job.id, api_key_id="someone-else") is None


def test_fail_records_the_error(db_session, job):
    access.fail_job(db_session, job_id=job.id, code=ErrorCode.estimation_failed, message="ValueError: singular")
    row = access.get_job(db_session, job_id=job.id, api_key_id=None)
    assert row.status == "failed" and row.error == {"code": "estimation_failed", "message": "ValueError: singular"}


def test_touch_keeps_progress_monotone_and_stops_for_inactive_jobs(db_session, job):
    assert access.touch_job(db_session, job_id=job.id, worker="w", stage="radar_track", progress=0.5)
    assert access.touch_job(db_session, job_id=job.id, worker="w", progress=0.2)
    db_session.expire_all()
    row = access.get_job(db_session, job_id=job.id, api_key_id=None)
    assert row.progress == pytest.approx(0.5) and row.stage == "radar_track" and row.worker == "w"
    access.fail_job(db_session, job_id=job.id, code=ErrorCode.worker_error, message="m")
    assert not access.touch_job(db_session, job_id=job.id, worker="w", progress=0.9)


def test_touch_sets_the_step_and_a_new_stage_clears_it(db_session, job):
    def row():
        db_session.expire_all()
        return access.get_job(db_session, job_id=job.id, api_key_id=None)

    access.touch_job(db_session, job_id=job.id, worker="w", stage="preparing", step="association: project")
    assert (row().stage, row().step) == ("preparing", "association: project")
    access.touch_job(db_session, job_id=job.id, worker="w", step="association: local_tracks")
    assert (row().stage, row().step) == ("preparing", "association: local_tracks")
    access.touch_job(db_session, job_id=job.id, worker="w", progress=0.3)  # heartbeat-like touch keeps it
    assert row().step == "association: local_tracks"
    access.touch_job(db_session, job_id=job.id, worker="w", stage="report")
    assert (row().stage, row().step) == ("report", None)
    access.touch_job(db_session, job_id=job.id, worker="w", step="x" * 500)
    assert row().step == "x" * 200  # the column's width


def test_artifacts_are_written_once(db_session, job):
    assert access.put_artifact(db_session, job_id=job.id, iteration=0, chunk=STATE_CHUNK, data=b"state", worker="a")
    assert access.put_artifact(db_session, job_id=job.id, iteration=0, chunk=1, data=b"one", worker="a")
    assert not access.put_artifact(db_session, job_id=job.id, iteration=0, chunk=1, data=b"again", worker="b")
    assert access.put_artifact(db_session, job_id=job.id, iteration=0, chunk=0, data=b"zero", worker="b")
    assert access.get_parts(db_session, job_id=job.id, iteration=0) == {0: b"zero", 1: b"one"}
    assert access.artifact_chunks(db_session, job_id=job.id, iteration=0) == {0, 1}
    assert access.get_artifact(db_session, job_id=job.id, iteration=0, chunk=STATE_CHUNK) == b"state"
    access.clear_artifact_data(db_session, job_id=job.id)
    assert access.get_parts(db_session, job_id=job.id, iteration=0) == {}
    assert [(a.chunk, a.worker) for a in access.list_artifacts(db_session, job_id=job.id)] == [
        (STATE_CHUNK, "a"),
        (0, "b"),
        (1, "a"),
    ]


def test_stale_jobs_are_claimed_once(db_session, job):
    access.transition_job(job, to=JobStatus.running)
    job.heartbeat_at = utcnow() - timedelta(minutes=5)
    db_session.flush()
    claimed = access.claim_stale_jobs(db_session, stale_after=timedelta(minutes=1))
    assert claimed == [(job.id, 2)]
    assert access.claim_stale_jobs(db_session, stale_after=timedelta(minutes=1)) == []  # stamped by the claim
    access.transition_job(job, to=JobStatus.succeeded)
    job.heartbeat_at = utcnow() - timedelta(minutes=5)
    assert access.claim_stale_jobs(db_session, stale_after=timedelta(minutes=1)) == []  # finished jobs stay


def test_the_report_is_written_once(db_session, job, small_report):
    access.store_report(db_session, job_id=job.id, report=small_report)
    assert access.get_report(db_session, job_id=job.id) == small_report
    assert small_report["sensors"] and small_report["targets"] and small_report["cells"]
    with pytest.raises(sqlalchemy.exc.IntegrityError):
        with db_session.begin_nested():
            access.store_report(db_session, job_id=job.id, report=small_report)


@pytest.mark.service
def test_the_report_answers_plain_sql_on_postgresql(pg_url, small_report):
    """The query of the models' docstring: sensor rows of a report straight from SQL."""
    engine = get_engine(pg_url)
    with engine.connect() as conn, conn.begin() as outer:
        session = sqlalchemy.orm.Session(bind=conn, join_transaction_mode="create_savepoint")
        key = access.create_api_key(session, name="sql")[0]
        rec = make_recording(session, key.id)
        job = access.create_job(session, api_key_id=key.id, recording_id=rec.id, options={}, chunks=1)
        access.store_report(session, job_id=job.id, report=small_report)
        rows = conn.execute(
            text(
                "SELECT s->>'sensor', s->>'channel', (s->'range_bias_m'->>'estimate')::float "
                "FROM job_reports, json_array_elements(report->'sensors') AS s "
                "WHERE job_id = :job AND s->'range_bias_m' IS NOT NULL"
            ),
            {"job": job.id},
        ).all()
        session.close()
        outer.rollback()
    want = [
        (r["sensor"], r["channel"], r["range_bias_m"]["estimate"])
        for r in small_report["sensors"]
        if "range_bias_m" in r
    ]
    assert sorted(rows) == sorted(want) and want


def test_a_part_finishing_after_its_job_was_cancelled_keeps_no_blob(db_session, job, key):
    """The race of a running chunk and a cancel: whichever commits first, the cancelled job holds no blob
    (cancel drops the stored ones; a part written afterwards is recorded without its data)."""
    assert access.put_artifact(db_session, job_id=job.id, iteration=0, chunk=0, data=b"before", worker="a")
    access.cancel_job(db_session, job_id=job.id, api_key_id=key.id)
    assert access.put_artifact(db_session, job_id=job.id, iteration=0, chunk=1, data=b"after", worker="b")
    access.replace_artifact(db_session, job_id=job.id, iteration=0, chunk=0, data=b"recomputed")
    db_session.expire_all()
    rows = access.list_artifacts(db_session, job_id=job.id)
    assert [(a.chunk, a.worker, a.data) for a in rows] == [(0, "a", None), (1, "b", None)]
    assert access.get_parts(db_session, job_id=job.id, iteration=0) == {}


def test_deleting_a_recording_removes_its_jobs_and_results(db_session, job, key, small_report):
    access.put_artifact(db_session, job_id=job.id, iteration=0, chunk=0, data=b"x", worker="w")
    access.store_report(db_session, job_id=job.id, report=small_report)
    assert access.delete_recording(db_session, recording_id=job.recording_id, api_key_id=key.id) == [job.id]
    db_session.flush()
    for model in (Job, JobArtifact, JobReport):
        assert (
            db_session.scalar(
                select(func.count())
                .select_from(model)
                .where(model.job_id == job.id if model is not Job else Job.id == job.id)
            )
            == 0
        )
    assert access.delete_recording(db_session, recording_id=job.recording_id, api_key_id=key.id) is None

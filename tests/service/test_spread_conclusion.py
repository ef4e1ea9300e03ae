"""The conclusion of a job spread over workers (``worker.conclusion``): its report, each corrected table and
each chunk of the figure data's residual pass a part of its own on any worker, then the finish; on SQLite and
PostgreSQL, the steps called directly as workers on other hosts would. The report equals the one-process
estimate to 1e-9, the corrected tables equal its corrected columns and the figure data its figure data to the
bit."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

import estimator
import recording
from atcbias.db import access
from tests.service.conftest import recording_files
from tests.service.test_worker_steps import (
    OPTIONS,
    assert_same_results,
    get_job,
    new_job,
    rt,  # noqa: F401  (fixture)
    stored_report,
)
from worker import conclusion, jobs


def to_conclusion(rt, job_id):  # noqa: F811
    """Run the job's preparation and passes; returns the step that follows the last fuse."""
    step = jobs.advance(rt, job_id, None)
    while step.kind not in ("conclude", "finish"):
        for k in step.chunks:
            jobs.run_chunk(rt, job_id, step.iteration, k)
        step = jobs.fuse_iteration(rt, job_id, step.iteration)
    return step


def one_process(directory):
    rec = recording.load_recording(*recording_files(directory))
    outcome = estimator.run(rec, OPTIONS, n_chunks=3)
    return rec, outcome


def assert_corrected_as_one_process(rt, job_id, outcome):  # noqa: F811
    job = get_job(rt, job_id)
    assert set(job.result_keys["corrected"]) == set(outcome.corrected)
    for table, columns in outcome.corrected.items():
        stored = pq.read_table(rt.storage.local_path(job.result_keys["corrected"][table], rt.cache_dir))
        assert stored.num_rows == len(getattr(outcome.recording, table))
        for name, values in columns.items():
            assert np.array_equal(stored.column(name).to_numpy(), values, equal_nan=True), (table, name)


def assert_figures_as_one_process(rt, job_id, directory) -> dict:  # noqa: F811
    """The job's stored figure data is the one-process figure data, to the bit; returns it."""
    key = get_job(rt, job_id).result_keys["figures"]
    stored = json.loads(b"".join(rt.storage.read_chunks(key)).decode("utf-8"))
    rec = recording.load_recording(*recording_files(directory))
    outcome = estimator.run(rec, OPTIONS, n_chunks=3, corrected=False, figures=True)
    assert stored == json.loads(json.dumps(jobs.json_safe(outcome.figures)))
    return stored


def test_parts_on_other_workers_conclude_as_one_process(rt, full_dir):  # noqa: F811
    job_id = new_job(rt, full_dir)
    step = to_conclusion(rt, job_id)
    # the report, radar, ADS-B, WAM, the residual pass in one chunk (fewer plots than a chunk's)
    assert (step.kind, step.chunks) == ("conclude", (0, 1, 2, 3, conclusion.RESIDUALS))
    for k in reversed(step.chunks):  # in any order, each on a worker of its own
        jobs.clear_caches()
        assert conclusion.conclude_part(rt, job_id, step.iteration, k)
        assert not conclusion.conclude_part(rt, job_id, step.iteration, k)  # run twice: stored once
    assert get_job(rt, job_id).status == "running"  # the parts alone do not finish the job
    assert conclusion.stored_report(rt, job_id)["sensors"]
    jobs.clear_caches()
    assert jobs.finish(rt, job_id, step.iteration)
    assert not jobs.finish(rt, job_id, step.iteration)
    _, outcome = one_process(full_dir)
    report = stored_report(rt, job_id)
    assert_same_results(report, jobs.json_safe(outcome.report.to_json()))
    assert "ingest" in report  # the finish adds what only the service knows (none stored by this test)
    assert_corrected_as_one_process(rt, job_id, outcome)
    assert rt.storage.exists(conclusion.figures_key(job_id))
    assert not rt.storage.exists(conclusion.report_key(job_id))  # the part went with the job's end


def test_a_lost_part_is_made_by_the_finish_and_a_resumed_job_concludes(rt, full_dir):  # noqa: F811
    job_id = new_job(rt, full_dir)
    step = to_conclusion(rt, job_id)
    assert conclusion.conclude_part(rt, job_id, step.iteration, 2)  # the others' tasks are lost
    token = get_job(rt, job_id).dispatches
    jobs.clear_caches()
    resumed = jobs.advance(rt, job_id, token)  # the sweep's resume message
    assert (resumed.kind, resumed.iteration, resumed.chunks) == ("conclude", step.iteration, (0, 1, 3, 4))
    assert jobs.finish(rt, job_id, step.iteration)  # makes the four missing parts itself
    _, outcome = one_process(full_dir)
    assert_same_results(stored_report(rt, job_id), jobs.json_safe(outcome.report.to_json()))
    assert_corrected_as_one_process(rt, job_id, outcome)


def test_a_cancelled_job_keeps_no_part(rt, full_dir):  # noqa: F811
    job_id = new_job(rt, full_dir)
    step = to_conclusion(rt, job_id)
    assert conclusion.conclude_part(rt, job_id, step.iteration, 1)
    assert rt.storage.exists(conclusion.table_key(job_id, "radar"))
    with rt.session() as s:
        job = access.get_job(s, job_id=job_id, api_key_id=None)
        access.cancel_job(s, job_id=job_id, api_key_id=job.api_key_id)
    assert not conclusion.conclude_part(rt, job_id, step.iteration, 0)
    assert not jobs.finish(rt, job_id, step.iteration)  # the chord's callback still runs: it clears up
    assert not rt.storage.exists(conclusion.table_key(job_id, "radar"))
    assert not rt.storage.exists(conclusion.report_key(job_id))
    assert get_job(rt, job_id).status == "cancelled"


def test_the_residual_chunks_on_other_workers_give_the_one_process_figure_data(rt, full_dir, monkeypatch):  # noqa: F811
    import estimator.figures

    monkeypatch.setattr(estimator.figures, "CHUNK_PLOTS", 1500)  # several chunks of whole aircraft
    job_id = new_job(rt, full_dir)
    step = to_conclusion(rt, job_id)
    residuals = [k for k in step.chunks if k >= conclusion.RESIDUALS]
    assert len(residuals) >= 3 and residuals == list(range(conclusion.RESIDUALS, conclusion.RESIDUALS + len(residuals)))
    for k in reversed(step.chunks):
        jobs.clear_caches()
        assert conclusion.conclude_part(rt, job_id, step.iteration, k)
    jobs.clear_caches()
    assert jobs.finish(rt, job_id, step.iteration)
    stored = assert_figures_as_one_process(rt, job_id, full_dir)
    assert sum(e["plots"] for e in stored["residuals"]) > 3 * 1500
    assert not rt.storage.exists(conclusion.residuals_key(job_id, 0))  # the parts went with the job's end


def test_a_report_part_without_the_figure_section_still_gives_the_figure_data(rt, full_dir):  # noqa: F811
    """A report part stored without the figures' radar − ADS-B section (by a worker of an earlier version) and a
    residual chunk that cannot be read: the finish makes both again, and the figure data is the one-process
    figure data."""
    job_id = new_job(rt, full_dir)
    step = to_conclusion(rt, job_id)
    for k in step.chunks:
        assert conclusion.conclude_part(rt, job_id, step.iteration, k)
    assert rt.storage.delete_prefix(conclusion.adsb_figures_key(job_id)) == 1
    with rt.storage.writer(conclusion.residuals_key(job_id, 0)) as fh:
        fh.write(b"not an archive")
    jobs.clear_caches()
    assert jobs.finish(rt, job_id, step.iteration)
    stored = assert_figures_as_one_process(rt, job_id, full_dir)
    assert stored["adsb_reference"]  # the scenario has ADS-B: the section is not empty


@pytest.mark.parametrize("tables", [True, False], ids=["stored-tables", "earlier-storage"])
def test_each_part_reads_only_what_it_needs_of_the_recording(rt, full_dir, monkeypatch, tables):  # noqa: F811
    """Each part on a worker of its own reads of the recording as associated only what it needs: a corrected
    table's part that table (the others are not read: on a labelled day 0.86 GB whole, the ADS-B table
    0.22 GB); the report part the stamps of every table alone, from the checked tables (its recording block is
    their spans and counts; on the day 53 MB); a residual chunk nothing. The finish then reads the radar table
    whole (the tracks' polylines) and the other tables' stamps. A recording stored before its checked tables
    names its tables from the recording as associated, read whole then, and its parts read whole tables. Either
    way the results are the one-process run's."""
    from estimator.types import Recording
    from worker import artifacts

    job_id = new_job(rt, full_dir, tables=tables)
    step = to_conclusion(rt, job_id)
    whole: list[tuple[str, ...]] = []  # the tables read whole from the recording as associated
    few: list[tuple[dict, tuple]] = []  # the columns read from the checked tables
    real_load, real_columns = artifacts.load_file, jobs.load_recording

    def load_file(path, kind=None, *, omit=()):
        value = real_load(path, kind, omit=omit)
        if kind is Recording:
            whole.append(tuple(t for t in jobs.TABLES if getattr(value, t) is not None))
            assert whole[-1] == tuple(t for t in jobs.TABLES if t not in omit)
        return value

    def load_recording(*a, **kw):
        value = real_columns(*a, **kw)
        if kw.get("columns") is not None:
            few.append((kw["columns"], kw.get("tables")))
            for t, columns in kw["columns"].items():  # only those columns hold values: the others take no memory
                table = getattr(value, t)
                held = [c for c in table.columns() if getattr(table, c).strides != (0,)]
                assert held == list(columns), (t, held)
        return value

    monkeypatch.setattr(artifacts, "load_file", load_file)
    monkeypatch.setattr(jobs, "load_recording", load_recording)
    stamps = {t: ("time",) for t in jobs.TABLES}
    for k in step.chunks:
        jobs.clear_caches()  # each part on a fresh worker process
        whole.clear()
        few.clear()
        assert conclusion.conclude_part(rt, job_id, step.iteration, k)
        assert conclusion.tables_read(k) == (stamps if k == 0 else {} if k >= 4 else {conclusion.PARTS[k]: None})
        if tables:
            assert whole == ([(conclusion.PARTS[k],)] if 0 < k < 4 else [])
            assert few == ([(stamps, jobs.TABLES)] if k == 0 else [({}, ())] if k >= 4 else [])
        else:  # the tables named from a whole read after the part, unless the part read them all
            read = jobs.TABLES if k == 0 else (conclusion.PARTS[k],) if k < 4 else ()
            assert whole == [read] + ([] if k == 0 else [jobs.TABLES]) and few == []
    jobs.clear_caches()
    whole.clear()
    few.clear()
    assert jobs.finish(rt, job_id, step.iteration)
    if tables:
        assert whole == [("radar",)] and few == [({"adsb": ("time",), "wam": ("time",)}, ("adsb", "wam"))]
    _, outcome = one_process(full_dir)
    assert_corrected_as_one_process(rt, job_id, outcome)
    assert_figures_as_one_process(rt, job_id, full_dir)
    assert_same_results(stored_report(rt, job_id), jobs.json_safe(outcome.report.to_json()))

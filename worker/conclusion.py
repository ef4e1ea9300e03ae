"""The conclusion of a job spread over workers: its report, each corrected table and each chunk of the figure
data's residual pass a part of its own.

Once the last pass is fused (the state is done) a job's conclusion is not one step of one worker but parts that
any worker runs, in parallel, then the finish that stores the results::

    conclude_part(job, i, 0)     report + the figures' radar − ADS-B section -> concluded/report.json, adsb.json
    conclude_part(job, i, k)     corrected table k (1 radar, 2 adsb, 3 wam)  -> corrected/<table>.parquet
    conclude_part(job, i, 4 + j) chunk j of the figures' residual pass       -> concluded/residuals/<j>.npz
    finish(job, i)               the figure data from the parts -> figures.json; the results and ``succeeded``,
                                 in one transaction (:func:`worker.jobs.finish`)

The report part is :func:`estimator.concluded_report`, a table part :func:`estimator.corrected_table`, a
residual part :func:`estimator.figure_residuals` and the finish's figure data :func:`estimator.concluded_figures`:
the report, the columns and the figure data of :func:`estimator.conclude` in one process, to the bit. A part is
written once (a task run twice finds it stored and stops), as plain data (JSON, Parquet, a residual chunk as a
:mod:`worker.artifacts` archive); the finish makes a part that is missing (its task lost) or unreadable itself,
as the fuse does with a track part, so a job whose parts never ran concludes in its finish alone. The report
travels as its JSON form, which the finish stores as the job's result.
"""

from __future__ import annotations

import json
import logging
import time
from typing import Any

from worker import artifacts, jobs
from worker.artifacts import ArtifactFormatError
from worker.runtime import Runtime

log = logging.getLogger("atcbias.worker")

PARTS = ("report", *jobs.TABLES)
"""The parts of a job's conclusion, by index: the report, then one per corrected table; from
:data:`RESIDUALS` on, the chunks of the figure data's residual pass."""
RESIDUALS = len(PARTS)
"""Index of the first residual part (chunk j of the residual pass is part ``RESIDUALS + j``)."""


def report_key(job_id: str) -> str:
    """Storage key of the report part (the report's JSON, before the finish adds ingest and change alerts)."""
    return f"jobs/{job_id}/concluded/report.json"


def adsb_figures_key(job_id: str) -> str:
    """Storage key of the figure data's radar − ADS-B section, made with the report part."""
    return f"jobs/{job_id}/concluded/adsb.json"


def residuals_key(job_id: str, j: int) -> str:
    """Storage key of chunk ``j`` of the figure data's residual pass."""
    return f"jobs/{job_id}/concluded/residuals/{j}.npz"


def figures_key(job_id: str) -> str:
    """Storage key of the HTML report's figure data (kept with the results)."""
    return f"jobs/{job_id}/figures.json"


def table_key(job_id: str, table: str) -> str:
    """Storage key of a corrected table (kept with the results)."""
    return f"jobs/{job_id}/corrected/{table}.parquet"


def part_key(job_id: str, k: int) -> str:
    if k >= RESIDUALS:
        return residuals_key(job_id, k - RESIDUALS)
    return report_key(job_id) if k == 0 else table_key(job_id, PARTS[k])


def parts_of(problem: Any, tables: tuple[str, ...]) -> tuple[int, ...]:
    """The parts of a job's conclusion: the report, each of the recording's ``tables`` that has rows
    (:func:`tables_of`), and each chunk of the figure data's residual pass."""
    import estimator

    chunks = len(estimator.figure_residual_spans(problem))
    return (
        (0,) + tuple(k for k, t in enumerate(PARTS) if k and t in tables) + tuple(range(RESIDUALS, RESIDUALS + chunks))
    )


def tables_of(rt: Runtime, job_id: str, problem: Any) -> tuple[str, ...]:
    """The tables of a job's recording that have rows: those of the stored tables' manifest
    (:func:`worker.jobs.stored_table_rows`: a step that holds only the problem, the last fuse, or one table of
    the recording, a table part, need not load the recording to know them), else (a recording stored before
    its checked tables) those of the whole recording as associated."""
    rows = jobs.stored_table_rows(rt, recording_id=jobs._job_fields(rt, job_id)[0])
    if rows is not None:
        return tuple(t for t in PARTS[1:] if rows.get(t, 0) > 0)
    rec = jobs.problem_for(rt, job_id, recording=True)[0].recording
    return tuple(t for t in PARTS[1:] if getattr(rec, t) is not None and len(getattr(rec, t)))


def tables_read(k: int) -> jobs.Reading:
    """What part ``k`` reads of the recording as associated (:data:`worker.jobs.Reading`): a corrected table
    its own table whole; the report the stamps of every table alone (its recording block is their spans and
    row counts, its sensors the setup's), read from the checked tables; a residual chunk nothing (its plots are
    the problem's)."""
    if k >= RESIDUALS:
        return {}
    return {PARTS[k]: None} if k else {t: ("time",) for t in jobs.TABLES}


FIGURES_READ: jobs.Reading = {"radar": None, "adsb": ("time",), "wam": ("time",)}
"""What the figure data made from the parts (:func:`store_figures`, in the finish) reads of the recording as
associated: the stamps of every table (the recording's span) and the radar plots whole (the tracks' polylines
draw the labelled plots outside every segment too)."""


def reading_of(readings: list[jobs.Reading]) -> jobs.Reading:
    """One :data:`worker.jobs.Reading` holding all of ``readings``."""
    out: jobs.Reading = {}
    for reading in readings:
        for table, columns in reading.items():
            held = out.get(table, ())
            if held is None or columns is None:
                out[table] = None
            else:
                out[table] = tuple(dict.fromkeys((*held, *columns)))
    return out


def missing(rt: Runtime, job_id: str, problem: Any) -> tuple[int, ...]:
    """The parts not stored yet."""
    parts = parts_of(problem, tables_of(rt, job_id, problem))
    return tuple(k for k in parts if not rt.storage.exists(part_key(job_id, k)))


def conclude_part(rt: Runtime, job_id: str, iteration: int, k: int) -> bool:
    """Make part ``k`` of the conclusion of a job whose state ``iteration`` is done, and store it. Returns True
    if this call stored it (False: stored already, or the job is no longer active at that iteration)."""
    if jobs._active(rt, job_id, iteration) is None or rt.storage.exists(part_key(job_id, k)):
        return False
    with jobs.heartbeat(rt, job_id) as hb:
        problem, _ = jobs.problem_for(rt, job_id, recording=True, tables=tables_read(k))
        state = jobs.state_for(rt, job_id, iteration)
        with rt.parallel_step():
            return make_part(rt, job_id, k, problem, state, hb)


def make_part(rt: Runtime, job_id: str, k: int, problem: Any, state: Any, hb: dict[str, bool]) -> bool:
    """Part ``k`` of the conclusion at the final ``state``, stored unless the job stopped meanwhile (``hb``:
    the caller's :func:`worker.jobs.heartbeat`)."""
    import estimator

    t0 = time.perf_counter()
    if k == 0:
        report_, adsb = estimator.concluded_report(
            problem, state, lambda step, fraction: jobs._touch(rt, job_id, stage="report", step=step)
        )
        report = json.dumps(jobs.json_safe(report_.to_json()), allow_nan=False).encode("utf-8")
        section = json.dumps(jobs.json_safe(adsb), allow_nan=False).encode("utf-8")
        if not hb["active"] or rt.storage.exists(report_key(job_id)):
            return False
        with rt.storage.writer(adsb_figures_key(job_id)) as fh:
            fh.write(section)
        with rt.storage.writer(report_key(job_id)) as fh:  # last: the part's mark of being done
            fh.write(report)
    elif k >= RESIDUALS:
        chunks = len(estimator.figure_residual_spans(problem))
        jobs._touch(rt, job_id, stage="figures", step=f"residuals: chunk {k - RESIDUALS + 1} of {chunks}")
        arrays = estimator.figure_residuals(problem, state, k - RESIDUALS)
        if not hb["active"] or rt.storage.exists(part_key(job_id, k)):
            return False
        with rt.storage.writer(part_key(job_id, k)) as fh:
            fh.write(artifacts.dumps(arrays))
    else:
        table = PARTS[k]
        jobs._touch(rt, job_id, stage="correcting", step=f"{table} table")
        columns = estimator.corrected_table(problem, state, table)
        if columns is None or not hb["active"] or rt.storage.exists(table_key(job_id, table)):
            return False
        jobs._touch(rt, job_id, stage="correcting", step=f"storing the {table} table")
        from recording import write_table

        with jobs.scratch(rt) as tmp:
            # Parquet: 3.4 M radar rows in 5-6 s and 71 MB against 25-28 s and 430 MB as CSV (measured, 2-core
            # machine under load); the API makes the CSV on the first request for it
            # (api.routes.results.corrected_in)
            rows = getattr(problem.recording, table)  # as associated: rows carry the labels the estimates refer to
            path = write_table(rows, tmp / f"{table}.parquet", fmt="parquet", extra_columns=columns)
            rt.storage.put_file(table_key(job_id, table), path, move=True)
        jobs._touch(rt, job_id, step=f"corrected {table} table stored")
    _advance_progress(rt, job_id, problem)
    name = PARTS[k] if k < RESIDUALS else f"residuals {k - RESIDUALS}"
    log.info("job %s: conclusion part %s made in %.1f s", job_id, name, time.perf_counter() - t0)
    return True


def _advance_progress(rt: Runtime, job_id: str, problem: Any) -> None:
    """Progress by the parts stored: from the end of the estimator's concluding steps towards 1."""
    from estimator.pipeline import CONCLUDING_SHARE, CONCLUDING_STEPS

    stored_from = 1.0 - CONCLUDING_SHARE * (1.0 - sum(CONCLUDING_STEPS.values()))
    parts = parts_of(problem, tables_of(rt, job_id, problem))
    done = sum(rt.storage.exists(part_key(job_id, k)) for k in parts)
    jobs._touch(rt, job_id, progress=stored_from + (1.0 - stored_from) * 0.95 * done / len(parts))


def store_figures(rt: Runtime, job_id: str, problem: Any, state: Any, report: dict[str, Any]) -> None:
    """The HTML report's figure data from the stored parts (:func:`estimator.concluded_figures`), stored at
    :func:`figures_key`; every part must be stored (the finish makes the missing ones first)."""
    import estimator

    jobs._touch(rt, job_id, stage="figures", step="figure data from the parts")
    if rt.storage.exists(adsb_figures_key(job_id)):
        adsb = json.loads(b"".join(rt.storage.read_chunks(adsb_figures_key(job_id))).decode("utf-8"))
    else:  # a report part stored by a worker of a version without the section: the comparison made again
        adsb = estimator.concluded_report(problem, state)[1]
    chunks = []
    for j in range(len(estimator.figure_residual_spans(problem))):
        try:
            chunks.append(artifacts.loads(b"".join(rt.storage.read_chunks(residuals_key(job_id, j))), dict))
        except ArtifactFormatError as exc:
            log.warning("job %s: residual chunk %d is unreadable (%s); recomputing it", job_id, j, exc)
            chunks.append(estimator.figure_residuals(problem, state, j))
    figures = estimator.concluded_figures(problem, state, report, adsb=adsb, residuals=chunks)
    del chunks
    blob = json.dumps(jobs.json_safe(figures), allow_nan=False).encode("utf-8")
    with rt.storage.writer(figures_key(job_id)) as fh:  # the HTML report's plot data (bounded size)
        fh.write(blob)


def stored_report(rt: Runtime, job_id: str) -> dict[str, Any]:
    """The report part as stored (its JSON)."""
    return json.loads(b"".join(rt.storage.read_chunks(report_key(job_id))).decode("utf-8"))


def result_keys(rt: Runtime, job_id: str, problem: Any) -> dict[str, Any]:
    """The storage keys of a concluded job's results: its corrected tables and figure data."""
    tables = tables_of(rt, job_id, problem)
    return {"corrected": {t: table_key(job_id, t) for t in tables}, "figures": figures_key(job_id)}

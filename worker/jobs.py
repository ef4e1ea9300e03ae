"""The steps of an estimation job as plain functions; ``worker.tasks`` wraps each in a Celery task.

A job runs the estimator's chunked form (``estimator/__init__.py``)::

    advance  : queued -> running; problem = prepare(recording, options); state_0 = initial_state(problem)
    run_chunk: part_(i,k) = track_pass(problem, state_i, track_chunks(problem, n)[k])     (k = 0..n-1, in parallel)
    fuse     : state_(i+1) = fuse(problem, state_i, [part_(i,0) .. part_(i,n-1)])          (once all parts are in)
    conclude : report = conclude(problem, state_i); corrected_table(problem, state_i, t)  (parts, in parallel)
    finish   : results, succeeded                           (once all parts are in: worker.conclusion)

Each step reads what it needs from the database (job row, artifacts) and storage (the recording files), so any
worker on any host can run any step. The prepared problem (``estimator.prepare``: association, projection,
segmentation) is made once, by the job's first step, and stored in storage (:func:`problem_for`); the other
worker processes load it from there and keep it in memory. It is a deterministic function of the recording and
the options, so a worker that cannot read it prepares it again and gets the same. The problem, the states and
the track-pass parts are stored as :mod:`worker.artifacts` (NumPy archives read without pickle, versioned): only
plain data travels between workers, and an artifact of another format is recomputed, never misread.
Artifacts ``(job, iteration, chunk)`` are written insert-or-ignore, so a step run twice (a redelivered message,
a recovery dispatch) computes the same bytes and changes nothing. State changes of the job row happen in short
transactions holding its row lock and are guarded by the state machine and ``jobs.iteration``; the results of a
job are written in the one transaction that moves it to ``succeeded``, so they exist exactly once.

Each step returns what has to happen next (:class:`Next`); the caller (a task, or :func:`run_inline`) dispatches it.
"""

from __future__ import annotations

import logging
import math
import tempfile
import threading
import time
from collections import OrderedDict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np

from atcbias.db import access
from atcbias.db.models import STATE_CHUNK
from atcbias.enums import ErrorCode, JobStatus
from atcbias.storage import StorageError
from worker import artifacts
from worker.artifacts import ArtifactFormatError
from worker.runtime import Runtime

if TYPE_CHECKING:
    from estimator.types import Recording

log = logging.getLogger("atcbias.worker")


@dataclass(frozen=True)
class Next:
    """What to dispatch after a step: the missing association windows of a preparation round or the round's
    serial step (:mod:`worker.preparation`), the missing track chunks of an iteration, its fuse, the missing
    parts of the conclusion (:mod:`worker.conclusion`; ``chunks``: their indices), or the finish."""

    kind: Literal["associate", "prepare", "iterate", "fuse", "conclude", "finish"]
    job_id: str
    iteration: int
    chunks: tuple[int, ...] = ()
    round: int = 0
    """Association round of ``associate`` (its windows are ``chunks``) and ``prepare`` (:mod:`worker.preparation`)."""


# --------------------------------------------------------------------------------------------------
# Per-process caches: the prepared problem of the last jobs and the last states (both derive from data in
# storage and the database, so a cache miss only costs time).
# --------------------------------------------------------------------------------------------------

TABLES = ("radar", "adsb", "wam")
"""The tables of a recording."""

Reading = dict[str, tuple[str, ...] | None]
"""What a step reads of a job's recording as associated, per table kind: every column (None) or only those
columns (never ``track``); a kind it does not name is not read (None in the recording). The columns other
than the labels are the checked tables' own (the association changes only ``track``), so a step that needs
no label reads them from the checked tables alone (:func:`problem_for`)."""

_LOCK = threading.Lock()
_PROBLEMS: OrderedDict[str, tuple[Any, int]] = OrderedDict()  # job -> (problem without its recording, chunks)
_ASSOCIATED: OrderedDict[str, tuple[Reading, Any]] = OrderedDict()  # job -> (what was read, the recording as
# associated holding it: the conclusion's)
_STATES: OrderedDict[tuple[str, int], Any] = OrderedDict()


def _remember(cache: OrderedDict, key: Any, value: Any, size: int) -> None:
    with _LOCK:
        cache[key] = value
        cache.move_to_end(key)
        while len(cache) > size:
            cache.popitem(last=False)


def clear_caches() -> None:
    from worker import preparation

    with _LOCK:
        _PROBLEMS.clear()
        _ASSOCIATED.clear()
        _STATES.clear()
    preparation.clear_cache()


def load_recording(
    rt: Runtime,
    *,
    recording_id: str,
    columns: dict[str, Any] | None = None,
    tables: tuple[str, ...] | None = None,
) -> Recording:
    """Read a stored recording: the checked tables the upload parser stored (``<prefix>/tables/``,
    ``recording.stored``) where they are, else (a recording stored before them) the uploaded files through the
    contract parser (``recording.load_recording``, within the settings' per-file limits when the parser takes
    them). Both give the same recording. ``columns`` (per table kind): of the checked tables only those are
    read, the others missing (``recording.read_stored``); ``tables``: of the checked tables only those kinds
    are read, the others None. A recording stored before them is read whole."""
    import recording as recording_io
    from atcbias.limits import loader_kwargs

    stored = _stored_tables(rt, recording_id)
    if stored.parts is not None:
        parts = stored.parts if tables is None else [(k, p) for k, p in stored.parts if k in tables]
        return recording_io.read_stored(stored.setup, parts, columns=columns)
    files = [rt.storage.local_path(f["key"], rt.cache_dir / recording_id) for f in stored.files]
    return recording_io.load_recording(stored.sensors, files, **loader_kwargs(rt.settings))


def load_window(rt: Runtime, *, recording_id: str, window: Any) -> tuple[Recording, dict[str, Any]] | None:
    """``(part, rows)``: only the rows of a stored recording that association window ``window`` reads
    (``recording.read_stored_window``: its ``[lo, hi)``, window 0 also the rows without a finite time) and their
    indices into the whole tables; None for a recording stored before its checked tables were (read it whole)."""
    import recording as recording_io

    stored = _stored_tables(rt, recording_id)
    if stored.parts is None:
        return None
    lo, hi, nonfinite = window.lo, window.hi, window.index == 0
    return recording_io.read_stored_window(stored.setup, stored.parts, lo, hi, nonfinite=nonfinite)


def stored_table_rows(rt: Runtime, *, recording_id: str) -> dict[str, int] | None:
    """Rows per table kind of a stored recording's checked tables, from their manifest alone (no table is
    read or fetched); None for a recording stored before its checked tables."""
    import recording as recording_io

    with rt.session() as s:
        row = access.get_recording(s, recording_id=recording_id, api_key_id=None)
        if row is None:
            raise LookupError(f"recording {recording_id} is gone")
        prefix = row.storage_prefix
    manifest_key = f"{prefix}/tables/manifest.json"
    if not rt.storage.exists(manifest_key):
        return None
    rows: dict[str, int] = {}
    for p in recording_io.read_manifest(rt.storage.local_path(manifest_key, rt.cache_dir / recording_id)):
        rows[p["kind"]] = rows.get(p["kind"], 0) + int(p["rows"])
    return rows


def load_rows(rt: Runtime, *, recording_id: str, rows: dict[str, Any]) -> Recording:
    """The rows ``rows[kind]`` (ascending indices into the whole tables) of a stored recording's checked
    tables, every column (``recording.read_stored_rows``: row groups holding none of them are not read);
    LookupError for a recording stored before its checked tables (read it whole)."""
    import recording as recording_io

    stored = _stored_tables(rt, recording_id)
    if stored.parts is None:
        raise LookupError(f"recording {recording_id} has no checked tables")
    return recording_io.read_stored_rows(stored.setup, stored.parts, rows)


class _StoredTables(NamedTuple):
    """What a stored recording is read from: ``setup`` (None without ``parts``), ``parts`` the local paths
    ``(kind, path)`` of its checked tables (None when it has none: stored before them), ``files`` its uploaded
    files' keys and ``sensors`` the local path of its sensors.json."""

    setup: Any
    parts: list[tuple[str, Path]] | None
    files: list[dict]
    sensors: Path


def _stored_tables(rt: Runtime, recording_id: str) -> _StoredTables:
    """The :class:`_StoredTables` of a stored recording; LookupError when it is gone."""
    import recording as recording_io

    with rt.session() as s:
        row = access.get_recording(s, recording_id=recording_id, api_key_id=None)
        if row is None:
            raise LookupError(f"recording {recording_id} is gone")
        sensors_key, file_keys, prefix = row.sensors_key, list(row.file_keys), row.storage_prefix
    cache = rt.cache_dir / recording_id
    sensors = rt.storage.local_path(sensors_key, cache)
    manifest_key = f"{prefix}/tables/manifest.json"
    if not rt.storage.exists(manifest_key):
        return _StoredTables(None, None, file_keys, sensors)
    for f in file_keys:  # the recording as stored is whole: a lost uploaded file is damage, not ignored
        if not rt.storage.exists(f["key"]):
            raise StorageError(f"no object {f['key']!r} in {rt.storage.url}")
    parts = recording_io.read_manifest(rt.storage.local_path(manifest_key, cache))
    paths = [(p["kind"], rt.storage.local_path(f"{prefix}/tables/{p['file']}", cache)) for p in parts]
    return _StoredTables(recording_io.load_sensors(sensors), paths, file_keys, sensors)


def problem_key(job_id: str) -> str:
    """Storage key of a job's prepared problem without its recording (:func:`problem_for`); the folder goes
    when the job ends."""
    return f"jobs/{job_id}/prepared/problem.npz"


def associated_key(job_id: str) -> str:
    """Storage key of the recording of a job's prepared problem (as associated: the labels its aircraft are)."""
    return f"jobs/{job_id}/prepared/recording.npz"


def problem_for(
    rt: Runtime,
    job_id: str,
    *,
    report_progress: bool = False,
    recording: bool = False,
    tables: tuple[str, ...] | Reading = TABLES,
) -> tuple[Any, int]:
    """``(problem, chunks)`` of a job (cached per process), the problem being ``estimator.prepare(recording,
    options)``: association, projection, heights, segmentation, the serial part of a job.

    The job's own preparation (``report_progress``: the first step of the job, its stage, step and progress
    following the preparation) stores the problem in storage as two artifacts (:mod:`worker.artifacts`: plain
    arrays, no code): the problem without its recording (:func:`problem_key`), which is all that the passes
    read, and the recording as associated (:func:`associated_key`), which only the conclusion reads (the report's
    recording block, the figures' plots outside the segments, the corrected tables). Every other worker process
    of the job loads them from there instead of preparing the problem again (on a day of traffic: seconds
    instead of minutes, the minutes that made a second worker useless); a process that runs only passes never
    loads the recording (on a day of 3.5 M plots 0.82 of the 1.26 GB the problem was with it). ``recording``:
    the problem with its recording (``problem.recording`` None otherwise), of which only the ``tables`` are
    read when it is loaded from storage: the kinds named (a tuple: every column of each) or a :data:`Reading`
    (a conclusion part that corrects one table reads that table alone; the report only the stamps of each
    table, read from the checked tables; the others are None or missing, unless this process holds them
    already). The problem is deterministic, so a worker that finds an artifact missing, or one it cannot read,
    prepares the problem itself from the stored recording and gets the same."""
    with _LOCK:
        hit = _PROBLEMS.get(job_id)
    if hit is None:
        hit = _loaded_problem(rt, job_id, report_progress)
    if not recording:
        return hit
    need: Reading = {t: None for t in tables} if isinstance(tables, tuple) else dict(tables)
    with _LOCK:
        held = _ASSOCIATED.get(job_id)
    if held is None or not _covers(held[0], need):
        associated, read = _stored_recording(rt, job_id, need)
        if associated is None:
            associated, read = _job_problem(rt, job_id, False).recording, {t: None for t in TABLES}
        held = (read, associated)
        _remember(_ASSOCIATED, job_id, held, 1)
    problem, chunks = hit
    return replace(problem, recording=held[1]), chunks


def _covers(held: Reading, need: Reading) -> bool:
    """Whether a recording read as ``held`` holds all that ``need`` reads."""
    for table, columns in need.items():
        if table not in held:
            return False
        have = held[table]
        if have is not None and (columns is None or not set(columns) <= set(have)):
            return False
    return True


def _loaded_problem(rt: Runtime, job_id: str, report_progress: bool) -> tuple[Any, int]:
    problem = None if report_progress else _stored_problem(rt, job_id)
    if problem is None:
        problem = _job_problem(rt, job_id, report_progress)
    if problem.recording is not None:  # prepared here, or stored whole by a worker of an earlier version
        problem = replace(problem, recording=None)
    from worker import preparation

    preparation.clear_cache()  # the stored recording is not needed now
    value = (problem, _job_fields(rt, job_id)[2])
    _remember(_PROBLEMS, job_id, value, 2)
    return value


def _job_fields(rt: Runtime, job_id: str) -> tuple[str, dict, int]:
    """``(recording id, options, chunks)`` of a job; LookupError when it is gone."""
    with rt.session() as s:
        job = access.get_job(s, job_id=job_id, api_key_id=None)
        if job is None:
            raise LookupError(f"job {job_id} is gone")
        return job.recording_id, dict(job.options), int(job.chunks)


def stored_artifact(
    rt: Runtime, job_id: str, key: str, kind: type, what: str, *, drop: bool = False, omit: tuple[str, ...] = ()
) -> Any | None:
    """The :mod:`worker.artifacts` archive of type ``kind`` stored at ``key`` (its fields ``omit`` not read:
    None), or None when it is missing or unusable (damaged, of another format, unreadable from storage: logged,
    naming ``what``; with ``drop`` it is deleted too, so that the caller's write-once store puts the one it
    makes again in its place)."""
    if not rt.storage.exists(key):
        return None
    cache = rt.cache_dir / "prepared"
    try:
        path = rt.storage.local_path(key, cache)
        try:
            return artifacts.load_file(path, kind, omit=omit)
        finally:
            if cache in path.parents:  # a downloaded copy (S3), not the stored object itself
                path.unlink(missing_ok=True)
    except (ArtifactFormatError, StorageError) as exc:
        log.warning("job %s: the stored %s is unusable (%s); making it here", job_id, what, exc)
        if drop:
            rt.storage.delete_prefix(key)
        return None


def _stored_problem(rt: Runtime, job_id: str) -> Any | None:
    from estimator.problem import Problem

    problem = stored_artifact(rt, job_id, problem_key(job_id), Problem, "problem")
    if problem is not None and problem.recording is not None:  # stored whole by a worker of an earlier version
        _remember(_ASSOCIATED, job_id, ({t: None for t in TABLES}, problem.recording), 1)
    return problem


def _stored_recording(rt: Runtime, job_id: str, need: Reading) -> tuple[Any | None, Reading]:
    """``(recording, read)``: the stored recording as associated read as ``need`` (:data:`Reading`), and what
    was read: the tables read whole from its artifact (:func:`associated_key`, the others' members not read),
    the tables of a few columns from the checked tables (a recording stored before them: read whole from the
    artifact); None when the artifact is needed and unusable."""
    from estimator.types import Recording

    whole = tuple(t for t in TABLES if t in need and need[t] is None)
    columns: Reading = {t: c for t, c in need.items() if c is not None}
    if any("track" in (c or ()) for c in columns.values()):
        raise ValueError("the labels are read with every column of their table")
    recording_id = _job_fields(rt, job_id)[0]
    if stored_table_rows(rt, recording_id=recording_id) is None:  # stored before its checked tables
        whole, columns = tuple(t for t in TABLES if t in need), {}
    elif not whole:  # no label needed: the checked tables alone (with no table named, their setup)
        return load_recording(rt, recording_id=recording_id, columns=columns, tables=tuple(columns)), columns
    read: Reading = {**{t: None for t in whole}, **columns}
    omit = tuple(t for t in TABLES if t not in whole)
    rec = stored_artifact(rt, job_id, associated_key(job_id), Recording, "recording of the problem", omit=omit)
    if rec is None or not columns:
        return rec, read
    few = load_recording(rt, recording_id=recording_id, columns=columns, tables=tuple(columns))
    return replace(rec, **{t: getattr(few, t) for t in columns}), read


def _job_problem(rt: Runtime, job_id: str, report_progress: bool) -> Any:
    """The job's problem prepared in this process (with its recording), stored where it is missing."""
    import estimator
    from worker.preparation import recording_of

    recording_id, options, _ = _job_fields(rt, job_id)
    if report_progress:
        _touch(rt, job_id, stage="preparing", step="reading the recording")
    rec = recording_of(rt, recording_id)
    progress = _progress_of(rt, job_id) if report_progress else None
    problem = estimator.prepare(rec, estimator.EstimationOptions.from_dict(options), progress=progress)
    if not (rt.storage.exists(problem_key(job_id)) and rt.storage.exists(associated_key(job_id))):
        store_problem(rt, job_id, problem, report_progress=report_progress)
    return problem


@contextmanager
def scratch(rt: Runtime) -> Iterator[Path]:
    """A temporary folder of this worker's data directory (``<data_dir>/tmp``), for files written before they
    are moved into storage; removed on exit."""
    root = rt.settings.data_path / "tmp"
    root.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=root) as tmp:
        yield Path(tmp)


def store_problem(rt: Runtime, job_id: str, problem: Any, *, report_progress: bool = True) -> None:
    """Store a job's prepared problem for the other workers (:func:`problem_for` loads it): its recording, then
    the problem without it (whose presence marks the preparation done); what is stored already is kept."""
    if report_progress:
        _touch(rt, job_id, stage="preparing", step="storing the prepared problem for the other workers")
    with scratch(rt) as tmp:
        if not rt.storage.exists(associated_key(job_id)):
            path = artifacts.dump_file(problem.recording, tmp / "recording.npz")
            rt.storage.put_file(associated_key(job_id), path, move=True)
        if not rt.storage.exists(problem_key(job_id)):
            path = artifacts.dump_file(replace(problem, recording=None), tmp / "problem.npz")
            rt.storage.put_file(problem_key(job_id), path, move=True)
    if report_progress and not _touch(rt, job_id):  # cancelled meanwhile
        rt.storage.delete_prefix(f"jobs/{job_id}/prepared")


def state_for(rt: Runtime, job_id: str, iteration: int) -> Any:
    """The estimator state after ``iteration`` fused iterations (artifact ``(job, iteration, -1)``)."""
    with _LOCK:
        hit = _STATES.get((job_id, iteration))
    if hit is not None:
        return hit
    with rt.session() as s:
        blob = access.get_artifact(s, job_id=job_id, iteration=iteration, chunk=STATE_CHUNK)
    if blob is None:
        raise LookupError(f"job {job_id}: the state of iteration {iteration} is not stored")
    from estimator.state import State

    try:
        state = artifacts.loads(blob, State)
    except ArtifactFormatError as exc:
        log.warning(
            "job %s: the stored state of iteration %d is unreadable (%s); recomputing it", job_id, iteration, exc
        )
        state = recompute_state(rt, job_id, iteration)
        with rt.session() as s:
            access.replace_artifact(
                s, job_id=job_id, iteration=iteration, chunk=STATE_CHUNK, data=artifacts.dumps(state)
            )
    _remember(_STATES, (job_id, iteration), state, 4)
    return state


def recompute_state(rt: Runtime, job_id: str, iteration: int) -> Any:
    """The state after ``iteration`` fused iterations, computed again from the initial state in this process
    (the estimator is deterministic: the same as the one a worker stored)."""
    import estimator

    problem, chunks = problem_for(rt, job_id)
    state = estimator.initial_state(problem)
    for _ in range(iteration):
        descriptors = estimator.track_chunks(problem, chunks)
        state = estimator.fuse(problem, state, [estimator.track_pass(problem, state, d) for d in descriptors])
    return state


def read_part(blob: bytes, job_id: str, iteration: int, chunk: int) -> Any | None:
    """A stored track-pass part, or None when it is in a format this version does not read."""
    from estimator.track_stage import TrackPart

    try:
        return artifacts.loads(blob, TrackPart)
    except ArtifactFormatError as exc:
        log.warning("job %s: part %d of iteration %d is unreadable (%s); recomputing it", job_id, chunk, iteration, exc)
        return None


def _active(rt: Runtime, job_id: str, iteration: int | None = None) -> Any | None:
    """The job if it is queued/running (and, given ``iteration``, has fused exactly that many iterations)."""
    with rt.session() as s:
        job = access.get_job(s, job_id=job_id, api_key_id=None)
    if job is None or job.status.terminal:
        return None
    if iteration is not None and job.iteration != iteration:
        return None
    return job


@contextmanager
def heartbeat(rt: Runtime, job_id: str) -> Iterator[dict[str, bool]]:
    """Stamp the job's heartbeat every ``heartbeat_interval_s`` while the block runs (so that a long chunk is
    not taken for a lost one). The yielded dict's ``active`` turns False once the job is no longer active
    (cancelled): the caller then drops its result."""
    status = {"active": True}
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(rt.settings.heartbeat_interval_s):
            try:
                with rt.session() as s:
                    status["active"] = access.touch_job(s, job_id=job_id, worker=rt.worker)
            except Exception:  # the next beat tries again; a lost job is recovered by the sweep
                log.warning("heartbeat of job %s failed", job_id, exc_info=True)

    thread = threading.Thread(target=beat, name=f"heartbeat-{job_id}", daemon=True)
    thread.start()
    try:
        yield status
    finally:
        stop.set()
        thread.join()


def _touch(
    rt: Runtime, job_id: str, *, stage: str | None = None, progress: float | None = None, step: str | None = None
) -> bool:
    with rt.session() as s:
        return access.touch_job(s, job_id=job_id, worker=rt.worker, stage=stage, progress=progress, step=step)


def _progress_of(rt: Runtime, job_id: str) -> Any:
    """An :data:`estimator.pipeline.ProgressFn` that writes stage, step and progress to the job's row."""

    def progress(stage: str, fraction: float, step: str) -> None:
        _touch(rt, job_id, stage=stage, progress=fraction, step=step)

    return progress


def _after_state(rt: Runtime, job_id: str, iteration: int, state: Any, problem: Any, chunks: int) -> Next:
    """What follows a stored state: when the estimator is done the parts of its conclusion still missing
    (:mod:`worker.conclusion`), or the finish; else the chunks still missing."""
    if state.done:
        from worker import conclusion

        parts = conclusion.missing(rt, job_id, problem)  # the tables from their manifest: no recording read
        return Next("conclude", job_id, iteration, parts) if parts else Next("finish", job_id, iteration)
    import estimator

    n = len(estimator.track_chunks(problem, chunks))
    with rt.session() as s:
        have = access.artifact_chunks(s, job_id=job_id, iteration=iteration)
    missing = tuple(k for k in range(n) if k not in have)
    return Next("iterate", job_id, iteration, missing) if missing else Next("fuse", job_id, iteration)


# --------------------------------------------------------------------------------------------------
# Steps
# --------------------------------------------------------------------------------------------------


def advance(rt: Runtime, job_id: str, token: int | None) -> Next | None:
    """Start a queued job, or resume a running one that the sweep found lost.

    ``token`` is the job's ``dispatches`` count when the message was sent. A queued job starts on any message;
    a running job is resumed only by the latest dispatch (``token == jobs.dispatches``), so that duplicate
    messages do not run the same iteration twice. Either way the count is bumped (the message is consumed).
    A job at iteration 0 without a stored problem is prepared first: here in one step, or spread over the
    workers (:mod:`worker.preparation`) when its recording has several association windows.
    """
    with rt.session() as s:
        job = access.lock_job(s, job_id=job_id)
        if job is None or job.status.terminal:
            return None
        if job.status is JobStatus.queued:
            access.transition_job(job, to=JobStatus.running, stage="preparing", worker=rt.worker)
        elif token != job.dispatches:
            return None
        else:
            job.heartbeat_at, job.worker = access.utcnow(), rt.worker
            log.info("job %s: resuming at iteration %d (dispatch %d)", job_id, job.iteration, token)
        job.dispatches += 1
        iteration = job.iteration
    if iteration == 0 and not rt.storage.exists(problem_key(job_id)):
        from worker import preparation

        spread = preparation.pending(rt, job_id)  # a recording of several association windows
        if spread is not None:
            return spread
        with heartbeat(rt, job_id):
            problem_for(rt, job_id, report_progress=True)  # one step: this worker prepares it
    return start_passes(rt, job_id, iteration)


def start_passes(rt: Runtime, job_id: str, iteration: int = 0) -> Next | None:
    """Go on with the passes of a job whose problem is prepared: its state ``iteration`` (state 0 made and
    stored when missing), then what follows it."""
    import estimator

    with heartbeat(rt, job_id) as hb:
        problem, chunks = problem_for(rt, job_id)
        try:
            state = state_for(rt, job_id, iteration)
        except LookupError:
            if iteration != 0:
                raise
            state = estimator.initial_state(problem)
            if not hb["active"]:
                return None
            with rt.session() as s:
                access.put_artifact(
                    s, job_id=job_id, iteration=0, chunk=STATE_CHUNK, data=artifacts.dumps(state), worker=rt.worker
                )
            _remember(_STATES, (job_id, 0), state, 4)
    _touch(rt, job_id, stage=state.stage, progress=state.progress, step=estimator.pass_step(problem, state))
    return _after_state(rt, job_id, iteration, state, problem, chunks)


def run_chunk(rt: Runtime, job_id: str, iteration: int, chunk: int) -> bool:
    """Track pass of one chunk of iteration ``iteration``; stores part ``(job, iteration, chunk)``.
    Returns True if this call stored it (False: already there, job no longer active, iteration over)."""
    if _active(rt, job_id, iteration) is None:
        return False
    with rt.session() as s:
        if chunk in access.artifact_chunks(s, job_id=job_id, iteration=iteration):
            return False
    import estimator

    with heartbeat(rt, job_id) as hb:
        problem, chunks = problem_for(rt, job_id)
        state = state_for(rt, job_id, iteration)
        descriptors = estimator.track_chunks(problem, chunks)
        t0 = time.perf_counter()
        with rt.parallel_step():
            part = estimator.track_pass(problem, state, descriptors[chunk])
        seconds = time.perf_counter() - t0
        if not hb["active"]:
            return False
    with rt.session() as s:
        wrote = access.put_artifact(
            s,
            job_id=job_id,
            iteration=iteration,
            chunk=chunk,
            data=artifacts.dumps(part),
            worker=rt.worker,
            seconds=seconds,
        )
        access.touch_job(
            s,
            job_id=job_id,
            worker=rt.worker,
            stage=state.stage,
            progress=state.progress,
            step=estimator.pass_step(problem, state),
        )
    return wrote


def fuse_iteration(rt: Runtime, job_id: str, iteration: int) -> Next | None:
    """Fuse the parts of ``iteration`` into the next state and store it (once: guarded by ``jobs.iteration``
    under the row lock). A part that is missing (its chunk task lost) is computed here."""
    if _active(rt, job_id, iteration) is None:
        return None
    import estimator

    with heartbeat(rt, job_id) as hb:
        problem, chunks = problem_for(rt, job_id)
        state = state_for(rt, job_id, iteration)
        descriptors = estimator.track_chunks(problem, chunks)
        with rt.session() as s:
            blobs = access.get_parts(s, job_id=job_id, iteration=iteration)
        parts = []
        for k, descriptor in enumerate(descriptors):
            stored = read_part(blobs[k], job_id, iteration, k) if k in blobs else None
            if stored is not None:
                parts.append(stored)
                continue
            if k not in blobs:
                log.warning("job %s: part %d of iteration %d missing at fuse; computing it here", job_id, k, iteration)
            t0 = time.perf_counter()
            part = estimator.track_pass(problem, state, descriptor)
            data = artifacts.dumps(part)
            with rt.session() as s:
                if k in blobs:
                    access.replace_artifact(s, job_id=job_id, iteration=iteration, chunk=k, data=data)
                else:
                    access.put_artifact(
                        s,
                        job_id=job_id,
                        iteration=iteration,
                        chunk=k,
                        data=data,
                        worker=rt.worker,
                        seconds=time.perf_counter() - t0,
                    )
            parts.append(part)
        new_state = estimator.fuse(problem, state, parts)
        blob = artifacts.dumps(new_state)
        if not hb["active"]:
            return None
    with rt.session() as s:
        job = access.lock_job(s, job_id=job_id)
        if job is None or job.status is not JobStatus.running or job.iteration != iteration:
            return None
        access.put_artifact(s, job_id=job_id, iteration=iteration + 1, chunk=STATE_CHUNK, data=blob, worker=rt.worker)
        job.iteration = iteration + 1
        job.stage = new_state.stage
        job.step = None if new_state.done else estimator.pass_step(problem, new_state)
        job.progress = max(job.progress, min(float(new_state.progress), 1.0))
        job.heartbeat_at, job.worker = access.utcnow(), rt.worker
    _remember(_STATES, (job_id, iteration + 1), new_state, 4)
    return _after_state(rt, job_id, iteration + 1, new_state, problem, chunks)


def recording_ingest(rt: Runtime, job_id: str) -> dict[str, Any] | None:
    """The ingest summary of the job's recording (what each file gave, warnings), as stored at upload."""
    with rt.session() as s:
        job = access.get_job(s, job_id=job_id, api_key_id=None)
        row = access.get_recording(s, recording_id=job.recording_id, api_key_id=None) if job is not None else None
        return dict(row.ingest) if row is not None and row.ingest else None


def change_alerts(session: Any, job: Any, report_json: dict[str, Any]) -> dict[str, Any] | None:
    """The report's ``change_alerts`` block (:func:`atcbias.history.change_alerts_block`): the job's terms
    compared with the latest earlier (by recording start) succeeded job of the same key that has the same
    sensor. Read in the transaction that finishes the job; None (and a warning) if it cannot be formed, so
    that the estimate is never lost to it."""
    from atcbias import history

    try:
        now = access.utcnow().isoformat().replace("+00:00", "Z")
        current = history.sensor_points(
            job_id=job.id,
            recording_id=job.recording_id,
            finished_at=now,
            recording=report_json.get("recording"),
            sensors=report_json.get("sensors"),
            units=report_json.get("units"),
        )
        with session.begin_nested():  # a failed read must not abort the transaction that stores the results
            reports = access.finished_reports(session, api_key_id=job.api_key_id, exclude_job_id=job.id)
        earlier = history.points_by_sensor(reports)
        return history.change_alerts_block(job_id=job.id, current=current, earlier=earlier)
    except Exception:
        log.warning(
            "job %s: the change alerts could not be formed; the report goes without them", job.id, exc_info=True
        )
        return None


def finish(rt: Runtime, job_id: str, iteration: int) -> bool:
    """Results of a job whose state ``iteration`` is done: the parts of its conclusion (:mod:`worker.conclusion`:
    the report, the corrected tables), each made here when no worker has stored it; then the report and the
    result keys are written and the job moves to ``succeeded`` in one transaction under the row lock. Returns
    True if this call did."""
    from worker import conclusion

    if _active(rt, job_id, iteration) is None:
        _drop_stopped(rt, job_id)
        return False
    with heartbeat(rt, job_id) as hb:
        missing = conclusion.missing(rt, job_id, problem_for(rt, job_id)[0])
        need = conclusion.reading_of([conclusion.FIGURES_READ, *(conclusion.tables_read(k) for k in missing)])
        problem, _chunks = problem_for(rt, job_id, recording=True, tables=need)
        state = state_for(rt, job_id, iteration)
        for k in missing:
            conclusion.make_part(rt, job_id, k, problem, state, hb)
        if not hb["active"]:
            rt.storage.delete_prefix(f"jobs/{job_id}")
            return False
        report_json = conclusion.stored_report(rt, job_id)
        conclusion.store_figures(rt, job_id, problem, state, report_json)
        if not hb["active"]:
            rt.storage.delete_prefix(f"jobs/{job_id}")
            return False
        report_json["ingest"] = recording_ingest(rt, job_id)
        keys = conclusion.result_keys(rt, job_id, problem)
    finished_here = False
    with rt.session() as s:
        job = access.lock_job(s, job_id=job_id)
        if job is None or job.status is not JobStatus.running or job.iteration != iteration:
            done = job is not None and job.status is JobStatus.succeeded
        else:
            alerts = change_alerts(s, job, report_json)
            if alerts is not None:
                report_json["change_alerts"] = alerts
            access.store_report(s, job_id=job_id, report=report_json)
            access.transition_job(
                job, to=JobStatus.succeeded, stage=None, step=None, progress=1.0, result_keys=keys, worker=rt.worker
            )
            access.clear_artifact_data(s, job_id=job_id)
            log.info(
                "job %s succeeded: %d sensor rows, %d targets, %d cells",
                job_id,
                len(report_json.get("sensors", [])),
                len(report_json.get("targets", [])),
                len(report_json.get("cells", [])),
            )
            finished_here = done = True
    if finished_here:
        try:
            for folder in ("prepared", "concluded"):
                rt.storage.delete_prefix(f"jobs/{job_id}/{folder}")
        except Exception:  # the job has succeeded; the files go with the recording
            log.warning("job %s: removing its prepared problem failed", job_id, exc_info=True)
        return True
    if not done:  # cancelled or failed meanwhile: its files go
        rt.storage.delete_prefix(f"jobs/{job_id}")
    return False


def _drop_stopped(rt: Runtime, job_id: str) -> None:
    """Remove what the parts of a cancelled or failed job's conclusion stored before it stopped."""
    with rt.session() as s:
        job = access.get_job(s, job_id=job_id, api_key_id=None)
        stopped = job is not None and job.status in (JobStatus.cancelled, JobStatus.failed)
    if stopped:
        rt.storage.delete_prefix(f"jobs/{job_id}")


def fail(rt: Runtime, job_id: str, *, code: ErrorCode, message: str) -> None:
    """Record why a job failed (``error = {code, message}``) and remove whatever it had stored (partly written
    corrected tables); a finished job is left as it is."""
    with rt.session() as s:
        job = access.fail_job(s, job_id=job_id, code=code, message=message)
        failed_here = job is not None and job.status is JobStatus.failed
    if failed_here:
        try:
            rt.storage.delete_prefix(f"jobs/{job_id}")
        except Exception:  # the failure is recorded; leftovers go with the recording
            log.warning("job %s: removing its stored files failed", job_id, exc_info=True)


def run_inline(rt: Runtime, job_id: str) -> None:
    """Run a job to the end in this process, step by step, exactly as the workers do (chunks one after the
    other). Used by tests of the steps and by command-line use without a queue."""
    with rt.session() as s:
        job = access.get_job(s, job_id=job_id, api_key_id=None)
        token = job.dispatches if job is not None else None
    from worker import preparation

    nxt = advance(rt, job_id, token)
    while nxt is not None:
        if nxt.kind == "associate":
            for k in nxt.chunks:
                preparation.associate_window(rt, job_id, nxt.round, k)
            nxt = preparation.prepare_round(rt, job_id, nxt.round)
        elif nxt.kind == "prepare":
            nxt = preparation.prepare_round(rt, job_id, nxt.round)
        elif nxt.kind == "iterate":
            for k in nxt.chunks:
                run_chunk(rt, job_id, nxt.iteration, k)
            nxt = fuse_iteration(rt, job_id, nxt.iteration)
        elif nxt.kind == "fuse":
            nxt = fuse_iteration(rt, job_id, nxt.iteration)
        elif nxt.kind == "conclude":
            from worker import conclusion

            for k in nxt.chunks:
                conclusion.conclude_part(rt, job_id, nxt.iteration, k)
            nxt = Next("finish", job_id, nxt.iteration)
        else:
            finish(rt, job_id, nxt.iteration)
            nxt = None


# --------------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------------


def json_safe(value: Any) -> Any:
    """``value`` with numpy scalars/arrays turned into Python numbers/lists and non-finite floats into None
    (JSON has no NaN; PostgreSQL rejects it)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.str_):
        return str(value)
    return value

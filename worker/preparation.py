"""The preparation of a job spread over workers: its association windows as tasks, its serial rounds once each.

For a recording of several association windows (:func:`estimator.preparation.association_windows`; a day of
traffic has twelve) the preparation is not one step of one worker but the rounds of
:mod:`estimator.preparation`, each window of a round a task of its own on any worker::

    pending(job)                the plan: windows, height model     -> prepared/plan.npz
    associate(job, round 1, k)  for every window k     (parallel)   -> prepared/round-1/window-k.npz
    prepare_round(job, 1)       first labels + first radar estimate -> prepared/offsets.json
    associate(job, round 2, k)  for every window k     (parallel)   -> prepared/round-2/window-k.npz
    prepare_round(job, 2)       re-associated labels, projection, segmentation -> the stored problem, state 0

then the passes go on as for any job (:mod:`worker.jobs`). Without re-association the first round ends the
preparation. A recording of one window is prepared in one step by the job's first worker, as before.

A window's task reads only the rows its window reads (:func:`worker.jobs.load_window`: the stored tables'
row groups of its time interval) and the stored plan (:class:`estimator.preparation.Plan`, made once by the
step that first needs it from the few columns it reads, :data:`estimator.preparation.PLAN_COLUMNS`), so its
memory is that of its window, whatever the recording's length. The first round's serial step reads the
recording's stamps, labels and channels (:data:`estimator.preparation.FIRST_ROUND_COLUMNS`) and the first
estimate's plots whole; only the step that makes the problem reads the whole recording, after it has stitched
both rounds on the stamps and labels alone (:data:`estimator.preparation.STITCH_COLUMNS`) and let the windows'
labels go.

Everything a round leaves is plain data in storage (:mod:`worker.artifacts` archives, read without pickle and
checked for their format and damage; JSON), under the job's
``prepared/`` folder, which goes when the job ends; a window's labels are written once (a task run twice finds
them and stops). :func:`pending` tells, from what storage holds, where a job's preparation stands, so a job
resumed by the sweep goes on from there; ``prepare_round`` computes a window that is missing (its task lost)
itself, as the fuse does with a missing track part. The composition is :func:`estimator.preparation.prepare`'s,
so the problem equals the one-process one.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from typing import TYPE_CHECKING, Any

from worker import artifacts, jobs
from worker.runtime import Runtime

if TYPE_CHECKING:
    from estimator.association.windows import WindowLabels
    from estimator.options import EstimationOptions
    from estimator.preparation import Plan
    from estimator.types import Recording

log = logging.getLogger("atcbias.worker")

_LOCK = threading.Lock()
_RECORDINGS: OrderedDict[str, Any] = OrderedDict()  # recording id -> Recording (the last one read)


def window_key(job_id: str, round_: int, k: int) -> str:
    """Storage key of the labels of window ``k`` of association round ``round_`` (1 or 2)."""
    return f"jobs/{job_id}/prepared/round-{round_}/window-{k:04d}.npz"


def offsets_key(job_id: str) -> str:
    """Storage key of the first estimate's offsets (:class:`estimator.preparation.Offsets`, JSON)."""
    return f"jobs/{job_id}/prepared/offsets.json"


def plan_key(job_id: str) -> str:
    """Storage key of the job's :class:`estimator.preparation.Plan` (windows and height model)."""
    return f"jobs/{job_id}/prepared/plan.npz"


def recording_of(rt: Runtime, recording_id: str) -> Recording:
    """The stored recording, whole (the last one read is kept in this process: a worker runs the serial
    rounds; it is let go once the process holds a job's problem, :func:`worker.jobs.problem_for`; the
    conclusion reads the recording as associated, which the preparation stored beside the problem)."""
    with _LOCK:
        hit = _RECORDINGS.get(recording_id)
    if hit is not None:
        return hit
    return _remember(recording_id, jobs.load_recording(rt, recording_id=recording_id))


def _remember(recording_id: str, rec: Recording) -> Recording:
    with _LOCK:
        _RECORDINGS.clear()
        _RECORDINGS[recording_id] = rec
    return rec


def clear_cache() -> None:
    with _LOCK:
        _RECORDINGS.clear()


def _job_options(rt: Runtime, job_id: str) -> tuple[str, EstimationOptions]:
    """``(recording id, options)`` of an active job."""
    import estimator

    job = jobs._active(rt, job_id)
    if job is None:
        raise LookupError(f"job {job_id} is no longer active")
    return job.recording_id, estimator.EstimationOptions.from_dict(dict(job.options))


def plan_for(rt: Runtime, job_id: str) -> tuple[str, EstimationOptions, Plan]:
    """``(recording id, options, plan)`` of an active job: the stored plan, else the plan of the recording
    (:func:`estimator.preparation.plan_of`, deterministic) made from its :data:`~estimator.preparation.
    PLAN_COLUMNS` alone (or from the recording this process holds whole already), stored."""
    from estimator.preparation import PLAN_COLUMNS, Plan, plan_of

    recording_id, options = _job_options(rt, job_id)
    plan = jobs.stored_artifact(rt, job_id, plan_key(job_id), Plan, "plan", drop=True)
    if plan is None:
        with _LOCK:
            rec = _RECORDINGS.get(recording_id)
        if rec is None:
            rec = jobs.load_recording(rt, recording_id=recording_id, columns=PLAN_COLUMNS)
        plan = plan_of(rec, options)
        del rec
        if not rt.storage.exists(plan_key(job_id)):
            with rt.storage.writer(plan_key(job_id)) as fh:
                fh.write(artifacts.dumps(plan))
    return recording_id, options, plan


def pending(rt: Runtime, job_id: str) -> jobs.Next | None:
    """Where the spread preparation of a job at iteration 0 stands: the next step (the windows of a round
    still missing, or a round's serial step), or None when the job's recording is of one window (the job's
    first worker prepares it in one step) or its problem is stored already."""
    if rt.storage.exists(jobs.problem_key(job_id)):
        return None
    _, options, plan = plan_for(rt, job_id)
    windows = plan.windows
    if len(windows) <= 1:
        return None
    missing = _missing(rt, job_id, 1, len(windows))
    if missing:
        return jobs.Next("associate", job_id, 0, missing, round=1)
    if not options.reassociate or not rt.storage.exists(offsets_key(job_id)):
        return jobs.Next("prepare", job_id, 0, round=1)
    missing = _missing(rt, job_id, 2, len(windows))
    if missing:
        return jobs.Next("associate", job_id, 0, missing, round=2)
    return jobs.Next("prepare", job_id, 0, round=2)


def _missing(rt: Runtime, job_id: str, round_: int, n: int) -> tuple[int, ...]:
    return tuple(k for k in range(n) if not rt.storage.exists(window_key(job_id, round_, k)))


def _offsets(rt: Runtime, job_id: str) -> Any:
    from estimator.preparation import Offsets

    return Offsets.from_json(b"".join(rt.storage.read_chunks(offsets_key(job_id))).decode("utf-8"))


def _store_window(rt: Runtime, job_id: str, round_: int, labels: WindowLabels) -> bool:
    key = window_key(job_id, round_, labels.window.index)
    if rt.storage.exists(key):
        return False
    with rt.storage.writer(key) as fh:
        fh.write(artifacts.dumps(labels))
    return True


def _stored_window(rt: Runtime, job_id: str, round_: int, k: int) -> WindowLabels | None:
    from estimator.association.windows import WindowLabels

    key, what = window_key(job_id, round_, k), f"labels of window {k} of round {round_}"
    return jobs.stored_artifact(rt, job_id, key, WindowLabels, what, drop=True)


def _tell(rt: Runtime, job_id: str, options: EstimationOptions) -> Any:
    from estimator.preparation import preparing_progress

    return preparing_progress(jobs._progress_of(rt, job_id), options, True)


def associate_window(rt: Runtime, job_id: str, round_: int, k: int) -> bool:
    """Associate window ``k`` of round ``round_`` of a job and store its labels. Returns True if this call
    stored them (False: already stored, or the job is no longer preparing)."""
    if jobs._active(rt, job_id, 0) is None or rt.storage.exists(window_key(job_id, round_, k)):
        return False
    with jobs.heartbeat(rt, job_id) as hb:
        recording_id, options, plan = plan_for(rt, job_id)
        windows = plan.windows
        offsets = _offsets(rt, job_id) if round_ == 2 else None
        t0 = time.perf_counter()
        with rt.parallel_step():
            labels = _window_labels(rt, recording_id, options, plan, windows[k], offsets)
        if not hb["active"]:
            return False
        wrote = _store_window(rt, job_id, round_, labels)
        done = len(windows) - len(_missing(rt, job_id, round_, len(windows)))
        step = "association" if round_ == 1 else "reassociation"
        _tell(rt, job_id, options)(step)(f"{done} of {len(windows)} windows", done / len(windows))
        log.info("job %s: window %d of round %d associated in %.1f s", job_id, k, round_, time.perf_counter() - t0)
    return wrote


def _window_labels(
    rt: Runtime, recording_id: str, options: EstimationOptions, plan: Plan, window: Any, offsets: Any
) -> WindowLabels:
    """The labels of one window from its rows alone (:func:`worker.jobs.load_window`), or from the whole
    recording when it was stored before its checked tables."""
    from estimator.preparation import associate_part, associate_rows

    read = jobs.load_window(rt, recording_id=recording_id, window=window)
    if read is None:
        return associate_part(recording_of(rt, recording_id), options, plan.atmosphere, window, offsets)
    return associate_rows(read[0], read[1], options, plan.atmosphere, window, offsets)


def prepare_round(rt: Runtime, job_id: str, round_: int) -> jobs.Next | None:
    """The serial step after the windows of round ``round_`` (1: stitch and the first estimate; 2, or 1
    without re-association: stitch, the problem stored, state 0); what follows it.

    Round 1 followed by re-association reads of the recording only :data:`estimator.preparation.
    FIRST_ROUND_COLUMNS` and then the first estimate's plots whole (:func:`worker.jobs.load_rows`). The step
    that makes the problem stitches the windows' labels on :data:`estimator.preparation.STITCH_COLUMNS` alone,
    lets the windows' labels and those columns go, and only then reads the recording whole and puts the labels
    on it (:func:`estimator.preparation.with_tracks`): the whole recording is never held beside the windows'
    labels or a round's other labels."""
    if jobs._active(rt, job_id, 0) is None:
        return None
    if rt.storage.exists(jobs.problem_key(job_id)):
        return jobs.start_passes(rt, job_id)
    from estimator import preparation

    with jobs.heartbeat(rt, job_id) as hb:
        recording_id, options, plan = plan_for(rt, job_id)
        atmosphere = plan.atmosphere
        tell = _tell(rt, job_id, options)
        parts = _parts(rt, job_id, 1, recording_id, options, plan, None)
        if round_ == 1 and options.reassociate:
            rec, radar_rows = _first_round_input(rt, recording_id)
            first = preparation.first_round(rec, options, atmosphere, parts, tell, radar_rows=radar_rows)
            del rec, parts
            assert first.offsets is not None
            if not hb["active"]:
                return None
            with rt.storage.writer(offsets_key(job_id)) as fh:
                fh.write(first.offsets.to_json().encode("utf-8"))
            return pending(rt, job_id)  # the windows of round 2
        columns, _ = _columns_of(rt, recording_id, preparation.STITCH_COLUMNS)
        if round_ == 1:
            labels = preparation.first_round(columns, options, atmosphere, parts, tell)
            del parts
        else:
            stitched = preparation.stitched(columns, options, parts)
            first = preparation.Labels(stitched.recording, stitched.report, _offsets(rt, job_id))
            del stitched, parts
            second = _parts(rt, job_id, 2, recording_id, options, plan, first.offsets)
            labels = preparation.second_round(columns, options, first, second)
            del first, second
        del columns  # the windows' labels and the stitches' columns are let go before the recording is read
        labels = preparation.with_tracks(labels, recording_of(rt, recording_id))
        tell("segmentation")("projection and segmentation", 0.0)
        problem = preparation.problem_of(labels, options, atmosphere)
        tell("segmentation")("projection and segmentation", 1.0)
        if not hb["active"]:
            return None
        jobs.store_problem(rt, job_id, problem)
    return jobs.start_passes(rt, job_id)


def _columns_of(rt: Runtime, recording_id: str, columns: dict[str, tuple[str, ...]]) -> tuple[Recording, bool]:
    """``(recording, whole)``: the recording this process holds whole, else only its ``columns`` read from the
    checked tables (the others missing: :func:`worker.jobs.load_recording`; ``whole`` False), else (a
    recording stored before them) the recording read whole."""
    with _LOCK:
        held = _RECORDINGS.get(recording_id)
    if held is not None or jobs.stored_table_rows(rt, recording_id=recording_id) is None:
        return recording_of(rt, recording_id), True
    return jobs.load_recording(rt, recording_id=recording_id, columns=columns), False


def _first_round_input(rt: Runtime, recording_id: str) -> tuple[Recording, Any]:
    """``(recording, radar_rows)`` for round 1's first estimate: the recording this process holds whole, or its
    :data:`~estimator.preparation.FIRST_ROUND_COLUMNS` read from the checked tables with a reader of whole
    radar rows (a recording stored before them: read whole, no reader)."""
    from estimator.preparation import FIRST_ROUND_COLUMNS

    rec, whole = _columns_of(rt, recording_id, FIRST_ROUND_COLUMNS)
    if whole:
        return rec, None

    def radar_rows(rows: Any) -> Any:
        return jobs.load_rows(rt, recording_id=recording_id, rows={"radar": rows}).radar

    return rec, radar_rows


def _parts(
    rt: Runtime,
    job_id: str,
    round_: int,
    recording_id: str,
    options: EstimationOptions,
    plan: Plan,
    offsets: Any,
) -> list[WindowLabels]:
    """The stored labels of every window of a round; a missing or unreadable one is associated here."""
    parts = []
    for w in plan.windows:
        labels = _stored_window(rt, job_id, round_, w.index)
        if labels is None:
            log.warning("job %s: window %d of round %d missing; associating it here", job_id, w.index, round_)
            labels = _window_labels(rt, recording_id, options, plan, w, offsets)
            rt.storage.delete_prefix(window_key(job_id, round_, w.index))  # an unreadable one is replaced
            _store_window(rt, job_id, round_, labels)
        parts.append(labels)
    return parts

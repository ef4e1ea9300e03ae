"""The preparation of a job spread over workers: its association windows as tasks, its serial rounds once each.

For a recording of several association windows (:func:`estimator.preparation.association_windows`; a day of
traffic has twelve) the preparation is not one step of one worker but the rounds of
:mod:`estimator.preparation`, each window of a round a task of its own on any worker::

    associate(job, round 1, k)  for every window k     (parallel)   -> prepared/round-1/window-k.npz
    prepare_round(job, 1)       first labels + first radar estimate -> prepared/offsets.json
    associate(job, round 2, k)  for every window k     (parallel)   -> prepared/round-2/window-k.npz
    prepare_round(job, 2)       re-associated labels, projection, segmentation -> the stored problem, state 0

then the passes go on as for any job (:mod:`worker.jobs`). Without re-association the first round ends the
preparation. A recording of one window is prepared in one step by the job's first worker, as before.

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
from worker.artifacts import ArtifactFormatError
from worker.runtime import Runtime

if TYPE_CHECKING:
    from estimator.association.windows import WindowLabels
    from estimator.options import EstimationOptions
    from estimator.types import Recording

log = logging.getLogger("atcbias.worker")

_LOCK = threading.Lock()
_RECORDINGS: OrderedDict[str, Any] = OrderedDict()  # recording id -> Recording (the last one read)
_HEIGHTS: OrderedDict[tuple[str, str], Any] = OrderedDict()  # (recording id, atmosphere option) -> its solution


def window_key(job_id: str, round_: int, k: int) -> str:
    """Storage key of the labels of window ``k`` of association round ``round_`` (1 or 2)."""
    return f"jobs/{job_id}/prepared/round-{round_}/window-{k:04d}.npz"


def offsets_key(job_id: str) -> str:
    """Storage key of the first estimate's offsets (:class:`estimator.preparation.Offsets`, JSON)."""
    return f"jobs/{job_id}/prepared/offsets.json"


def recording_of(rt: Runtime, recording_id: str) -> Recording:
    """The stored recording (the last one read is kept in this process: a worker runs several windows; it is
    let go once the process holds a job's problem, :func:`worker.jobs.problem_for`; the conclusion reads the
    recording as associated, which the preparation stored beside the problem)."""
    with _LOCK:
        hit = _RECORDINGS.get(recording_id)
    if hit is not None:
        return hit
    rec = jobs.load_recording(rt, recording_id=recording_id)
    with _LOCK:
        _RECORDINGS.clear()
        _HEIGHTS.clear()
        _RECORDINGS[recording_id] = rec
    return rec


def height_model_of(recording_id: str, rec: Recording, atmosphere: str) -> Any:
    """The height model of a stored recording (:func:`estimator.atmosphere.height_model`: a deterministic
    function of the recording and the ``atmosphere`` option, kept with the recording in this process, so
    that a worker's windows of one job compute it once)."""
    from estimator.atmosphere import height_model

    key = (recording_id, atmosphere)
    with _LOCK:
        hit = _HEIGHTS.get(key)
    if hit is not None:
        return hit
    solution = height_model(rec, atmosphere)
    with _LOCK:
        if recording_id in _RECORDINGS:
            _HEIGHTS[key] = solution
    return solution


def clear_cache() -> None:
    with _LOCK:
        _RECORDINGS.clear()
        _HEIGHTS.clear()


def _job_inputs(rt: Runtime, job_id: str) -> tuple[Recording, EstimationOptions, Any]:
    """``(recording, options, atmosphere)`` of a job."""
    import estimator

    job = jobs._active(rt, job_id)
    if job is None:
        raise LookupError(f"job {job_id} is no longer active")
    rec = recording_of(rt, job.recording_id)
    options = estimator.EstimationOptions.from_dict(dict(job.options))
    return rec, options, height_model_of(job.recording_id, rec, options.atmosphere)


def _windows(rec: Recording, options: EstimationOptions) -> list:
    from estimator.preparation import association_windows

    return association_windows(rec, options)


def pending(rt: Runtime, job_id: str) -> jobs.Next | None:
    """Where the spread preparation of a job at iteration 0 stands: the next step (the windows of a round
    still missing, or a round's serial step), or None when the job's recording is of one window (the job's
    first worker prepares it in one step) or its problem is stored already."""
    if rt.storage.exists(jobs.problem_key(job_id)):
        return None
    rec, options, _ = _job_inputs(rt, job_id)
    windows = _windows(rec, options)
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

    key = window_key(job_id, round_, k)
    if not rt.storage.exists(key):
        return None
    try:
        return artifacts.loads(b"".join(rt.storage.read_chunks(key)), WindowLabels)
    except ArtifactFormatError as exc:
        log.warning("job %s: window %d of round %d is unreadable (%s); associating it again", job_id, k, round_, exc)
        return None


def _tell(rt: Runtime, job_id: str, options: EstimationOptions) -> Any:
    from estimator.preparation import preparing_progress

    return preparing_progress(jobs._progress_of(rt, job_id), options, True)


def associate_window(rt: Runtime, job_id: str, round_: int, k: int) -> bool:
    """Associate window ``k`` of round ``round_`` of a job and store its labels. Returns True if this call
    stored them (False: already stored, or the job is no longer preparing)."""
    if jobs._active(rt, job_id, 0) is None or rt.storage.exists(window_key(job_id, round_, k)):
        return False
    from estimator.preparation import associate_part

    with jobs.heartbeat(rt, job_id) as hb:
        rec, options, atmosphere = _job_inputs(rt, job_id)
        windows = _windows(rec, options)
        offsets = _offsets(rt, job_id) if round_ == 2 else None
        t0 = time.perf_counter()
        with rt.parallel_step():
            labels = associate_part(rec, options, atmosphere, windows[k], offsets)
        if not hb["active"]:
            return False
        wrote = _store_window(rt, job_id, round_, labels)
        done = len(windows) - len(_missing(rt, job_id, round_, len(windows)))
        step = "association" if round_ == 1 else "reassociation"
        _tell(rt, job_id, options)(step)(f"{done} of {len(windows)} windows", done / len(windows))
        log.info("job %s: window %d of round %d associated in %.1f s", job_id, k, round_, time.perf_counter() - t0)
    return wrote


def prepare_round(rt: Runtime, job_id: str, round_: int) -> jobs.Next | None:
    """The serial step after the windows of round ``round_`` (1: stitch and the first estimate; 2, or 1
    without re-association: stitch, the problem stored, state 0); what follows it."""
    if jobs._active(rt, job_id, 0) is None:
        return None
    if rt.storage.exists(jobs.problem_key(job_id)):
        return jobs.start_passes(rt, job_id)
    from estimator import preparation

    with jobs.heartbeat(rt, job_id) as hb:
        rec, options, atmosphere = _job_inputs(rt, job_id)
        windows = _windows(rec, options)
        tell = _tell(rt, job_id, options)
        parts = _parts(rt, job_id, 1, rec, options, atmosphere, windows, None)
        if round_ == 1:
            first = preparation.first_round(rec, options, atmosphere, parts, tell)
            if first.offsets is not None:
                if not hb["active"]:
                    return None
                with rt.storage.writer(offsets_key(job_id)) as fh:
                    fh.write(first.offsets.to_json().encode("utf-8"))
                return pending(rt, job_id)  # the windows of round 2
            labels = first
        else:
            stitched = preparation.stitched(rec, options, parts)
            first = preparation.Labels(stitched.recording, stitched.report, _offsets(rt, job_id))
            del stitched, parts
            second = _parts(rt, job_id, 2, rec, options, atmosphere, windows, first.offsets)
            labels = preparation.second_round(rec, options, first, second)
        tell("segmentation")("projection and segmentation", 0.0)
        problem = preparation.problem_of(labels, options, atmosphere)
        tell("segmentation")("projection and segmentation", 1.0)
        if not hb["active"]:
            return None
        jobs.store_problem(rt, job_id, problem)
    return jobs.start_passes(rt, job_id)


def _parts(
    rt: Runtime,
    job_id: str,
    round_: int,
    rec: Recording,
    options: EstimationOptions,
    atmosphere: Any,
    windows: list,
    offsets: Any,
) -> list[WindowLabels]:
    """The stored labels of every window of a round; a missing or unreadable one is associated here."""
    from estimator.preparation import associate_part

    parts = []
    for w in windows:
        labels = _stored_window(rt, job_id, round_, w.index)
        if labels is None:
            log.warning("job %s: window %d of round %d missing; associating it here", job_id, w.index, round_)
            labels = associate_part(rec, options, atmosphere, w, offsets)
            rt.storage.delete_prefix(window_key(job_id, round_, w.index))  # an unreadable one is replaced
            _store_window(rt, job_id, round_, labels)
        parts.append(labels)
    return parts

"""The fault part of :mod:`bench.hostile_probes`: ``kill -9`` of the embedded worker's pool process during a job,
then pool processes killed again and again as soon as they appear; each timed until the jobs end and a new job
succeeds, and /healthz read afterwards."""

from __future__ import annotations

import os
import signal
import time
from typing import TYPE_CHECKING, Any

import httpx

from atcbias.procs import children
from bench.hostile_harness import JOB_TIMEOUT_S, TERMINAL, Probe, health_words

if TYPE_CHECKING:
    from bench.hostile_probes import Prober


def kill(pids: list[int]) -> list[int]:
    done = []
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
            done.append(pid)
        except ProcessLookupError:
            pass
    return done


def job_outcome(job: dict[str, Any]) -> str:
    err = job.get("error") or {}
    return f"{job['status']}/{err.get('code')}" if err else job["status"]


def fault_pool_kill(p: Prober, recording_id: str) -> dict[str, Any]:
    """kill -9 of the pool process during a job; a job submitted right after."""
    job_id = p.start_job(recording_id, 10)
    deadline = time.monotonic() + JOB_TIMEOUT_S
    while time.monotonic() < deadline:
        job = p.c.get(f"/jobs/{job_id}", headers=p.h).json()
        if job["status"] in TERMINAL or (job["status"] == "running" and job["iteration"] >= 1):
            break
        time.sleep(0.1)
    pool = p.svc.pool()
    at = f"killed at {job['status']} iteration {job['iteration']}"
    t0 = time.monotonic()
    killed = kill(pool)
    next_id = p.start_job(recording_id, 2)
    if not killed:
        p.add(Probe("faults", "pool process killed during a job", 0, False, "no pool", f"no pool process; {at}"))
    done = {job_id: None, next_id: None}
    jobs: dict[str, dict[str, Any]] = {}
    while None in done.values() and time.monotonic() - t0 < JOB_TIMEOUT_S:
        for jid in [j for j, t in done.items() if t is None]:
            jobs[jid] = p.c.get(f"/jobs/{jid}", headers=p.h).json()
            if jobs[jid]["status"] in TERMINAL:
                done[jid] = time.monotonic() - t0
        time.sleep(0.2)
    out = {"pool_pids": killed, "at": at}
    for label, jid in (("killed_job", job_id), ("next_job", next_id)):
        job, seconds = jobs.get(jid, {"status": "unknown"}), done[jid]
        ok = job["status"] == "succeeded"
        out[f"{label}_s"] = round(seconds, 1) if seconds is not None else None
        out[f"{label}_outcome"] = job_outcome(job)
        wait = f"{seconds:.1f} s" if seconds is not None else f"not within {JOB_TIMEOUT_S:.0f} s"
        name = "job whose pool process was killed" if label == "killed_job" else "job submitted right after the kill"
        p.add(Probe("faults", f"{name}: succeeds", 200, ok, job_outcome(job), f"{wait} after the kill; {at}"))
    return out


def fault_repeated_kills(p: Prober, recording_id: str, kills: int = 6) -> dict[str, Any]:
    """Pool processes killed ``kills`` times, each as soon as it appears (those a worker forks to replace a dead
    one as well as those of the worker the supervisor restarts), during a job; then a new job and /healthz."""
    job_id = p.start_job(recording_id, 10)
    deadline = time.monotonic() + JOB_TIMEOUT_S
    while time.monotonic() < deadline and p.c.get(f"/jobs/{job_id}", headers=p.h).json()["status"] == "queued":
        time.sleep(0.1)
    killed: list[int] = []
    workers: set[int] = set()
    t0 = time.monotonic()
    while len(killed) < kills and time.monotonic() - t0 < 180:
        for worker in p.svc.workers():
            for pid in children(worker):
                if pid not in killed and len(killed) < kills and kill([pid]):
                    killed.append(pid)
                    workers.add(worker)
        time.sleep(0.02)
    t_last = time.monotonic()
    span = f"{len(killed)} pool processes of {len(workers)} worker process(es) killed in {t_last - t0:.1f} s"
    if len(killed) < kills:
        p.add(Probe("faults", f"bench kills {kills} pool processes", 0, False, "too few", span))
    new_id = p.start_job(recording_id, 2)
    new = p.wait_job(new_id)
    new_s = time.monotonic() - t_last
    first = p.wait_job(job_id)
    out: dict[str, Any] = {"kills": len(killed), "workers": len(workers), "kill_span_s": round(t_last - t0, 1)}
    out["killed_job_outcome"] = job_outcome(first)
    out["new_job_outcome"] = job_outcome(new)
    out["new_job_s"] = round(new_s, 1) if new["status"] == "succeeded" else None
    err = first.get("error") or {}
    ok = first["status"] == "succeeded" or (first["status"] == "failed" and err.get("code") == "worker_lost")
    note = f"{span}; {err.get('message', '')}".strip("; ")[:200]
    p.add(Probe("faults", "their job: succeeded or failed worker_lost", 200, ok, job_outcome(first), note))
    ok = new["status"] == "succeeded"
    note = f"{new_s:.1f} s after the last kill"
    p.add(Probe("faults", "new job after the kills: succeeds", 200, ok, job_outcome(new), note))

    def recovered(r: httpx.Response) -> str | None:
        workers = r.json().get("workers")
        return health_words(r, p.svc) or (None if workers in ("ok", "idle") else f"workers: {workers}")

    r = p.send("faults", "/healthz after the kills", {200}, "GET", "/healthz", recovered)
    out["healthz"] = {"status": r.status_code, "body": r.json()} if r is not None else {"status": 0}
    return out

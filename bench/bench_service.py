"""Service benchmark: upload throughput, end-to-end job time, time per stage and peak memory per process of a
recording, with one and two workers, side by side in one run; optionally the CLI on the same files as the baseline.

``python -m bench.bench_service [--repeat N] [--chunks N] [--production] [--preset paper|full|...]
[--unlabelled] [--aircraft N] [--day FLIGHTS [--hours H]] [--workers 1,2] [--cli]`` starts ``atcbias api`` and the
worker processes in a temporary data directory (embedded default: SQLite, SQL broker transport, local storage;
with ``--production``: PostgreSQL and Redis from ``ATCBIAS_BENCH_POSTGRES_URL`` / ``ATCBIAS_BENCH_REDIS_URL``),
uploads the recording over HTTP ``--repeat`` times and runs one job per repetition, and prints the medians side
by side. The recording is a simulated scenario (default the paper's), or with ``--day`` the day of
:func:`bench.bench_report_day.write_day` (the ``full`` scenario repeated to ``FLIGHTS`` flights over ``--hours``;
``--unlabelled`` empties its labels so that the job associates every row).

Per stage: seconds from the first poll that shows the job in a stage to the first that shows the next (the job is
polled every 0.2 s). Peak memory: the largest ``VmHWM`` (peak resident set) of any process of the API's tree (the
upload parser included) and of each worker's tree (its pool processes included), sampled every 0.5 s. ``--cli``:
``atcbias estimate`` on the same files, its wall time and peak RSS. The machine's 2 cores bound what two workers
can gain. ``--logs DIR``: the workers log at level info and their logs are kept in ``DIR``; printed per
deployment, the tasks that raised a worker process's peak memory (each task logs its seconds and its process's
peak: :mod:`worker.tasks`), the largest last.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from typing import Any
from contextlib import contextmanager
from pathlib import Path

import httpx

from atcbias.enums import JobStatus
from atcbias.procs import children, vm_kib
from cli.commands.service import _stop, follow_job, free_port, upload_recording, wait_healthy


def _env(data: Path, extra: dict[str, str]) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ATCBIAS_")}
    env.update(
        {
            "ATCBIAS_DATA_DIR": str(data),
            "ATCBIAS_QUEUE": f"atcbias-bench-{uuid.uuid4().hex[:8]}",
            "ATCBIAS_LOG_LEVEL": "warning",
            **extra,
        }
    )
    return env


def _start(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    with open(log, "ab") as fh:
        return subprocess.Popen(
            [sys.executable, "-m", "cli.main", *args],
            env=env,
            stdout=fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )


def _create_key(env: dict[str, str]) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "cli.main", "keys", "create", "bench"],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return out.strip().splitlines()[-1]


def _tree(pid: int) -> set[int]:
    """``pid`` and every living descendant."""
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        out.add(p)
        todo.extend(children(p) - out)
    return out


def _hwm_gb(pid: int) -> float:
    """Peak resident set (``VmHWM``) of ``pid`` in GB, 0 if it has ended."""
    return vm_kib(pid, "VmHWM") / 1e6


@contextmanager
def memory_peaks(roots: dict[str, int], interval: float = 0.5) -> Iterator[dict[str, float]]:
    """Largest peak RSS (GB) of any process in each root's tree, sampled every ``interval`` s while inside."""
    peaks = dict.fromkeys(roots, 0.0)
    stop = threading.Event()

    def sample() -> None:
        while True:
            for name, pid in roots.items():
                peaks[name] = max([peaks[name], *(_hwm_gb(p) for p in _tree(pid))])
            if stop.wait(interval):
                return

    thread = threading.Thread(target=sample, daemon=True)
    thread.start()
    try:
        yield peaks
    finally:
        stop.set()
        thread.join()


def stage_seconds(client: httpx.Client, job_id: str, timeout: float) -> tuple[dict[str, Any], dict[str, float]]:
    """Follow a job to its end: ``(final job, seconds per stage in the order the stages ran)``."""
    marks: list[tuple[float, str]] = []

    def poll(job: dict[str, Any]) -> None:
        stage = job["stage"] or job["status"]
        if JobStatus(job["status"]).terminal:
            return
        if not marks or marks[-1][1] != stage:
            marks.append((time.perf_counter(), stage))

    done = follow_job(client, job_id, lambda line: None, timeout=timeout, interval=0.2, on_poll=poll)
    marks.append((time.perf_counter(), "end"))
    seconds: dict[str, float] = {}
    for (t0, stage), (t1, _) in zip(marks[:-1], marks[1:]):
        seconds[stage] = seconds.get(stage, 0.0) + t1 - t0
    return done, seconds


def _files(rec_dir: Path) -> tuple[Path, list[Path]]:
    sensors = rec_dir / "sensors.json"
    return sensors, sorted(p for p in rec_dir.iterdir() if p.is_file() and p.name not in ("sensors.json", "truth.json"))


def run(
    workers: int,
    rec_dir: Path,
    repeat: int,
    chunks: int,
    extra: dict[str, str],
    tmp: Path,
    warm_dir: Path | None = None,
    timeout: float = 3600.0,
    logs: Path | None = None,
) -> dict:
    """One deployment with ``workers`` worker processes: upload MB/s, job seconds, seconds per stage (medians over
    ``repeat``) and peak memory per process. Each worker first runs a job on ``warm_dir`` (default the recording
    itself): every worker process compiles/loads the estimator once."""
    data = tmp / f"data-{workers}w-{uuid.uuid4().hex[:6]}"
    env = _env(data, {"ATCBIAS_CHUNKS": str(chunks), **extra, **({"ATCBIAS_LOG_LEVEL": "info"} if logs else {})})
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    key = _create_key(env)
    procs = [_start(["api", "--port", str(port)], env, data / "api.log")]
    procs += [_start(["worker"], env, data / f"worker-{i}.log") for i in range(workers)]
    sensors, files = _files(rec_dir)
    size_mb = sum(p.stat().st_size for p in [sensors, *files]) / 1e6
    uploads, jobs, stages = [], [], []
    try:
        wait_healthy(base, procs[0])
        with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}, timeout=timeout) as client:
            warm_sensors, warm_files = _files(warm_dir or rec_dir)
            warm = upload_recording(client, warm_files, warm_sensors)
            for _ in range(workers):
                job = client.post("/jobs", json={"recording_id": warm["id"]}).json()
                follow_job(client, job["id"], lambda line: None, timeout=timeout)
            roots = {"api": procs[0].pid, **{f"worker {i + 1}": p.pid for i, p in enumerate(procs[1:])}}
            with memory_peaks(roots) as peaks:
                for _ in range(repeat):
                    t0 = time.perf_counter()
                    rec = upload_recording(client, files, sensors)
                    uploads.append(size_mb / (time.perf_counter() - t0))
                    t0 = time.perf_counter()
                    job = client.post("/jobs", json={"recording_id": rec["id"]}).json()
                    done, seconds = stage_seconds(client, job["id"], timeout)
                    if done["status"] != "succeeded":
                        raise RuntimeError(f"job {job['id']} {done['status']}: {done['error']}")
                    jobs.append(time.perf_counter() - t0)
                    stages.append(seconds)
    finally:
        for p in reversed(procs):
            _stop(p)
        if logs is not None:
            logs.mkdir(parents=True, exist_ok=True)
            for i in range(workers):
                kept = logs / f"{workers}w-worker-{i + 1}.log"
                kept.write_bytes((data / f"worker-{i}.log").read_bytes())
                print(f"  worker {i + 1} of {workers}: the tasks that raised its peak memory ({kept})")
                for raised in peak_raises(kept.read_text(errors="replace"))[-6:]:
                    print(f"    {raised}")
    names = list(dict.fromkeys(name for seconds in stages for name in seconds))
    return {
        "workers": workers,
        "size_mb": size_mb,
        "upload_mb_s": statistics.median(uploads),
        "job_s": statistics.median(jobs),
        "job_s_all": jobs,
        "stages": {name: statistics.median(s.get(name, 0.0) for s in stages) for name in names},
        "peak_gb": dict(peaks),
    }


def peak_raises(log_text: str) -> list[str]:
    """The task lines of a worker's log (:mod:`worker.tasks`) that raised its process's peak memory, in the
    order of their peaks."""
    lines = [ln.split("job ", 1)[-1] for ln in log_text.splitlines() if "(raised from" in ln]
    return sorted(lines, key=lambda ln: float(ln.split("process peak memory ")[1].split(" GB")[0]))


def run_cli(rec_dir: Path, tmp: Path) -> tuple[float, float]:
    """``(wall seconds, peak RSS GB)`` of ``atcbias estimate`` on ``rec_dir`` (the one-process baseline)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "cli.main", "estimate", str(rec_dir), "--out", str(tmp / "cli-report.json")],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    assert proc.stderr is not None
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"atcbias estimate failed:\n{err.decode()[-2000:]}")
    return time.perf_counter() - t0, usage.ru_maxrss / 1e6


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--chunks", type=int, default=8)
    parser.add_argument("--production", action="store_true", help="PostgreSQL + Redis instead of the embedded default")
    parser.add_argument(
        "--aircraft",
        type=int,
        default=61,
        help="fleet size of the scenario (61 is the paper's; larger jobs show what workers add)",
    )
    parser.add_argument("--preset", default="paper", help="simulator preset (paper, full, ...)")
    parser.add_argument(
        "--unlabelled", action="store_true", help="rows without track labels: the job associates them first"
    )
    parser.add_argument("--day", type=int, default=0, help="flights of a day of the full scenario (0: the preset)")
    parser.add_argument("--hours", type=float, default=24.0, help="span of the --day recording")
    parser.add_argument("--workers", default="1,2", help="worker counts to compare, comma-separated")
    parser.add_argument("--cli", action="store_true", help="also time atcbias estimate on the same files")
    parser.add_argument("--logs", type=Path, default=None, help="keep the workers' info-level logs here")
    args = parser.parse_args(argv)

    import simulator
    from simulator.cli import write_simulation

    with tempfile.TemporaryDirectory(prefix="atcbias-bench-") as tmp_name:
        tmp = Path(tmp_name)
        import dataclasses

        warm_dir = None
        if args.day:
            from bench.bench_report_day import write_day

            rec_dir = tmp / "day"
            _, summary = write_day(rec_dir, args.day, args.hours, 1, unlabelled=args.unlabelled)
            print(summary, flush=True)
            warm_dir = tmp / "warm"
            write_simulation(simulator.simulate("small_full", 1), warm_dir, "csv")
        else:
            scenario = simulator.preset(args.preset)
            if args.aircraft != scenario.fleet.n_aircraft:
                scenario = dataclasses.replace(
                    scenario, fleet=dataclasses.replace(scenario.fleet, n_aircraft=args.aircraft)
                )
            sim = simulator.simulate(scenario, 1, labels=not args.unlabelled)
            rec_dir = tmp / args.preset
            write_simulation(sim, rec_dir, "csv")
            print(f"{args.preset} scenario: {sim.summary()}", flush=True)
        rows = []
        for workers in (int(w) for w in args.workers.split(",")):
            with _backend(args.production) as (extra, backend):
                rows.append(run(workers, rec_dir, args.repeat, args.chunks, extra, tmp, warm_dir, logs=args.logs))
            print(f"  {workers} worker(s): job {rows[-1]['job_s']:.1f} s", flush=True)
        cli = run_cli(rec_dir, tmp) if args.cli else None
    print(f"backend: {backend}; {args.chunks} chunks per iteration; medians of {args.repeat} runs")
    heads = [f"{r['workers']} worker(s)" for r in rows]
    print(f"{'':<30}" + "".join(f"{h:>14}" for h in heads))

    def line(label: str, values: list[float], fmt: str) -> None:
        print(f"{label:<30}" + "".join(f"{v:>14{fmt}}" for v in values))

    line("upload size (MB)", [r["size_mb"] for r in rows], ".1f")
    line("upload throughput (MB/s)", [r["upload_mb_s"] for r in rows], ".1f")
    line("job end to end (s)", [r["job_s"] for r in rows], ".2f")
    for stage in dict.fromkeys(name for r in rows for name in r["stages"]):
        line(f"  {stage} (s)", [r["stages"].get(stage, 0.0) for r in rows], ".1f")
    for proc in dict.fromkeys(name for r in rows for name in r["peak_gb"]):
        line(f"peak RSS {proc} (GB)", [r["peak_gb"].get(proc, 0.0) for r in rows], ".2f")
    if len(rows) > 1:
        print(
            f"speed-up {rows[0]['workers']} -> {rows[-1]['workers']} workers: {rows[0]['job_s'] / rows[-1]['job_s']:.2f}"
        )
        for stage in rows[0]["stages"]:
            if rows[-1]["stages"].get(stage):
                print(f"  {stage}: {rows[0]['stages'][stage] / rows[-1]['stages'][stage]:.2f}")
    for row in rows:
        print(f"  job runs with {row['workers']} worker(s): {', '.join(f'{x:.2f} s' for x in row['job_s_all'])}")
    if cli is not None:
        print(
            f"CLI atcbias estimate: {cli[0]:.1f} s, peak RSS {cli[1]:.2f} GB; service / CLI: "
            + ", ".join(f"{r['workers']} worker(s) {r['job_s'] / cli[0]:.2f}" for r in rows)
        )


@contextmanager
def _backend(production: bool):  # noqa: ANN202
    """``(extra environment, description)``; production: a fresh PostgreSQL database, dropped afterwards."""
    if not production:
        yield {}, "embedded (SQLite, SQL broker transport, local storage)"
        return
    from sqlalchemy import create_engine, text

    admin_url = os.environ.get("ATCBIAS_BENCH_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres")
    redis_url = os.environ.get("ATCBIAS_BENCH_REDIS_URL", "redis://127.0.0.1:6379/13")
    name = f"atcbias_bench_{uuid.uuid4().hex[:8]}"
    admin = create_engine(admin_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    try:
        yield (
            {
                "ATCBIAS_DATABASE_URL": admin_url.rsplit("/", 1)[0] + f"/{name}",
                "ATCBIAS_BROKER_URL": redis_url,
                "ATCBIAS_RESULT_BACKEND": redis_url,
            },
            "production (PostgreSQL, Redis, local storage)",
        )
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


if __name__ == "__main__":
    main()

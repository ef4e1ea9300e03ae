"""Service benchmark: upload throughput and end-to-end job time of a simulated recording, one and two workers.

``python bench/bench_service.py [--repeat N] [--chunks N] [--production] [--preset paper|full|...]
[--unlabelled] [--aircraft N]`` starts ``atcbias api`` and the worker processes in a temporary data directory
(embedded default: SQLite, SQL broker transport, local storage; with ``--production``: PostgreSQL and Redis from
``ATCBIAS_BENCH_POSTGRES_URL`` / ``ATCBIAS_BENCH_REDIS_URL``), uploads the recording (default the paper
scenario) over HTTP ``--repeat`` times and runs one job per repetition, and prints the medians side by side.
The machine's 2 cores bound what two workers can gain.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

import httpx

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


def run(workers: int, rec_dir: Path, repeat: int, chunks: int, extra: dict[str, str], tmp: Path) -> dict:
    """One deployment with ``workers`` worker processes: upload MB/s and job seconds (medians over ``repeat``)."""
    data = tmp / f"data-{workers}w-{uuid.uuid4().hex[:6]}"
    env = _env(data, {"ATCBIAS_CHUNKS": str(chunks), **extra})
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    key = _create_key(env)
    procs = [_start(["api", "--port", str(port)], env, data / "api.log")]
    procs += [_start(["worker"], env, data / f"worker-{i}.log") for i in range(workers)]
    sensors = rec_dir / "sensors.json"
    files = sorted(p for p in rec_dir.iterdir() if p.is_file() and p.name not in ("sensors.json", "truth.json"))
    size_mb = sum(p.stat().st_size for p in [sensors, *files]) / 1e6
    uploads, jobs = [], []
    try:
        wait_healthy(base, procs[0])
        with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}, timeout=600) as client:
            # warm-up job: every worker process compiles/loads the estimator once
            warm = upload_recording(client, files, sensors)
            for _ in range(workers):
                job = client.post("/jobs", json={"recording_id": warm["id"]}).json()
                follow_job(client, job["id"], lambda line: None)
            for _ in range(repeat):
                t0 = time.perf_counter()
                rec = upload_recording(client, files, sensors)
                uploads.append(size_mb / (time.perf_counter() - t0))
                t0 = time.perf_counter()
                job = client.post("/jobs", json={"recording_id": rec["id"]}).json()
                done = follow_job(client, job["id"], lambda line: None, interval=0.05)
                if done["status"] != "succeeded":
                    raise RuntimeError(f"job {job['id']} {done['status']}: {done['error']}")
                jobs.append(time.perf_counter() - t0)
    finally:
        for p in reversed(procs):
            _stop(p)
    return {
        "workers": workers,
        "size_mb": size_mb,
        "upload_mb_s": statistics.median(uploads),
        "job_s": statistics.median(jobs),
        "job_s_all": jobs,
    }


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
    args = parser.parse_args(argv)

    import simulator
    from simulator.cli import write_simulation

    with tempfile.TemporaryDirectory(prefix="atcbias-bench-") as tmp_name:
        tmp = Path(tmp_name)
        import dataclasses

        scenario = simulator.preset(args.preset)
        if args.aircraft != scenario.fleet.n_aircraft:
            scenario = dataclasses.replace(
                scenario, fleet=dataclasses.replace(scenario.fleet, n_aircraft=args.aircraft)
            )
        sim = simulator.simulate(scenario, 1, labels=not args.unlabelled)
        rec_dir = tmp / args.preset
        write_simulation(sim, rec_dir, "csv")
        print(f"{args.preset} scenario: {sim.summary()}")
        rows = []
        for workers in (1, 2):
            with _backend(args.production) as (extra, backend):
                rows.append(run(workers, rec_dir, args.repeat, args.chunks, extra, tmp))
    print(f"backend: {backend}; {args.chunks} chunks per iteration; medians of {args.repeat} runs")
    print(f"{'':<28}{'1 worker':>12}{'2 workers':>12}")
    print(f"{'upload size (MB)':<28}{rows[0]['size_mb']:>12.1f}{rows[1]['size_mb']:>12.1f}")
    print(f"{'upload throughput (MB/s)':<28}{rows[0]['upload_mb_s']:>12.1f}{rows[1]['upload_mb_s']:>12.1f}")
    print(f"{'job end to end (s)':<28}{rows[0]['job_s']:>12.2f}{rows[1]['job_s']:>12.2f}")
    for row in rows:
        print(f"  job runs with {row['workers']} worker(s): {', '.join(f'{x:.2f} s' for x in row['job_s_all'])}")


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

"""Service commands: ``atcbias serve | api | worker | demo``, ``atcbias db upgrade|current``, ``atcbias keys
create|list|revoke``.

``atcbias serve`` is the embedded service: the API (uvicorn) and one worker on one machine, with every file
under ``ATCBIAS_DATA_DIR`` (SQLite database, SQLAlchemy broker transport, database result backend, local
storage) — the production code paths with other URLs. A supervisor thread (:class:`WorkerSupervisor`) restarts
the worker when it dies, when one of its pool processes dies (the SQL transport cannot hand the message that
process held to another one: the worker would hold its only prefetch slot for ever) or when it is jammed (active
jobs, no work on any for ``ATCBIAS_JAMMED_AFTER_S``: dispatching them again is no work), and dispatches the jobs
of the dead processes again at once. A pool process that is born and killed between two of its looks is found by
name: an active job stamped by a process of this host that no longer runs. ``atcbias demo`` starts it, simulates
the paper scenario, uploads it over HTTP with a fresh key, follows the job and prints the bias table with the
truth."""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import typer

from atcbias.enums import JobStatus

if TYPE_CHECKING:
    import httpx

    from atcbias.settings import Settings

db_app = typer.Typer(help="The service database.", no_args_is_help=True)
keys_app = typer.Typer(help="API keys.", no_args_is_help=True)


def _settings(data_dir: Path | None = None) -> Settings:
    """The settings, with ``--data-dir`` exported so that child processes see the same files."""
    from atcbias.settings import get_settings

    if data_dir is not None:
        os.environ["ATCBIAS_DATA_DIR"] = str(data_dir.expanduser().resolve())
        get_settings.cache_clear()
    settings = get_settings()
    settings.ensure_dirs()
    return settings


def _upgrade(settings: Settings) -> None:
    """Migrate the database; an SQL broker gets its tables too (before several processes open it)."""
    from atcbias.db.migrate import upgrade

    upgrade(settings.effective_database_url)
    if settings.effective_broker_url.startswith("sqla+"):
        from atcbias.db.broker import ensure_broker_tables

        ensure_broker_tables(settings.effective_broker_url, (settings.queue,))


DataDirOpt = typer.Option(None, "--data-dir", help="ATCBIAS_DATA_DIR (default ./data)")

# --------------------------------------------------------------------------------------------------
# db
# --------------------------------------------------------------------------------------------------


@db_app.command("upgrade")
def db_upgrade(revision: str = typer.Argument("head"), data_dir: Path | None = DataDirOpt) -> None:
    """Apply the database migrations (ATCBIAS_DATABASE_URL)."""
    from atcbias.db.migrate import current_revision, upgrade

    settings = _settings(data_dir)
    upgrade(settings.effective_database_url, revision)
    typer.echo(f"database at revision {current_revision(settings.effective_database_url)}")


@db_app.command("current")
def db_current(data_dir: Path | None = DataDirOpt) -> None:
    """Print the database's migration revision."""
    from atcbias.db.migrate import current_revision

    typer.echo(current_revision(_settings(data_dir).effective_database_url) or "empty")


# --------------------------------------------------------------------------------------------------
# keys
# --------------------------------------------------------------------------------------------------


def create_key(settings: Settings, name: str) -> str:
    """A new API key named ``name`` in the settings' database (migrated first); returns the key text."""
    from atcbias.db import access
    from atcbias.db.engine import session_scope

    _upgrade(settings)
    with session_scope(settings.effective_database_url) as session:
        _row, token = access.create_api_key(session, name=name)
    return token


@keys_app.command("create")
def keys_create(
    name: str = typer.Argument(..., help="who or what the key is for"), data_dir: Path | None = DataDirOpt
) -> None:
    """Create an API key; the key is printed alone on the last line (it is not stored, only its hash)."""
    try:
        token = create_key(_settings(data_dir), name)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"API key {name!r} created; send it as 'Authorization: Bearer <key>'. It is shown only once:")
    typer.echo(token)


@keys_app.command("list")
def keys_list(data_dir: Path | None = DataDirOpt) -> None:
    """List the API keys (ids and names; the keys themselves are not stored)."""
    from atcbias.db import access
    from atcbias.db.engine import session_scope

    settings = _settings(data_dir)
    _upgrade(settings)
    with session_scope(settings.effective_database_url) as session:
        for row in access.list_api_keys(session):
            state = f"revoked {row.revoked_at.isoformat()}" if row.revoked_at else "active"
            typer.echo(f"{row.id}  {row.created_at.isoformat()}  {state:<10}  {row.name}")


@keys_app.command("revoke")
def keys_revoke(
    key_id: str = typer.Argument(..., help="the key id (from 'atcbias keys list')"), data_dir: Path | None = DataDirOpt
) -> None:
    """Revoke an API key (its requests are refused with 403 from then on)."""
    from atcbias.db import access
    from atcbias.db.engine import session_scope

    settings = _settings(data_dir)
    with session_scope(settings.effective_database_url) as session:
        row = access.revoke_api_key(session, key_id=key_id)
    if row is None:
        typer.echo(f"error: no API key {key_id}", err=True)
        raise typer.Exit(1)
    typer.echo(f"revoked {key_id} ({row.name})")


# --------------------------------------------------------------------------------------------------
# api / worker / serve
# --------------------------------------------------------------------------------------------------


def _run_api(settings: Settings, host: str, port: int) -> None:
    import uvicorn

    from api.app import create_app

    uvicorn.run(create_app(settings), host=host, port=port, log_level=settings.log_level, access_log=False)


def api_command(
    host: str = typer.Option("127.0.0.1", "--host"),
    port: int = typer.Option(8000, "--port"),
    data_dir: Path | None = DataDirOpt,
) -> None:
    """Run the HTTP API (uvicorn); migrations are applied at start (ATCBIAS_AUTO_MIGRATE)."""
    _run_api(_settings(data_dir), host, port)


def worker_command(
    concurrency: int | None = typer.Option(None, "--concurrency", "-c", help="processes (ATCBIAS_WORKER_CONCURRENCY)"),
    pool: str | None = typer.Option(None, "--pool", help="prefork | solo | threads"),
    data_dir: Path | None = DataDirOpt,
) -> None:
    """Run a Celery worker (scale by starting more of them, on any host sharing database, broker, storage)."""
    settings = _settings(data_dir)
    from worker.app import app

    app.worker_main(
        [
            "worker",
            f"--concurrency={concurrency or settings.worker_concurrency}",
            f"--pool={pool or settings.worker_pool}",
            f"--loglevel={settings.log_level.upper()}",
            "-Q",
            settings.queue,
            "-n",
            f"atcbias-{os.getpid()}@%h",
            "--without-gossip",
            "--without-mingle",
        ]
    )


def _stop(proc: subprocess.Popen, timeout: float = 20.0) -> None:
    """Stop a child started in its own process group: SIGTERM to the child itself (a Celery worker then
    shuts its pool down in order; signalling the pool processes too can hang that), then SIGKILL to the group.
    A child that already exited gets its group killed (pool processes it left behind)."""
    if proc.poll() is not None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        return
    try:
        os.kill(proc.pid, signal.SIGTERM)
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
    except ProcessLookupError:
        pass


def _die_with_parent() -> None:
    """In a child before exec (Linux): SIGTERM when the parent dies, even if it is killed outright."""
    import ctypes

    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def start_worker_process() -> subprocess.Popen:
    """``atcbias worker`` as a child process in its own process group, ended when this process ends."""
    return subprocess.Popen(
        [sys.executable, "-m", "cli.main", "worker"],
        env=os.environ.copy(),
        start_new_session=True,
        preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
    )


def _exit_on_sigterm(signum: int, _frame: FrameType | None) -> None:
    raise SystemExit(128 + signum)


def dead_processes_of_this_host(names: list[str]) -> list[str]:
    """Of the ``<host>:<pid>`` names, those of this host whose process no longer runs."""
    from atcbias.procs import alive

    host = socket.gethostname()
    out = []
    for name in names:
        where, _, pid = name.rpartition(":")
        if where == host and pid.isdigit() and not alive(int(pid)):
            out.append(name)
    return out


class WorkerSupervisor:
    """Keeps the embedded worker alive (module docstring): checks every ``supervise_interval_s``."""

    def __init__(self, settings: Settings, start: Callable[[], subprocess.Popen] = start_worker_process) -> None:
        self.settings = settings
        self._start = start
        self.proc: subprocess.Popen | None = None
        self.pool: set[int] = set()
        self.handled: set[str] = set()
        """Names of dead processes whose jobs were dispatched again already."""
        self.restarts = 0
        self.started_at = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._log = logging.getLogger("atcbias.serve")

    def start(self) -> subprocess.Popen:
        self.proc = self._start()
        self.pool = set()
        self.started_at = time.monotonic()
        return self.proc

    def run_in_background(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="atcbias-worker-supervisor", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
        if self.proc is not None:
            _stop(self.proc)

    def _loop(self) -> None:
        while not self._stop.wait(self.settings.supervise_interval_s):
            try:
                self.check()
            except Exception:  # the next round tries again
                self._log.exception("supervising the worker failed")

    def problem(self) -> tuple[str, list[str], float] | None:
        """``(why the worker must be restarted, names of the dead processes, seconds it may take to stop)``, or
        None while it is well (a worker whose pool process died cannot finish that task: no long grace)."""
        from atcbias.procs import children, worker_name

        assert self.proc is not None
        if self.proc.poll() is not None:
            dead = [self.proc.pid, *self.pool]
            return f"the worker exited with {self.proc.returncode}", [worker_name(p) for p in dead], 0.0
        now = children(self.proc.pid)
        lost, self.pool = self.pool - now, self.pool | now
        self.pool -= lost
        if lost:
            return (
                f"pool process(es) {sorted(lost)} of the worker died",
                [worker_name(p) for p in sorted(lost)] + [worker_name(self.proc.pid)],
                3.0,
            )
        from atcbias.db import access
        from atcbias.db.engine import session_scope

        with session_scope(self.settings.effective_database_url) as s:
            stampers = access.active_job_workers(s)
            settled = time.monotonic() - self.started_at > self.settings.jammed_after_s
            health = access.work_health(s) if settled else None
        gone = sorted(set(dead_processes_of_this_host(stampers)) - self.handled)
        if gone:  # a pool process born and killed between two looks: its job names it
            return (
                f"process(es) {', '.join(gone)} that worked on active jobs died",
                [*gone, worker_name(self.proc.pid)],
                3.0,
            )
        if health is not None:
            silent = health.last_heartbeat_s
            if health.active and silent is not None and silent > self.settings.jammed_after_s:
                return (
                    f"the worker is jammed: {health.active} active jobs, none stamped for {silent:.0f} s",
                    [worker_name(self.proc.pid)],
                    10.0,
                )
        return None

    def check(self) -> bool:
        """Restart the worker if :meth:`problem` says so; returns True if it did."""
        found = self.problem()
        if found is None or self._stop.is_set():
            return False
        from atcbias.procs import worker_name

        reason, dead, grace = found
        dead = sorted({*dead, *(worker_name(p) for p in self.pool)})  # the restart ends the whole pool
        self.restarts += 1
        self._log.error("%s: restarting it (restart %d)", reason, self.restarts)
        assert self.proc is not None
        _stop(self.proc, timeout=grace)
        if self.restarts > 3:  # dying again and again: do not spin
            self._stop.wait(min(2.0 ** (self.restarts - 3), 60.0))
        if self._stop.is_set():
            return False
        self.start()
        self.handled.update(dead)
        self.redispatch(dead)
        return True

    def redispatch(self, dead: list[str]) -> list[str]:
        """Dispatch the active jobs of the dead processes again (their messages died with them)."""
        from api.queue import enqueue_job, make_client
        from atcbias.storage import open_storage
        from worker.runtime import Runtime
        from worker.sweeper import redispatch_jobs_of

        client = make_client(self.settings)
        rt = Runtime(settings=self.settings, storage=open_storage(self.settings), worker="atcbias-serve")
        return redispatch_jobs_of(rt, lambda job_id, token: enqueue_job(client, job_id=job_id, token=token), dead)


def serve_command(
    port: int = typer.Option(8000, "--port"),
    host: str = typer.Option("127.0.0.1", "--host"),
    data_dir: Path | None = DataDirOpt,
) -> None:
    """The embedded service: API and one worker on this machine, every file under ATCBIAS_DATA_DIR."""
    settings = _settings(data_dir)
    _upgrade(settings)
    typer.echo(f"atcbias: data in {settings.data_path}, API on http://{host}:{port} (docs: /docs)", err=True)
    # uvicorn shuts down gracefully on SIGTERM and then raises the signal again: as SystemExit here, so that
    # the worker is stopped below instead of the process ending on the spot
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    supervisor = WorkerSupervisor(settings)
    supervisor.start()
    supervisor.run_in_background()
    try:
        _run_api(settings, host, port)
    finally:
        supervisor.stop()


def register(app: typer.Typer) -> None:
    app.add_typer(db_app, name="db")
    app.add_typer(keys_app, name="keys")
    app.command("api")(api_command)
    app.command("worker")(worker_command)
    app.command("serve")(serve_command)
    app.command("demo")(demo_command)


# --------------------------------------------------------------------------------------------------
# demo
# --------------------------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_healthy(base: str, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    import httpx

    deadline = time.monotonic() + timeout
    last = "no answer"
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the service exited with code {proc.returncode}")
        try:
            r = httpx.get(f"{base}/healthz", timeout=5)
            if r.status_code == 200:
                return
            last = r.text
        except httpx.TransportError as exc:
            last = repr(exc)
        time.sleep(0.3)
    raise RuntimeError(f"the service did not become healthy within {timeout:.0f} s: {last}")


def upload_recording(client: httpx.Client, files: list[Path], sensors: Path) -> dict[str, Any]:
    """POST /recordings with ``sensors`` and ``files`` (streamed from disk)."""
    handles = [open(p, "rb") for p in [sensors, *files]]
    try:
        parts = [("sensors", (sensors.name, handles[0], "application/json"))]
        parts += [("files", (p.name, h, "application/octet-stream")) for p, h in zip(files, handles[1:], strict=True)]
        r = client.post("/recordings", files=parts)
    finally:
        for h in handles:
            h.close()
    if r.status_code != 201:
        raise RuntimeError(f"upload failed: {r.status_code} {r.text}")
    return r.json()


def follow_job(
    client: httpx.Client,
    job_id: str,
    echo: Callable[[str], object],
    timeout: float = 1800.0,
    interval: float = 0.5,
    on_poll: Callable[[dict[str, Any]], object] | None = None,
) -> dict[str, Any]:
    """Poll GET /jobs/{id} until it ends, calling ``echo(line)`` whenever status/stage/step/progress change
    (and ``on_poll(job)`` with every job read, if given)."""
    deadline = time.monotonic() + timeout
    seen = None
    while True:
        job = client.get(f"/jobs/{job_id}").raise_for_status().json()
        if on_poll is not None:
            on_poll(job)
        now = (job["status"], job["stage"], job.get("step"), round(job["progress"], 2), job["iteration"])
        if now != seen:
            echo(
                f"  {job['status']:<10} stage={job['stage'] or '-':<12} iteration={job['iteration']} "
                f"progress={100 * job['progress']:5.1f}%" + (f"  {job['step']}" if job.get("step") else "")
            )
            seen = now
        if JobStatus(job["status"]).terminal:
            return job
        if time.monotonic() > deadline:
            raise RuntimeError(f"job {job_id} did not finish within {timeout:.0f} s")
        time.sleep(interval)


def demo_command(
    preset: str = typer.Option("paper", "--preset", help="simulator preset (paper | small)"),
    seed: int = typer.Option(1, "--seed"),
    port: int = typer.Option(0, "--port", help="API port (0: a free one)"),
    data_dir: Path | None = typer.Option(
        None, "--data-dir", help="keep the service's files here (default: a temporary directory, removed afterwards)"
    ),
) -> None:
    """Start the embedded service, simulate a scenario, upload it over HTTP, follow the job, print the biases."""
    import httpx

    import simulator
    from cli.display import format_bias_table
    from simulator.cli import write_simulation

    with tempfile.TemporaryDirectory(prefix="atcbias-demo-") as tmp:
        root = Path(data_dir).expanduser().resolve() if data_dir else Path(tmp) / "data"
        settings = _settings(root)
        port = port or free_port()
        base = f"http://127.0.0.1:{port}"
        log_path = settings.data_path / "service.log"
        typer.echo(f"starting the embedded service on {base} (data: {settings.data_path}, log: {log_path})")
        with open(log_path, "ab") as log:
            proc = subprocess.Popen(
                [sys.executable, "-m", "cli.main", "serve", "--port", str(port)],
                env=os.environ.copy(),
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        try:
            wait_healthy(base, proc)
            key = create_key(settings, "demo")
            typer.echo(f"simulating the {preset!r} scenario (seed {seed})")
            sim = simulator.simulate(preset, seed)
            typer.echo(f"  {sim.summary()}")
            rec_dir = Path(tmp) / "recording"
            paths = write_simulation(sim, rec_dir, "csv")
            sensors = rec_dir / "sensors.json"
            files = [p for p in paths if p.name not in ("sensors.json", "truth.json")]
            with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}, timeout=300) as client:
                t0 = time.perf_counter()
                rec = upload_recording(client, files, sensors)
                size = sum(p.stat().st_size for p in [sensors, *files])
                typer.echo(
                    f"uploaded recording {rec['id']}: {rec['tables']} ({size / 1e6:.1f} MB in "
                    f"{time.perf_counter() - t0:.1f} s)"
                )
                r = client.post("/jobs", json={"recording_id": rec["id"]})
                if r.status_code != 202:
                    raise RuntimeError(f"job creation failed: {r.status_code} {r.text}")
                job = r.json()
                typer.echo(f"job {job['id']} ({r.headers['location']}):")
                t0 = time.perf_counter()
                job = follow_job(client, job["id"], typer.echo)
                if job["status"] != "succeeded":
                    raise RuntimeError(f"job {job['id']} {job['status']}: {job['error']}")
                typer.echo(f"job finished in {time.perf_counter() - t0:.1f} s")
                report = client.get(f"/jobs/{job['id']}/report").raise_for_status().json()
            truth = json.loads((rec_dir / "truth.json").read_text())
            typer.echo("")
            typer.echo(format_bias_table(report, truth))
        except Exception as exc:
            typer.echo(f"demo failed: {exc}", err=True)
            if log_path.exists():
                tail = log_path.read_text(errors="replace").splitlines()[-40:]
                typer.echo("last lines of the service log:\n" + "\n".join(tail), err=True)
            raise typer.Exit(1) from exc
        finally:
            _stop(proc, timeout=60.0)

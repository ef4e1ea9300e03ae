"""Fault injection (``faults``): real service processes, killed or cut off by PID in the middle of a job. Each
case ends with the job succeeded once (or failed with a clear reason), later jobs running and nothing left
behind (no staging folder, no scratch file, no work files, artifact blobs cleared).

- the embedded service (``atcbias serve``): ``kill -9`` of the worker's pool process (what the kernel's OOM
  killer does), then of the worker process itself; pool processes killed again and again, some before the
  supervisor has seen them, until the job fails with ``worker_lost``;
- production (PostgreSQL + Redis): ``kill -9`` of a worker while a chord of track chunks is in flight;
- a Redis restart: a Redis server of the test's own (started as ``scripts/services.sh`` starts one, on a free
  port) killed and started again, its data lost;
- a PostgreSQL outage: the service reaches PostgreSQL through a TCP relay of the test, which drops every
  connection and refuses new ones for a while, then lets them through again;
- a PostgreSQL restart: a PostgreSQL server of the test's own (initdb in the test's folder, a free port; the
  machine's server is never touched) killed by PID with all its backends, and started again (crash recovery);
- a full disk: the storage layer raising ``ENOSPC``, for an upload and for a job's corrected tables.

Recovery times are printed (``pytest -s``) and kept as ``record_property`` entries of the test report.
"""

from __future__ import annotations

import errno
import os
import select
import shutil
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func
from sqlalchemy import select as sql_select

from atcbias.db import access
from atcbias.db.models import STATE_CHUNK, JobArtifact
from atcbias.procs import children
from tests.service.conftest import wait_job
from tests.service.test_end_to_end import assert_results_once, start_job, upload

pytestmark = pytest.mark.faults


# --------------------------------------------------------------------------------------------------
# Helpers


def wait_until(predicate, timeout: float, what: str, interval: float = 0.1):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout:.0f} s: {what}")
        time.sleep(interval)


def job_under_way(svc, client, recording_id: str, iterations: int) -> tuple[dict, dict]:
    """Start a job and wait until it has fused two iterations (or ended): ``(job, its state then)``."""
    job = start_job(client, recording_id, {"iterations": iterations})
    at = wait_job(
        client,
        job["id"],
        until=lambda j: j["iteration"] >= 2 or j["status"] not in ("queued", "running"),
        service=svc,
    )
    return job, at


def assert_database_unavailable(client, *paths: str) -> None:
    for path in paths:
        r = client.get(path)
        assert r.status_code == 503 and r.json()["error"]["code"] == "database_unavailable", (path, r.text)


def progressed(client, job_id: str, beyond: int):
    job = client.get(f"/jobs/{job_id}").json()
    return job if job["iteration"] > beyond or job["status"] in ("succeeded", "failed") else None


def assert_no_leftovers(svc, job_ids: list[str]) -> None:
    data = svc.settings.data_path
    for sub in ("staging", "tmp"):
        left = [p for p in (data / sub).rglob("*") if p.is_file()] if (data / sub).exists() else []
        assert left == [], (sub, left)
    storage = data / "storage" / "jobs"
    for job_id in job_ids:
        assert not (storage / job_id / "work").exists()
    with svc.db() as s:
        blobs = s.scalar(
            sql_select(func.count())
            .select_from(JobArtifact)
            .where(JobArtifact.job_id.in_(job_ids), JobArtifact.data.is_not(None))
        )
    assert blobs == 0, "artifact blobs of finished jobs must be cleared"


def assert_succeeded_once(svc, client, job_id: str, iterations: int) -> dict:
    done = wait_job(client, job_id, timeout=300, service=svc)
    assert done["status"] == "succeeded", (done, svc.logs())
    report = client.get(f"/jobs/{job_id}/report").json()
    assert_results_once(svc, job_id, report)
    with svc.db() as s:
        states = s.scalar(
            sql_select(func.count())
            .select_from(JobArtifact)
            .where(JobArtifact.job_id == job_id, JobArtifact.chunk == STATE_CHUNK)
        )
    assert states <= iterations + 1  # one stored state per fused iteration: no iteration was fused twice
    return done


def note(record_property, name: str, seconds: float) -> None:
    record_property(name, round(seconds, 1))
    print(f"\n{name}: {seconds:.1f} s")


# --------------------------------------------------------------------------------------------------
# Embedded: the pool process, then the worker, killed


def test_embedded_pool_process_and_worker_killed(make_service, small_dir, record_property):
    svc = make_service(chunks="4", jammed_after_s="60")
    serve = svc.serve()
    with svc.client(svc.key()) as c:
        rec = upload(c, small_dir)
        # 1. the pool process running the job's tasks
        job, at = job_under_way(svc, c, rec["id"], 10)
        worker = wait_until(lambda: children(serve.pid), 10, "the worker process")
        (worker_pid,) = worker
        pool = wait_until(lambda: children(worker_pid), 10, "the pool process")
        t0 = time.monotonic()
        for pid in pool:
            os.kill(pid, signal.SIGKILL)
        wait_until(lambda: progressed(c, job["id"], at["iteration"]), 180, "progress after the pool kill")
        note(record_property, "recovery after kill -9 of the pool process", time.monotonic() - t0)
        assert_succeeded_once(svc, c, job["id"], 10)
        new_worker = children(serve.pid)
        assert new_worker and new_worker != worker, "the supervisor restarted the worker"
        # 2. the worker process itself
        second, at = job_under_way(svc, c, rec["id"], 10)
        (worker_pid,) = children(serve.pid)
        t0 = time.monotonic()
        os.kill(worker_pid, signal.SIGKILL)
        wait_until(lambda: progressed(c, second["id"], at["iteration"]), 180, "progress after the worker kill")
        note(record_property, "recovery after kill -9 of the embedded worker", time.monotonic() - t0)
        assert_succeeded_once(svc, c, second["id"], 10)
        # 3. a later job runs as usual, and the service says so
        third = start_job(c, rec["id"], {"iterations": 2})
        assert_succeeded_once(svc, c, third["id"], 2)
        health = c.get("/healthz").json()
        assert health["workers"] == "idle" and health["oldest_queued_s"] is None
    assert "restarting it" in serve.tail(400)
    assert_no_leftovers(svc, [job["id"], second["id"], third["id"]])


def test_embedded_pool_killed_again_and_again(make_service, small_dir, record_property):
    """Pool processes killed again and again (the OOM killer on a recording too large for the machine): first
    three killed as soon as they appear, often within a second of the worker's restart and before the supervisor
    has seen them; then the process working on the job, each time it has stamped it. The service never jams:
    the job fails with ``worker_lost`` once ``ATCBIAS_MAX_WORKER_LOSSES`` processes died on it, the next job runs
    as usual and /healthz says the workers are there."""
    svc = make_service(chunks="2", jammed_after_s="60", max_worker_losses="3")
    serve = svc.serve()

    def stamper(job_id: str) -> int | None:
        with svc.db() as s:
            job = access.get_job(s, job_id=job_id, api_key_id=None)
        if job is None or job.worker is None or job.status.terminal:
            return None
        pid = int(job.worker.rpartition(":")[2])
        return pid if any(pid in children(w) for w in children(serve.pid)) else None

    with svc.client(svc.key()) as c:
        rec = upload(c, small_dir)
        job = start_job(c, rec["id"], {"iterations": 10})
        wait_job(c, job["id"], until=lambda j: j["status"] == "running", service=svc)
        killed: set[int] = set()
        t0 = time.monotonic()
        while len(killed) < 3 and time.monotonic() - t0 < 120:  # 1. at once, whatever they do
            for worker_pid in children(serve.pid):
                for pid in children(worker_pid) - killed:
                    os.kill(pid, signal.SIGKILL)
                    killed.add(pid)
            time.sleep(0.05)
        assert len(killed) == 3, f"only {len(killed)} pool processes appeared"
        while c.get(f"/jobs/{job['id']}").json()["status"] in ("queued", "running"):  # 2. the one at work
            pid = wait_until(
                lambda: stamper(job["id"]) or c.get(f"/jobs/{job['id']}").json()["status"] == "failed",
                180,
                "a pool process working on the job",
            )
            if pid is True:
                break
            os.kill(pid, signal.SIGKILL)
            killed.add(pid)
        done = wait_job(c, job["id"], timeout=300, service=svc)
        record_property("pool kills", len(killed))
        print(f"\n{len(killed)} pool processes killed; the job {done['status']}: {done.get('error')}")
        assert done["status"] == "failed", done
        assert done["error"]["code"] == "worker_lost" and "died 3 times" in done["error"]["message"], done
        t1 = time.monotonic()
        later = start_job(c, rec["id"], {"iterations": 2})
        assert_succeeded_once(svc, c, later["id"], 2)
        note(record_property, "a new job after the kills ran in", time.monotonic() - t1)
        health = c.get("/healthz")
        assert health.status_code == 200 and health.json()["workers"] == "idle", health.text
    assert_no_leftovers(svc, [job["id"], later["id"]])


# --------------------------------------------------------------------------------------------------
# Production: a worker killed mid-chord


def production(request, make_service, **settings):
    pg, redis = request.getfixturevalue("pg_url"), request.getfixturevalue("redis_url")
    return make_service(**{"database_url": pg, "broker_url": redis, "result_backend": redis, **settings})


def chord_in_flight(svc, job_id: str):
    """True while some, not all, track chunks of the job's current iteration are stored."""
    with svc.db() as s:
        job = access.get_job(s, job_id=job_id, api_key_id=None)
        if job is None or job.iteration < 1:
            return False
        have = access.artifact_chunks(s, job_id=job_id, iteration=job.iteration)
    return 0 < len(have) < job.chunks


@pytest.mark.service
def test_production_worker_killed_mid_chord(request, make_service, small_dir, record_property):
    svc = production(request, make_service, chunks="8")
    svc.api()
    doomed = svc.worker("worker-a")
    svc.worker("worker-b")
    with svc.client(svc.key()) as c:
        rec = upload(c, small_dir)
        job = start_job(c, rec["id"], {"iterations": 8})
        wait_until(lambda: chord_in_flight(svc, job["id"]), 180, "a chord in flight", interval=0.02)
        at = c.get(f"/jobs/{job['id']}").json()
        t0 = time.monotonic()
        doomed.kill()  # SIGKILL to the worker and its pool
        wait_until(lambda: progressed(c, job["id"], at["iteration"]), 180, "progress after the kill")
        note(record_property, "recovery after kill -9 of a production worker mid-chord", time.monotonic() - t0)
        assert_succeeded_once(svc, c, job["id"], 8)
        later = start_job(c, rec["id"], {"iterations": 2})
        assert_succeeded_once(svc, c, later["id"], 2)
    assert_no_leftovers(svc, [job["id"], later["id"]])


# --------------------------------------------------------------------------------------------------
# Redis restarted (its data lost)


class RedisServer:
    """A Redis server of the test's own, started as scripts/services.sh starts one (no persistence)."""

    def __init__(self, tmp: Path) -> None:
        from cli.commands.service import free_port

        self.binary = shutil.which("redis-server")
        self.port = free_port()
        self.tmp = tmp
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> None:
        import redis

        self.proc = subprocess.Popen(
            [
                self.binary,
                "--bind",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--save",
                "",
                "--appendonly",
                "no",
                "--dir",
                str(self.tmp),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        client = redis.Redis.from_url(self.url, socket_connect_timeout=1)

        def pong() -> bool:
            try:
                return bool(client.ping())
            except redis.ConnectionError:
                return False

        wait_until(pong, 20, "redis-server to answer")
        client.close()

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture
def own_redis(tmp_path):
    server = RedisServer(tmp_path)
    if server.binary is None:
        if os.environ.get("CI"):
            pytest.fail("redis-server is not installed; CI is set, so the fault tests must not be skipped")
        pytest.skip("redis-server is not installed")
    server.start()
    try:
        yield server
    finally:
        server.kill()


@pytest.mark.service
def test_redis_restart_mid_job(request, make_service, own_redis, small_dir, record_property):
    pg = request.getfixturevalue("pg_url")
    svc = make_service(chunks="4", database_url=pg, broker_url=own_redis.url, result_backend=own_redis.url)
    svc.api()
    svc.worker()
    with svc.client(svc.key()) as c:
        rec = upload(c, small_dir)
        job, at = job_under_way(svc, c, rec["id"], 8)
        own_redis.kill()
        t0 = time.monotonic()
        r = c.post("/jobs", json={"recording_id": rec["id"]})
        assert r.status_code == 503 and r.json()["error"]["code"] == "broker_unavailable", r.text
        health = c.get("/healthz")
        assert health.status_code == 503 and health.json()["error"]["details"]["broker"] == "down"
        time.sleep(2.0)
        own_redis.start()  # empty: every message and chord counter is gone
        wait_until(lambda: progressed(c, job["id"], at["iteration"]), 180, "progress after the Redis restart")
        note(record_property, "recovery after a Redis restart", time.monotonic() - t0)
        assert_succeeded_once(svc, c, job["id"], 8)
        later = start_job(c, rec["id"], {"iterations": 2})
        assert_succeeded_once(svc, c, later["id"], 2)
        with svc.db() as s:
            assert (
                access.count_active_jobs(
                    s, api_key_id=access.get_job(s, job_id=later["id"], api_key_id=None).api_key_id
                )
                == 0
            )
    assert_no_leftovers(svc, [job["id"], later["id"]])


# --------------------------------------------------------------------------------------------------
# PostgreSQL unreachable for a while


class TcpRelay:
    """Forwards 127.0.0.1:<port> to a target port; :meth:`down` drops every connection and refuses new ones
    until :meth:`up`."""

    def __init__(self, target_port: int) -> None:
        from cli.commands.service import free_port

        self.port = free_port()
        self.target = target_port
        self.conns: list[socket.socket] = []
        self.listener: socket.socket | None = None
        self.lock = threading.Lock()

    def up(self) -> None:
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen(64)
        self.listener = listener
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    def down(self) -> None:
        with self.lock:
            if self.listener is not None:
                self.listener.close()
                self.listener = None
            for s in self.conns:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                s.close()
            self.conns.clear()

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:
                return
            try:
                upstream = socket.create_connection(("127.0.0.1", self.target), timeout=5)
            except OSError:
                client.close()
                continue
            with self.lock:
                if self.listener is not listener:
                    client.close()
                    upstream.close()
                    return
                self.conns += [client, upstream]
            threading.Thread(target=self._pump, args=(client, upstream), daemon=True).start()

    @staticmethod
    def _pump(a: socket.socket, b: socket.socket) -> None:
        try:
            while True:
                ready, _, _ = select.select([a, b], [], [], 1.0)
                for s in ready:
                    data = s.recv(65536)
                    if not data:
                        raise OSError("closed")
                    (b if s is a else a).sendall(data)
        except (OSError, ValueError):
            for s in (a, b):
                try:
                    s.close()
                except OSError:
                    pass


@pytest.mark.service
def test_postgresql_outage_mid_job(request, make_service, small_dir, record_property):
    from sqlalchemy.engine import make_url

    pg = make_url(request.getfixturevalue("pg_url"))
    relay = TcpRelay(pg.port or 5432)
    relay.up()
    try:
        svc = production(
            request,
            make_service,
            chunks="4",
            database_url=pg.set(port=relay.port).render_as_string(hide_password=False),
            task_retry_backoff_s="1",
        )
        svc.api()
        svc.worker()
        with svc.client(svc.key()) as c:
            rec = upload(c, small_dir)
            job, at = job_under_way(svc, c, rec["id"], 8)
            relay.down()
            t0 = time.monotonic()
            assert_database_unavailable(c, f"/jobs/{job['id']}", "/recordings", "/jobs")
            health = c.get("/healthz")
            assert health.status_code == 503 and health.json()["error"]["details"]["database"] == "down"
            assert str(relay.port) not in health.text
            time.sleep(max(0.0, 6.0 - (time.monotonic() - t0)))
            relay.up()
            wait_until(lambda: progressed(c, job["id"], at["iteration"]), 180, "progress after the outage")
            note(record_property, "recovery after a 6 s PostgreSQL outage", time.monotonic() - t0)
            assert_succeeded_once(svc, c, job["id"], 8)
            later = start_job(c, rec["id"], {"iterations": 2})
            assert_succeeded_once(svc, c, later["id"], 2)
        assert_no_leftovers(svc, [job["id"], later["id"]])
    finally:
        relay.down()


class PostgresServer:
    """A PostgreSQL server of the test's own (initdb in the test's folder, trust auth on 127.0.0.1 and a free
    port), so that it can be killed by PID and started again (crash recovery) without touching the machine's
    server. PostgreSQL refuses to run as root: as root the cluster belongs to the ``postgres`` user."""

    def __init__(self, tmp: Path) -> None:
        import glob

        from cli.commands.service import free_port

        found = sorted(glob.glob("/usr/lib/postgresql/*/bin/pg_ctl"))
        self.bindir = Path(found[-1]).parent if found else None
        self.port = free_port()
        self.data = tmp / "pgdata"
        self.run = tmp / "pgrun"

    @property
    def url(self) -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/postgres"

    def _as_owner(self, *args: str) -> list[str]:
        return ["runuser", "-u", "postgres", "--", *args] if os.geteuid() == 0 else list(args)

    def init(self) -> None:
        assert self.bindir is not None
        for d in (self.data, self.run):
            d.mkdir(parents=True)
            if os.geteuid() == 0:
                shutil.chown(d, "postgres", "postgres")
        if os.geteuid() == 0:  # the cluster's owner must reach its folders
            for parent in self.data.parents:
                if parent == Path("/tmp") or parent == Path("/"):
                    break
                parent.chmod(parent.stat().st_mode | 0o711)
        subprocess.run(
            self._as_owner(str(self.bindir / "initdb"), "-D", str(self.data), "-U", "postgres", "--auth=trust"),
            check=True,
            capture_output=True,
        )

    def start(self) -> None:
        import psycopg

        subprocess.run(
            self._as_owner(
                str(self.bindir / "pg_ctl"),
                "-D",
                str(self.data),
                "-l",
                str(self.run / "log"),
                "-o",
                f"-p {self.port} -k {self.run} -c listen_addresses=127.0.0.1",
                "start",
            ),
            check=True,
            capture_output=True,
        )

        def answers() -> bool:
            try:
                psycopg.connect(
                    f"host=127.0.0.1 port={self.port} user=postgres dbname=postgres", connect_timeout=1
                ).close()
                return True
            except psycopg.OperationalError:
                return False

        wait_until(answers, 60, "the test's PostgreSQL to answer")

    def kill(self) -> None:
        """``kill -9`` of the postmaster and of every backend (as the OOM killer or a power cut would)."""
        pid_file = self.data / "postmaster.pid"
        if not pid_file.exists():
            return
        pid = int(pid_file.read_text().split()[0])
        for process in [*children(pid), pid]:
            try:
                os.kill(process, signal.SIGKILL)
            except ProcessLookupError:  # a backend that ended between the listing and the kill
                pass
        wait_until(
            lambda: not Path(f"/proc/{pid}").exists() or "Z" in Path(f"/proc/{pid}/stat").read_text(),
            20,
            "the postmaster to die",
        )

    def stop(self) -> None:
        subprocess.run(
            self._as_owner(str(self.bindir / "pg_ctl"), "-D", str(self.data), "-m", "immediate", "stop"),
            capture_output=True,
        )


@pytest.fixture
def own_postgres(tmp_path):
    server = PostgresServer(tmp_path)
    if server.bindir is None:
        if os.environ.get("CI"):
            pytest.fail("PostgreSQL's server binaries are not installed; CI is set, so the fault tests must run")
        pytest.skip("PostgreSQL's server binaries are not installed")
    server.init()
    server.start()
    try:
        yield server
    finally:
        server.stop()
        server.kill()


@pytest.mark.service
def test_postgresql_killed_and_restarted_mid_job(request, make_service, own_postgres, small_dir, record_property):
    """The database server itself killed by PID mid-job (every backend with it) and started again after 6 s
    (crash recovery): keyed calls are 503 meanwhile, the job then finishes once and later jobs run."""
    redis_url = request.getfixturevalue("redis_url")
    svc = make_service(
        chunks="4",
        database_url=own_postgres.url,
        broker_url=redis_url,
        result_backend=redis_url,
        task_retry_backoff_s="1",
    )
    svc.api()
    svc.worker()
    with svc.client(svc.key()) as c:
        rec = upload(c, small_dir)
        job, at = job_under_way(svc, c, rec["id"], 8)
        own_postgres.kill()
        t0 = time.monotonic()
        assert_database_unavailable(c, f"/jobs/{job['id']}", "/recordings")
        assert c.get("/healthz").status_code == 503
        time.sleep(max(0.0, 6.0 - (time.monotonic() - t0)))
        own_postgres.start()
        wait_until(lambda: progressed(c, job["id"], at["iteration"]), 180, "progress after the restart")
        note(record_property, "recovery after kill -9 of PostgreSQL and a restart 6 s later", time.monotonic() - t0)
        assert_succeeded_once(svc, c, job["id"], 8)
        later = start_job(c, rec["id"], {"iterations": 2})
        assert_succeeded_once(svc, c, later["id"], 2)
    assert_no_leftovers(svc, [job["id"], later["id"]])


# --------------------------------------------------------------------------------------------------
# Disk full (simulated at the storage layer)


class FullDisk:
    """A storage backend whose writes fail with ENOSPC once ``after`` more writes succeeded (reads work)."""

    def __init__(self, inner, after: int = 0) -> None:
        self.inner, self.after, self.full = inner, after, True

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def _write(self) -> None:
        if self.full:
            if self.after <= 0:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            self.after -= 1

    def put_file(self, key, path, *, move=False):
        self._write()
        return self.inner.put_file(key, path, move=move)

    def writer(self, key):
        self._write()
        return self.inner.writer(key)


def test_disk_full_on_upload_and_on_a_job(tmp_path, small_dir):
    from api.app import create_app
    from atcbias.storage import LocalStorage
    from tests.service.test_api import _assert_nothing_stored, assert_error, auth, make_settings, new_key
    from tests.service.test_api import upload as api_upload
    from worker import jobs
    from worker.runtime import Runtime
    from worker.tasks import error_code, failure_message

    settings = make_settings(tmp_path)
    app = create_app(settings)
    healthy = app.state.storage
    with TestClient(app, raise_server_exceptions=False) as c:
        key = new_key(settings)
        app.state.storage = FullDisk(healthy, after=1)  # sensors.json fits, the radar table does not
        err = assert_error(api_upload(c, key, small_dir), 503, "storage_unavailable")
        assert "full" in err["message"]
        _assert_nothing_stored(settings)
        app.state.storage = healthy
        rec = api_upload(c, key, small_dir).json()
        job = c.post("/jobs", json={"recording_id": rec["id"], "options": {"iterations": 1}}, headers=auth(key)).json()

        rt = Runtime(settings=settings, storage=FullDisk(LocalStorage(settings.data_path / "storage")), worker="w")
        jobs.clear_caches()
        try:  # what the task wrapper does with a permanent failure
            jobs.run_inline(rt, job["id"])
            pytest.fail("the corrected tables cannot have been written")
        except OSError as exc:
            jobs.fail(rt, job["id"], code=error_code(exc), message=failure_message(exc))
        failed = c.get(f"/jobs/{job['id']}", headers=auth(key)).json()
        assert failed["status"] == "failed" and failed["error"]["code"] == "storage_error"
        assert "storage is full" in failed["error"]["message"]
        assert not (settings.data_path / "storage" / "jobs" / job["id"]).exists()
        scratch = settings.data_path / "tmp"
        assert not scratch.exists() or not any(scratch.iterdir())

        rt.storage.full = False  # space again: a later job runs
        later = c.post(
            "/jobs", json={"recording_id": rec["id"], "options": {"iterations": 1}}, headers=auth(key)
        ).json()
        jobs.run_inline(rt, later["id"])
        assert c.get(f"/jobs/{later['id']}", headers=auth(key)).json()["status"] == "succeeded"
        assert c.get(f"/jobs/{later['id']}/corrected/radar", headers=auth(key)).status_code == 200


# --------------------------------------------------------------------------------------------------
# The sweep's rules, in-process


@pytest.fixture
def sweep_rt(tmp_path):
    from atcbias.db.migrate import upgrade
    from atcbias.settings import Settings
    from atcbias.storage import LocalStorage
    from worker.runtime import Runtime

    settings = Settings(_env_file=None, data_dir=tmp_path / "data", stale_after_s=60)
    upgrade(settings.effective_database_url)
    return Runtime(settings=settings, storage=LocalStorage(tmp_path / "storage"), worker="sweeper")


def _jobs(rt, n: int, *, silent_s: float, worker: str | None = None) -> list[str]:
    from datetime import timedelta

    from atcbias.db.models import utcnow

    with rt.session() as s:
        key = access.create_api_key(s, name="k")[0]
        rid = access.new_id()
        access.create_recording(
            s,
            recording_id=rid,
            api_key_id=key.id,
            storage_prefix=f"recordings/{rid}",
            sensors_key="x",
            file_keys=[],
            sensors=[],
            tables={},
            total_bytes=0,
        )
        ids = []
        for _ in range(n):
            job = access.create_job(s, api_key_id=key.id, recording_id=rid, options={}, chunks=1)
            job.heartbeat_at = utcnow() - timedelta(seconds=silent_s)
            job.worker = worker
            ids.append(job.id)
    return ids


def test_a_busy_queue_delays_the_sweep_only_while_someone_works(sweep_rt):
    from worker.sweeper import BUSY_QUEUE_FACTOR, stale_limit, sweep_once

    assert stale_limit(sweep_rt, 0, None) == 60
    assert stale_limit(sweep_rt, 5, 10.0) == 60 * BUSY_QUEUE_FACTOR  # work goes on: a long queue is waited for
    assert stale_limit(sweep_rt, 5, 100.0) == 60  # nobody works: waiting messages are no excuse
    lost = _jobs(sweep_rt, 2, silent_s=100)
    sent: list[tuple[str, int]] = []
    assert sorted(sweep_once(sweep_rt, lambda j, t: sent.append((j, t)), queued_messages=7)) == sorted(lost)
    assert sorted(j for j, _ in sent) == sorted(lost)
    assert sweep_once(sweep_rt, lambda j, t: sent.append((j, t)), queued_messages=7) == []  # claimed: stamped


def test_jobs_of_a_dead_pool_process_are_dispatched_at_once(sweep_rt):
    from atcbias.procs import worker_name
    from worker.sweeper import PoolWatch, redispatch_jobs_of

    child = subprocess.Popen(["sleep", "60"])
    try:
        watch = PoolWatch()
        assert child.pid in watch.seen
        mine = _jobs(sweep_rt, 2, silent_s=1, worker=worker_name(child.pid))
        other = _jobs(sweep_rt, 1, silent_s=1, worker=worker_name(1))
        child.kill()
        child.wait()
        dead = watch.gone()
        assert dead == [worker_name(child.pid)]
    finally:
        if child.poll() is None:
            child.kill()
    sent: list[tuple[str, int]] = []
    assert sorted(redispatch_jobs_of(sweep_rt, lambda j, t: sent.append((j, t)), dead)) == sorted(mine)
    assert other[0] not in [j for j, _ in sent] and all(t == 2 for _, t in sent)  # dispatch counted once more


def test_one_death_counts_one_loss_and_the_job_fails_at_the_limit(sweep_rt):
    """Both the worker's own sweeper and the embedded supervisor see a pool death: it counts once; a job that
    lost ``max_worker_losses`` workers fails with ``worker_lost`` instead of being dispatched to the next one."""
    from worker.sweeper import redispatch_jobs_of

    sent: list[tuple[str, int]] = []
    (job_id,) = _jobs(sweep_rt, 1, silent_s=1, worker="h:1001")
    assert redispatch_jobs_of(sweep_rt, lambda j, t: sent.append((j, t)), ["h:1001"]) == [job_id]
    assert redispatch_jobs_of(sweep_rt, lambda j, t: sent.append((j, t)), ["h:1001"]) == []  # the same death
    for loss, name in enumerate(["h:1002", "h:1003"], start=2):
        with sweep_rt.session() as s:
            access.touch_job(s, job_id=job_id, worker=name)
        claimed = redispatch_jobs_of(sweep_rt, lambda j, t: sent.append((j, t)), [name])
        assert claimed == ([job_id] if loss < sweep_rt.settings.max_worker_losses else [])
    with sweep_rt.session() as s:
        job = access.get_job(s, job_id=job_id, api_key_id=None)
        assert job is not None and job.status.value == "failed" and job.worker_losses == 3
        assert job.error["code"] == "worker_lost" and "died 3 times" in job.error["message"]
    assert len(sent) == 2


def test_dispatching_a_silent_job_again_is_not_work(sweep_rt):
    """A re-dispatch stamps ``dispatched_at``, not the heartbeat: a jammed worker whose jobs are dispatched again
    and again stays silent to the supervisor and to /healthz, and the claim still holds other sweepers off."""
    from datetime import timedelta

    (job_id,) = _jobs(sweep_rt, 1, silent_s=400)
    with sweep_rt.session() as s:
        job = access.get_job(s, job_id=job_id, api_key_id=None)
        assert job is not None
        before = job.dispatches
    with sweep_rt.session() as s:
        assert access.claim_stale_jobs(s, stale_after=timedelta(seconds=60)) == [(job_id, before + 1)]
    with sweep_rt.session() as s:
        assert access.claim_stale_jobs(s, stale_after=timedelta(seconds=60)) == []  # claimed just now
        health = access.work_health(s)
    assert health.last_heartbeat_s is not None and health.last_heartbeat_s >= 399


def test_the_supervisor_finds_a_pool_process_it_never_saw_by_the_job_it_stamped(sweep_rt, monkeypatch):
    """A pool process born and killed between two looks of the supervisor is not in its list of children, but
    the job it worked on names it: the supervisor restarts the worker (which holds that process's message) and
    dispatches the job again."""
    from atcbias.procs import worker_name
    from cli.commands.service import WorkerSupervisor, dead_processes_of_this_host

    ghost = subprocess.Popen(["sleep", "60"])
    ghost.kill()
    ghost.wait()
    (job_id,) = _jobs(sweep_rt, 1, silent_s=1, worker=worker_name(ghost.pid))
    assert dead_processes_of_this_host([worker_name(ghost.pid), worker_name(os.getpid()), "elsewhere:1"]) == [
        worker_name(ghost.pid)
    ]
    started: list[subprocess.Popen] = []

    def start() -> subprocess.Popen:
        started.append(subprocess.Popen(["sleep", "60"]))
        return started[-1]

    sent: list[str] = []
    supervisor = WorkerSupervisor(sweep_rt.settings, start=start)
    monkeypatch.setattr(supervisor, "redispatch", lambda dead: sent.extend(dead) or [])
    try:
        supervisor.start()
        reason, dead, _ = supervisor.problem()
        assert "worked on active jobs died" in reason and worker_name(ghost.pid) in dead
        assert supervisor.check() and len(started) == 2 and worker_name(ghost.pid) in sent
        assert supervisor.problem() is None  # handled: no second restart for the same death
    finally:
        for proc in started:
            proc.kill()
            proc.wait()


def test_workers_state_tells_a_dead_worker_from_an_idle_one():
    from api.routes.health import workers_state
    from atcbias.settings import Settings

    settings = Settings(_env_file=None, stale_after_s=60, sweep_interval_s=15)
    health = access.WorkHealth
    assert workers_state(health(active=0, oldest_queued_s=None, last_heartbeat_s=None), settings) == "idle"
    alive = dict(last_worker_beat_s=10.0)
    assert workers_state(health(active=0, oldest_queued_s=None, last_heartbeat_s=None, **alive), settings) == "idle"
    assert workers_state(health(active=2, oldest_queued_s=5.0, last_heartbeat_s=3.0, **alive), settings) == "ok"
    dead = dict(last_worker_beat_s=80.0)  # every registered worker silent beyond 5 sweeps and stale_after_s
    assert workers_state(health(active=0, oldest_queued_s=None, last_heartbeat_s=None, **dead), settings) == "none"
    waiting = health(active=1, oldest_queued_s=70.0, last_heartbeat_s=70.0, **dead)  # and a job waits in vain
    assert workers_state(waiting, settings) == "down"
    jammed = health(active=1, oldest_queued_s=200.0, last_heartbeat_s=400.0, **alive)  # beats, but works on nothing
    assert workers_state(jammed, settings) == "down"

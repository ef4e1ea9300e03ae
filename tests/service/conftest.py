"""Fixtures of the service tests.

PostgreSQL and Redis (``@pytest.mark.service``): ``ATCBIAS_TEST_POSTGRES_URL`` (default the local server's
``postgres`` database, used only to create and drop a test database of our own) and ``ATCBIAS_TEST_REDIS_URL``
(default ``redis://127.0.0.1:6379/14``; every test session uses its own queue name). When they cannot be reached
the tests are skipped, except where the environment variable ``CI`` is set: there they fail.

The embedded default (SQLite database, SQLAlchemy broker transport, database result backend) needs nothing but
a temporary directory.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import AbstractContextManager
from pathlib import Path

import httpx
import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.orm import Session

from atcbias.db import access
from atcbias.db.engine import get_engine, normalize_url
from atcbias.db.migrate import upgrade
from atcbias.settings import Settings

PG_ADMIN_URL = os.environ.get("ATCBIAS_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres")
REDIS_URL = os.environ.get("ATCBIAS_TEST_REDIS_URL", "redis://127.0.0.1:6379/14")
SESSION_TAG = uuid.uuid4().hex[:10]


def _unavailable(what: str, exc: Exception) -> None:
    message = f"{what} is not reachable ({exc!r})"
    if os.environ.get("CI"):
        pytest.fail(f"{message}; CI is set, so the service tests must not be skipped")
    pytest.skip(message)


# --------------------------------------------------------------------------------------------------
# PostgreSQL and Redis
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def pg_url() -> Iterator[str]:
    """A fresh PostgreSQL database with the migrations applied (dropped at the end of the session)."""
    admin = create_engine(normalize_url(PG_ADMIN_URL), isolation_level="AUTOCOMMIT")
    name = f"atcbias_test_{SESSION_TAG}"
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
    except Exception as exc:  # reported as skip/fail right below
        admin.dispose()
        _unavailable(f"PostgreSQL at {PG_ADMIN_URL}", exc)
    url = normalize_url(PG_ADMIN_URL).rsplit("/", 1)[0] + f"/{name}"
    upgrade(url)
    try:
        yield url
    finally:
        get_engine(url).dispose()
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


@pytest.fixture(scope="session")
def redis_url() -> Iterator[str]:
    """Redis for broker and result backend; the session's queues (named with SESSION_TAG) are removed at the
    end (task results expire by themselves)."""
    import redis

    client = redis.Redis.from_url(REDIS_URL, socket_connect_timeout=3)
    try:
        client.ping()
    except Exception as exc:
        client.close()
        _unavailable(f"Redis at {REDIS_URL}", exc)
    try:
        yield REDIS_URL
    finally:
        for key in client.scan_iter(match=f"*atcbias-test-{SESSION_TAG}*"):
            client.delete(key)
        for tag, payload in client.hgetall("unacked").items():  # messages of workers killed by the tests
            if SESSION_TAG.encode() in payload:
                client.hdel("unacked", tag)
                client.zrem("unacked_index", tag)
        client.close()


@pytest.fixture(scope="session")
def sqlite_url(tmp_path_factory) -> str:
    url = f"sqlite:///{tmp_path_factory.mktemp('sqlite') / 'atcbias.sqlite'}"
    upgrade(url)
    return url


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.service)])
def db_url(request) -> str:
    """The service database on each supported backend (migrated)."""
    return request.getfixturevalue("sqlite_url" if request.param == "sqlite" else "pg_url")


@pytest.fixture
def db_session(db_url: str) -> Iterator[Session]:
    """A session whose every change is rolled back after the test (outer transaction + savepoints, so that
    the code under test may commit)."""
    engine = get_engine(db_url)
    conn = engine.connect()
    outer = conn.begin()
    session = Session(bind=conn, join_transaction_mode="create_savepoint", expire_on_commit=False)
    try:
        yield session
    finally:
        session.close()
        outer.rollback()
        conn.close()


# --------------------------------------------------------------------------------------------------
# Recordings
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def small_sim():
    import simulator

    return simulator.simulate("small", 7)


@pytest.fixture(scope="session")
def small_dir(small_sim, tmp_path_factory) -> Path:
    """The ``small`` simulator preset written as a recording directory (sensors.json, radar.csv, truth.json)."""
    from simulator.cli import write_simulation

    out = tmp_path_factory.mktemp("small")
    write_simulation(small_sim, out, "csv")
    return out


@pytest.fixture(scope="session")
def full_sim():
    """The ``small_full`` preset: radars, ADS-B and WAM (every table and result section)."""
    import simulator

    return simulator.simulate("small_full", 3)


@pytest.fixture(scope="session")
def full_dir(full_sim, tmp_path_factory) -> Path:
    from simulator.cli import write_simulation

    out = tmp_path_factory.mktemp("small_full")
    write_simulation(full_sim, out, "csv.gz")
    return out


def recording_files(directory: Path) -> tuple[Path, list[Path]]:
    """``(sensors.json, [measurement files])`` of a recording directory."""
    files = sorted(p for p in directory.iterdir() if p.is_file() and p.name not in ("sensors.json", "truth.json"))
    return directory / "sensors.json", files


def blas_threads() -> set[int]:
    """The thread counts of the BLAS libraries this process has loaded (numpy's, and scipy's once loaded)."""
    import numpy as np
    from threadpoolctl import threadpool_info

    np.dot(np.ones((2, 2)), np.ones((2, 2)))  # numpy's BLAS loaded
    return {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}


def multipart(sensors: Path, files: list[Path]) -> list:
    parts = [("sensors", (sensors.name, sensors.read_bytes(), "application/json"))]
    parts += [("files", (p.name, p.read_bytes(), "text/csv")) for p in files]
    return parts


# --------------------------------------------------------------------------------------------------
# Service processes
# --------------------------------------------------------------------------------------------------


def service_env(data_dir: Path, **settings: str) -> dict[str, str]:
    """Environment of a service process: its own data directory and queue, fast recovery timings."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ATCBIAS_")}
    env.update(
        {
            "ATCBIAS_DATA_DIR": str(data_dir),
            "ATCBIAS_QUEUE": f"atcbias-test-{SESSION_TAG}-{uuid.uuid4().hex[:6]}",
            "ATCBIAS_HEARTBEAT_INTERVAL_S": "0.5",
            "ATCBIAS_STALE_AFTER_S": "4",
            "ATCBIAS_SWEEP_INTERVAL_S": "1",
            "ATCBIAS_LOG_LEVEL": "info",
        }
    )
    env.update({f"ATCBIAS_{k.upper()}": str(v) for k, v in settings.items()})
    return env


class Proc:
    """A child process in its own process group, with its output in a log file."""

    def __init__(self, args: list[str], env: dict[str, str], log: Path) -> None:
        self.log = log
        self._fh = open(log, "ab")
        self.popen = subprocess.Popen(args, env=env, stdout=self._fh, stderr=subprocess.STDOUT, start_new_session=True)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def kill(self) -> None:
        """SIGKILL the whole group (main process and pool children): a worker lost without warning."""
        if self.popen.poll() is None:
            os.killpg(self.popen.pid, signal.SIGKILL)
            self.popen.wait()

    def terminate(self) -> None:
        """SIGTERM to the process itself (a worker then stops its pool in order)."""
        if self.popen.poll() is None:
            os.kill(self.popen.pid, signal.SIGTERM)

    def stop(self) -> None:
        from cli.commands.service import _stop

        _stop(self.popen, timeout=60.0)
        self._fh.close()

    def tail(self, n: int = 60) -> str:
        return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])


class Service:
    """Processes of one test deployment; everything is stopped at teardown."""

    def __init__(self, tmp: Path, env: dict[str, str]) -> None:
        self.tmp = tmp
        self.env = env
        self.procs: list[Proc] = []
        self.base: str | None = None

    def start(self, *command: str, name: str) -> Proc:
        proc = Proc([sys.executable, "-m", "cli.main", *command], self.env, self.tmp / f"{name}.log")
        self.procs.append(proc)
        return proc

    def worker(self, name: str = "worker") -> Proc:
        return self.start("worker", name=name)

    def api(self) -> Proc:
        from cli.commands.service import free_port

        port = free_port()
        proc = self.start("api", "--port", str(port), name="api")
        self.base = f"http://127.0.0.1:{port}"
        self.wait_healthy(proc)
        return proc

    def serve(self) -> Proc:
        from cli.commands.service import free_port

        port = free_port()
        proc = self.start("serve", "--port", str(port), name="serve")
        self.base = f"http://127.0.0.1:{port}"
        self.wait_healthy(proc)
        return proc

    def wait_healthy(self, proc: Proc, timeout: float = 60.0) -> None:
        from cli.commands.service import wait_healthy

        try:
            wait_healthy(self.base, proc.popen, timeout)
        except RuntimeError as exc:
            raise AssertionError(f"{exc}\n{proc.tail()}") from exc

    @property
    def settings(self) -> Settings:
        return Settings(_env_file=None, **{k[8:].lower(): v for k, v in self.env.items() if k.startswith("ATCBIAS_")})

    def db(self) -> AbstractContextManager[Session]:
        """A session on the deployment's database (committed at the end of the block)."""
        from atcbias.db.engine import session_scope

        return session_scope(self.settings.effective_database_url)

    def key(self, name: str = "tester") -> str:
        upgrade(self.settings.effective_database_url)
        with self.db() as s:
            return access.create_api_key(s, name=name)[1]

    def client(self, key: str) -> httpx.Client:
        return httpx.Client(base_url=self.base, headers={"Authorization": f"Bearer {key}"}, timeout=60)

    def logs(self) -> str:
        return "\n\n".join(f"--- {p.log.name}\n{p.tail()}" for p in self.procs)

    def close(self) -> None:
        for p in self.procs:  # all at once: each worker takes a few seconds to shut down
            p.terminate()
        for p in reversed(self.procs):
            p.stop()


@pytest.fixture
def make_service(tmp_path) -> Iterator:
    services: list[Service] = []

    def make(**settings: str) -> Service:
        data = tmp_path / f"data{len(services)}"
        data.mkdir()
        svc = Service(tmp_path, service_env(data, **settings))
        services.append(svc)
        return svc

    yield make
    for svc in services:
        svc.close()


def wait_job(
    client: httpx.Client,
    job_id: str,
    *,
    until=lambda j: j["status"] in ("succeeded", "failed", "cancelled"),
    timeout: float = 120.0,
    service: Service | None = None,
) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        job = client.get(f"/jobs/{job_id}").raise_for_status().json()
        if until(job):
            return job
        if time.monotonic() > deadline:
            logs = service.logs() if service else ""
            raise AssertionError(f"job {job_id} still {job['status']} after {timeout:.0f} s: {job}\n{logs}")
        time.sleep(0.2)


def migration_head() -> str:
    """The newest revision of migrations/versions (what ``atcbias db upgrade`` must reach)."""
    from alembic.script import ScriptDirectory

    from atcbias.db.migrate import alembic_config

    head = ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head()
    assert head is not None
    return head

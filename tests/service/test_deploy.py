"""Deployment checks: the product installed exactly as the image installs it, run as docker-compose runs it.

``test_installed_product_serves_a_job`` (``service``): a fresh virtual environment gets ``requirements.lock``
and then the product as a wheel without dependencies, from a copy of just what the Dockerfile copies (so a
package missing from the Dockerfile or from pyproject's dependencies fails here, as it would in the image). The
environment with the locked dependencies is cached under ``.venv-deploy/<hash of the lock file>``; the product
is installed again on every run. Then, from a directory outside the repository and without ``PYTHONPATH``:
``atcbias db upgrade`` on a fresh PostgreSQL database, ``atcbias keys create``, ``atcbias api`` and two
``atcbias worker`` processes on Redis (a database number of their own), one upload -> job -> report over HTTP.

``test_compose_file_*``: docker-compose.yml's services, their commands (valid ``atcbias`` command lines) and
every ``ATCBIAS_*`` variable they set (a field of :class:`atcbias.settings.Settings`).
"""

from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml
from typer.testing import CliRunner

from atcbias.settings import Settings
from tests.service.conftest import PG_ADMIN_URL, Proc, migration_head, multipart, recording_files, wait_job

ROOT = Path(__file__).resolve().parents[2]
DEPLOY_REDIS_URL = os.environ.get("ATCBIAS_TEST_DEPLOY_REDIS_URL", "redis://127.0.0.1:6379/13")
"""Redis of the deployment test: another database number than the other service tests (14)."""
IMAGE_SOURCE = "/tmp/src"
"""Where the Dockerfile copies the product's sources before installing them."""


# --------------------------------------------------------------------------------------------------
# The image's install, reproduced
# --------------------------------------------------------------------------------------------------


def dockerfile_instructions() -> list[tuple[str, str]]:
    """``(INSTRUCTION, arguments)`` of the Dockerfile, continuation lines joined."""
    out: list[tuple[str, str]] = []
    pending = ""
    for line in (ROOT / "Dockerfile").read_text().splitlines():
        if not pending and (not line.strip() or line.lstrip().startswith("#")):
            continue
        pending += line.rstrip("\\").strip() + " "
        if not line.rstrip().endswith("\\"):
            word, _, rest = pending.strip().partition(" ")
            out.append((word.upper(), rest.strip()))
            pending = ""
    return out


def image_sources() -> list[tuple[Path, str]]:
    """``(repository path, path below IMAGE_SOURCE)`` of every ``COPY`` into the image's source directory."""
    copies = []
    for word, args in dockerfile_instructions():
        if word != "COPY":
            continue
        *sources, dest = shlex.split(args)
        if not dest.startswith(IMAGE_SOURCE):
            continue
        below = dest[len(IMAGE_SOURCE) :].strip("/")
        for src in sources:
            target = f"{below}/{Path(src).name}" if dest.endswith("/") or len(sources) > 1 else below
            copies.append((ROOT / src, target.strip("/")))
    return copies


def test_the_dockerfile_installs_the_lock_and_then_the_product_without_dependencies():
    runs = [args for word, args in dockerfile_instructions() if word == "RUN"]
    assert any(r.startswith("pip install -r requirements.lock") for r in runs), runs
    assert any(r.startswith(f"pip install --no-deps {IMAGE_SOURCE}") for r in runs), runs
    copied = {target.split("/")[0] for _, target in image_sources()}
    packages = {p.name for p in ROOT.iterdir() if (p / "__init__.py").is_file() and p.name not in ("tests", "bench")}
    assert packages <= copied, f"packages the image does not copy: {sorted(packages - copied)}"


def _lock_hash() -> str:
    return hashlib.sha256((ROOT / "requirements.lock").read_bytes()).hexdigest()[:16]


def _run(args: list[str], **kw: Any) -> subprocess.CompletedProcess[str]:
    result = subprocess.run(args, capture_output=True, text=True, **kw)
    assert result.returncode == 0, f"{' '.join(map(str, args))} failed:\n{result.stdout}\n{result.stderr}"
    return result


def clean_env(**extra: str) -> dict[str, str]:
    """The environment without the checkout on the path and without any ATCBIAS_* setting of the caller."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ATCBIAS_", "PYTHON", "VIRTUAL_ENV"))}
    env["PATH"] = os.pathsep.join(
        p for p in env.get("PATH", "").split(os.pathsep) if not p.startswith(str(ROOT)) and ".venv" not in p
    )
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def deploy_venv(tmp_path_factory) -> Path:
    """A virtual environment with requirements.lock (cached per lock file) and the product installed as a wheel
    from a copy of what the Dockerfile copies; returns its ``bin`` directory."""
    venv = ROOT / ".venv-deploy" / _lock_hash()
    done = venv / ".locked-dependencies-installed"
    if not done.exists():
        shutil.rmtree(venv, ignore_errors=True)
        venv.parent.mkdir(exist_ok=True)
        _run([sys.executable, "-m", "venv", str(venv)], timeout=300)
        _run(
            [str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "-r", str(ROOT / "requirements.lock")],
            timeout=1800,
            env=clean_env(),
        )
        done.touch()
    src = tmp_path_factory.mktemp("image") / "src"
    src.mkdir()
    for path, target in image_sources():
        dest = src / target
        if path.is_dir():
            shutil.copytree(path, dest, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, dest)
    _run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--no-deps", "--force-reinstall", str(src)],
        timeout=600,
        env=clean_env(),
    )
    return venv / "bin"


@pytest.fixture
def fresh_pg_database() -> Iterator[str]:
    """The URL of a new, empty PostgreSQL database (dropped afterwards)."""
    from sqlalchemy import create_engine, text

    from atcbias.db.engine import normalize_url

    admin = create_engine(normalize_url(PG_ADMIN_URL), isolation_level="AUTOCOMMIT")
    name = f"atcbias_deploy_{uuid.uuid4().hex[:12]}"
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
    except Exception as exc:
        admin.dispose()
        if os.environ.get("CI"):
            pytest.fail(f"PostgreSQL at {PG_ADMIN_URL} is not reachable ({exc!r}); CI must not skip this")
        pytest.skip(f"PostgreSQL at {PG_ADMIN_URL} is not reachable ({exc!r})")
    try:
        yield normalize_url(PG_ADMIN_URL).rsplit("/", 1)[0] + f"/{name}"
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


@pytest.fixture
def deploy_redis() -> Iterator[tuple[str, str]]:
    """``(redis url, queue name)``; the queue's keys are removed afterwards."""
    import redis

    client = redis.Redis.from_url(DEPLOY_REDIS_URL, socket_connect_timeout=3)
    try:
        client.ping()
    except Exception as exc:
        client.close()
        if os.environ.get("CI"):
            pytest.fail(f"Redis at {DEPLOY_REDIS_URL} is not reachable ({exc!r}); CI must not skip this")
        pytest.skip(f"Redis at {DEPLOY_REDIS_URL} is not reachable ({exc!r})")
    queue = f"atcbias-deploy-{uuid.uuid4().hex[:10]}"
    try:
        yield DEPLOY_REDIS_URL, queue
    finally:
        for key in client.scan_iter(match=f"*{queue}*"):
            client.delete(key)
        for tag, payload in client.hgetall("unacked").items():
            if queue.encode() in payload:
                client.hdel("unacked", tag)
                client.zrem("unacked_index", tag)
        client.close()


@pytest.mark.service
def test_installed_product_serves_a_job(deploy_venv, fresh_pg_database, deploy_redis, small_dir, tmp_path):
    from cli.commands.service import free_port, wait_healthy

    redis_url, queue = deploy_redis
    run_dir = tmp_path / "run"  # outside the repository: only the installed product is importable
    run_dir.mkdir()
    env = clean_env(
        ATCBIAS_DATABASE_URL=fresh_pg_database,
        ATCBIAS_BROKER_URL=redis_url,
        ATCBIAS_RESULT_BACKEND=redis_url,
        ATCBIAS_DATA_DIR=str(tmp_path / "data"),
        ATCBIAS_STORAGE_URL=str(tmp_path / "storage"),
        ATCBIAS_QUEUE=queue,
        ATCBIAS_CHUNKS="4",
        ATCBIAS_AUTO_MIGRATE="false",
        ATCBIAS_LOG_LEVEL="info",
    )
    atcbias = str(deploy_venv / "atcbias")

    where = _run(
        [
            str(deploy_venv / "python"),
            "-c",
            "import api, atcbias, cli, estimator, migrations, worker; "
            "print('\\n'.join(m.__file__ for m in (api, atcbias, cli, estimator, migrations, worker)))",
        ],
        cwd=run_dir,
        env=env,
    ).stdout.split()
    site = str(deploy_venv.parent / "lib")
    assert all(path.startswith(site) for path in where), where

    assert f"revision {migration_head()}" in _run([atcbias, "db", "upgrade"], cwd=run_dir, env=env, timeout=300).stdout
    key = _run([atcbias, "keys", "create", "deploy"], cwd=run_dir, env=env, timeout=120).stdout.splitlines()[-1]

    port = free_port()
    procs = [
        Proc([atcbias, "api", "--port", str(port)], env, tmp_path / "api.log"),
        Proc([atcbias, "worker"], env, tmp_path / "worker1.log"),
        Proc([atcbias, "worker"], env, tmp_path / "worker2.log"),
    ]
    base = f"http://127.0.0.1:{port}"
    try:
        try:
            wait_healthy(base, procs[0].popen, timeout=120)
        except RuntimeError as exc:
            raise AssertionError(f"{exc}\n{procs[0].tail()}") from exc
        health = httpx.get(f"{base}/healthz", timeout=10).json()
        assert {k: health[k] for k in ("database", "broker", "storage")} == {
            "database": "ok",
            "broker": "ok",
            "storage": "ok",
        }
        assert health["workers"] == "idle" and health["oldest_queued_s"] is None  # no job yet
        with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}, timeout=120) as client:
            r = client.post("/recordings", files=multipart(*recording_files(small_dir)))
            assert r.status_code == 201, r.text
            rec = r.json()
            r = client.post("/jobs", json={"recording_id": rec["id"], "options": {"iterations": 2}})
            assert r.status_code == 202, r.text
            done = wait_job(client, r.json()["id"], timeout=300)
            logs = "\n".join(f"--- {p.log.name}\n{p.tail()}" for p in procs)
            assert done["status"] == "succeeded", (done, logs)
            report = client.get(f"/jobs/{done['id']}/report").raise_for_status().json()
            csv_rows = client.get(f"/jobs/{done['id']}/sensors", params={"format": "csv"}).raise_for_status().text
        assert {s["sensor"] for s in report["sensors"]} == set(rec["sensors"])
        assert all(s["range_bias_m"]["sigma"] > 0 for s in report["sensors"] if "range_bias_m" in s)
        assert len(csv_rows.splitlines()) == len(report["sensors"]) + 1
        assert all(p.popen.poll() is None for p in procs), "a service process exited"
    finally:
        for p in procs:
            p.terminate()
        for p in reversed(procs):
            p.stop()


# --------------------------------------------------------------------------------------------------
# docker-compose.yml
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_compose_file_has_the_services_with_their_commands(compose):
    services = compose["services"]
    assert set(services) == {"postgres", "redis", "migrate", "api", "worker"}
    assert services["migrate"]["command"] == ["atcbias", "db", "upgrade"]
    assert services["api"]["command"][:2] == ["atcbias", "api"]
    assert services["worker"]["command"] == ["atcbias", "worker"]
    for name in ("migrate", "api", "worker"):
        assert services[name]["build"] == "." and (ROOT / "Dockerfile").is_file()
        for dependency in services[name].get("depends_on", {}):
            assert dependency in services, (name, dependency)
    assert services["api"]["depends_on"]["migrate"]["condition"] == "service_completed_successfully"
    # the worker's healthcheck pings the node name that `atcbias worker` gives itself (PID 1 in the container)
    assert "-d atcbias-1@$$HOSTNAME" in " ".join(services["worker"]["healthcheck"]["test"])
    assert 'f"atcbias-{os.getpid()}@%h"' in (ROOT / "cli" / "commands" / "service.py").read_text()


def test_compose_commands_are_valid_command_lines(compose):
    from cli.main import app

    for name in ("migrate", "api", "worker"):
        command = compose["services"][name]["command"]
        assert command[0] == "atcbias"
        result = CliRunner().invoke(app, [*command[1:], "--help"])
        assert result.exit_code == 0, (name, result.output)


def test_compose_sets_only_settings_that_exist(compose):
    known = {f"ATCBIAS_{name.upper()}" for name in Settings.model_fields}
    for name, service in compose["services"].items():
        env = service.get("environment") or {}
        names = {k for k in env if k.startswith("ATCBIAS_")}
        assert names <= known, (name, sorted(names - known))
    shared = compose["x-atcbias-env"]
    assert {"ATCBIAS_DATABASE_URL", "ATCBIAS_BROKER_URL", "ATCBIAS_RESULT_BACKEND"} <= set(shared)
    assert shared["ATCBIAS_AUTO_MIGRATE"] == "false"  # the migrate service applies the migrations once

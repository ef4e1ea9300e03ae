"""The harness of :mod:`bench.hostile_probes`: processes as /proc shows them (peak memory of the API and of its
upload parser), the inputs (simulated recordings, decompression bombs built by streaming, hand-made CSV cells
and multipart bodies) and a fresh embedded service (``atcbias serve`` with its own data folder and API keys),
stopped with everything it started."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from atcbias.procs import alive, children, vm_kib
from cli.commands.service import free_port
from cli.commands.service import wait_healthy as service_wait_healthy

ROOT = Path(__file__).resolve().parents[1]
"""The repository root: the working directory of every ``python -m cli.main`` started here."""
MIB = 1024 * 1024
SAMPLE_S = 0.05
"""Memory sampling interval during a bomb upload."""
JOB_TIMEOUT_S = 300.0
TERMINAL = ("succeeded", "failed", "cancelled")
HEALTH_WORDS = {"ok", "down", "idle", "none"}
"""The words of /healthz (``none``: no worker alive, nothing waiting)."""

# --------------------------------------------------------------------------------------------------
# Processes (Linux /proc)


def descendants(pid: int) -> list[int]:
    """Every living descendant of ``pid``, parents before their children."""
    out, todo = [], [pid]
    while todo:
        for child in sorted(children(todo.pop())):
            out.append(child)
            todo.append(child)
    return out


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


class PeakSampler:
    """Samples, every :data:`SAMPLE_S`, the VmRSS of the API process and the VmHWM of its upload parser
    children (``python -m api.parse_upload``); keeps the peaks (KiB)."""

    def __init__(self, api_pid: int) -> None:
        self.api_pid = api_pid
        self.api_peak = vm_kib(api_pid, "VmRSS")
        self.parser_peak = 0
        self.parsers: set[int] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rss-sampler", daemon=True)

    def _run(self) -> None:
        while True:
            self.api_peak = max(self.api_peak, vm_kib(self.api_pid, "VmRSS"))
            for child in children(self.api_pid):
                if "api.parse_upload" in cmdline(child):
                    self.parsers.add(child)
                    self.parser_peak = max(self.parser_peak, vm_kib(child, "VmHWM"))
            if self._stop.wait(SAMPLE_S):
                return

    def __enter__(self) -> PeakSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


# --------------------------------------------------------------------------------------------------
# Inputs: the simulated recordings and the bombs


def simulate(out: Path, fmt: str) -> Path:
    """``atcbias simulate out --preset small --seed 1 --format fmt``."""
    subprocess.run(
        [sys.executable, "-m", "cli.main", "simulate", str(out), "--preset", "small", "--seed", "1", "--format", fmt],
        cwd=ROOT,
        check=True,
        capture_output=True,
    )
    return out


def _deflate_repeated(path: Path, head: bytes, unit: bytes, target: int) -> int:
    """Write ``head`` then ``unit`` repeated to ``target`` octets as one gzip stream, piece by piece; returns the
    expanded size."""
    comp = zlib.compressobj(9, zlib.DEFLATED, 31)
    total = len(head)
    with open(path, "wb") as fh:
        fh.write(comp.compress(head))
        while total < target:
            fh.write(comp.compress(unit))
            total += len(unit)
        fh.write(comp.flush())
    return total


@dataclass
class Bomb:
    """One decompression bomb on disk and the name it is uploaded under."""

    label: str
    path: Path
    upload_name: str
    expanded: int


def make_bombs(radar_csv: Path, out: Path, target: int) -> list[Bomb]:
    """The three bombs (module docstring), each expanding to about ``target`` octets."""
    out.mkdir(parents=True, exist_ok=True)
    lines = radar_csv.read_bytes().splitlines(keepends=True)
    header, block = lines[0], b"".join(lines[1:201])
    rows_unit = block * max(1, MIB // len(block))  # whole rows, ~1 MiB
    bombs = [
        Bomb("rows.csv.gz", out / "rows.csv.gz", "radar.csv.gz", 0),
        Bomb("zeros.csv.gz", out / "zeros.csv.gz", "radar.csv.gz", 0),
        Bomb("zeros.ast.gz", out / "zeros.ast.gz", "radar.ast.gz", 0),
    ]
    bombs[0].expanded = _deflate_repeated(bombs[0].path, header, rows_unit, target)
    bombs[1].expanded = _deflate_repeated(bombs[1].path, header, b"0" * MIB, target)
    bombs[2].expanded = _deflate_repeated(bombs[2].path, b"", b"\0" * MIB, target)
    return bombs


def radar_with(radar: str, row: int = 5, **cells: str) -> bytes:
    """``radar`` (CSV text) with the cells of data row ``row`` replaced."""
    lines = radar.splitlines()
    names = lines[0].split(",")
    values = lines[row].split(",")
    for name, value in cells.items():
        values[names.index(name)] = value
    lines[row] = ",".join(values)
    return ("\n".join(lines) + "\n").encode()


def radar_with_labels(radar: str, labels: tuple[str, ...]) -> tuple[bytes, dict[str, str]]:
    """``radar`` with its first track labels renamed to ``labels``; returns the CSV and ``{old: new}``."""
    lines = radar.splitlines()
    col = lines[0].split(",").index("track")
    rows = [line.split(",") for line in lines[1:]]
    seen = sorted({r[col] for r in rows if r[col]})
    renamed = dict(zip(seen, labels, strict=False))
    for r in rows:
        r[col] = renamed.get(r[col], r[col])
    return ("\n".join([lines[0], *(",".join(r) for r in rows)]) + "\n").encode(), renamed


def raw_multipart(sensors: bytes, data: bytes, disposition: bytes) -> tuple[bytes, str]:
    """A multipart body written by hand (sensors.json, then one file part with ``disposition``)."""
    boundary = "hostile-probe-boundary"
    body = (
        f'--{boundary}\r\nContent-Disposition: form-data; name="sensors"; filename="sensors.json"\r\n'
        "Content-Type: application/json\r\n\r\n"
    ).encode() + sensors
    body += f"\r\n--{boundary}\r\n".encode() + b"Content-Disposition: " + disposition + b"\r\n"
    body += b"Content-Type: text/csv\r\n\r\n" + data + f"\r\n--{boundary}--\r\n".encode()
    return body, f"multipart/form-data; boundary={boundary}"


# --------------------------------------------------------------------------------------------------
# The service


def service_env(data: Path) -> dict[str, str]:
    """The caller's environment without its ``ATCBIAS_*`` settings, with the bench's data folder."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ATCBIAS_")}
    env.update({"ATCBIAS_DATA_DIR": str(data), "ATCBIAS_LOG_LEVEL": "warning"})
    return env


@dataclass
class Service:
    """A running ``atcbias serve`` of the bench."""

    proc: subprocess.Popen
    base: str
    port: int
    data: Path
    env: dict[str, str]
    log: Path
    seen: set[int] = field(default_factory=set)
    """Every descendant process seen (so that none outlives the bench)."""

    @property
    def pid(self) -> int:
        return self.proc.pid

    def workers(self) -> list[int]:
        """The embedded worker process(es): children of ``serve`` running ``cli.main worker``."""
        found = [p for p in children(self.pid) if "cli.main worker" in cmdline(p)]
        self.seen.update(found)
        return found

    def pool(self) -> list[int]:
        """The worker's pool processes (children of the worker)."""
        found = [p for w in self.workers() for p in children(w)]
        self.seen.update(found)
        return found

    def key(self, name: str) -> str:
        """``atcbias keys create name`` against the service's data folder: the key (last line)."""
        out = subprocess.run(
            [sys.executable, "-m", "cli.main", "keys", "create", name],
            cwd=ROOT,
            env=self.env,
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        return out.strip().splitlines()[-1].strip()

    def last_exception(self) -> str:
        """The last ``SomeError: message`` line of the service log (what a 500 hides from the client)."""
        time.sleep(0.2)  # let the log line land
        for line in reversed(self.tail(400).splitlines()):
            head = line.split(":", 1)[0]
            if ":" in line and head.isidentifier() and head.endswith(("Error", "Exception")):
                return line.strip()[:150]
        return "no exception line"

    def tail(self, lines: int = 30) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


def wait_healthy(svc: Service, timeout: float = 120.0) -> None:
    """Until ``/healthz`` answers 200 (the CLI's own wait), the service's log tail in the error otherwise."""
    try:
        service_wait_healthy(svc.base, svc.proc, timeout)
    except RuntimeError as exc:
        raise RuntimeError(f"{exc}\n{svc.tail()}") from None


def stop_service(svc: Service) -> None:
    """SIGTERM to ``serve`` (it stops its worker), then SIGKILL to whatever of it is left, by PID."""
    svc.seen.update(descendants(svc.pid))
    if svc.proc.poll() is None:
        svc.proc.send_signal(signal.SIGTERM)
        try:
            svc.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            svc.proc.kill()
            svc.proc.wait(timeout=10)
    deadline = time.monotonic() + 10
    left = [p for p in svc.seen if alive(p)]
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        left = [p for p in left if alive(p)]
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@contextmanager
def embedded_service(work: Path) -> Iterator[Service]:
    """``atcbias serve`` on a free port with ``work/data`` as ATCBIAS_DATA_DIR, stopped on leaving."""
    data = work / "data"
    data.mkdir(parents=True, exist_ok=True)
    env = service_env(data)
    port = free_port()
    log = work / "serve.log"
    with open(log, "ab") as fh:
        proc = subprocess.Popen(
            [sys.executable, "-m", "cli.main", "serve", "--port", str(port)],
            cwd=ROOT,
            env=env,
            stdout=fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    svc = Service(proc=proc, base=f"http://127.0.0.1:{port}", port=port, data=data, env=env, log=log)
    try:
        wait_healthy(svc)
        yield svc
    finally:
        stop_service(svc)


@dataclass
class Probe:
    """One request (or fault) and how its answer compares with the contract."""

    group: str
    name: str
    status: int
    allowed: bool
    code: str
    note: str = ""


def health_words(r: httpx.Response, svc: Service) -> str | None:
    """None when a /healthz body holds status words only: ``ok``/``down``/``idle``, null, or numbers (ages,
    counts) that are neither under a host/port/pid key nor the port or a PID of the service."""
    try:
        body = r.json()
    except ValueError:
        return f"not JSON: {r.text[:80]}"
    if not isinstance(body, dict):
        return f"not an object: {r.text[:80]}"
    if "error" in body:
        body = (body["error"] or {}).get("details") or {}
    ours = {svc.port, svc.pid, *svc.seen}

    def fine(key: str, value: object) -> bool:
        if value is None or value in HEALTH_WORDS:
            return True
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        return number and value not in ours and not any(w in key for w in ("host", "port", "pid", "addr"))

    odd = {k: v for k, v in body.items() if not fine(k, v)}
    leaks = [
        w
        for w in ("127.0.0.1", "localhost", f":{svc.port}", str(svc.data), "sqlite", "Error", "Traceback")
        if w in r.text
    ]
    if odd or leaks:
        return f"not status words only: {odd} leaks={leaks}"
    return None

"""Acceptance benchmark of the service's hostile-input and fault handling: hostile requests and process kills
against a fresh embedded service, every answer held against the API contract. The harness (processes, inputs,
the service) is :mod:`bench.hostile_harness`, the fault part :mod:`bench.hostile_faults`.

Run from the repository root::

    python -m bench.hostile_probes [--quick] [--json out.json] [--workdir DIR] [--keep]

What it does, all by itself and on this machine only:

1. simulates the ``small`` scenario (``atcbias simulate DIR --preset small --seed 1``, once as CSV and once
   with ``--format asterix``) and builds three decompression bombs in a streaming way (the bench never holds
   more than a few MB): ``radar.csv.gz`` of valid-looking rows (one 200-row block of the simulation repeated:
   the times go back at every block), ``radar.csv.gz`` of ASCII zeros after the header (one single line) and
   ``radar.ast.gz`` of NUL octets, each expanding to ~1 GiB (``--quick``: ~100 MiB);
2. starts ``atcbias serve`` (API + one supervised worker, SQLite, SQL broker transport, local storage) on a
   free port with a temporary ``ATCBIAS_DATA_DIR`` (every other ``ATCBIAS_*`` variable of the caller is
   dropped: the service runs on its defaults), creates two API keys with ``atcbias keys create`` and waits
   for ``/healthz``;
3. runs the probe groups below, then stops the service and everything it started (also on errors or
   Ctrl-C) and removes the temporary directory (unless ``--keep``).

Probe groups (``group`` column of the table):

- ``radar-cells``: impossible values in one cell of an uploaded ``radar.csv`` (``range_m`` 1e12, 1e308,
  1e400, NaN, negative; ``time`` ±1e300; ``flight_level`` 1e308; ``azimuth_deg`` 400): 422 naming the file;
- ``sensors``: hostile ``sensors.json`` (nested 200k deep, a 5,000-digit integer, ``date`` 9999-12-31 and
  0001-01-01, 8 MiB, documents that are not an object): 422 (413 for the size);
- ``options``: ``POST /jobs`` bodies sent as raw JSON bytes with NaN, ±Infinity, 1e400, an unknown option,
  wrong types: 422 with a body that is strict JSON;
- ``pagination``: ``?offset=2**63``, negative, huge ``limit``: 422;
- ``ids``: ids with NUL octets and path traversal strings in paths, bodies and file names: 404/422 (400/201
  for a file name, which must not escape the storage folder);
- ``filenames``: ``Łódź.csv`` as raw UTF-8 and as RFC 5987 ``filename*``: 201 with the name kept;
- ``tenant``: the second key reads, deletes, cancels and starts jobs on the first key's recording and job: 404
  each time, and the first key still has them;
- ``healthz``: anonymous ``/healthz`` gives status words only (no host, port, path or exception text);
- ``csv``: a track label ``=1+2`` (and ``@SUM(A1)``, ``-2+3``) in the upload comes back neutralised
  (``'=1+2``) in the CSV of the finished job's corrected radar table and of its targets;
- ``bombs``: each bomb uploaded (streamed from disk) while the API process's memory is sampled: 413/422
  naming the file, the staging folder empty afterwards;
- ``faults``: ``kill -9`` of the embedded worker's pool process during a job (the job must still succeed,
  and a job submitted right after must succeed); then pool processes killed six times as soon as they appear
  (whichever worker forked them, during a job: the job ends succeeded, or failed with ``worker_lost``), a new
  job must succeed and ``/healthz`` must say 200 with status words.

Reading the output: one line per probe while it runs, then the table ``group | name | status | allowed |
code | note``. ``status`` is the HTTP status (``0``: no answer at all, e.g. a connection reset); ``allowed`` is
``yes`` when the status is one the contract allows for that request *and* the probe's own check held (the
note says what failed otherwise); ``code`` is the ``error.code`` of the answer (faults: the job's final state
and error code). 5xx is never allowed (a 503 only where a dependency is really down, which no probe here
arranges).

Machine figures of the summary (and of ``--json``, key ``summary``):

- ``probes``, ``5xx`` (must be 0), ``no_answer`` (must be 0), ``disallowed`` (must be 0), ``failed`` (names);
- ``api_baseline_mib``: VmRSS of the API process (the ``serve`` process itself: uvicorn runs in it) before
  the first bomb; per bomb ``api_peak_mib`` (highest VmRSS sampled every 50 ms during the upload),
  ``api_growth_mib`` (peak minus that upload's own baseline: the issue asks that a 1 GiB expansion does not
  grow it by 1 GiB), ``parser_peak_mib`` (highest VmHWM of a child of the API process running
  ``api.parse_upload``, the memory-bounded parser: 0 when the pre-check refused the file before parsing),
  ``upload_s``, ``compressed_mib`` and ``expanded_mib``;
- ``pool_kill``: ``killed_job_s`` (kill → the killed job succeeded), ``next_job_s`` (submitted right after the
  kill → succeeded); ``repeated_kills``: ``kills`` and ``workers`` (pool processes killed, and how many worker
  processes they belonged to: a worker forks a new pool process at once when one dies, even while the
  supervisor stops it, so several kills may hit one worker), ``kill_span_s``, ``killed_job_outcome``,
  ``new_job_s`` (submitted right after the last kill → succeeded), ``healthz`` (status and body afterwards:
  the workers word must be ``ok`` or ``idle``).

Between probes the client reconnects after a 5xx or a missing answer: uvicorn closes the connection after an
unexpected error, and the next probe would otherwise fail on the dead kept-alive connection.

Exit status: 0 when every probe was allowed, 1 when any answer was a 5xx, missing or disallowed, 2 when the
bench itself could not run (simulation, service start-up).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import httpx

from bench.hostile_harness import (
    JOB_TIMEOUT_S,
    TERMINAL,
    Probe,
    health_words,
    Bomb,
    embedded_service,
    make_bombs,
    MIB,
    PeakSampler,
    radar_with,
    radar_with_labels,
    raw_multipart,
    Service,
    simulate,
    vm_kib,
)
from atcbias.csv_safety import safe_cell
from bench.hostile_faults import fault_pool_kill, fault_repeated_kills

FULL_BOMB = 1024 * MIB
QUICK_BOMB = 100 * MIB
FORMULAS = ("=1+2", "@SUM(A1)", "-2+3")
"""Track labels a spreadsheet would run as formulas."""


# --------------------------------------------------------------------------------------------------
# Probes


def error_code(r: httpx.Response) -> str:
    try:
        body = r.json()
    except ValueError:
        return "-" if r.status_code < 400 else "(not JSON)"
    if isinstance(body, dict) and isinstance(body.get("error"), dict):
        return str(body["error"].get("code"))
    return "-"


def error_text(r: httpx.Response) -> str:
    """Message and details of an error answer, as one string (for checks that it names something)."""
    try:
        err = r.json().get("error") or {}
    except (ValueError, AttributeError):
        return r.text[:2000]
    return f"{err.get('message', '')} {json.dumps(err.get('details', {}), default=str)}"


def strict_json(r: httpx.Response) -> bool:
    """True when the body parses as JSON without NaN/Infinity."""

    def refuse(const: str) -> None:
        raise ValueError(const)

    try:
        json.loads(r.text, parse_constant=refuse)
    except ValueError:
        return False
    return True


class Prober:
    """Sends the probes and records them (:class:`Probe`)."""

    def __init__(self, svc: Service, key: str, key2: str) -> None:
        self.svc = svc
        self.key = key
        self.key2 = key2
        self.h = {"Authorization": f"Bearer {key}"}
        self.h2 = {"Authorization": f"Bearer {key2}"}
        self.c = httpx.Client(base_url=svc.base, timeout=900)
        self.probes: list[Probe] = []

    def close(self) -> None:
        self.c.close()

    def reconnect(self) -> None:
        """A fresh client: the server closes the connection after an unexpected error (a 500), and the next
        probe must not fail for that on a kept-alive connection."""
        self.c.close()
        self.c = httpx.Client(base_url=self.svc.base, timeout=900)

    def add(self, probe: Probe) -> Probe:
        probe.note = " ".join(probe.note.split())  # one line
        self.probes.append(probe)
        mark = "ok " if probe.allowed else "BAD"
        print(f"{mark} {probe.status:>3} {probe.group:<11} {probe.name:<48} {probe.code:<22} {probe.note}"[:230])
        sys.stdout.flush()
        return probe

    def send(
        self,
        group: str,
        name: str,
        allowed: set[int],
        method: str,
        url: str,
        check: Callable[[httpx.Response], str | None] | None = None,
        **kwargs: Any,
    ) -> httpx.Response | None:
        """One request; ``check(response)`` returns None when the answer is right, else what is wrong."""
        try:
            r = self.c.request(method, url, **kwargs)
        except httpx.TransportError as exc:
            self.add(Probe(group, name, 0, False, "no answer", f"{type(exc).__name__}: {exc}"[:200]))
            self.reconnect()
            return None
        problem = None
        if r.status_code in allowed and check is not None:
            problem = check(r)
        ok = r.status_code in allowed and problem is None and r.status_code < 500
        note = problem or ("" if r.status_code in allowed else f"allowed {sorted(allowed)}: {error_text(r)[:100]}")
        if r.status_code >= 500:
            self.reconnect()
            note = f"{note}; log: {self.svc.last_exception()}"
        self.add(Probe(group, name, r.status_code, ok, error_code(r), note))
        return r

    def upload(
        self, group: str, name: str, allowed: set[int], files: list[tuple], sensors: bytes, headers=None, check=None
    ) -> httpx.Response | None:
        parts = [("sensors", ("sensors.json", sensors, "application/json"))] + [("files", f) for f in files]
        return self.send(group, name, allowed, "POST", "/recordings", check, files=parts, headers=headers or self.h)

    def raw_upload(
        self, group: str, name: str, allowed: set[int], sensors: bytes, data: bytes, disposition: bytes, check=None
    ) -> httpx.Response | None:
        """An upload whose file part has the ``Content-Disposition`` value ``disposition``, written by hand."""
        body, ctype = raw_multipart(sensors, data, disposition)
        headers = {**self.h, "Content-Type": ctype}
        return self.send(group, name, allowed, "POST", "/recordings", check, content=body, headers=headers)

    def wait_job(self, job_id: str, timeout: float = JOB_TIMEOUT_S) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while True:
            job = self.c.get(f"/jobs/{job_id}", headers=self.h).json()
            if job["status"] in TERMINAL or time.monotonic() > deadline:
                return job
            time.sleep(0.2)

    def start_job(self, recording_id: str, iterations: int) -> str:
        r = self.c.post(
            "/jobs", json={"recording_id": recording_id, "options": {"iterations": iterations}}, headers=self.h
        )
        if r.status_code != 202:
            raise RuntimeError(f"POST /jobs answered {r.status_code}: {r.text[:300]}")
        return r.json()["id"]


def names_file(name: str) -> Callable[[httpx.Response], str | None]:
    def check(r: httpx.Response) -> str | None:
        return None if name in error_text(r) else f"the answer does not name {name}: {error_text(r)[:120]}"

    return check


# --------------------------------------------------------------------------------------------------
# Probe groups


def probe_radar_cells(p: Prober, radar: str, sensors: bytes) -> None:
    cells = [
        ("range_m", "1e12"),
        ("range_m", "1e308"),
        ("range_m", "1e400"),
        ("range_m", "NaN"),
        ("range_m", "-5"),
        ("time", "1e300"),
        ("time", "-1e300"),
        ("flight_level", "1e308"),
        ("azimuth_deg", "400"),
    ]
    for column, value in cells:
        data = radar_with(radar, **{column: value})
        p.upload(
            "radar-cells",
            f"{column}={value}",
            {422},
            [("radar.csv", data, "text/csv")],
            sensors,
            check=names_file("radar.csv"),
        )


def probe_sensors(p: Prober, radar: bytes, sensors: bytes) -> None:
    files = [("radar.csv", radar, "text/csv")]

    def with_field(key: str, value: str) -> bytes:
        d = json.loads(sensors)
        d[key] = "@@VALUE@@"
        return json.dumps(d).replace('"@@VALUE@@"', value).encode()

    first_alt = json.loads(sensors)
    first_alt["sensors"][0]["alt_m"] = "@@VALUE@@"
    big_int = json.dumps(first_alt).replace('"@@VALUE@@"', "9" * 5000).encode()
    cases: list[tuple[str, bytes, set[int]]] = [
        ("nested 200k deep", b'{"a": ' + b"[" * 200_000 + b"]" * 200_000 + b"}", {413, 422}),
        ("nested 100k objects", b'{"a": ' * 100_000 + b"1" + b"}" * 100_000, {413, 422}),
        ("5000-digit integer", big_int, {422}),
        ("date 9999-12-31", with_field("date", '"9999-12-31"'), {422}),
        ("date 0001-01-01", with_field("date", '"0001-01-01"'), {422}),
        ("8 MiB file", b'{"x": "' + b"a" * (8 * MIB) + b'"}', {413, 422}),
        ("array, not an object", b"[1, 2, 3]", {422}),
        ("string, not an object", b'"sensors"', {422}),
        ("null document", b"null", {422}),
        ("not UTF-8", b"\xff\xfe\x00{", {422}),
    ]
    for name, body, allowed in cases:
        p.upload("sensors", name, allowed, files, body, check=names_file("sensors.json"))


def probe_options(p: Prober, recording_id: str) -> None:
    headers = {**p.h, "Content-Type": "application/json"}
    raw_options = [
        ("sigma NaN", '{"transponder_delay_sigma_m": NaN}'),
        ("sigma Infinity", '{"transponder_delay_sigma_m": Infinity}'),
        ("sigma -Infinity", '{"transponder_delay_sigma_m": -Infinity}'),
        ("sigma 1e400", '{"transponder_delay_sigma_m": 1e400}'),
        ("iterations 1e400", '{"iterations": 1e400}'),
        ("iterations 5000 digits", '{"iterations": ' + "9" * 5000 + "}"),
        ("NaN nested in unknown", '{"nested": {"deep": [1, NaN]}}'),
        ("unknown option", '{"no_such_option": 1}'),
        ("iterations as string", '{"iterations": "3"}'),
        ("iterations 2.5", '{"iterations": 2.5}'),
        ("iterations true", '{"iterations": true}'),
        ("estimate_noise as string", '{"estimate_noise": "yes"}'),
        ("mode as number", '{"mode": 5}'),
        ("options as list", "[1, 2]"),
        ("options as string", '"fast"'),
    ]

    def strict(r: httpx.Response) -> str | None:
        return None if strict_json(r) else "the 422 body is not strict JSON (NaN/Infinity in it)"

    for name, raw in raw_options:
        body = f'{{"recording_id": "{recording_id}", "options": {raw}}}'.encode()
        p.send("options", name, {422}, "POST", "/jobs", strict, content=body, headers=headers)
    body = f'{{"recording_id": "{recording_id}", "options": {{"iterations": NaN}}}}'.encode()
    p.send("options", "NaN without Content-Type", {422}, "POST", "/jobs", strict, content=body, headers=p.h)
    deep = b'{"recording_id": "x", "options": {"a": ' + b"[" * 200_000 + b"]" * 200_000 + b"}}"
    p.send("options", "body nested 200k deep", {422}, "POST", "/jobs", strict, content=deep, headers=headers)
    huge = b'{"recording_id": "' + b"x" * (3 * MIB) + b'"}'
    p.send("options", "body 3 MiB", {413}, "POST", "/jobs", content=huge, headers=headers)
    p.send(
        "options", "body not UTF-8", {400, 422}, "POST", "/jobs", content=b'{"recording_id": "\xff"}', headers=headers
    )


def probe_pagination(p: Prober) -> None:
    for path in ("/recordings", "/jobs"):
        for name, params in [
            ("offset=2**63", {"offset": str(2**63)}),
            ("offset=2**64", {"offset": str(2**64)}),
            ("offset=-1", {"offset": "-1"}),
            ("offset=5000 digits", {"offset": "9" * 5000}),
            ("limit=2**63", {"limit": str(2**63)}),
            ("limit=1000000", {"limit": "1000000"}),
            ("limit=-1", {"limit": "-1"}),
        ]:
            p.send("pagination", f"GET {path}?{name}", {422}, "GET", path, params=params, headers=p.h)


def probe_ids(p: Prober, job_id: str, sensors: bytes, radar: bytes) -> None:
    for path in (
        "/jobs/a%00b",
        "/recordings/a%00b",
        "/jobs/a%00b/report",
        "/jobs/a%00b/corrected/radar",
        "/sensors/R%00A/history",
    ):
        p.send("ids", f"GET {path}", {404, 422}, "GET", path, headers=p.h)
    p.send("ids", "DELETE /recordings/a%00b", {404, 422}, "DELETE", "/recordings/a%00b", headers=p.h)
    p.send(
        "ids", "POST /jobs recording_id NUL", {404, 422}, "POST", "/jobs", json={"recording_id": "a\0b"}, headers=p.h
    )
    p.send(
        "ids", "GET /jobs?recording_id=NUL", {200, 422}, "GET", "/jobs", params={"recording_id": "a\0b"}, headers=p.h
    )
    traversal = [
        "/recordings/..%2F..%2F..%2Fetc%2Fpasswd",
        "/recordings/%2e%2e%2f%2e%2e%2fstorage",
        "/jobs/..%2F..%2Fdata%2Fatcbias.sqlite/report",
        f"/jobs/{job_id}/corrected/..%2F..%2Fsensors.json",
        "/sensors/..%2F..%2F..%2Fetc%2Fpasswd/history",
    ]
    for path in traversal:
        p.send("ids", f"GET {path}", {404, 422}, "GET", path, headers=p.h)
    p.send(
        "ids",
        "POST /jobs recording_id ../..",
        {404, 422},
        "POST",
        "/jobs",
        json={"recording_id": "../../../etc/passwd"},
        headers=p.h,
    )
    escape = "hostile-escape.csv"

    def stays_inside(r: httpx.Response) -> str | None:
        data = p.svc.data
        outside = [q for q in (data.parent, data.parent.parent, data.parent.parent.parent) if (q / escape).exists()]
        return f"a file escaped to {outside}" if outside else None

    disposition = f'form-data; name="files"; filename="../../../{escape}"'.encode()
    p.raw_upload("ids", "upload filename ../../../x.csv", {201, 400, 422}, sensors, radar, disposition, stays_inside)
    disposition = b'form-data; name="files"; filename="a\0b.csv"'
    p.raw_upload("ids", "upload filename with NUL", {201, 400, 422}, sensors, radar, disposition)


def probe_filenames(p: Prober, sensors: bytes, radar: bytes) -> None:
    def named(r: httpx.Response) -> str | None:
        names = [f.get("name") for f in r.json().get("files", [])]
        return None if names == ["Łódź.csv"] else f"file names came back as {names}"

    p.upload("filenames", "Łódź.csv (raw UTF-8, httpx)", {201}, [("Łódź.csv", radar, "text/csv")], sensors, check=named)
    disposition = b'form-data; name="files"; filename="lodz.csv"; filename*=UTF-8\'\'%C5%81%C3%B3d%C5%BA.csv'
    p.raw_upload("filenames", "filename*=UTF-8''%C5%81%C3%B3d%C5%BA.csv", {201}, sensors, radar, disposition, named)
    disposition = b'form-data; name="files"; filename="caf\xe9.csv"'
    p.raw_upload("filenames", "filename Latin-1 octet caf\\xe9.csv", {201, 400, 422}, sensors, radar, disposition)
    disposition = b"form-data; name=\"files\"; filename*=UTF-8''%C5.csv"
    p.raw_upload("filenames", "filename* not UTF-8", {400, 422}, sensors, radar, disposition)


def probe_tenant(p: Prober, recording_id: str, job_id: str) -> None:
    other = p.h2
    calls = [
        ("GET recording", "GET", f"/recordings/{recording_id}", {}),
        ("DELETE recording", "DELETE", f"/recordings/{recording_id}", {}),
        ("POST /jobs on it", "POST", "/jobs", {"json": {"recording_id": recording_id}}),
        ("GET job", "GET", f"/jobs/{job_id}", {}),
        ("GET job report", "GET", f"/jobs/{job_id}/report", {}),
        ("GET job targets", "GET", f"/jobs/{job_id}/targets", {}),
        ("GET corrected radar", "GET", f"/jobs/{job_id}/corrected/radar", {}),
        ("POST cancel job", "POST", f"/jobs/{job_id}/cancel", {}),
    ]
    for name, method, url, kw in calls:
        p.send("tenant", f"key 2: {name}", {404}, method, url, headers=other, **kw)

    def absent(r: httpx.Response) -> str | None:
        ids = [x.get("id") for x in r.json()]
        return "the first key's item is listed" if recording_id in ids or job_id in ids else None

    p.send("tenant", "key 2: GET /recordings lists none", {200}, "GET", "/recordings", absent, headers=other)
    p.send("tenant", "key 2: GET /jobs lists none", {200}, "GET", "/jobs", absent, headers=other)
    p.send("tenant", "key 1: recording still there", {200}, "GET", f"/recordings/{recording_id}", headers=p.h)
    p.send("tenant", "key 1: job still there", {200}, "GET", f"/jobs/{job_id}", headers=p.h)


def probe_healthz(p: Prober) -> None:
    p.send(
        "healthz", "anonymous /healthz: status words only", {200}, "GET", "/healthz", lambda r: health_words(r, p.svc)
    )


def neutralised(expected: tuple[str, ...]) -> Callable[[httpx.Response], str | None]:
    def check(r: httpx.Response) -> str | None:
        cells = {x for row in csv.reader(io.StringIO(r.text)) for x in row}
        raw = sorted(x for x in cells if safe_cell(x) != x)  # the contract's formula cells, as-is
        missing = [f for f in expected if "'" + f not in cells]
        if raw or missing:
            return f"formula cells as-is: {raw[:4]}; not found neutralised: {missing}"
        return None

    return check


def probe_csv(p: Prober, radar: str, sensors: bytes) -> str:
    """Upload with formula labels, run a job, check its CSV downloads; returns the job id."""
    data, renamed = radar_with_labels(radar, FORMULAS)
    r = p.upload("csv", "upload with labels =1+2, @SUM(A1), -2+3", {201}, [("radar.csv", data, "text/csv")], sensors)
    if r is None or r.status_code != 201:
        raise RuntimeError("the upload with formula labels was refused")
    job_id = p.start_job(r.json()["id"], 2)
    job = p.wait_job(job_id)
    ok = job["status"] == "succeeded"
    p.add(Probe("csv", "job on it succeeds", 200, ok, job["status"], "" if ok else str(job.get("error"))[:150]))
    check = neutralised(tuple(renamed.values()))
    downloads = [
        ("corrected radar CSV neutralised", f"/jobs/{job_id}/corrected/radar", {}, {}),
        ("corrected radar CSV (gzip) neutralised", f"/jobs/{job_id}/corrected/radar", {}, {"Accept-Encoding": "gzip"}),
        ("targets CSV neutralised", f"/jobs/{job_id}/targets", {"format": "csv"}, {}),
    ]
    for name, url, params, headers in downloads:
        p.send("csv", name, {200}, "GET", url, check, params=params, headers={**p.h, **headers})
    return job_id


def staging_files(svc: Service) -> list[Path]:
    staging = svc.data / "staging"
    return [q for q in staging.rglob("*") if q.is_file()] if staging.exists() else []


def probe_bombs(p: Prober, bombs: list[Bomb], sensors: bytes) -> dict[str, Any]:
    """Upload each bomb while sampling memory; returns the memory figures (MiB)."""
    api = p.svc.pid
    figures: dict[str, Any] = {"api_baseline_mib": round(vm_kib(api, "VmRSS") / 1024, 1), "bombs": {}}
    for bomb in bombs:
        baseline = vm_kib(api, "VmRSS")
        t0 = time.monotonic()
        with PeakSampler(api) as sampler, open(bomb.path, "rb") as fh:
            files = [
                ("sensors", ("sensors.json", sensors, "application/json")),
                ("files", (bomb.upload_name, fh, "application/gzip")),
            ]
            try:
                r: httpx.Response | None = p.c.post("/recordings", files=files, headers=p.h)
            except httpx.TransportError as exc:
                r, failure = None, f"{type(exc).__name__}: {exc}"
            time.sleep(0.3)  # one more sample after the answer
        seconds = time.monotonic() - t0
        fig = {
            "compressed_mib": round(bomb.path.stat().st_size / MIB, 1),
            "expanded_mib": round(bomb.expanded / MIB, 1),
            "api_baseline_mib": round(baseline / 1024, 1),
            "api_peak_mib": round(sampler.api_peak / 1024, 1),
            "api_growth_mib": round((sampler.api_peak - baseline) / 1024, 1),
            "parser_peak_mib": round(sampler.parser_peak / 1024, 1),
            "parser_processes": len(sampler.parsers),
            "upload_s": round(seconds, 1),
            "status": r.status_code if r is not None else 0,
        }
        figures["bombs"][bomb.label] = fig
        memo = (
            f"{fig['compressed_mib']} MiB -> {fig['expanded_mib']} MiB, {seconds:.1f} s, API "
            f"{fig['api_baseline_mib']:.0f}->{fig['api_peak_mib']:.0f} MiB, parser {fig['parser_peak_mib']:.0f} MiB"
        )
        name = f"{bomb.label} as {bomb.upload_name}"
        if r is None or r.status_code >= 500:
            p.reconnect()
        if r is None:
            p.add(Probe("bombs", name, 0, False, "no answer", f"{failure}; {memo}"[:200]))
            continue
        problems = []
        if r.status_code in (413, 422) and bomb.upload_name not in error_text(r):
            problems.append(f"does not name {bomb.upload_name}")
        left = staging_files(p.svc)
        if left:
            problems.append(f"staging left: {len(left)} files")
        ok = r.status_code in (413, 422) and not problems
        note = "; ".join([*problems, memo, error_text(r)[:90]])
        p.add(Probe("bombs", name, r.status_code, ok, error_code(r), note))
    return figures


# --------------------------------------------------------------------------------------------------
# Report


def table(probes: list[Probe]) -> str:
    rows = [("group", "name", "status", "allowed", "code", "note")]
    rows += [(x.group, x.name, str(x.status), "yes" if x.allowed else "NO", x.code, x.note[:70]) for x in probes]
    widths = [min(48, max(len(r[i]) for r in rows)) for i in range(5)]
    lines = []
    for r in rows:
        lines.append("  ".join(c[:w].ljust(w) for c, w in zip(r[:5], widths, strict=False)) + "  " + r[5])
    lines.insert(1, "-" * (sum(widths) + 2 * 5 + 20))
    return "\n".join(lines)


def summarise(probes: list[Probe], bombs: dict[str, Any], faults: dict[str, Any], seconds: float) -> dict[str, Any]:
    return {
        "probes": len(probes),
        "5xx": sum(x.status >= 500 for x in probes),
        "no_answer": sum(x.status == 0 for x in probes),
        "disallowed": sum(not x.allowed for x in probes),
        "failed": [f"{x.group}: {x.name} -> {x.status} {x.code}" for x in probes if not x.allowed],
        **bombs,
        **faults,
        "bench_s": round(seconds, 1),
    }


def print_summary(s: dict[str, Any]) -> None:
    print(
        f"\nprobes run: {s['probes']}   5xx seen: {s['5xx']}   no answer: {s['no_answer']}   "
        f"disallowed: {s['disallowed']}   ({s['bench_s']:.0f} s)"
    )
    if "api_baseline_mib" in s:
        print(f"API process (serve) baseline RSS: {s['api_baseline_mib']:.0f} MiB")
        for label, f in s.get("bombs", {}).items():
            print(
                f"  bomb {label:<13} {f['compressed_mib']:>6.1f} MiB gz -> {f['expanded_mib']:>6.0f} MiB: status "
                f"{f['status']}, API peak {f['api_peak_mib']:.0f} MiB (+{f['api_growth_mib']:.0f}), parser child "
                f"peak {f['parser_peak_mib']:.0f} MiB, {f['upload_s']:.1f} s"
            )
    if "pool_kill" in s:
        k = s["pool_kill"]
        print(
            f"kill -9 of the pool process ({k['at']}): killed job {k['killed_job_outcome']} after "
            f"{k['killed_job_s']} s, next job {k['next_job_outcome']} after {k['next_job_s']} s"
        )
    if "repeated_kills" in s:
        k = s["repeated_kills"]
        print(
            f"{k['kills']} pool processes of {k['workers']} workers killed in {k['kill_span_s']} s: their job "
            f"{k['killed_job_outcome']}; new job {k['new_job_outcome']} {k['new_job_s']} s after the last kill; "
            f"/healthz {k['healthz']}"
        )
    for line in s["failed"]:
        print(f"  FAILED {line}")


# --------------------------------------------------------------------------------------------------
# Main


def guarded(p: Prober, group: str, fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)``; an exception of the bench (not of a probe's answer) is recorded as a failed probe of
    ``group`` and the next group runs."""
    try:
        return fn(*args)
    except (httpx.HTTPError, RuntimeError, ValueError, KeyError, OSError) as exc:
        p.add(Probe(group, "bench could not finish the group", 0, False, type(exc).__name__, str(exc)[:200]))
        return None


def run(work: Path, quick: bool) -> tuple[list[Probe], dict[str, Any]]:
    t_start = time.monotonic()
    print(f"simulating the small scenario (CSV, ASTERIX) in {work}", flush=True)
    small = simulate(work / "small", "csv")
    small_ast = simulate(work / "small_ast", "asterix")
    target = QUICK_BOMB if quick else FULL_BOMB
    print(f"building the bombs (~{target // MIB} MiB each)", flush=True)
    bombs = make_bombs(small / "radar.csv", work / "bombs", target)
    sensors = (small / "sensors.json").read_bytes()
    radar = (small / "radar.csv").read_text()
    radar_b = radar.encode()
    bomb_figures: dict[str, Any] = {}
    fault_figures: dict[str, Any] = {}
    with embedded_service(work) as svc:
        print(f"service: {svc.base} (serve pid {svc.pid}, data {svc.data}, log {svc.log})", flush=True)
        p = Prober(svc, svc.key("hostile-probes"), svc.key("hostile-probes-other"))
        try:
            r = p.upload("setup", "valid CSV recording", {201}, [("radar.csv", radar_b, "text/csv")], sensors)
            if r is None or r.status_code != 201:
                raise RuntimeError("the valid recording was refused")
            recording_id = r.json()["id"]
            ast = (small_ast / "radar.ast").read_bytes()
            p.upload(
                "setup",
                "valid ASTERIX recording",
                {201},
                [("radar.ast", ast, "application/octet-stream")],
                (small_ast / "sensors.json").read_bytes(),
            )
            guarded(p, "radar-cells", probe_radar_cells, p, radar, sensors)
            guarded(p, "sensors", probe_sensors, p, radar_b, sensors)
            guarded(p, "options", probe_options, p, recording_id)
            guarded(p, "pagination", probe_pagination, p)
            guarded(p, "filenames", probe_filenames, p, sensors, radar_b)
            guarded(p, "healthz", probe_healthz, p)
            job_id = guarded(p, "csv", probe_csv, p, radar, sensors) or "0" * 32
            guarded(p, "ids", probe_ids, p, job_id, sensors, radar_b)
            guarded(p, "tenant", probe_tenant, p, recording_id, job_id)
            bomb_figures = guarded(p, "bombs", probe_bombs, p, bombs, sensors) or {}
            fault_figures["pool_kill"] = guarded(p, "faults", fault_pool_kill, p, recording_id)
            fault_figures["repeated_kills"] = guarded(p, "faults", fault_repeated_kills, p, recording_id)
            fault_figures = {k: v for k, v in fault_figures.items() if v is not None}
        finally:
            p.close()
            serve_log = svc.tail(400)
    if "Traceback" in serve_log:
        print("\n(the service log has tracebacks; see --keep to keep it)")
    return p.probes, summarise(p.probes, bomb_figures, fault_figures, time.monotonic() - t_start)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.hostile_probes", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="bombs of ~100 MiB instead of ~1 GiB")
    ap.add_argument("--json", type=Path, help="write the probes and the summary here")
    ap.add_argument("--workdir", type=Path, help="parent of the temporary folder (default: the system's)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder (data, log, bombs)")
    args = ap.parse_args(argv)
    if args.workdir:
        args.workdir.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="atcbias-hostile-", dir=args.workdir))

    def on_signal(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, on_signal)
    try:
        probes, summary = run(work, args.quick)
    except (RuntimeError, subprocess.CalledProcessError, KeyboardInterrupt) as exc:
        print(f"hostile_probes could not run: {exc}", file=sys.stderr)
        return 2
    finally:
        if args.keep:
            print(f"kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    print("\n" + table(probes))
    print_summary(summary)
    if args.json:
        args.json.write_text(
            json.dumps({"quick": args.quick, "probes": [asdict(x) for x in probes], "summary": summary}, indent=1)
        )
    return 1 if summary["5xx"] or summary["no_answer"] or summary["disallowed"] else 0


if __name__ == "__main__":
    sys.exit(main())

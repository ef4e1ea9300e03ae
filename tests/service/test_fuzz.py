"""Property-based fuzz of the HTTP API from its own OpenAPI document (schemathesis): every operation gets requests
generated from its schema (valid ones and, in a second round, ones that break it), with a valid API key, against the
service in-process on each database backend (SQLite, the embedded default; PostgreSQL, which refuses text that SQLite
takes, e.g. a NUL character); no response may be a 5xx, and every response must be one the document declares for the
operation, with its content type and a body that matches the declared schema. Bounded: a fixed number of examples
per operation, derandomised (the same requests every run), and a wall-clock budget of :data:`BUDGET_S` seconds over
all operations, per backend.

To exercise more than 404s, the key owns one recording and one queued job, and the generated path
identifiers are replaced by those a third of the time; another third, every identifier of the request (path, the
``recording_id`` of a query or body) gets a NUL character, which PostgreSQL refuses in text (schemathesis itself
does not generate one in a URL).
"""

from __future__ import annotations

import time
from collections import Counter

import pytest
from fastapi.testclient import TestClient

from tests.service.test_api import auth, make_settings, new_key, upload

schemathesis = pytest.importorskip("schemathesis")

BUDGET_S = 55.0
EXAMPLES = 25
"""Examples per operation and generation mode."""


def test_no_generated_request_is_answered_5xx(tmp_path, small_dir, db_url):
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import strategies as st
    from hypothesis.errors import Unsatisfiable
    from schemathesis.core.failures import FailureGroup
    from schemathesis.generation import GenerationMode
    from schemathesis.specs.openapi.checks import (
        content_type_conformance,
        response_schema_conformance,
        status_code_conformance,
    )

    conformance = [status_code_conformance, content_type_conformance, response_schema_conformance]

    from api.app import create_app

    cfg = make_settings(tmp_path, database_url=db_url)
    app = create_app(cfg)
    with TestClient(app, raise_server_exceptions=False) as client:  # runs the start-up (migrations)
        key = new_key(cfg)
        rec = upload(client, key, small_dir).json()
        job = client.post("/jobs", json={"recording_id": rec["id"]}, headers=auth(key)).json()
        known = {"recording_id": rec["id"], "job_id": job["id"], "sensor": "RA"}
        schema = schemathesis.openapi.from_asgi("/openapi.json", app)
        operations = sorted(
            (result.ok() for result in schema.get_all_operations()), key=lambda op: op.method.upper() == "DELETE"
        )  # the known recording goes last
        assert len(operations) >= 12, [op.label for op in operations]
        statuses: Counter[int] = Counter()
        server_errors: list[str] = []
        nonconforming: list[str] = []
        deadline = time.monotonic() + BUDGET_S
        probes = 0

        def run(op, mode) -> None:
            @settings(
                max_examples=EXAMPLES,
                derandomize=True,
                deadline=None,
                database=None,
                phases=[Phase.explicit, Phase.generate],
                suppress_health_check=list(HealthCheck),
            )
            @given(case=op.as_strategy(generation_mode=mode), ids=st.sampled_from(["generated", "known", "nul"]))
            def probe(case, ids) -> None:
                nonlocal probes
                if time.monotonic() > deadline:
                    return
                if ids == "known" and case.path_parameters:
                    for name in case.path_parameters:
                        if name in known:
                            case.path_parameters[name] = known[name]
                if ids == "nul":
                    for name, value in (case.path_parameters or {}).items():
                        case.path_parameters[name] = f"{value}\x00"
                    for part in (case.query, case.body):
                        if isinstance(part, dict) and "recording_id" in part:
                            part["recording_id"] = f"{known['recording_id']}\x00"
                response = case.call(headers=auth(key))
                probes += 1
                statuses[response.status_code] += 1
                if response.status_code >= 500:
                    server_errors.append(
                        f"{op.label} -> {response.status_code}: {case.as_curl_command()}\n{response.text[:500]}"
                    )
                try:
                    case.validate_response(response, checks=conformance, headers=auth(key))
                except FailureGroup as group:
                    nonconforming.append(
                        f"{op.label} -> {response.status_code}: {case.as_curl_command()}\n"
                        + "\n".join(f"{f.code} {f.title}: {f.message[:300]}" for f in group.exceptions)
                    )

            try:
                probe()
            except Unsatisfiable:  # nothing of this operation can be made invalid (no parameters, no body)
                unsatisfiable.append(f"{op.label} ({mode.value})")

        unsatisfiable: list[str] = []
        for op in operations:
            for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
                if time.monotonic() < deadline:
                    run(op, mode)
    print(
        f"\nfuzz: {probes} requests over {len(operations)} operations, statuses {dict(sorted(statuses.items()))}; "
        f"nothing invalid to generate for {unsatisfiable}"
    )
    assert probes >= 5 * len(operations)
    assert server_errors == [], "\n\n".join(server_errors[:5])
    kinds = Counter(entry.split(":", 1)[0] + " " + entry.splitlines()[1].split(":", 1)[0] for entry in nonconforming)
    assert nonconforming == [], (
        f"{len(nonconforming)} responses do not match the document: {dict(kinds)}\n\n" + "\n\n".join(nonconforming[:5])
    )

"""One composition of the stages: the CLI and the service give the same report on the same recording.

The recording is unlabelled and one radar channel is stamped 2 s late, so that the association, the first
radar estimate and the re-association on corrected data (``estimator.pipeline.prepare``) all matter: a
front end that skipped any of them would give other labels and other numbers.

The service runs the job in one track chunk, as the CLI does, so that both do the same arithmetic in the
same order and agree to 1e-9; that several chunks give the one-process estimate is tested in
``test_worker_steps`` (the same chunking on both sides: summing the chunks' information in another order
moves a term by ~1e-9 of its value, far below its sigma).
"""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
from typer.testing import CliRunner

from tests.service.conftest import multipart, recording_files, wait_job
from tests.service.test_worker_steps import assert_same_report

LATE_CHANNEL_S = 2.0
"""Time bias of RB's SSR channel: 500 m of along-track offset at 250 m/s, far outside a noise-only gate."""


@pytest.fixture(scope="module")
def late_unlabelled(tmp_path_factory):
    """The ``small`` preset, unlabelled, with RB/ssr stamped ``LATE_CHANNEL_S`` late."""
    import simulator
    from simulator.cli import write_simulation

    scenario = simulator.preset("small")
    radars = tuple(
        replace(
            r,
            channels=tuple(
                replace(ch, time_bias_s=LATE_CHANNEL_S) if (r.id, ch.channel) == ("RB", "ssr") else ch
                for ch in r.channels
            ),
        )
        for r in scenario.radars
    )
    result = simulator.simulate(replace(scenario, radars=radars), 11, labels=False)
    out = tmp_path_factory.mktemp("late_unlabelled")
    write_simulation(result, out, "csv")
    (out / "truth.json").unlink(missing_ok=True)
    return out


def _cli_report(directory, tmp_path) -> dict:
    from cli.main import app

    out = tmp_path / "cli-report.json"
    result = CliRunner().invoke(app, ["estimate", str(directory), "--out", str(out)])
    assert result.exit_code == 0, result.output
    return json.loads(out.read_text())


def test_cli_and_service_give_the_same_report(make_service, late_unlabelled, tmp_path):
    want = _cli_report(late_unlabelled, tmp_path)
    diag = want["diagnostics"]
    assert diag["association"]["aircraft"] > 0, "the recording must have gone through the association"
    assert diag["reassociation_changed_rows"] is not None, "the re-association on corrected data must have run"
    rb_ssr = next(s for s in want["sensors"] if (s["sensor"], s["channel"]) == ("RB", "ssr"))
    others = [s["time_bias_s"]["estimate"] for s in want["sensors"] if s["channel"] in ("psr", "ssr", "modes")]
    # mean radar time bias = 0: RB/ssr stands out from the others by about LATE_CHANNEL_S
    assert rb_ssr["time_bias_s"]["estimate"] - min(others) > 0.8 * LATE_CHANNEL_S

    svc = make_service(chunks="1")
    svc.serve()
    with svc.client(svc.key()) as c:
        sensors, files = recording_files(late_unlabelled)
        rec = c.post("/recordings", files=multipart(sensors, files))
        assert rec.status_code == 201, rec.text
        job = c.post("/jobs", json={"recording_id": rec.json()["id"]})
        assert job.status_code == 202, job.text
        done = wait_job(c, job.json()["id"], service=svc, timeout=300)
        assert done["status"] == "succeeded", done
        got = c.get(f"/jobs/{done['id']}/report").raise_for_status().json()
    for section in ("sensors", "targets", "cells"):
        assert_same_report(got[section], want[section])
    for key in ("reassociation_changed_rows", "segments", "aircraft", "plots_used", "history"):
        assert_same_report(got["diagnostics"][key], diag[key])
    assert_same_report(_without_timings(got["diagnostics"]["association"]), _without_timings(diag["association"]))


def _without_timings(association: dict) -> dict:
    return {k: v for k, v in association.items() if k != "timings"}

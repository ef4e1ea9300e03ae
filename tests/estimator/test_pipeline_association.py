"""Unlabelled recordings through the whole estimator: association in prepare, re-association on corrected data."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import estimator
from simulator import simulate


def _time_bias(report, sensor, channel):
    return report.channel(sensor, channel).terms["time_bias_s"]


def test_unlabelled_recording_is_associated_and_estimated():
    labelled = simulate("small", 4)
    unlabelled = simulate("small", 4, labels=False)
    r_lab = estimator.estimate(labelled.recording)
    r_unl = estimator.estimate(unlabelled.recording)
    assert "association" in r_unl.diagnostics and "association" not in r_lab.diagnostics
    assert isinstance(r_unl.diagnostics["reassociation_changed_rows"], int)
    for s in r_lab.sensors:
        u = r_unl.channel(s.sensor, s.channel)
        for name, t in s.terms.items():
            # same data, same aircraft: the association reproduces the labelled estimate within its sigma
            assert abs(u.terms[name].estimate - t.estimate) < 0.5 * t.sigma, (s.sensor, s.channel, name)


def test_reassociation_on_corrected_data_recovers_a_late_radar():
    """A radar stamping 3 s late defeats part of the first association; the radar estimate's time biases
    steer the second one, which changes assignments, and the final time biases show the 3 s."""
    sim = simulate("small", 3, labels=False)
    rec = sim.recording
    late = rec.radar.sensor == "RB"
    rec = dataclasses.replace(rec, radar=rec.radar.replace(time=np.where(late, rec.radar.time + 3.0, rec.radar.time)))
    report = estimator.estimate(rec)
    assert report.diagnostics["reassociation_changed_rows"] > 0
    truth = {(s["sensor"], s["channel"]): s["time_bias_s"] for s in sim.truth.to_dict()["sensors"]}
    d_est = _time_bias(report, "RB", "ssr").estimate - _time_bias(report, "RA", "ssr").estimate
    d_true = truth[("RB", "ssr")] + 3.0 - truth[("RA", "ssr")]
    sig = np.hypot(_time_bias(report, "RB", "ssr").sigma, _time_bias(report, "RA", "ssr").sigma)
    assert abs(d_est - d_true) < 4 * sig


def test_progress_runs_through_every_step_and_never_goes_back():
    """``run`` tells every step of the preparation (both associations, the first estimate, segmentation), then
    the passes, then the end; the fraction of the whole run never decreases and ends at 1 - CONCLUDING_SHARE
    before the corrected columns, within the documented shares."""
    from estimator.association import STEP_SHARES
    from estimator.pipeline import CONCLUDING_SHARE, CONCLUDING_STEPS, PREPARING_SHARE

    calls: list[tuple[str, float, str]] = []
    outcome = estimator.run(
        simulate("small", 4, labels=False).recording,
        {"iterations": 2},
        progress=lambda stage, fraction, step: calls.append((stage, fraction, step)),
    )
    fractions = [f for _, f, _ in calls]
    assert fractions == sorted(fractions) and 0.0 <= fractions[0] and fractions[-1] <= 1.0
    preparing = [(f, step) for stage, f, step in calls if stage == "preparing"]
    steps = [step for _, step in preparing]
    for part in ("association", "reassociation"):
        assert [f"{part}: {name}" for name in STEP_SHARES] == [s for s in steps if s.startswith(part + ":")]
    assert "first estimate: radar pass 2 of 2" in steps and steps[-1] == "segmentation: projection and segmentation"
    assert max(f for f, _ in preparing) == pytest.approx(PREPARING_SHARE)
    passes = [(stage, f, step) for stage, f, step in calls if stage in ("radar_track", "adsb_wam")]
    assert [step for _, _, step in passes] == ["radar pass 1 of 2", "radar pass 2 of 2"]
    assert passes[0][1] == pytest.approx(PREPARING_SHARE)
    assert [(stage, step) for stage, _, step in calls[-3:]] == [
        ("report", "ADS-B comparison"),
        ("report", "bias tables"),
        ("correcting", "radar table"),
    ]
    before_correcting = CONCLUDING_STEPS["report"] + CONCLUDING_STEPS["figures"]
    assert calls[-1][1] == pytest.approx(1.0 - CONCLUDING_SHARE + before_correcting * CONCLUDING_SHARE)
    assert outcome.corrected is not None


def test_progress_of_a_labelled_recording_has_no_association_steps():
    calls: list[tuple[str, float, str]] = []
    estimator.run(
        simulate("small", 4).recording,
        {"iterations": 1},
        progress=lambda stage, fraction, step: calls.append((stage, fraction, step)),
        corrected=False,
    )
    preparing = [step for stage, _, step in calls if stage == "preparing"]
    assert preparing == ["", "segmentation: projection and segmentation"]

"""Unlabelled recordings through the whole estimator: association in prepare, re-association on corrected data."""

from __future__ import annotations

import dataclasses

import numpy as np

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

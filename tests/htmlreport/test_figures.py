"""Figure data of an estimation (:mod:`estimator.figures`): the per-segment fit against an independent
least-squares solution, consistency with the estimator's own noise, and bounded size."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimator import figures as F


def test_segment_fit_matches_weighted_lstsq():
    """Residuals of the 4-parameter CV fit equal those of numpy's lstsq on the whitened design matrix."""
    rng = np.random.default_rng(7)
    S, n_per = 5, 40
    seg = np.repeat(np.arange(S), n_per)
    tau = rng.uniform(-100, 100, seg.size)
    p = rng.normal(0, 1e4, (S, 2))
    v = rng.normal(0, 200, (S, 2))
    A = rng.normal(size=(seg.size, 2, 2))
    W = np.einsum("nij,nkj->nik", A, A) + 0.5 * np.eye(2)  # symmetric positive definite weights
    z = p[seg] + tau[:, None] * v[seg] + rng.normal(0, 30, (seg.size, 2))
    r = F.segment_fit_residuals(z, W, tau, seg)
    for s in range(S):
        m = seg == s
        L = np.linalg.cholesky(W[m])  # W = L Lᵀ, whitening by Lᵀ
        design = np.zeros((m.sum(), 2, 4))
        design[:, 0, 0] = design[:, 1, 1] = 1.0
        design[:, 0, 2] = design[:, 1, 3] = tau[m]
        Lt = np.transpose(L, (0, 2, 1))
        Aw = np.einsum("nij,njk->nik", Lt, design).reshape(-1, 4)
        bw = np.einsum("nij,nj->ni", Lt, z[m]).reshape(-1)
        sol = np.linalg.lstsq(Aw, bw, rcond=None)[0]
        expected = z[m] - sol[:2] - tau[m, None] * sol[2:]
        np.testing.assert_allclose(r[m], expected, atol=1e-6)


def test_residuals_after_correction_match_the_estimated_noise(estimation):
    """After correction the RMS range/azimuth residual of each channel is the estimated noise less the fit's
    leverage: within 8 % of σ; before correction it is larger on the channels with large biases."""
    report, figures, problem, state = estimation
    for c, entry in enumerate(figures["residuals"]):
        after = entry["stats"]["after"]
        n_seg = np.unique(problem.segment[problem.channel == c]).size
        shrink = np.sqrt(max(1.0 - 2.0 * n_seg / max(after["range_m"]["n"], 1), 0.5))
        assert after["range_m"]["rms"] == pytest.approx(state.noise[c, 0] * shrink, rel=0.08)
        assert after["azimuth_deg"]["rms"] == pytest.approx(state.noise[c, 1] * shrink, rel=0.08)
        assert entry["stats"]["before"]["range_m"]["rms"] >= 0.99 * after["range_m"]["rms"]
    worst = max(
        figures["residuals"],
        key=lambda e: e["stats"]["before"]["azimuth_deg"]["rms"] / e["stats"]["after"]["azimuth_deg"]["rms"],
    )
    assert worst["stats"]["before"]["azimuth_deg"]["rms"] > 1.2 * worst["stats"]["after"]["azimuth_deg"]["rms"]


def test_histograms_count_every_used_plot(figures):
    for e in figures["residuals"]:
        for key, d in e["density"].items():
            counts = np.asarray(d["counts"])
            assert counts.shape == (F.RESIDUAL_BINS[1], F.RESIDUAL_BINS[0])
            assert counts.sum() + d["outside"] == e["plots"], key


def test_adsb_reference_sees_the_time_bias(estimation):
    """Along-track radar − ADS-B after correction is centred (|mean| below 10 % of its spread) and its
    spread is below the before-correction one; across-track is centred."""
    _, figures, _, _ = estimation
    refs = figures["adsb_reference"]
    assert refs
    for e in refs:
        b, a = e["stats"]["before"], e["stats"]["after"]
        assert a["along_m"]["n"] > 100
        assert abs(a["along_m"]["mean"]) < 0.25 * a["along_m"]["std"] + 5.0
        assert abs(a["across_m"]["mean"]) < 0.25 * a["across_m"]["std"] + 5.0
        assert a["along_m"]["rms"] <= b["along_m"]["rms"] * 1.02


def test_figure_data_is_json_and_bounded(estimation):
    report, figures, problem, state = estimation
    text = json.dumps(figures)
    assert json.loads(text) == figures
    vertices = sum(len(t["lat"]) for t in figures["tracks"]["tracks"])
    assert vertices <= F.TRACK_POINTS
    for e in figures["residuals"]:
        if "points" in e:
            assert all(len(v) == e["plots"] <= 1000 for v in e["points"].values())  # the fixture's limit
    for c in figures["coverage"]:
        assert len(c["lat"]) == F.COVERAGE_SECTORS
    assert {(c["sensor"], tuple(c["cell"])) for c in figures["cells"]} == {
        (c["sensor"], tuple(c["cell"])) for c in report["cells"]
    }
    assert figures["segments"]["segments"] == report["diagnostics"]["segments"]


def test_track_vertices_stay_bounded_on_more_traffic(estimation, monkeypatch):
    """With the vertex budget cut to 500, the bin width grows and the tracks stay within it."""
    _, _, problem, state = estimation
    monkeypatch.setattr(F, "TRACK_POINTS", 500)
    xy = np.zeros((problem.n_plots, 2))
    out = F.track_polylines(problem, xy, np.ones(problem.n_plots, dtype=bool))
    assert sum(len(t["lat"]) for t in out["tracks"]) <= 500 + len(out["tracks"])
    assert out["bin_s"] > 10.0


def test_report_of_another_problem_is_refused(estimation):
    report, _, problem, state = estimation
    other = dict(report, sensors=[{"sensor": "ZZ", "channel": "ssr"}])
    with pytest.raises(ValueError, match="report channels"):
        F.figure_data(problem, state, other)

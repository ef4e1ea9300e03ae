"""ADS-B and WAM stages, staged and joint modes, corrected data, and their Monte Carlo acceptance."""

from __future__ import annotations

import numpy as np
import pytest

import estimator
from bench.montecarlo_full import corrected_residuals, format_result, run
from simulator import simulate


@pytest.fixture(scope="module")
def small_full():
    return simulate("small_full", seed=2)


@pytest.fixture(scope="module")
def reports(small_full):
    return {mode: estimator.estimate(small_full.recording, {"mode": mode}) for mode in ("staged", "joint")}


def test_report_lists_every_channel_target_and_cell(small_full, reports):
    rec = small_full.recording
    for rep in reports.values():
        channels = {(s.sensor, s.channel) for s in rep.sensors}
        assert ("ADSB", "adsb") in channels and ("WAM", "wam") in channels
        assert {(r.id, ch) for r in rec.setup.radars for ch in r.channels} <= channels
        cells = {tuple(c.cell) for c in rep.cells}
        xy = estimator.geodesy.StereographicPlane(*rec.setup.projection_center).to_plane(
            rec.wam.lat_deg, rec.wam.lon_deg
        )
        assert cells == {tuple(v) for v in np.floor(xy / rec.setup.wam[0].cell_size_m).astype(int)}
        adsb_labels = set(np.unique(rec.adsb.track))
        with_adsb = {t.target for t in rep.targets if "adsb_time_bias_s" in t.terms}
        assert with_adsb == adsb_labels
        for c in rep.cells:
            for term in c.terms.values():
                j = term.to_json()
                assert set(j) >= {"estimate", "sigma", "ci95", "crlb_sigma"}


def test_estimates_against_truth(small_full, reports):
    truth = small_full.truth.to_dict()
    tt = {t["target"]: t for t in truth["targets"]}
    cells = {tuple(c["cell"]): c for c in truth["cells"]}
    wam_true = next(s for s in truth["sensors"] if s["channel"] == "wam")["time_bias_s"]
    for mode, rep in reports.items():
        for tg in rep.targets:
            term = tg.terms.get("adsb_time_bias_s")
            if term is not None and term.observable:
                assert abs(term.estimate - tt[tg.target]["adsb_time_bias_s"]) < 4 * term.sigma, (mode, tg.target)
        wam = next(s for s in rep.sensors if s.channel == "wam").terms["time_bias_s"]
        assert abs(wam.estimate - wam_true) < 4 * wam.sigma
        z = [
            (c.terms[q].estimate - cells[tuple(c.cell)][q]) / c.terms[q].sigma
            for c in rep.cells
            if c.terms["x_bias_m"].observable
            for q in ("x_bias_m", "y_bias_m")
        ]
        assert len(z) >= 20
        assert np.sqrt(np.mean(np.square(z))) < 1.5 and np.max(np.abs(z)) < 4.5, mode


@pytest.fixture(scope="module")
def reports_same_segments(small_full):
    """Both modes on the same segments: the goodness-of-fit test (which may reject a segment in one mode and
    not in the other, their residuals being against different trajectories) switched off."""
    return {
        mode: estimator.estimate(small_full.recording, {"mode": mode, "gof_significance": 0.0})
        for mode in ("staged", "joint")
    }


def test_joint_mode_sharpens_the_radar_terms(reports_same_segments):
    """ADS-B as the absolute reference: radar range and azimuth biases get smaller sigmas in joint mode."""
    staged, joint = reports_same_segments["staged"], reports_same_segments["joint"]
    for s in staged.sensors:
        if s.channel not in ("psr", "ssr", "modes"):
            continue
        j = joint.channel(s.sensor, s.channel)
        for name in ("range_bias_m", "azimuth_bias_deg"):
            assert j.terms[name].crlb_sigma < s.terms[name].sigma
            # the joint estimator attains the joint bound it reports
            assert j.terms[name].crlb_sigma == pytest.approx(s.terms[name].crlb_sigma, rel=0.05)


def test_time_reference_is_the_adsb_fleet(reports):
    for rep in reports.values():
        assert rep.diagnostics["time_reference"].startswith("fleet-mean ADS-B latency")
        own = [
            t.terms["adsb_time_bias_s"].estimate
            for t in rep.targets
            if "adsb_time_bias_s" in t.terms and t.terms["adsb_time_bias_s"].observable
        ]
        assert abs(np.mean(own)) < 1e-9


def test_corrected_radar_agrees_with_corrected_adsb(small_full, reports):
    res = corrected_residuals(small_full.recording, reports["joint"])
    assert res
    for key, (mean_r, mean_a, n) in res.items():
        assert n > 50
        assert abs(mean_r) < 10.0 and abs(mean_a) < 0.01, key  # small scenario; the full one is tighter


def test_corrected_tables_have_the_contract_columns(small_full, reports):
    cols = estimator.correct(small_full.recording, reports["staged"])
    assert set(cols["radar"]) == {"range_m_corrected", "azimuth_deg_corrected", "time_corrected"}
    assert set(cols["adsb"]) == {"time_corrected"}
    assert set(cols["wam"]) == {"lat_deg_corrected", "lon_deg_corrected", "time_corrected"}
    assert all(np.isfinite(v).all() for t in cols.values() for v in t.values())


@pytest.mark.slow
def test_full_scenario_ten_seeds():
    res = run("full", range(10))
    print(format_result(res))
    for mode, r in res.items():
        assert r["adsb"]["rms_error_s"] < 0.05 and r["adsb"]["coverage95"] >= 0.90, mode
        assert r["cells"]["rms_error_m"] < 8.0, mode
        w = r["wam_time"]  # one WAM time bias per seed: 10 draws
        assert w["n"] == 10, mode
        assert round(w["n"] * (1.0 - w["coverage95"])) <= 2, mode  # an honest band misses ≥ 3 of 10 w.p. 0.012
        assert 0.46 <= w["rms_normalised"] <= 1.59, mode  # 99 % interval of √(χ²₁₀/10)
        for key, v in r["residuals"].items():
            assert abs(v["mean_range_m"]) < 5.0 and abs(v["mean_azimuth_deg"]) < 0.005, (mode, key)
    for name in ("range_bias_m", "azimuth_bias_deg"):
        assert res["joint"]["radar"][name]["rms_over_crlb"] <= res["staged"]["radar"][name]["rms_over_crlb"] + 0.05


def test_the_joint_bound_is_left_out_of_the_passes_before_the_last():
    """The staged ADS-B/WAM fuse without its joint bound gives the same estimate and sigmas and no bound; the
    run's final state carries the bound of its last pass, the same as a fuse asked for it."""
    from estimator.sensor_fusion import fuse_adsb_wam_staged, time_columns

    problem = estimator.prepare(simulate("small_full", 5).recording, {"iterations": 2})
    state = estimator.initial_state(problem)
    while state.phase != "adsb_wam":
        state = estimator.fuse(
            problem, state, [estimator.track_pass(problem, state, c) for c in estimator.track_chunks(problem, 1)]
        )
    parts = [estimator.track_pass(problem, state, c) for c in estimator.track_chunks(problem, 1)]
    args = (problem, state.x, parts, state.theta_cov, state.radar_sigma)
    with_bound, without = fuse_adsb_wam_staged(*args), fuse_adsb_wam_staged(*args, joint_bound=False)
    assert without.crlb is None and with_bound.crlb is not None
    assert np.array_equal(with_bound.x, without.x) and np.array_equal(with_bound.sigma, without.sigma)
    # through the passes: the state before the last keeps the radar phase's bound, the last has the joint one
    between = estimator.fuse(problem, state, parts)
    assert not between.done and np.array_equal(between.crlb, state.crlb)
    while not state.done:
        last_parts = [estimator.track_pass(problem, state, c) for c in estimator.track_chunks(problem, 1)]
        before, state = state, estimator.fuse(problem, state, last_parts)
    x = before.x.copy()
    x[time_columns(problem)] += before.time_shift_s  # the fuse works in the radar frame
    joint = fuse_adsb_wam_staged(problem, x, last_parts, before.theta_cov, before.radar_sigma).crlb
    assert state.crlb is not None and np.array_equal(state.crlb, joint)


@pytest.mark.slow
def test_staged_transponder_delays_reach_the_joint_bound_on_the_full_scenario():
    """Staged mode takes each aircraft's delays again in the ADS-B/WAM stage, on its radar plots and ADS-B/WAM
    reports together, the channel terms held with their uncertainty carried in: on 10 seeds of ``full`` (960
    observable delays) their errors are at the joint bound (RMS of e/CRLB; 1.23 when the delays were the radar
    stage's, 1.00 now on 30 seeds), their bands honest (RMS z, 95 % coverage: Binomial(960, 0.95) has sd
    0.7 %, so an honest band leaves 93–97 % with probability 0.004), and the channel terms' NEES inside its
    interval."""
    from bench.montecarlo import format_summary, run_montecarlo

    result = run_montecarlo("full", range(10))
    print(format_summary(result))
    delays = result["transponder_delays"]
    assert delays["n"] >= 900
    assert delays["rms_in_crlb"] <= 1.1
    assert 0.9 <= delays["rms_normalised"] <= 1.1
    assert 93 <= round(100 * delays["coverage95"]) <= 97
    low, high = result["nees"]["interval95"]
    assert low <= result["nees"]["mean"] <= high
    for name, s in result["per_term"].items():
        assert s["rms_normalised"] < 1.15 and s["coverage95"] >= 0.9, name

"""The height model in the estimator (option ``atmosphere``) against the simulator's independent day.

The simulator's atmosphere (:mod:`simulator.atmosphere`, its own ISA chain) makes Mode C the true pressure
altitude and the radar see the true geometry; ADS-B/WAM report the true height above the ellipsoid plus
GNSS noise. Checked here, on small seeded scenarios:

- the day estimated from ADS-B/WAM geometric heights agrees with the simulator's within its sigmas, and the
  heights it gives agree with the true heights (the geoid/QNH trade-off of the troposphere leaves heights
  right even where QNH alone is not determined); outliers do not move it;
- ``fixed`` with the true day in sensors.json recovers the range biases; ``ignore`` on the same data misses
  the range-bias bands (the effect is real and seen);
- the default (``auto``) on a standard-day recording without geometric heights is exactly the former model;
- the propagated height-model uncertainty equals the response of a whole re-estimation to the same height
  change (first-order propagation checked against brute force).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import estimator
from estimator import atmosphere as atm
from estimator import pipeline
from estimator.geodesy import flight_level_to_height_m
from estimator.sensor_fusion import fuse_radar
from estimator.types import Atmosphere as SetupAtmosphere
from simulator import preset, simulate
from simulator.atmosphere import Atmosphere
from simulator.scenario import GeometricHeightConfig

STRONG_DAY = Atmosphere(qnh_hpa=1035.0, temperature_deviation_k=18.0, geoid_undulation_m=45.0)


def _with_day(recording, day: Atmosphere):
    setup = dataclasses.replace(
        recording.setup,
        atmosphere=SetupAtmosphere(qnh_hpa=day.qnh_hpa, temperature_deviation_k=day.temperature_deviation_k),
        geoid_undulation_m=day.geoid_undulation_m,
    )
    return dataclasses.replace(recording, setup=setup)


@pytest.fixture(scope="module")
def day_sims():
    sc = dataclasses.replace(preset("small_full"), random_day=True, geometric_heights=True)
    return [simulate(sc, seed=s) for s in range(4)]


def test_simulated_reports_carry_geometric_heights(day_sims):
    sim = day_sims[0]
    adsb, wam = sim.recording.adsb, sim.recording.wam
    has = np.isfinite(adsb.geometric_height_m)
    assert has.any()
    # a share of the equipped aircraft reports a GNSS height, in every one of its reports; the others never
    half = dataclasses.replace(
        preset("small_full"), random_day=True, geometric_heights=True, geometric_height=GeometricHeightConfig(0.5)
    )
    other = simulate(half, seed=0).recording.adsb
    with_h = np.isfinite(other.geometric_height_m)
    per_aircraft = {a: with_h[other.address == a] for a in np.unique(other.address)}
    assert all(v.all() or not v.any() for v in per_aircraft.values())
    assert 0 < sum(v.all() for v in per_aircraft.values()) < len(per_aircraft)
    # GNSS height = true height + noise of ~10 m (per-aircraft offset + white)
    err = adsb.geometric_height_m[has] - sim.adsb_ideal.height_m[has]
    assert 7.0 < np.std(err) < 13.0 and abs(np.mean(err)) < 5.0
    assert np.isfinite(wam.geometric_height_m).all()
    assert 25.0 < np.std(wam.geometric_height_m - sim.wam_ideal.height_m) < 35.0


def test_geometric_heights_round_trip_through_the_recording_files(day_sims, tmp_path):
    from recording.load import load_recording_dir
    from recording.writers import write_recording

    rec = _with_day(day_sims[0].recording, day_sims[0].truth.atmosphere)
    write_recording(rec, tmp_path)
    back = load_recording_dir(tmp_path)
    np.testing.assert_array_equal(back.adsb.geometric_height_m, rec.adsb.geometric_height_m)
    np.testing.assert_array_equal(back.wam.geometric_height_m, rec.wam.geometric_height_m)
    assert back.setup.atmosphere == rec.setup.atmosphere
    assert back.setup.geoid_undulation_m == rec.setup.geoid_undulation_m


def test_estimated_day_agrees_with_the_simulator_within_its_sigmas(day_sims):
    fl = np.linspace(100.0, 390.0, 30)
    for sim in day_sims:
        day = sim.truth.atmosphere
        sol = atm.height_model(sim.recording, "auto")
        assert sol.used == "estimate" and sol.estimated == atm.PARAMETERS
        for k, name in enumerate(atm.PARAMETERS):
            sigma = sol.sigma(name)
            assert abs(sol.values[k] - getattr(day, name)) <= 3.0 * sigma, (name, sol.values[k], getattr(day, name))
        # ΔT is determined (sub-kelvin); the robust scale finds the simulator's noise
        assert sol.sigma("temperature_deviation_k") < 1.5
        assert sol.observable[0]
        assert 7.0 < sol.scale_m[0] < 13.0 and 25.0 < sol.scale_m[1] < 35.0
        # heights of the estimated day against the true day's, within 3 sigma of the propagated height sigma
        h_est = atm.flight_level_heights(sol.model, fl)
        h_true = day.height_of_flight_level(fl)
        G = sol.gradient(fl * 30.48)
        h_sigma = np.sqrt(np.einsum("ik,kl,il->i", G, sol.covariance, G))
        assert np.all(np.abs(h_est - h_true) <= 3.0 * h_sigma + 1.0), np.max(np.abs(h_est - h_true))
        assert np.max(h_sigma) < 15.0


def test_estimate_is_robust_to_outliers(day_sims):
    sim = day_sims[1]
    adsb = sim.recording.adsb
    rng = np.random.default_rng(7)
    gh = adsb.geometric_height_m.copy()
    bad = np.flatnonzero(np.isfinite(gh))
    bad = rng.choice(bad, size=bad.size // 50, replace=False)  # 2% of the reports 300–900 m off
    gh[bad] += rng.uniform(300.0, 900.0, bad.size) * rng.choice([-1.0, 1.0], bad.size)
    spoiled = dataclasses.replace(sim.recording, adsb=adsb.replace(geometric_height_m=gh))
    clean, dirty = atm.height_model(sim.recording, "estimate"), atm.height_model(spoiled, "estimate")
    assert dirty.outliers >= bad.size
    assert abs(dirty.values[0] - clean.values[0]) < clean.sigma("temperature_deviation_k")
    fl = np.linspace(100.0, 390.0, 10)
    assert np.max(np.abs(atm.flight_level_heights(dirty.model, fl) - atm.flight_level_heights(clean.model, fl))) < 3.0


def test_modes_and_their_choice(day_sims):
    sim = day_sims[0]
    given = _with_day(sim.recording, sim.truth.atmosphere)
    assert atm.height_model(given, "auto").used == "fixed"  # sensors.json gives the day
    fixed = atm.height_model(given, "fixed")
    assert fixed.model.physical and fixed.source["qnh_hpa"] == "sensors.json" and not fixed.estimated
    fl = np.array([100.0, 350.0])
    np.testing.assert_allclose(
        atm.flight_level_heights(fixed.model, fl), sim.truth.atmosphere.height_of_flight_level(fl), atol=1e-6
    )
    # the geoid of sensors.json is kept when estimating
    est = atm.height_model(given, "estimate")
    assert est.estimated == ("temperature_deviation_k", "qnh_hpa")
    assert est.values[2] == sim.truth.atmosphere.geoid_undulation_m
    assert atm.height_model(given, "ignore").model == atm.HeightModel(source="ignored")
    # no geometric heights: estimate turns to the radar geometry (tests/estimator/test_day_from_radar.py);
    # auto falls back to the convention
    bare = dataclasses.replace(preset("small"), atmosphere=STRONG_DAY)
    rec = simulate(bare, seed=0).recording
    assert atm.height_model(rec, "estimate").used == "radar"
    assert atm.height_model(rec, "auto").model is atm.CONVENTION
    with pytest.raises(ValueError, match="atmosphere"):
        estimator.EstimationOptions(atmosphere="guess")


def _range_z(report, truth):
    tv = {(s["sensor"], s["channel"]): s for s in truth["sensors"]}
    return np.array(
        [
            (ch.terms["range_bias_m"].estimate - tv[(ch.sensor, ch.channel)]["range_bias_m"])
            / ch.terms["range_bias_m"].sigma
            for ch in report.sensors
            if ch.channel in ("psr", "ssr", "modes")
        ]
    )


def test_fixed_true_day_recovers_range_biases_and_ignoring_it_misses_the_bands():
    sc = dataclasses.replace(preset("small"), atmosphere=STRONG_DAY)
    z_fixed, z_ignore = [], []
    for seed in range(3):
        sim = simulate(sc, seed=seed)
        truth = sim.truth.to_dict()
        given = _with_day(sim.recording, STRONG_DAY)
        rep = estimator.estimate(given)
        assert rep.header["atmosphere"]["used"] == "fixed" and rep.header["atmosphere"]["model"] == "physical"
        z_fixed.append(_range_z(rep, truth))
        z_ignore.append(_range_z(estimator.estimate(given, {"atmosphere": "ignore"}), truth))
    z_fixed, z_ignore = np.concatenate(z_fixed), np.concatenate(z_ignore)
    assert np.mean(np.abs(z_fixed) <= 1.96) >= 0.75 and np.max(np.abs(z_fixed)) < 4.0, z_fixed
    # the small scenario's range-bias sigmas are ~15 m, so some channels still hide the error; most do not
    assert np.mean(np.abs(z_ignore) <= 1.96) <= 0.5 and np.median(np.abs(z_ignore)) > 3.0, z_ignore
    assert np.sqrt(np.mean(z_ignore**2)) > 3.0 * np.sqrt(np.mean(z_fixed**2)), (z_fixed, z_ignore)


def test_default_is_the_former_model_on_a_standard_day_recording():
    sim = simulate("small", seed=3)
    rec = sim.recording
    assert not np.isfinite(getattr(rec.adsb, "geometric_height_m", np.array([np.nan]))).any()
    problem = pipeline.prepare(rec)
    assert problem.atmosphere.used == "fixed" and problem.atmosphere.model is atm.CONVENTION
    secondary = problem.channel_mode[problem.channel] >= 0
    fl = rec.radar.flight_level[problem.row[secondary]]
    np.testing.assert_array_equal(problem.height_m[secondary], flight_level_to_height_m(fl))
    default = estimator.estimate(rec)
    ignored = estimator.estimate(rec, {"atmosphere": "ignore"})
    assert [s.to_json() for s in default.sensors] == [s.to_json() for s in ignored.sensors]
    assert [t.to_json() for t in default.targets] == [t.to_json() for t in ignored.targets]
    block = default.header["atmosphere"]
    assert block["mode"] == "auto" and block["used"] == "fixed" and block["model"] == "convention"
    assert block["qnh_hpa"] == {"estimate": 1013.25, "sigma": None, "observable": None, "source": "isa"}


def _run(problem):
    state = pipeline.initial_state(problem)
    while not state.done:
        state = pipeline.fuse(problem, state, [pipeline.track_pass(problem, state, np.arange(problem.index.n_tracks))])
    return state


def test_propagated_uncertainty_equals_the_response_of_a_whole_re_estimation(day_sims):
    """M = S L of the final pass (finite differences along the analytic height gradient) against running
    every pass again with the plots' heights moved by the same 1-sigma change of the day."""
    rec = day_sims[2].recording
    options = estimator.EstimationOptions(atmosphere="estimate", mode="joint", estimate_noise=False)
    problem = pipeline.prepare(rec, options)
    sol = problem.atmosphere
    state = _run(problem)
    w, V = np.linalg.eigh(sol.covariance)
    L = V * np.sqrt(np.maximum(w, 0.0))
    D = sol.gradient(problem.pressure_altitude_m) @ L
    everyone = np.arange(problem.index.n_tracks)
    base = fuse_radar(problem, state.x, [pipeline.track_pass(problem, state, everyone)])
    M = pipeline.atmosphere_sensitivity(problem, state, base)
    nt = 6 * problem.index.n_channels
    k = int(np.argmax(np.abs(D).max(axis=0)))  # the direction that moves plots the most
    moved_state = _run(dataclasses.replace(problem, height_m=problem.height_m + D[:, k]))
    brute = moved_state.x[:nt] - state.x[:nt]
    big = np.abs(brute) > 0.2 * np.abs(brute).max()
    assert big.sum() >= 3
    np.testing.assert_allclose(M[:nt, k][big], brute[big], rtol=0.1, atol=0.02 * np.abs(brute).max())
    # the final sigmas carry the propagated share
    assert np.all(state.sigma[:nt] ** 2 + 1e-12 >= np.einsum("ik,ik->i", M[:nt], M[:nt]))

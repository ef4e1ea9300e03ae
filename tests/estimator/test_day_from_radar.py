"""The day's atmosphere estimated from the radar geometry, jointly with the biases (option ``radar``).

- the joint step of :func:`estimator.day_from_radar.day_step` against the closed form of a linear-Gaussian
  problem in the heights (weighted least squares of heights observed directly, and a bias that is a linear
  function of them);
- on the simulator's independent day (:mod:`simulator.atmosphere`: Mode C the true pressure altitude, radar
  plots from the true geometry) with only the geoid undulation in sensors.json: the estimated temperature
  deviation and QNH agree with the day within their bands, the range biases within theirs, while the
  former model on the same data misses them; ``estimate`` without geometric heights does the same.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import estimator
from estimator import atmosphere as atm
from estimator.day_from_radar import STEPS, day_step, heights_of_day, reference_day
from estimator.heights import ellipsoidal_height_and_gradient
from simulator import preset, simulate
from simulator.atmosphere import Atmosphere
from tests.estimator.test_atmosphere import _range_z

DAY = Atmosphere(qnh_hpa=1028.0, temperature_deviation_k=14.0, geoid_undulation_m=40.0)


@dataclasses.dataclass(frozen=True)
class _Heights:
    """The part of a Problem the day step reads: pressure altitudes, heights, the atmosphere solution."""

    pressure_altitude_m: np.ndarray
    height_m: np.ndarray
    atmosphere: atm.AtmosphereSolution
    n_plots: int = 0


def test_day_step_is_the_closed_form_of_a_linear_gaussian_problem():
    rng = np.random.default_rng(7)
    hp = rng.uniform(1000.0, 10500.0, 400)
    values = np.array([0.0, 1013.25, 30.0])
    sol = atm.radar_reference("radar", values, given_geoid=True)
    h_ref, _ = ellipsoidal_height_and_gradient(hp, 1013.25, 0.0, 30.0)
    problem = _Heights(hp, h_ref, sol, n_plots=hp.size)
    true_day = np.array([6.0, 1020.0])
    h_true, _ = ellipsoidal_height_and_gradient(hp, true_day[1], true_day[0], 30.0)
    sigma_h = rng.uniform(20.0, 60.0, hp.size)
    observed = h_true + sigma_h * rng.standard_normal(hp.size)
    M = rng.standard_normal((hp.size, 3)) * 1e-3  # three "biases" that are linear in the heights

    def profile(moved):
        r = (observed - moved.height_m) / sigma_h
        return float(r @ r), M.T @ moved.height_m

    # linearised about the current day the problem is exactly linear: the step is its weighted least squares
    current = np.array([4.0, 1016.0])
    step = day_step(problem, current, profile)
    h0, J = heights_of_day(problem, current)
    W = sigma_h**-2
    lam_p = np.diag(atm.PRIOR_SIGMA[:2] ** -2.0)
    info = J.T @ (W[:, None] * J) + lam_p
    expected = np.linalg.solve(info, J.T @ (W * (observed - h0)) - lam_p @ (current - reference_day(sol)))
    np.testing.assert_allclose(step.delta, expected, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(step.covariance, np.linalg.inv(info), rtol=1e-6)
    np.testing.assert_allclose(step.sensitivity, M.T @ J, rtol=1e-6, atol=1e-12)
    assert step.profile.shape == (6,) and np.all(STEPS > 0)
    # iterated, it converges to the day within its sigma
    day = current
    for _ in range(4):
        day = day + day_step(problem, day, profile).delta
    z = (day - true_day) / np.sqrt(np.diag(step.covariance))
    assert np.all(np.abs(z) < 3.0), z


def _geoid_only(recording, day: Atmosphere):
    return dataclasses.replace(
        recording, setup=dataclasses.replace(recording.setup, geoid_undulation_m=day.geoid_undulation_m)
    )


@pytest.fixture(scope="module")
def paper_runs():
    sc = dataclasses.replace(preset("paper"), atmosphere=DAY)
    out = []
    for seed in (0, 1):
        sim = simulate(sc, seed=seed)
        rec = _geoid_only(sim.recording, DAY)
        out.append(
            (
                sim.truth.to_dict(),
                estimator.estimate(rec, {"atmosphere": "radar"}),
                estimator.estimate(rec, {"atmosphere": "fixed"}),
            )
        )
    return out


def test_the_radar_geometry_finds_the_day_and_the_range_biases(paper_runs):
    z_radar, z_fixed = [], []
    for truth, radar, fixed in paper_runs:
        block = radar.header["atmosphere"]
        assert block["used"] == "radar" and block["model"] == "physical"
        assert block["geoid_undulation_m"]["source"] == "sensors.json"
        for name, true in (("temperature_deviation_k", DAY.temperature_deviation_k), ("qnh_hpa", DAY.qnh_hpa)):
            p = block[name]
            assert p["source"] == "radar" and p["sigma"] > 0
            assert abs(p["estimate"] - true) <= 3.0 * p["sigma"], (name, p)
        # the temperature deviation is determined (QNH, a near-constant height offset, much less)
        assert block["temperature_deviation_k"]["observable"]
        assert block["temperature_deviation_k"]["sigma"] < 2.0
        days = [h["day"] for h in radar.diagnostics["history"] if "day" in h]
        assert len(days) == radar.header["options"]["iterations"]
        z_radar.append(_range_z(radar, truth))
        z_fixed.append(_range_z(fixed, truth))  # ISA heights: the day folded into the biases
    z_radar, z_fixed = np.concatenate(z_radar), np.concatenate(z_fixed)
    assert np.mean(np.abs(z_radar) <= 1.96) >= 0.75 and np.max(np.abs(z_radar)) < 4.0, z_radar
    assert np.mean(np.abs(z_fixed) <= 1.96) <= 0.3, z_fixed


def test_estimate_without_geometric_heights_uses_the_radar_geometry():
    sc = dataclasses.replace(preset("small"), atmosphere=DAY)
    rec = simulate(sc, seed=0).recording
    sol = atm.height_model(rec, "estimate")
    assert sol.used == "radar" and sol.estimated == ("temperature_deviation_k", "qnh_hpa")
    assert sol.source["temperature_deviation_k"] == "radar" and sol.source["geoid_undulation_m"] == "isa"
    assert atm.height_model(rec, "auto").model is atm.CONVENTION  # auto keeps the convention
    with pytest.raises(ValueError, match="radar"):
        estimator.EstimationOptions(atmosphere="guess")

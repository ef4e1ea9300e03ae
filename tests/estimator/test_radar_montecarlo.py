"""Monte Carlo acceptance of the radar estimator on the paper scenario (Table 1), on the simulator's WGS-84
geodesic legs with climbs, descents and speed changes (what the estimator must not assume).

Thresholds (the product's acceptance): every term class's 95 % band holds in 93–97 % of the cases (whole
percent); RMS error / CRLB sigma at most 1.2 per term class; RMS range-bias error at most 3 m and
azimuth-bias error at most 0.0015°; normalised errors of honest sigmas (RMS of (est − true)/σ below 1.2,
and below 1.1 per class); the NEES of the channel terms inside its 95 % chi-square interval; estimated
noise within 5 % of the truth.

The acceptance asks for at least 20 seeds; the test runs 100 (seeds 0–99, the first 20 included). On 20
seeds a class has 140 terms: the count inside an honest band is Binomial(140, 0.95), sd 1.8 %, and falls
outside 93–97 % with probability 0.17 per class — 0.73 that one of the seven classes does, whatever the
estimator. On 100 seeds (700 terms, sd 0.8 %) that is 0.0026 per class and 0.018 for any: the check then
fails for sigmas off by a few percent, not for the draw.

At one fifth of the noise (systematic errors do not hide there), the plane model's misfit of geodesic legs
is seen by the goodness-of-fit test and the geodesic model's is not.
"""

from dataclasses import replace

import numpy as np
import pytest

from bench.montecarlo import format_summary, run_montecarlo, scaled_noise


@pytest.mark.slow
def test_paper_scenario_hundred_seeds():
    result = run_montecarlo("paper", range(100))
    print(format_summary(result))
    terms = result["per_term"]
    rb = terms["range_bias_m"]
    assert rb["n"] == 100 * 7
    assert rb["rms_error"] <= 3.0
    assert terms["azimuth_bias_deg"]["rms_error"] <= 0.0015
    for name, s in terms.items():
        assert 93 <= round(100 * s["coverage95"]) <= 97, name  # the acceptance is stated in whole percent
        assert s["rms_over_crlb"] <= 1.2, name
        assert s["rms_normalised"] < 1.1, name
    delays = result["transponder_delays"]
    assert 93 <= round(100 * delays["coverage95"]) <= 97 and delays["rms_normalised"] < 1.2
    low, high = result["nees"]["interval95"]
    assert low <= result["nees"]["mean"] <= high
    for key, (r, a) in result["noise_ratio"].items():  # estimated noise within 5% of the truth
        assert abs(r - 1) < 0.05 and abs(a - 1) < 0.05, key
    assert np.isfinite(result["median_estimate_s"])


def _rejected(scenario, seed, options, centre_shift_deg=0.0):
    import estimator
    from simulator import simulate

    sim = simulate(scenario, seed=seed)
    setup = sim.recording.setup
    lat, lon = setup.projection_center
    recording = replace(sim.recording, setup=replace(setup, projection_center=(lat + centre_shift_deg, lon)))
    report = estimator.estimate(recording, options)
    return report.diagnostics["segments_rejected_model_misfit"], report.diagnostics["segments"]


@pytest.mark.slow
def test_goodness_of_fit_sees_the_plane_model_on_geodesic_legs_at_low_noise():
    """Legs are geodesics; the system plane's tangent point 220 km from the traffic makes them bow by up to
    ~15 m: the plane model leaves curved residuals that the curvature / serial-correlation tests reject, the
    geodesic model leaves white residuals (rejections at the false-alarm rate)."""
    scenario = scaled_noise("paper", 0.2)
    plane, n = _rejected(scenario, 1, {"kinematics": "plane"}, centre_shift_deg=2.0)
    geodesic, _ = _rejected(scenario, 1, {"kinematics": "geodesic"}, centre_shift_deg=2.0)
    assert plane >= 5
    assert geodesic <= max(2, int(0.01 * n))


def _far_plane(scenario, shift_deg: float):
    """The scenario with its system plane's tangent point ``shift_deg`` north of where it was and the traffic
    kept over the radars (the traffic area's centre moved south on the plane by the same distance)."""
    lat, lon = scenario.projection_center
    fleet = replace(
        scenario.fleet,
        area_center_m=(scenario.fleet.area_center_m[0], scenario.fleet.area_center_m[1] - shift_deg * 111_000.0),
    )
    return replace(scenario, projection_center=(lat + shift_deg, lon), fleet=fleet)


@pytest.mark.slow
def test_goodness_of_fit_flags_legs_that_are_lines_of_the_plane():
    """Legs flown as straight lines of the system plane (not how aircraft fly; here a plane whose tangent
    point is 220 km from the traffic, so its lines bow against the geodesics) do not fit the geodesic model:
    flagged by the goodness-of-fit test instead of biasing the estimates."""
    scenario = replace(_far_plane(scaled_noise("paper", 0.2), 2.0), legs="plane")
    geodesic, n = _rejected(scenario, 1, {"kinematics": "geodesic"})
    plane, _ = _rejected(scenario, 1, {"kinematics": "plane"})
    assert geodesic >= 5
    assert plane <= max(2, int(0.01 * n))

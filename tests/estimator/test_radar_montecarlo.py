"""Monte Carlo acceptance of the radar estimator on the paper scenario (Table 1), 20 seeds.

Thresholds (the product's acceptance): range biases inside their 95% band in at least 90% of the
cases; RMS range-bias error below 8 m; RMS azimuth-bias error below 0.003°; RMS error / CRLB sigma at
most 1.5 for every term; normalised errors of honest sigmas (RMS of (est − true)/σ below 1.3).
"""

import numpy as np
import pytest

from bench.montecarlo import format_summary, run_montecarlo


@pytest.mark.slow
def test_paper_scenario_twenty_seeds():
    result = run_montecarlo("paper", range(20))
    print(format_summary(result))
    terms = result["per_term"]
    rb = terms["range_bias_m"]
    assert rb["n"] == 20 * 7
    assert rb["coverage95"] >= 0.90
    assert rb["rms_error"] < 8.0
    assert terms["azimuth_bias_deg"]["rms_error"] < 0.003
    for name, s in terms.items():
        assert s["rms_over_crlb"] <= 1.5, name
        assert s["rms_normalised"] < 1.3, name
        assert s["coverage95"] >= 0.85, name
    delays = result["transponder_delays"]
    assert delays["coverage95"] >= 0.90 and delays["rms_normalised"] < 1.3
    for key, (r, a) in result["noise_ratio"].items():  # estimated noise within 5% of the truth
        assert abs(r - 1) < 0.05 and abs(a - 1) < 0.05, key
    assert np.isfinite(result["median_estimate_s"])

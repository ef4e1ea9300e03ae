"""The Monte Carlo benchmarks' class statistics against closed forms (bench/montecarlo.py ``TermStats``).

An efficient, honest estimator draws e_i ~ N(0, CRLB_i²). On a class whose bounds differ from term to term
(transponder delays or ADS-B latencies of short and long flights, PSR and Mode S range biases) the RMS error
over the mean bound is then √(mean CRLB²) / mean CRLB > 1, while the RMS of e_i / CRLB_i is 1: only the
second can serve as the efficiency figure of such a class.
"""

from __future__ import annotations

import numpy as np

from bench.montecarlo import TermStats, rms_in_units


def _stats(bounds: np.ndarray, scale: float, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    errors = scale * bounds * rng.standard_normal(bounds.size)
    st = TermStats()
    for e, c in zip(errors, bounds, strict=True):
        st.add(float(e), float(scale * c), float(c), True)
    return st.summary()


def test_errors_in_units_of_their_own_bound_are_one_for_an_efficient_estimator():
    rng = np.random.default_rng(3)
    bounds = rng.lognormal(mean=0.0, sigma=0.6, size=20_000)  # spread like per-flight latencies
    s = _stats(bounds, 1.0, seed=4)
    # sampling error of an RMS over n draws: 1/√(2n) = 0.5 %; 5 standard errors
    assert abs(s["rms_in_crlb"] - 1.0) < 0.025
    expected = np.sqrt(np.mean(bounds**2)) / np.mean(bounds)  # 1.19 for this spread
    assert expected > 1.15
    assert abs(s["rms_over_crlb"] - expected) < 0.03 * expected
    assert abs(s["rms_normalised"] - 1.0) < 0.025


def test_an_inefficient_estimator_is_seen_in_both_figures():
    bounds = np.full(20_000, 2.0)  # equal bounds: the two figures agree
    s = _stats(bounds, 1.3, seed=5)
    assert abs(s["rms_in_crlb"] - 1.3) < 0.035
    assert abs(s["rms_over_crlb"] - s["rms_in_crlb"]) < 1e-12
    assert abs(s["rms_normalised"] - 1.0) < 0.025  # its own sigma (1.3 × the bound) is honest


def test_terms_without_a_bound_are_left_out():
    e = np.array([1.0, 2.0, 3.0])
    assert rms_in_units(e, np.array([1.0, np.nan, 0.0])) == 1.0
    assert np.isnan(rms_in_units(e, np.array([np.nan, np.nan, np.nan])))

"""Monte Carlo of heights as they are (bench/montecarlo_heights.py) on the simulator's random days.

- ``paper_day``, 20 seeds, the day given in sensors.json (option ``fixed``);
- ``full_day``, 10 seeds, ADS-B/WAM geometric heights and nothing given (option ``auto`` estimates the day);
- ``paper_day``, 20 seeds, only the geoid undulation given: the day estimated from the radar geometry
  (option ``radar``, :mod:`estimator.day_from_radar`).

Each against the same seeds of its standard-day base preset (``paper``, ``full``: the same traffic, sensors
and noise draws; heights = FL · 30.48 m), so that what the day costs is measured apart from what the
estimator achieves anyway. Checked: the range terms (the ones the heights move) meet the acceptance — 95 %
band in 93–97 % (whole percent), RMS error / CRLB ≤ 1.2; every term class's coverage and RMS error / CRLB
stay within sampling noise of the standard day (3 points, 5 %); the estimated temperature deviation and
QNH within their 95 % bands; and ``atmosphere="ignore"`` on the same data misses the range-bias bands.

Measured when written (seeds 0–19 / 0–9): the standard day itself leaves some classes outside the absolute
acceptance (``full``: eccentricities 91–93 %, RMS/CRLB up to 1.29 for time biases, delays and ADS-B
latencies; ``paper``: eccentricity sine 92.9 %), and the days match it within those tolerances.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench.montecarlo_heights import format_result, run

Z95 = 1.959963984540054


def _compare(day: dict, base: dict, option: str, base_option: str | None = None) -> None:
    terms, ref = day["summary"][option], base["summary"][base_option or option]
    for name in ("range_bias_m", "range_gain"):
        assert 93 <= round(100 * terms[name]["coverage95"]) <= 97, name
        assert terms[name]["rms_over_crlb"] <= 1.2, name
    for name, s in terms.items():
        assert abs(s["coverage95"] - ref[name]["coverage95"]) <= 0.03 + 1e-9, name
        assert s["rms_over_crlb"] <= 1.05 * ref[name]["rms_over_crlb"], name
    ignored = day["summary"]["ignore"]["range_bias_m"]
    assert ignored["coverage95"] < 0.5 and ignored["rms_normalised"] > 3.0


@pytest.fixture(scope="module")
def paper_base():
    """The standard day's figures on the same 20 seeds (the same traffic, sensors and noise draws)."""
    base = run("paper", range(20), "fixed", ignore_seeds=0)
    print(format_result(base))
    return base


@pytest.mark.slow
def test_paper_day_with_the_day_in_sensors_json(paper_base):
    day = run("paper_day", range(20), "fixed", ignore_seeds=4)
    print(format_result(day))
    _compare(day, paper_base, "fixed")


@pytest.mark.slow
def test_paper_day_estimated_from_the_radar_geometry(paper_base):
    """Nothing of the weather given (only the geoid undulation, which a geoid model knows): the day estimated
    from the radar geometry jointly with the biases (option ``radar``). Besides the comparison with the
    standard day, the day's own bands: RMS of z within the 99 % interval of 20 draws, √(χ²₂₀/20) in
    [0.61, 1.41] (widened to [0.6, 1.45]), and at most 3 of 20 outside the 95 % band (P = 0.016 if honest)."""
    day = run("paper_day", range(20), "radar", ignore_seeds=2, give="geoid")
    print(format_result(day))
    _compare(day, paper_base, "radar", "fixed")
    for name in ("temperature_deviation_k", "qnh_hpa"):
        z = np.array([row[name]["z"] for row in day["seeds"]])
        assert all(row["used"] == "radar" for row in day["seeds"])
        assert 0.6 <= float(np.sqrt(np.mean(z**2))) <= 1.45, (name, z)
        assert int(np.sum(np.abs(z) > Z95)) <= 3, (name, z)


@pytest.mark.slow
def test_full_day_estimates_the_day_from_geometric_heights():
    day = run("full_day", range(10), "auto", ignore_seeds=3)
    base = run("full", range(10), "auto", ignore_seeds=0)
    print(format_result(day))
    print(format_result(base))
    _compare(day, base, "auto")
    for row in day["seeds"]:
        assert row["used"] == "estimate"
        for name in ("temperature_deviation_k", "qnh_hpa"):
            assert abs(row[name]["z"]) <= Z95, (row["seed"], name)

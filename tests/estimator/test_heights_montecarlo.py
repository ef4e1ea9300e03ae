"""Monte Carlo of heights as they are (bench/montecarlo_heights.py) on the simulator's random days.

- ``paper_day``, 20 seeds, the day given in sensors.json (option ``fixed``);
- ``full_day``, 10 seeds, ADS-B/WAM geometric heights and nothing given (option ``auto`` estimates the day).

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

import pytest

from bench.montecarlo_heights import format_result, run

Z95 = 1.959963984540054


def _compare(day: dict, base: dict, option: str) -> None:
    terms, ref = day["summary"][option], base["summary"][option]
    for name in ("range_bias_m", "range_gain"):
        assert 93 <= round(100 * terms[name]["coverage95"]) <= 97, name
        assert terms[name]["rms_over_crlb"] <= 1.2, name
    for name, s in terms.items():
        assert abs(s["coverage95"] - ref[name]["coverage95"]) <= 0.03 + 1e-9, name
        assert s["rms_over_crlb"] <= 1.05 * ref[name]["rms_over_crlb"], name
    ignored = day["summary"]["ignore"]["range_bias_m"]
    assert ignored["coverage95"] < 0.5 and ignored["rms_normalised"] > 3.0


@pytest.mark.slow
def test_paper_day_with_the_day_in_sensors_json():
    day = run("paper_day", range(20), "fixed", ignore_seeds=4)
    base = run("paper", range(20), "fixed", ignore_seeds=0)
    print(format_result(day))
    print(format_result(base))
    _compare(day, base, "fixed")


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

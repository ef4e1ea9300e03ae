"""No systematic error left in the radar time biases (issue 15's low-noise acceptance), measured as it can be.

The same seed simulated at full noise and at one fifth of it draws the same standard-normal noise, so each
term's error splits into the noise draw's part (proportional to the noise) and the systematic part b that
does not shrink (:mod:`bench.systematic`, β = b / σ(×0.2)). "At one fifth of the noise, no term beyond 3σ"
asks that β be small; beyond β, the z of a term at ×0.2 is the z of the same seed at full noise — a normal
draw, beyond 3 in 14 % of honest 56-term samples.

Seeds 0–7 of ``paper`` (7 channels: 56 time biases), measured: max |β| 0.58, RMS β 0.23; max |z| at ×0.2
3.33 (R1-psr, seed 1), at ×1 3.12 for the same term — the same draw (|z(×0.2) − z(×1)| ≤ 0.46 for every
term). Seeds 8–15 (not asserted): max |β| 0.41, RMS 0.21, max |z| 2.84 at ×0.2 and 2.82 at ×1. The measure
sees what does not scale: at ×0.05 the Mode C quantisation (100 ft SSR, 25 ft Mode S, a constant height
error per aircraft and level, hence a ground-range error ≈ Δh·h/ρ) gives max |β| 1.51, RMS 0.53 (0.68 / 0.31
with the quantisation switched off in the simulator) — ≈ 0.15 σ at ×0.2.
Thresholds: |β| ≤ 1 for every time-bias term, RMS β ≤ 0.4, |z(×0.2) − z(×1)| ≤ 1.
"""

import numpy as np
import pytest

from bench.systematic import format_summary, split_errors, summary
from estimator.types import RADAR_TERMS

SEEDS = range(8)


@pytest.mark.slow
def test_no_systematic_time_bias_error_at_one_fifth_of_the_noise():
    t = split_errors("paper", SEEDS, 0.2)
    print(format_summary(summary(t)))
    k = RADAR_TERMS.index("time_bias_s")
    beta = t.beta[:, :, k]
    assert beta.shape == (8, 7)
    assert np.max(np.abs(beta)) <= 1.0
    assert np.sqrt(np.mean(beta**2)) <= 0.4
    # the low-noise z is the full-noise z of the same draw: what lies beyond 3σ at ×0.2 is noise, not model
    assert np.max(np.abs(t.z_low[:, :, k] - t.z_full[:, :, k])) <= 1.0

"""ADS-B position quality: NACp → 95 % bound (EPU) → per-axis sigma (the one table of the estimator).

RTCA DO-260B, navigation accuracy category for position: NACp k bounds the horizontal position error
at 95 % by EPU_k. With the error a circular 2-D Gaussian of per-axis sigma σ, the 95 % radius is
σ·sqrt(2 ln 20) ≈ 2.4477 σ, hence σ = EPU / sqrt(2 ln 20).

NACp 0 means "EPU ≥ 10 NM or unknown" and carries no usable bound: it maps to nan like a missing
NACp, and callers substitute their own default for both.
"""

from __future__ import annotations

import numpy as np

NACP_EPU_95_M = np.array([np.nan, 18520.0, 7408.0, 3704.0, 1852.0, 926.0, 555.6, 185.2, 92.6, 30.0, 10.0, 3.0])
"""(12,) 95 % horizontal position bound (EPU, metres) of NACp 0..11; nan for NACp 0 (unknown)."""
RAYLEIGH_95 = float(np.sqrt(2.0 * np.log(20.0)))
"""Radius containing 95 % of a circular 2-D Gaussian, in per-axis sigmas (≈ 2.4477)."""


def nacp_sigma_m(nacp: np.ndarray) -> np.ndarray:
    """Per-axis sigma (m) of reports with NACp ``nacp`` (n,): EPU / sqrt(2 ln 20); nan for NACp 0, missing
    (nan) or out-of-range values."""
    nacp = np.asarray(nacp, dtype=np.float64)
    known = np.isfinite(nacp) & (nacp >= 0) & (nacp <= 11) & (nacp == np.round(nacp))
    out = np.full(nacp.shape, np.nan)
    out[known] = NACP_EPU_95_M[nacp[known].astype(np.int64)] / RAYLEIGH_95
    return out

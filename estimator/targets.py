"""Target biases (paper 3.4 radar, 3.7 ADS-B): which aircraft carry which per-aircraft terms, and the
fleet value given to aircraft that the data cannot determine.

The per-aircraft terms themselves — SSR and Mode S transponder delays d_j^ssr, d_j^modes (3.4) and
ADS-B time biases Δt_j (3.7) — are parameters of the one exact fusion of
:mod:`estimator.sensor_fusion`; this module holds what is specific to targets around it.
"""

from __future__ import annotations

import numpy as np

from estimator.problem import Problem

MAD_TO_SIGMA = 1.4826
"""Median absolute deviation → standard deviation of a normal distribution."""


def delay_modes_of_tracks(problem: Problem) -> np.ndarray:
    """(T, 2) bool: aircraft j has used plots of reply mode ssr (0) / modes (1)."""
    out = np.zeros((problem.index.n_tracks, 2), dtype=bool)
    mode = problem.channel_mode[problem.channel]
    for m in (0, 1):
        out[np.unique(problem.track[mode == m]), m] = True
    return out


def fleet_spread(estimates: np.ndarray, sigmas: np.ndarray) -> float:
    """Spread of a per-aircraft term across the fleet, net of its estimation noise (paper 3.6–3.7).

    With estimates x_j (m,) of true values spread by s around the fleet value and estimation sigmas
    σ_j (m,), Var(x_j) ≈ s² + mean σ²; the spread is estimated robustly as
    ``s = sqrt(max(MAD_σ(x)² − mean(σ²), 0))`` with MAD_σ = 1.4826·median|x − median x| (the standard
    deviation for fewer than three aircraft). It is the sigma of the fleet value given to an aircraft
    with reports but no straight segment.
    """
    x = np.asarray(estimates, dtype=np.float64)
    s = np.asarray(sigmas, dtype=np.float64)
    if x.size == 0:
        return 0.0
    mad = MAD_TO_SIGMA * np.median(np.abs(x - np.median(x))) if x.size > 2 else float(np.std(x))
    return float(np.sqrt(max(mad**2 - float(np.mean(s**2)), 0.0)))

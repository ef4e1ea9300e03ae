"""The estimator's state between Gauss–Newton passes: plain data (numpy arrays, floats, str).

Every field is what a pass needs from the previous one, so a worker on any host can run the next pass
from the stored state and the problem alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimator.problem import DEFAULT_WAM_SIGMA_M

PHASES = ("radar", "adsb_wam")
"""``radar``: the radar stages (paper 3.2–3.4, and every sensor at once in joint mode); ``adsb_wam``: the
staged ADS-B and WAM stages (3.5–3.9) on the bias-corrected radar data."""


@dataclass
class State:
    """Estimator state between passes. P parameters (:class:`~estimator.problem.ParameterIndex`),
    C radar channels, S segments."""

    iteration: int  # radar passes fused so far
    x: np.ndarray  # (P,) joint parameters (radar, then ADS-B/WAM)
    noise: np.ndarray  # (C,2) sigma range_m, azimuth_deg used as weights
    segment_velocity: np.ndarray  # (S,2) plane velocity of each segment for the time-bias columns of H_b
    segment_position: np.ndarray  # (S,2) plane position of each segment at its reference time
    segment_rejected: np.ndarray | None = None  # (S,) bool: failed the goodness-of-fit test, left out
    done: bool = False
    stage: str = "radar_track"  # stage that runs next (radar_track | adsb_wam | report)
    progress: float = 0.0
    sigma: np.ndarray | None = None  # (P,) 1-sigma of the latest fusion
    observable: np.ndarray | None = None  # (P,) bool
    active: np.ndarray | None = None  # (P,) bool: carried by data
    theta_cov: np.ndarray | None = None  # (6C,6C) covariance of the channel terms
    residual_sums: np.ndarray | None = None  # (C, len(RESIDUAL_COLUMNS)) of the latest radar pass
    first_residual_sums: np.ndarray | None = None  # the same of the first pass (no correction yet)
    timings: dict = field(default_factory=dict)
    history: list = field(default_factory=list)
    phase: str = "radar"  # one of PHASES
    adsb_wam_iteration: int = 0  # staged ADS-B/WAM passes fused so far
    adsb_wam_noise: np.ndarray = field(default_factory=lambda: np.array([1.0, DEFAULT_WAM_SIGMA_M]))
    """(2,) ADS-B noise scale (times the NACp sigma) and WAM per-axis sigma in metres."""
    radar_sigma: np.ndarray | None = None  # (P,) radar-stage sigmas before the time-reference shift
    radar_observable: np.ndarray | None = None  # (P,) bool
    crlb: np.ndarray | None = None  # (P,) Cramér-Rao bound sigma of the joint problem
    time_shift_s: float = 0.0  # time-reference shift applied to every time bias
    adsb_wam_sums: np.ndarray | None = None  # (2,3) ADS-B / WAM Σ rᵀWr, degrees of freedom, reports
    day: np.ndarray | None = None  # (2,) (ΔT K, QNH hPa) estimated from the radar geometry (None: not estimated)
    day_covariance: np.ndarray | None = None  # (2,2) its covariance (estimator.day_from_radar)

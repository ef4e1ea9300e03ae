"""Gates and tolerances of the association (:class:`AssociationOptions`).

Every tolerance of a bias is a bound ``b`` read as ``bias_bound_sigmas`` sigma of a zero-mean Gaussian
(``sigma = b / bias_bound_sigmas``); every gate on a 2-D residual is a chi-square quantile with 2 degrees
of freedom, ``g = chi2_2(1 - p) = -2 ln p``, so that a correct row falls outside with probability ``p``.
Where each option enters is stated in the module of its step (:mod:`estimator.association`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

from scipy.stats import chi2

__all__ = ["AssociationOptions"]


@dataclass(frozen=True)
class AssociationOptions:
    """Gates and tolerances of :func:`estimator.association.associate` (the step modules say where each enters)."""

    max_speed_mps: float = 400.0
    """Fastest ground speed considered (track initiation, joining strands across a gap)."""
    noise_scale: float = 1.5
    """Multiplier of the prior measurement sigmas in every gate (the real noise is not known yet)."""
    range_bias_m: float = 200.0
    """Bound of a radar channel's range bias (plus range gain times range) tolerated by the gates."""
    azimuth_bias_deg: float = 0.2
    """Bound of a radar channel's azimuth bias (plus eccentricity)."""
    time_bias_s: float = 1.0
    """Bound of a radar channel's time bias."""
    adsb_time_bias_s: float = 1.5
    """Bound of an aircraft's ADS-B latency."""
    wam_time_bias_s: float = 0.5
    """Bound of a WAM sensor's time bias."""
    wam_bias_m: float = 100.0
    """Bound of a WAM cell's position bias (per axis)."""
    bias_bound_sigmas: float = 2.0
    """The bounds above are taken as this many sigma of a zero-mean Gaussian tolerance."""
    adsb_sigma_m: float = 30.0
    """ADS-B position sigma when a report has no NACp."""
    wam_sigma_m: float = 50.0
    """WAM position sigma (per axis)."""
    height_gate_m: float = 120.0
    """Largest difference between two Mode C / barometric heights of one aircraft at one time."""
    vertical_rate_mps: float = 8.0
    """Vertical-rate allowance added to the height gate per second of extrapolation (local tracks)."""
    max_acceleration_mps2: float = 15.0
    """Manoeuvre acceleration covered at 2 sigma by the extrapolation gates."""
    typical_acceleration_mps2: float = 2.0
    """Acceleration sigma used to choose between the two pairings of two same-code aircraft that met."""
    track_ambiguity_margin: float = 4.0
    """Cost (-2 log-likelihood) by which a row's best local track must beat a second confirmed one; closer
    is an ambiguous encounter of two same-code aircraft and both tracks end (no track carries two)."""
    gate_probability: float = 1e-3
    """Probability that a correct row falls outside the plot/link gate (chi-square, 2 dof)."""
    track_gate_probability: float = 1e-4
    """The same for the local tracker's gate."""
    link_min_fraction: float = 0.8
    """Fraction of compared rows inside the gate for two strands to pass as one aircraft."""
    cannot_link_fraction: float = 0.5
    """Below this fraction (at least 3 rows compared) two strands cannot be one aircraft."""
    link_min_points: int = 2
    """Fewest compared rows for two strands to pass."""
    max_link_points: int = 40
    """Most rows compared per strand pair (evenly spread over the overlap)."""
    ambiguity_margin: float = 16.0
    """Summed d^2 by which the best aircraft must beat the second for a strand to join it."""
    plot_ambiguity_margin: float = 6.0
    """d^2 by which the best aircraft must beat the second for a single row to join it."""
    min_aircraft_rows: int = 6
    """Fewest secondary rows of an aircraft made here."""
    min_aircraft_duration_s: float = 30.0
    """Shortest aircraft made here."""
    continuity_gap_s: float = 60.0
    """Longest gap joined by the continuity test (squawk change, coverage gap)."""
    max_extrapolation_s: float = 20.0
    """Furthest a trajectory is extrapolated beyond its first/last row for a gate."""
    nominal_height_m: float = 6000.0
    """Height used to place a primary plot on the plane before its aircraft is known (search only)."""
    max_height_m: float = 15000.0
    """Highest aircraft considered when searching candidates for a primary plot."""
    track_process_noise: float = 200.0
    """Acceleration spectral density (m^2/s^3) of the local tracker's constant-velocity model."""
    smoother_process_noise: float = 1.0
    """Jerk spectral density (m^2/s^5) of the smoother's constant-acceleration model."""
    interpolation_process_noise: float = 10.0
    """Acceleration spectral density (m^2/s^3) added to a trajectory's covariance between smoothed states."""
    grid_cell_m: float = 10000.0
    """Cell size of the candidate search grid."""
    grid_bucket_s: float = 60.0
    """Time bucket of the candidate search grid."""
    window_s: float = 7200.0
    """Core length of a time window (:mod:`estimator.association.windows`): a recording spanning longer is
    associated window by window and stitched; a shorter one in one piece, exactly as before. Two hours: longer
    than the simulator's scenarios (1.5 h, which stay one window) and than most flights, twelve windows a day
    to spread over workers, the overlaps add ``2 window_overlap_s / window_s`` = 25 % rows; on the benchmark
    day (2,015 flights, 6.65 M rows) a window reads ~0.7 M rows and the association's peak falls from 3.4 to
    1.6 GB (``python -m bench.bench_association_windows``)."""
    window_overlap_s: float = 900.0
    """Seconds of data each window reads beyond each end of its core. It must exceed what one decision of the
    association can span: a local track bridges at most ``max(3.5 scans, max_extrapolation_s)`` (~45 s), the
    continuity test ``continuity_gap_s`` plus a scan (~75 s), an aircraft must last ``min_aircraft_duration_s``
    (30 s); 900 s is ten times that, so a row at a core border is associated with a quarter hour of its
    aircraft on either side, and neighbouring windows share hundreds of rows per aircraft to stitch on.
    At most ``window_s / 2`` (only neighbouring windows share rows)."""

    def __post_init__(self) -> None:
        positive = (
            "max_speed_mps",
            "noise_scale",
            "range_bias_m",
            "azimuth_bias_deg",
            "time_bias_s",
            "adsb_time_bias_s",
            "wam_time_bias_s",
            "wam_bias_m",
            "bias_bound_sigmas",
            "adsb_sigma_m",
            "wam_sigma_m",
            "height_gate_m",
            "max_acceleration_mps2",
            "typical_acceleration_mps2",
            "continuity_gap_s",
            "max_extrapolation_s",
            "nominal_height_m",
            "max_height_m",
            "track_process_noise",
            "smoother_process_noise",
            "interpolation_process_noise",
            "grid_cell_m",
            "grid_bucket_s",
            "min_aircraft_duration_s",
            "window_s",
            "window_overlap_s",
        )
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"association option {name} must be a finite number > 0, got {v!r}")
        if self.vertical_rate_mps < 0:
            raise ValueError("association option vertical_rate_mps must be >= 0")
        for name in ("gate_probability", "track_gate_probability"):
            v = getattr(self, name)
            if not 0.0 < v < 0.5:
                raise ValueError(f"association option {name} must be within (0, 0.5), got {v!r}")
        if not 0.0 < self.cannot_link_fraction < self.link_min_fraction <= 1.0:
            raise ValueError("association options need 0 < cannot_link_fraction < link_min_fraction <= 1")
        if self.link_min_points < 1 or self.max_link_points < max(3, self.link_min_points):
            raise ValueError(
                "association options need link_min_points >= 1 and max_link_points >= max(3, link_min_points)"
            )
        if self.min_aircraft_rows < 2:
            raise ValueError("association option min_aircraft_rows must be >= 2")
        if self.ambiguity_margin < 0 or self.plot_ambiguity_margin < 0 or self.track_ambiguity_margin < 0:
            raise ValueError("association ambiguity margins must be >= 0")
        if self.window_overlap_s > self.window_s / 2:
            raise ValueError("association option window_overlap_s must be at most window_s / 2")
        if self.max_height_m <= self.nominal_height_m:
            raise ValueError("association option max_height_m must exceed nominal_height_m")

    @property
    def gate(self) -> float:
        """Plot/link gate ``g = chi2_2(1 - gate_probability)`` on ``d^T S^-1 d``."""
        return float(chi2.ppf(1.0 - self.gate_probability, 2))

    @property
    def track_gate(self) -> float:
        """Local tracker gate ``chi2_2(1 - track_gate_probability)``."""
        return float(chi2.ppf(1.0 - self.track_gate_probability, 2))

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> "AssociationOptions":
        values = dict(values or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown association option(s): {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

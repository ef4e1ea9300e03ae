"""Options of an estimation run (validated at the top of :func:`estimator.estimate`)."""

from __future__ import annotations

from dataclasses import dataclass, fields, asdict
from typing import Any, Literal


@dataclass(frozen=True)
class EstimationOptions:
    mode: Literal["staged", "joint"] = "staged"
    """``staged``: radar first, then ADS-B and WAM (paper Fig. 1); ``joint``: one filter per aircraft."""
    iterations: int = 3
    """Gauss-Newton passes (correct, re-project, re-estimate) of the radar stage."""
    estimate_noise: bool = True
    """Re-estimate each channel's range/azimuth noise from the residuals (paper Table 1)."""
    transponder_delay_sigma_m: float = 30.0
    """Prior 1-sigma of one aircraft's transponder delay (per reply mode), fleet mean zero."""
    min_segment_duration_s: float = 60.0
    """Shortest constant-velocity segment used."""
    min_segment_plots: int = 8
    """Fewest plots of one channel that make that channel's part of a segment usable."""
    segment_significance: float = 1e-3
    """False-alarm probability of the chi-square test that ends a constant-velocity segment."""
    gof_significance: float = 1e-3
    """False-alarm probability of the per-segment serial-correlation test of the residuals
    (:mod:`estimator.goodness_of_fit`); segments that fail it leave the later passes. 0 switches it off."""
    associate: bool = True
    """Associate rows without a ``track`` label first (off when the caller has associated already)."""
    kinematics: Literal["geodesic", "plane"] = "geodesic"
    """Motion of a constant-velocity segment: ``geodesic`` (a WGS-84 geodesic flown at constant ground speed,
    :mod:`estimator.kinematics`) or ``plane`` (a straight line of the system plane; regression tests only)."""
    reassociate: bool = True
    """After associating, estimate the radar biases once and associate again on corrected data (time and
    range/azimuth offsets); the second association is kept when it changes assignments. That first estimate
    is made on the radar plots of at most about 500,000 plots' worth of whole aircraft spread over the
    recording (every aircraft of a smaller recording)."""
    association_window_s: float = 7200.0
    """Length of the time windows the association works in (s): a recording spanning longer is associated
    window by window, each window with 900 s of its neighbours' data, and the windows' aircraft are joined
    across the borders (:mod:`estimator.association.windows`); the workers associate the windows in
    parallel. At least 1800 s. A shorter recording is associated in one piece."""
    atmosphere: Literal["auto", "estimate", "radar", "fixed", "ignore"] = "auto"
    """Height model of flight levels (:mod:`estimator.atmosphere`): ``fixed`` the atmosphere and geoid
    undulation of sensors.json (ISA and geoid 0, i.e. height = FL · 30.48 m, when absent); ``estimate``
    temperature deviation and QNH (and the geoid undulation where sensors.json gives none) from ADS-B/WAM
    reports with ``geometric_height_m``, their uncertainty carried into the radar sigmas, or from the radar
    geometry when there are none; ``radar`` temperature deviation and QNH from the radar geometry, jointly
    with the biases (:mod:`estimator.day_from_radar`; eleven extra track passes per pass); ``auto``
    ``estimate`` when enough such reports exist and sensors.json gives no atmosphere, else ``fixed`` (so a
    recording with neither keeps height = FL · 30.48 m: on a real day ask ``radar``, which finds the
    temperature deviation to about 0.6 K on the paper scenario); ``ignore`` height = FL · 30.48 m whatever is
    known (regression only)."""

    def __post_init__(self) -> None:
        if self.mode not in ("staged", "joint"):
            raise ValueError(f"mode must be 'staged' or 'joint', not {self.mode!r}")
        if not (1 <= self.iterations <= 20):
            raise ValueError("iterations must be within 1..20")
        if not (self.transponder_delay_sigma_m > 0):
            raise ValueError("transponder_delay_sigma_m must be > 0")
        if not (self.min_segment_duration_s > 0):
            raise ValueError("min_segment_duration_s must be > 0")
        if self.kinematics not in ("geodesic", "plane"):
            raise ValueError(f"kinematics must be 'geodesic' or 'plane', not {self.kinematics!r}")
        if self.atmosphere not in ("auto", "estimate", "radar", "fixed", "ignore"):
            raise ValueError(
                f"atmosphere must be 'auto', 'estimate', 'radar', 'fixed' or 'ignore', not {self.atmosphere!r}"
            )
        if not (1800.0 <= self.association_window_s < float("inf")):
            raise ValueError("association_window_s must be a number of seconds >= 1800")
        if self.min_segment_plots < 3:
            raise ValueError("min_segment_plots must be >= 3")
        if not (0 <= self.gof_significance < 0.5):
            raise ValueError("gof_significance must be within [0, 0.5)")
        if not (0 < self.segment_significance < 0.5):
            raise ValueError("segment_significance must be within (0, 0.5)")

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> "EstimationOptions":
        values = dict(values or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown option(s): {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

"""Result types of the estimator, shaped like the report of ``shared/contract/api.md``."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

Z95 = 1.959963984540054
"""Two-sided 95% quantile of the standard normal distribution."""


@dataclass(frozen=True)
class Term:
    """One estimated quantity: estimate, 1-sigma, 95% band, Cramér-Rao bound sigma, observability.

    ``reference``: the term is fixed by a convention, not estimated (e.g. the ADS-B time bias, which is the
    time reference: zero by definition). Every term serialises with the same keys."""

    estimate: float
    sigma: float
    crlb_sigma: float | None = None
    observable: bool = True
    reference: bool = False

    @property
    def ci95(self) -> tuple[float, float]:
        return (self.estimate - Z95 * self.sigma, self.estimate + Z95 * self.sigma)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "estimate": _finite(self.estimate),
            "sigma": _finite(self.sigma),
            "ci95": [_finite(v) for v in self.ci95],
        }
        out["crlb_sigma"] = None if self.crlb_sigma is None else _finite(self.crlb_sigma)
        out["observable"] = bool(self.observable)
        out["reference"] = bool(self.reference)
        return out


def _finite(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


@dataclass
class ChannelResult:
    """Biases of one virtual sensor (a radar channel, an ADS-B or a WAM sensor)."""

    sensor: str
    channel: str  # psr | ssr | modes | adsb | wam
    plots: int
    targets: int
    terms: dict[str, Term] = field(default_factory=dict)  # keys from types.RADAR_TERMS (radar), time_bias_s
    noise: dict[str, float] | None = None  # {"range_m", "azimuth_deg"} for radars
    extra: dict[str, Any] = field(default_factory=dict)  # diagnostics (chi2 per dof, ...)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "sensor": self.sensor,
            "channel": self.channel,
            "plots": self.plots,
            "targets": self.targets,
        }
        if self.noise is not None:
            out["noise"] = {k: _finite(v) for k, v in self.noise.items()}
        for name, term in self.terms.items():
            out[name] = term.to_json()
        out.update(self.extra)
        return out


@dataclass
class TargetResult:
    """Biases of one aircraft: transponder delays per reply mode, ADS-B time bias."""

    target: str
    address: str | None = None
    mode3a: str | None = None
    terms: dict[str, Term] = field(
        default_factory=dict
    )  # ssr_transponder_delay_m, modes_transponder_delay_m, adsb_time_bias_s
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"target": self.target, "address": self.address or None, "mode3a": self.mode3a or None}
        for name, term in self.terms.items():
            out[name] = term.to_json()
        out.update(self.extra)
        return out


@dataclass
class CellResult:
    """X/Y bias of one WAM cell."""

    sensor: str
    cell: tuple[int, int]
    center_lat_deg: float
    center_lon_deg: float
    plots: int
    terms: dict[str, Term] = field(default_factory=dict)  # x_bias_m, y_bias_m

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "sensor": self.sensor,
            "cell": list(self.cell),
            "center_lat_deg": self.center_lat_deg,
            "center_lon_deg": self.center_lon_deg,
            "plots": self.plots,
        }
        for name, term in self.terms.items():
            out[name] = term.to_json()
        return out


@dataclass
class EstimationReport:
    """Everything the estimator returns for a recording (the contract report without ``job``)."""

    sensors: list[ChannelResult] = field(default_factory=list)
    targets: list[TargetResult] = field(default_factory=list)
    cells: list[CellResult] = field(default_factory=list)
    diagnostics: dict[str, Any] = field(default_factory=dict)  # stage timings, plot counts, iterations
    header: dict[str, Any] = field(default_factory=dict)  # schema/software version, units, options, recording

    def to_json(self) -> dict[str, Any]:
        return {
            **self.header,
            "sensors": [s.to_json() for s in self.sensors],
            "targets": [t.to_json() for t in self.targets],
            "cells": [c.to_json() for c in self.cells],
            "diagnostics": self.diagnostics,
        }

    def channel(self, sensor: str, channel: str) -> ChannelResult:
        for s in self.sensors:
            if s.sensor == sensor and s.channel == channel:
                return s
        raise KeyError((sensor, channel))

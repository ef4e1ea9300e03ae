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

    @classmethod
    def from_json(cls, value: dict[str, Any]) -> Term:
        """The term of its :meth:`to_json` form (a null number, not finite when written, reads as NaN)."""
        crlb = value.get("crlb_sigma")
        return cls(
            estimate=_number(value["estimate"]),
            sigma=_number(value["sigma"]),
            crlb_sigma=None if crlb is None else float(crlb),
            observable=bool(value.get("observable", True)),
            reference=bool(value.get("reference", False)),
        )


def _finite(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _number(v: float | None) -> float:
    return math.nan if v is None else float(v)


def _is_term(value: Any) -> bool:
    return isinstance(value, dict) and {"estimate", "sigma", "ci95"} <= value.keys()


def _terms_and_rest(value: dict[str, Any], fixed: tuple[str, ...]) -> tuple[dict[str, Term], dict[str, Any]]:
    """The terms of a row's JSON form (every value shaped as :meth:`Term.to_json`) and its other keys but
    ``fixed``, in their order."""
    terms = {k: Term.from_json(v) for k, v in value.items() if _is_term(v)}
    rest = {k: v for k, v in value.items() if k not in fixed and k not in terms}
    return terms, rest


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

    @classmethod
    def from_json(cls, value: dict[str, Any]) -> ChannelResult:
        terms, extra = _terms_and_rest(value, ("sensor", "channel", "plots", "targets", "noise"))
        noise = value.get("noise")
        return cls(
            sensor=value["sensor"],
            channel=value["channel"],
            plots=int(value["plots"]),
            targets=int(value["targets"]),
            terms=terms,
            noise=None if noise is None else {k: _number(v) for k, v in noise.items()},
            extra=extra,
        )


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

    @classmethod
    def from_json(cls, value: dict[str, Any]) -> TargetResult:
        terms, extra = _terms_and_rest(value, ("target", "address", "mode3a"))
        return cls(
            target=value["target"],
            address=value.get("address") or "",
            mode3a=value.get("mode3a") or "",
            terms=terms,
            extra=extra,
        )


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

    @classmethod
    def from_json(cls, value: dict[str, Any]) -> CellResult:
        terms, _ = _terms_and_rest(value, ())
        return cls(
            sensor=value["sensor"],
            cell=(int(value["cell"][0]), int(value["cell"][1])),
            center_lat_deg=float(value["center_lat_deg"]),
            center_lon_deg=float(value["center_lon_deg"]),
            plots=int(value["plots"]),
            terms=terms,
        )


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

    @classmethod
    def from_json(cls, value: dict[str, Any]) -> EstimationReport:
        """The report of its :meth:`to_json` form, e.g. a report the CLI or the service wrote, read back to apply
        its corrections to a recording (``correct(recording, EstimationReport.from_json(json.load(f)))``):
        every term's numbers as they were written (JSON keeps a float to the bit; a null reads as NaN). Keys
        beyond the report's own (``ingest``, ``change_alerts``) are left out."""
        own = ("sensors", "targets", "cells", "diagnostics", "ingest", "change_alerts")
        return cls(
            sensors=[ChannelResult.from_json(v) for v in value.get("sensors", [])],
            targets=[TargetResult.from_json(v) for v in value.get("targets", [])],
            cells=[CellResult.from_json(v) for v in value.get("cells", [])],
            diagnostics=dict(value.get("diagnostics", {})),
            header={k: v for k, v in value.items() if k not in own},
        )

    def channel(self, sensor: str, channel: str) -> ChannelResult:
        for s in self.sensors:
            if s.sensor == sensor and s.channel == channel:
                return s
        raise KeyError((sensor, channel))

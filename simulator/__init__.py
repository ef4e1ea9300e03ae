"""Traffic simulator (radar, ADS-B, WAM): the independent reference for the estimator.

Pure computation: :func:`simulate` returns an :class:`estimator.types.Recording` (radar plots, ADS-B and
WAM reports with the contract's error models) together with the :class:`~simulator.truth.Truth` that
produced it, the ideal (error-free) value of every row and the true aircraft of every row. Files are
written by ``atcbias simulate`` (:mod:`simulator.cli`).

Modules: :mod:`~simulator.scenario` (configuration), :mod:`~simulator.presets` (``paper``, ``small``,
``full``, ``small_full``, ``paper_day``, ``full_day``), :mod:`~simulator.trajectories` (aircraft motion; what
the simulator models that the estimator does not is listed there), :mod:`~simulator.geodesic_legs` (WGS-84
geodesic legs, speed changes and turns, the default), :mod:`~simulator.plane_legs` (the former plane legs),
:mod:`~simulator.vertical` (climbs, descents, level-offs), :mod:`~simulator.atmosphere` (pressure altitude →
height above the ellipsoid on a non-standard day), :mod:`~simulator.geometry` (stereographic plane, ECEF, ENU,
geodesics, radar horizon; pyproj only, independent of ``estimator.geodesy``), :mod:`~simulator.radar` (beam
crossings, coverage, error model, clutter), :mod:`~simulator.adsb` (ADS-B latency and NACp noise),
:mod:`~simulator.wam` (WAM bias field, cells), :mod:`~simulator.truth` (truth and its JSON file),
:mod:`~simulator.core` (``simulate``).
"""

from simulator.adsb import ReportIdeal
from simulator.atmosphere import Atmosphere, random_day
from simulator.core import SimulationResult, simulate
from simulator.presets import PRESETS, preset
from simulator.scenario import (
    AdsbConfig,
    AssociationConfig,
    ChannelConfig,
    FleetConfig,
    RadarConfig,
    Scenario,
    ScriptedAircraft,
    WamBump,
    WamConfig,
)
from simulator.trajectories import Fleet, GeodesicLeg, Leg, VerticalSegment
from simulator.truth import AdsbTruth, ChannelTruth, PlotIdeal, TargetTruth, Truth, WamTruth, ideal_plots
from simulator.wam import CellTruth

__all__ = [
    "simulate",
    "SimulationResult",
    "preset",
    "PRESETS",
    "Scenario",
    "RadarConfig",
    "ChannelConfig",
    "FleetConfig",
    "AdsbConfig",
    "WamConfig",
    "WamBump",
    "ScriptedAircraft",
    "AssociationConfig",
    "Truth",
    "ChannelTruth",
    "TargetTruth",
    "AdsbTruth",
    "WamTruth",
    "CellTruth",
    "PlotIdeal",
    "ReportIdeal",
    "ideal_plots",
    "Atmosphere",
    "random_day",
    "Fleet",
    "Leg",
    "GeodesicLeg",
    "VerticalSegment",
]

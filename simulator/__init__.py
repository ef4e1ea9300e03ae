"""Radar traffic simulator: the independent reference for the estimator.

Pure computation: :func:`simulate` returns an :class:`estimator.types.Recording` (radar plots with the
contract's error model) together with the :class:`~simulator.truth.Truth` that produced it and the
ideal (error-free) value of every plot. Files are written by ``atcbias simulate`` (:mod:`simulator.cli`).

Modules: :mod:`~simulator.scenario` (configuration), :mod:`~simulator.presets` (``paper``, ``small``),
:mod:`~simulator.trajectories` (analytic legs and turns), :mod:`~simulator.geometry` (stereographic
plane, ECEF, ENU, radar horizon; pyproj only, independent of ``estimator.geodesy``),
:mod:`~simulator.radar` (beam crossings, coverage, error model), :mod:`~simulator.truth` (truth and its
JSON file), :mod:`~simulator.core` (``simulate``).
"""

from simulator.core import SimulationResult, simulate
from simulator.presets import PRESETS, preset
from simulator.scenario import ChannelConfig, FleetConfig, RadarConfig, Scenario
from simulator.truth import ChannelTruth, PlotIdeal, TargetTruth, Truth, ideal_plots

__all__ = ["simulate", "SimulationResult", "preset", "PRESETS", "Scenario", "RadarConfig", "ChannelConfig",
           "FleetConfig", "Truth", "ChannelTruth", "TargetTruth", "PlotIdeal", "ideal_plots"]

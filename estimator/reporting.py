"""The report of a finished estimation: channel, target and cell rows (shared/contract/api.md).

No estimation happens here: every number comes from the final :class:`~estimator.state.State`.
``sigma`` is the estimator's own, widened by sqrt(max(1, χ²/dof)) of the channel's residuals where they
exceed the noise model; ``crlb_sigma`` is the Cramér-Rao bound of the joint problem of this data set.
"""

from __future__ import annotations

from datetime import datetime, timezone
from importlib import metadata

import numpy as np

from estimator.adsb_reference import AdsbComparison, channel_accuracy
from estimator.problem import N_TERMS, REPORT_ADSB, Problem
from estimator.results import CellResult, ChannelResult, EstimationReport, TargetResult, Term
from estimator.state import State
from estimator.targets import delay_modes_of_tracks, fleet_spread
from estimator.track_stage import RS, chi2_dof, chi2_inflation
from estimator.types import RADAR_TERMS

TIME_REFERENCE_RADAR = "mean radar channel time bias = 0"
TIME_REFERENCE_ADSB = "fleet-mean ADS-B latency = 0 (GPS time)"
DELAY_TERMS = ((0, "ssr_transponder_delay_m"), (1, "modes_transponder_delay_m"))
"""Reply mode index and report name of the per-aircraft transponder delays."""


def term(state: State, i: int, scale: float = 1.0) -> Term:
    """Parameter ``i`` of the final state as a reported term, its sigma multiplied by ``scale``."""
    crlb = state.crlb if state.crlb is not None else state.sigma
    return Term(
        estimate=float(state.x[i]),
        sigma=float(state.sigma[i] * scale),
        crlb_sigma=float(crlb[i]),
        observable=bool(state.observable[i]),
    )


def rejected_plots(problem: Problem, state: State) -> np.ndarray:
    """(n,) bool: plots of segments that failed the goodness-of-fit test (:mod:`estimator.goodness_of_fit`)."""
    if state.segment_rejected is None:
        return np.zeros(problem.n_plots, dtype=bool)
    return state.segment_rejected[problem.segment]


def radar_channel_rows(
    problem: Problem, state: State, inflation: np.ndarray, comparison: AdsbComparison | None = None
) -> list[ChannelResult]:
    """One row per radar channel: the six terms of eq. (1)/(3), noise, plot accounting, χ²/dof and the
    accuracy before and after correction against the fused reference (:func:`accuracy_block`) and against
    ADS-B (:func:`estimator.adsb_reference.channel_accuracy` of ``comparison``, made here when None)."""
    idx = problem.index
    adsb = channel_accuracy(problem, state, comparison)
    misfit = rejected_plots(problem, state)
    used_ch = np.bincount(problem.channel[~misfit], minlength=idx.n_channels)
    misfit_ch = np.bincount(problem.channel[misfit], minlength=idx.n_channels)
    dof = chi2_dof(state.residual_sums)
    rows = []
    for c, (sensor, channel) in enumerate(problem.channels):
        targets = np.unique(problem.track[problem.channel == c]).size
        chi2 = state.residual_sums[c, RS["chi2"]]
        rows.append(
            ChannelResult(
                sensor=sensor,
                channel=channel,
                plots=int(problem.channel_plots[c]),
                targets=int(targets),
                terms={name: term(state, N_TERMS * c + k, inflation[c]) for k, name in enumerate(RADAR_TERMS)},
                noise={"range_m": float(state.noise[c, 0]), "azimuth_deg": float(state.noise[c, 1])},
                extra={
                    "plots_used": int(used_ch[c]),
                    "plots_excluded": {
                        **{r: int(v[c]) for r, v in problem.excluded.items()},
                        "model_misfit": int(misfit_ch[c]),
                    },
                    "chi2_per_dof": float(chi2 / dof[c]) if dof[c] > 0 else None,
                    "accuracy": {
                        "before_correction": accuracy_block(state.first_residual_sums, c),
                        "after_correction": accuracy_block(state.residual_sums, c),
                        "adsb_reference": adsb[c],
                    },
                },
            )
        )
    return rows


def target_rows(problem: Problem, state: State, inflation: np.ndarray) -> list[TargetResult]:
    """One row per aircraft with its transponder delays (paper 3.4); sigmas widened like the channels of
    that reply mode."""
    idx = problem.index
    modes_used = delay_modes_of_tracks(problem)
    mode_infl = [
        max([inflation[c] for c in range(idx.n_channels) if problem.channel_mode[c] == m] or [1.0]) for m in (0, 1)
    ]
    rows = []
    for j, label in enumerate(problem.tracks):
        terms = {name: term(state, int(idx.delay(j, m)), mode_infl[m]) for m, name in DELAY_TERMS if modes_used[j, m]}
        rows.append(
            TargetResult(
                target=str(label),
                address=problem.track_address[j] or None,
                mode3a=problem.track_mode3a[j] or None,
                terms=terms,
                extra={"plots": int(problem.track_start[j + 1] - problem.track_start[j])},
            )
        )
    return rows


def add_adsb_rows(problem: Problem, state: State, sensors: list[ChannelResult], targets: list[TargetResult]) -> str:
    """ADS-B time biases per aircraft (3.5–3.7) into ``targets`` and the ADS-B sensor rows into
    ``sensors``; returns the time reference in force.

    Aircraft with ADS-B reports but no straight segment get the fleet value (zero by the time reference)
    with the fleet's spread as sigma (:func:`estimator.targets.fleet_spread`), flagged not observable.
    """
    idx, reports = problem.index, problem.adsb_wam
    if reports is None or not idx.n_adsb:
        return TIME_REFERENCE_RADAR
    cols = np.asarray(idx.adsb_time(np.arange(idx.n_adsb)))
    own = np.flatnonzero(state.active[cols])
    if not own.size:
        return TIME_REFERENCE_RADAR
    by_label = {t.target: t for t in targets}
    spread = fleet_spread(state.x[cols[own]], state.sigma[cols[own]])
    for j in own:
        by_label[str(problem.tracks[j])].terms["adsb_time_bias_s"] = term(state, int(cols[j]))
    for label in reports.adsb_labels:
        target = by_label.get(str(label))
        if target is None:
            target = TargetResult(target=str(label), extra={"plots": 0})
            targets.append(target)
            by_label[str(label)] = target
        if "adsb_time_bias_s" not in target.terms:
            target.terms["adsb_time_bias_s"] = Term(estimate=0.0, sigma=spread, crlb_sigma=None, observable=False)
    n_adsb_rows = int((reports.kind == REPORT_ADSB).sum())
    for sensor, count in reports.adsb_reports.items():
        sensors.append(
            ChannelResult(
                sensor=sensor,
                channel="adsb",
                plots=count,
                targets=int(reports.adsb_labels.size),
                terms={"time_bias_s": Term(estimate=0.0, sigma=0.0, crlb_sigma=0.0, observable=True, reference=True)},
                extra={
                    "plots_used": n_adsb_rows,
                    "noise_scale": float(state.adsb_wam_noise[0]),
                    "fleet_spread_s": spread,
                    "time_reference": TIME_REFERENCE_ADSB,
                },
            )
        )
    return TIME_REFERENCE_ADSB


def wam_rows(problem: Problem, state: State) -> tuple[list[ChannelResult], list[CellResult]]:
    """WAM sensor rows (one time bias each, 3.9) and cell rows (X/Y bias per cell, 3.8–3.9)."""
    idx, reports = problem.index, problem.adsb_wam
    sensors: list[ChannelResult] = []
    cells: list[CellResult] = []
    if reports is None:
        return sensors, cells
    for w, sensor in enumerate(problem.recording.setup.wam):
        if sensor.id not in reports.wam_reports:
            continue
        rows = reports.wam == w
        sensors.append(
            ChannelResult(
                sensor=sensor.id,
                channel="wam",
                plots=reports.wam_reports[sensor.id],
                targets=int(np.unique(reports.track[rows]).size),
                terms={"time_bias_s": term(state, int(idx.wam_time(w)))},
                extra={
                    "plots_used": int(rows.sum()),
                    "noise_m": float(state.adsb_wam_noise[1]),
                    "cells": int((reports.cell_sensor == w).sum()),
                },
            )
        )
    if idx.n_cells:
        centres = (reports.cell_ij + 0.5) * reports.cell_size[:, None]
        lat_c, lon_c = problem.plane.to_geodetic(centres)
        for k in range(idx.n_cells):
            cells.append(
                CellResult(
                    sensor=problem.recording.setup.wam[int(reports.cell_sensor[k])].id,
                    cell=(int(reports.cell_ij[k, 0]), int(reports.cell_ij[k, 1])),
                    center_lat_deg=float(lat_c[k]),
                    center_lon_deg=float(lon_c[k]),
                    plots=int(reports.cell_reports[k]),
                    terms={"x_bias_m": term(state, int(idx.cell(k, 0))), "y_bias_m": term(state, int(idx.cell(k, 1)))},
                )
            )
    return sensors, cells


def diagnostics(problem: Problem, state: State, time_reference: str) -> dict:
    """Mode, passes and their history, stage timings, plot/segment/aircraft counts, association."""
    rejected = 0 if state.segment_rejected is None else int(state.segment_rejected.sum())
    out = {
        "mode": problem.options.mode,
        "iterations": state.iteration,
        "history": state.history,
        "timings_s": state.timings,
        "plots_used": int(problem.n_plots - rejected_plots(problem, state).sum()),
        "segments": int(problem.segment_track.shape[0]),
        "segments_rejected_model_misfit": rejected,
        "aircraft": int(problem.index.n_tracks),
        "kinematics": problem.options.kinematics,
        "time_reference": time_reference,
    }
    if state.time_shift_s:
        out["radar_frame_shift_s"] = state.time_shift_s
    if problem.association is not None:
        out["association"] = problem.association.to_json()
        out["reassociation_changed_rows"] = problem.reassociation_changes
    return out


SCHEMA_VERSION = 2
"""Version of the report's JSON layout (1: the first contract; 2: header block, every term with the same keys,
``reference`` terms, per-channel ``accuracy``). Fields added without changing the layout of existing ones, such
as ``accuracy.adsb_reference``, keep the version."""

UNITS = {
    "range_bias_m": "m",
    "range_gain": "1 (dimensionless: 1e-6 = 1 ppm = 0.1 m at 100 km)",
    "azimuth_bias_deg": "deg",
    "eccentricity_sin_deg": "deg",
    "eccentricity_cos_deg": "deg",
    "time_bias_s": "s",
    "ssr_transponder_delay_m": "m",
    "modes_transponder_delay_m": "m",
    "adsb_time_bias_s": "s",
    "x_bias_m": "m (east on the system plane)",
    "y_bias_m": "m (north on the system plane)",
}
"""Unit of every reported term (also in its name)."""

SIGMA_DEFINITION = (
    "sigma: the estimator's 1-sigma. Radar terms and transponder delays: sigma_post x sqrt(max(1, chi2/dof)) of "
    "the channel's residuals, sigma_post the radar stage's posterior (= crlb_sigma on radar-only data and in "
    "joint mode; in staged mode with ADS-B/WAM the radar stage uses the radar data only, so sigma may exceed "
    "crlb_sigma beyond that factor). ADS-B/WAM terms, and transponder delays, in staged mode with ADS-B/WAM: "
    "the ADS-B/WAM stage's posterior on all of the aircraft's data with the radar channel terms' uncertainty "
    "carried in (consider covariance); delays widened as above. crlb_sigma: the Cramer-Rao bound of the joint "
    "problem of "
    "this data set (all sensors and segments)."
)


def software_version() -> str:
    """Installed version of the product, or ``unknown`` when it runs from a source tree without metadata."""
    try:
        return metadata.version("atc-bias-estimator")
    except metadata.PackageNotFoundError:
        return "unknown"


def _utc(t: float) -> str:
    return datetime.fromtimestamp(float(t), tz=timezone.utc).isoformat().replace("+00:00", "Z")


def recording_block(problem: Problem) -> dict:
    """The recording as the estimator saw it: time span (ISO 8601 UTC) per table and overall, sensors."""
    rec = problem.recording
    spans = {}
    for name in ("radar", "adsb", "wam"):
        table = getattr(rec, name)
        if table is not None and len(table):
            t = table.time[np.isfinite(table.time)]
            if t.size:
                spans[name] = [_utc(t.min()), _utc(t.max())]
    starts = [v[0] for v in spans.values()]
    ends = [v[1] for v in spans.values()]
    setup = rec.setup
    sensors = (
        [
            {
                "id": r.id,
                "kind": "radar",
                "lat_deg": r.lat_deg,
                "lon_deg": r.lon_deg,
                "alt_m": r.alt_m,
                "channels": list(r.channels),
                "rotation_period_s": r.rotation_period_s,
                "sac": r.sac,
                "sic": r.sic,
            }
            for r in setup.radars
        ]
        + [{"id": a.id, "kind": "adsb", "sac": a.sac, "sic": a.sic} for a in setup.adsb]
        + [{"id": w.id, "kind": "wam", "sac": w.sac, "sic": w.sic, "cell_size_m": w.cell_size_m} for w in setup.wam]
    )
    return {
        "span_utc": [min(starts), max(ends)] if starts else None,
        "table_spans_utc": spans,
        "projection_center": {"lat_deg": setup.projection_center[0], "lon_deg": setup.projection_center[1]},
        "date": setup.date,
        "sensors": sensors,
        "tables": rec.table_counts(),
    }


def accuracy_block(sums: np.ndarray | None, c: int) -> dict | None:
    """Residuals of channel ``c`` against the fused reference (each segment's trajectory fitted to all sensors
    of the aircraft): count, mean and RMS of range (m), azimuth (deg), along- and across-track (m)."""
    if sums is None or sums[c, RS["plots"]] <= 0:
        return None
    n = float(sums[c, RS["plots"]])
    out: dict = {"plots": int(n)}
    for label, first, second in (
        ("range_m", "sum_dr", "sum_dr2"),
        ("azimuth_deg", "sum_da", "sum_da2"),
        ("along_track_m", "sum_along", "sum_along2"),
        ("across_track_m", "sum_across", "sum_across2"),
    ):
        out[label] = {"mean": float(sums[c, RS[first]] / n), "rms": float(np.sqrt(sums[c, RS[second]] / n))}
    return out


def atmosphere_block(problem: Problem) -> dict | None:
    """The height model and the day (:mod:`estimator.atmosphere`): ``mode`` (the option), ``used`` (what
    ``auto`` became), ``model`` (``convention``: height = FL · 30.48 m; ``physical``: ISA with QNH, ΔT and
    the geoid undulation), then per parameter ``qnh_hpa``, ``temperature_deviation_k``,
    ``geoid_undulation_m``: ``estimate``, ``sigma`` and ``observable`` (null where not estimated), ``source``
    (``adsb_wam`` estimated from geometric heights, ``radar`` from the radar geometry, ``sensors.json``,
    ``isa`` default, ``ignored``); estimated from the radar geometry, the plots used; from geometric heights the
    reports and aircraft used, the robust white scale of GNSS − model height and the per-aircraft offset
    sigma per kind, and the outliers."""
    sol = problem.atmosphere
    if sol is None:
        return None
    from estimator.atmosphere import PARAMETERS

    out: dict = {"mode": sol.mode, "used": sol.used, "model": "physical" if sol.model.physical else "convention"}
    for k, name in enumerate(PARAMETERS):
        estimated = name in sol.estimated
        sig = sol.sigma(name)
        out[name] = {
            "estimate": _finite_or_none(sol.values[k]),
            "sigma": None if sig is None else _finite_or_none(sig),
            "observable": bool(sol.observable[sol.estimated.index(name)]) if estimated else None,
            "source": sol.source.get(name, "isa"),
        }
    if sol.used == "radar":
        out["plots"] = problem.n_plots
    elif sol.estimated:
        out["reports"] = sol.reports
        out["aircraft"] = sol.aircraft
        out["residual_scale_m"] = {"adsb": _finite_or_none(sol.scale_m[0]), "wam": _finite_or_none(sol.scale_m[1])}
        out["aircraft_offset_sigma_m"] = {
            "adsb": _finite_or_none(sol.aircraft_sigma_m[0]),
            "wam": _finite_or_none(sol.aircraft_sigma_m[1]),
        }
        out["outliers"] = sol.outliers
    return out


def _finite_or_none(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def header(problem: Problem) -> dict:
    return {
        "schema_version": SCHEMA_VERSION,
        "software": {"name": "atc-bias-estimator", "version": software_version()},
        "options": problem.options.to_dict(),
        "recording": recording_block(problem),
        "atmosphere": atmosphere_block(problem),
        "units": UNITS,
        "sigma_definition": SIGMA_DEFINITION,
    }


def build_report(problem: Problem, state: State, comparison: AdsbComparison | None = None) -> EstimationReport:
    """The report of the final state: channel terms, noise and accuracy, targets' transponder delays and ADS-B
    time biases, WAM time biases and cells, diagnostics. ``comparison``: the radar − ADS-B differences
    (:func:`estimator.adsb_reference.adsb_comparison`) when already made."""
    if state.sigma is None:
        raise ValueError("a report needs a state that has been through fuse()")
    inflation = chi2_inflation(state.residual_sums)
    sensors = radar_channel_rows(problem, state, inflation, comparison)
    targets = target_rows(problem, state, inflation)
    time_reference = add_adsb_rows(problem, state, sensors, targets)
    wam_sensors, cells = wam_rows(problem, state)
    sensors += wam_sensors
    return EstimationReport(
        sensors=sensors,
        targets=targets,
        cells=cells,
        diagnostics=diagnostics(problem, state, time_reference),
        header=header(problem),
    )

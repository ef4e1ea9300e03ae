"""The staged estimation (paper Fig. 1) in chunked form, and its one-call wrapper :func:`estimate`.

Radar stages, repeated as Gauss–Newton passes (each followed by correction and re-projection):

1. ``radar_track`` (3.2): per aircraft, batch track bias information on corrected, re-projected plots
   (:mod:`estimator.radar_track`) — the part that runs in parallel chunks;
2. ``radar_sensor`` (3.3) and ``radar_target`` (3.4): exact information fusion of all aircraft with the
   transponder delays as parameters (:mod:`estimator.radar_sensor`);
3. ``noise``: channel range/azimuth noise re-estimated from the residuals (paper Table 1) and fed back
   into the next pass's weights.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from estimator.options import EstimationOptions
from estimator.problem import N_TERMS, RadarProblem
from estimator.problem import prepare as _prepare
from estimator.problem import DEFAULT_WAM_SIGMA_M
from estimator.radar_sensor import FusionResult, delay_modes_of_tracks, fuse_aux_staged, fuse_radar, time_columns
from estimator.radar_track import RESIDUAL_COLUMNS, RS, TrackPart
from estimator.radar_track import track_pass as _track_pass
from estimator.results import CellResult, ChannelResult, EstimationReport, TargetResult, Term
from estimator.types import RADAR_TERMS, Recording

ProgressFn = Callable[[str, float], None]

MIN_NOISE_PLOTS = 30
"""Fewest residuals of a channel for its noise to be re-estimated."""


@dataclass
class State:
    """Estimator state between passes (picklable plain data)."""

    iteration: int
    x: np.ndarray                  # (P,) joint radar parameters
    noise: np.ndarray              # (C,2) sigma range_m, azimuth_deg used as weights
    segment_velocity: np.ndarray   # (S,2)
    done: bool = False
    stage: str = "radar_track"
    progress: float = 0.0
    sigma: np.ndarray | None = None
    observable: np.ndarray | None = None
    active: np.ndarray | None = None
    theta_cov: np.ndarray | None = None
    residual_sums: np.ndarray | None = None
    timings: dict = field(default_factory=dict)
    history: list = field(default_factory=list)
    phase: str = "radar"           # radar | reference (staged ADS-B/WAM stages on corrected radar data)
    reference_iteration: int = 0
    aux_noise: np.ndarray = field(default_factory=lambda: np.array([1.0, DEFAULT_WAM_SIGMA_M]))
    radar_sigma: np.ndarray | None = None       # radar-stage sigmas before the time-reference shift
    radar_observable: np.ndarray | None = None
    crlb: np.ndarray | None = None
    time_shift_s: float = 0.0
    aux_sums: np.ndarray | None = None


def has_unlabelled_rows(recording: Recording) -> bool:
    return any(t is not None and len(t) and bool((t.track == "").any())
               for t in (recording.radar, recording.adsb, recording.wam))


def associated(recording: Recording):
    """``(recording with every associable row labelled, association report or None)``.

    Rows without ``track`` are associated (:func:`estimator.association.associate`); a recording whose rows
    all carry labels is returned as it is. Deterministic, so every worker gets the same labels."""
    if not has_unlabelled_rows(recording):
        return recording, None
    from estimator.association import associate

    result = associate(recording)
    return result.recording, result.report


def prepare(recording: Recording, options: EstimationOptions | dict | None = None) -> RadarProblem:
    """The estimation problem of ``recording``; unlabelled rows are associated first (``problem.recording``
    is then the associated recording, ``problem.association`` its report)."""
    if not isinstance(options, EstimationOptions):
        options = EstimationOptions.from_dict(options)
    labelled, report = associated(recording) if options.associate else (recording, None)
    changes = None
    if report is not None and options.reassociate:
        labelled, report, changes = _reassociated(recording, labelled, report, options)
    problem = _prepare(labelled, options)
    problem.association = report
    problem.reassociation_changes = changes
    return problem


def _reassociated(recording: Recording, labelled: Recording, report, options: EstimationOptions):
    """Association re-run on data corrected by a first radar estimate (two Gauss–Newton passes).

    The radar time biases and range/azimuth biases of that estimate steer the second association
    (``time_offsets``, ``position_offsets``). Returns (recording, report, rows whose assignment changed);
    the second association is used when it changes anything."""
    from estimator.association import associate

    quick = _prepare(labelled, replace(options, mode="staged"))
    x = np.zeros(quick.index.size)
    velocity = quick.segment_velocity
    tracks = np.arange(quick.index.n_tracks)
    for _ in range(2):
        part = _track_pass(quick, x, quick.prior_noise, velocity, tracks)
        x = fuse_radar(quick, x, [part]).x
        velocity = velocity.copy()
        velocity[part.segments] = part.segment_velocity
    theta = x[: N_TERMS * quick.index.n_channels].reshape(-1, N_TERMS)
    time_offsets = {key: float(theta[c, 5]) for c, key in enumerate(quick.channels)}
    position_offsets = {key: (float(theta[c, 0]), float(theta[c, 2])) for c, key in enumerate(quick.channels)}
    second = associate(recording, time_offsets=time_offsets, position_offsets=position_offsets)
    changed = sum(_assignment_changes(getattr(labelled, t).track, getattr(second.recording, t).track)
                  for t in ("radar", "adsb", "wam") if getattr(labelled, t) is not None)
    if changed:
        return second.recording, second.report, changed
    return labelled, report, 0


def _assignment_changes(first: np.ndarray, second: np.ndarray) -> int:
    """Rows whose aircraft differs between two labellings of the same rows (labels are arbitrary names:
    each first-pass aircraft is matched to the second-pass label most of its rows carry)."""
    both = (first != "") & (second != "")
    changed = int(np.sum((first != "") != (second != "")))
    if both.any():
        pairs, counts = np.unique(np.char.add(np.char.add(first[both].astype(str), "\x1f"),
                                              second[both].astype(str)), return_counts=True)
        owner = np.array([p.split("\x1f")[0] for p in pairs])
        best = {}
        for o, c in zip(owner, counts):
            best[o] = max(best.get(o, 0), int(c))
        changed += int(both.sum()) - sum(best.values())
    return changed


def initial_state(problem: RadarProblem) -> State:
    return State(iteration=0, x=np.zeros(problem.index.size), noise=problem.prior_noise.copy(),
                 segment_velocity=problem.segment_velocity.copy())


def track_chunks(problem: RadarProblem, n_chunks: int) -> list[np.ndarray]:
    """Aircraft indices split into at most ``n_chunks`` chunks of about equal plot counts."""
    T = problem.index.n_tracks
    n_chunks = max(1, min(int(n_chunks), T))
    plots = np.diff(problem.track_start)
    cum = np.cumsum(plots)
    total = cum[-1] if T else 0
    bounds = np.searchsorted(cum, np.linspace(0, total, n_chunks + 1)[1:-1], side="left")
    edges = np.unique(np.r_[0, bounds + 1, T])
    return [np.arange(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _uses_aux(problem: RadarProblem, state: State) -> bool:
    return problem.aux is not None and (problem.options.mode == "joint" or state.phase == "reference")


def track_pass(problem: RadarProblem, state: State, chunk: np.ndarray) -> TrackPart:
    """The track-level work of one pass for the aircraft ``chunk`` (what workers run in parallel)."""
    aux_noise = state.aux_noise if _uses_aux(problem, state) else None
    return _track_pass(problem, state.x, state.noise, state.segment_velocity, chunk, aux_noise=aux_noise)


def _updated_noise(noise: np.ndarray, residual_sums: np.ndarray) -> np.ndarray:
    """Unbiased noise variances from the residuals, per channel and coordinate.

    With the kinematic fit's leverage q_k = [J⁻¹ A P Aᵀ J⁻ᵀ]_ii, E[dR_k²] = σ_R² − q_k, hence
    σ_R² = (Σ dR² + Σ q) / n (the same for azimuth).
    """
    out = noise.copy()
    n = residual_sums[:, RS["plots"]]
    ok = n >= MIN_NOISE_PLOTS
    out[ok, 0] = np.sqrt((residual_sums[ok, RS["sum_dr2"]] + residual_sums[ok, RS["leverage_r"]]) / n[ok])
    out[ok, 1] = np.sqrt((residual_sums[ok, RS["sum_da2"]] + residual_sums[ok, RS["leverage_a"]]) / n[ok])
    return out


def _chi2_dof(residual_sums: np.ndarray) -> np.ndarray:
    """(C,) degrees of freedom of the residual χ²: 2 per plot less the kinematic fit's leverage."""
    return 2 * residual_sums[:, RS["plots"]] - residual_sums[:, RS["leverage"]]


REFERENCE_ITERATIONS = 3
"""Gauss–Newton passes of the staged ADS-B/WAM stages (noise scales re-estimated in between)."""


def _updated_aux_noise(aux_noise: np.ndarray, parts: list[TrackPart]) -> tuple[np.ndarray, np.ndarray]:
    """ADS-B noise scale and WAM sigma scaled by sqrt(χ²/dof) of their residuals."""
    sums = sum((p.aux_sums for p in parts if p.aux_sums is not None), np.zeros((2, 3)))
    out = aux_noise.copy()
    for k in (0, 1):
        if sums[k, 2] >= MIN_NOISE_PLOTS and sums[k, 1] > 0:
            out[k] = aux_noise[k] * np.sqrt(sums[k, 0] / sums[k, 1])
    return out, sums


def _fuse_reference(problem: RadarProblem, state: State, parts: list[TrackPart]) -> State:
    """Staged ADS-B/WAM step with the radar estimate fixed, then the contract's time reference."""
    t0 = _time.perf_counter()
    x_radar_frame = state.x.copy()
    x_radar_frame[time_columns(problem)] += state.time_shift_s  # undo the previous shift
    result = fuse_aux_staged(problem, x_radar_frame, parts, state.theta_cov, state.radar_sigma)
    aux_noise, aux_sums = _updated_aux_noise(state.aux_noise, parts)
    velocity = state.segment_velocity.copy()
    for part in parts:
        velocity[part.segments] = part.segment_velocity
    nr = problem.index.radar_size
    observable = result.observable.copy()
    observable[:nr] = state.radar_observable[:nr]
    it = state.reference_iteration + 1
    done = it >= REFERENCE_ITERATIONS
    timings = dict(state.timings)
    timings["adsb_wam"] = timings.get("adsb_wam", 0.0) + _time.perf_counter() - t0
    history = state.history + [{"stage": "adsb_wam", "iteration": it, "aux_noise": aux_noise.tolist()}]
    return replace(state, x=result.x, sigma=result.sigma, crlb=result.crlb, observable=observable,
                   active=result.active | state.active, aux_noise=aux_noise, aux_sums=aux_sums,
                   reference_iteration=it, done=done, time_shift_s=result.shift_s, segment_velocity=velocity,
                   stage="report" if done else "adsb_wam", progress=min(1.0, 0.9 + 0.1 * it / REFERENCE_ITERATIONS),
                   timings=timings, history=history)


def fuse(problem: RadarProblem, state: State, parts: list[TrackPart]) -> State:
    """Sensor and target stages on the parts of one pass, noise update, convergence bookkeeping."""
    if state.phase == "reference":
        return _fuse_reference(problem, state, parts)
    t0 = _time.perf_counter()
    result: FusionResult = fuse_radar(problem, state.x, parts)
    velocity = state.segment_velocity.copy()
    residual_sums = np.zeros((problem.index.n_channels, len(RESIDUAL_COLUMNS)))
    for part in parts:
        velocity[part.segments] = part.segment_velocity
        residual_sums += part.residual_sums
    # residuals of the first pass still contain the uncorrected biases: noise from later passes only
    noise = state.noise
    if problem.options.estimate_noise and state.iteration >= 1:
        noise = _updated_noise(state.noise, residual_sums)
    it = state.iteration + 1
    determined = result.active & (result.sigma > 0)
    norm_step = float(np.max(np.abs(result.step[determined]) / result.sigma[determined])) \
        if determined.any() else 0.0
    aux_noise, aux_sums = state.aux_noise, state.aux_sums
    if _uses_aux(problem, state) and state.iteration >= 1:
        aux_noise, aux_sums = _updated_aux_noise(state.aux_noise, parts)
    done = it >= problem.options.iterations
    phase = state.phase
    staged_aux = done and problem.aux is not None and problem.options.mode == "staged"
    if staged_aux:
        done, phase = False, "reference"
    timings = dict(state.timings)
    timings["radar_sensor"] = timings.get("radar_sensor", 0.0) + _time.perf_counter() - t0
    history = state.history + [{"iteration": it, "max_step_sigma": norm_step,
                                "chi2_per_dof": float(residual_sums[:, RS["chi2"]].sum()
                                                      / max(_chi2_dof(residual_sums).sum(), 1.0))}]
    stage = "report" if done else ("adsb_wam" if staged_aux else "radar_track")
    progress = it / problem.options.iterations * (0.9 if problem.aux is not None and problem.options.mode == "staged" else 1.0)
    return replace(state, iteration=it, x=result.x, noise=noise, segment_velocity=velocity, done=done,
                   stage=stage, progress=progress, phase=phase,
                   sigma=result.sigma, observable=result.observable, active=result.active,
                   theta_cov=result.theta_cov, residual_sums=residual_sums, timings=timings, history=history,
                   radar_sigma=result.sigma.copy(), radar_observable=result.observable.copy(), crlb=result.crlb,
                   aux_noise=aux_noise, aux_sums=aux_sums)


def _chi2_inflation(residual_sums: np.ndarray) -> np.ndarray:
    """(C,) sqrt(max(1, χ²/dof)) per channel: widens sigmas where residuals exceed the noise model."""
    dof = _chi2_dof(residual_sums)
    ratio = np.where(dof > 0, residual_sums[:, RS["chi2"]] / np.maximum(dof, 1.0), 1.0)
    return np.sqrt(np.maximum(ratio, 1.0))


def _term(state: State, i: int, scale: float = 1.0) -> Term:
    crlb = state.crlb if state.crlb is not None else state.sigma
    return Term(estimate=float(state.x[i]), sigma=float(state.sigma[i] * scale), crlb_sigma=float(crlb[i]),
                observable=bool(state.observable[i]))


def finish(problem: RadarProblem, state: State) -> EstimationReport:
    """The report of the final state: channel terms and noise, targets' transponder delays and ADS-B time
    biases, WAM time biases and cells. ``sigma`` is the estimator's own (χ²-widened where residuals exceed
    the noise model); ``crlb_sigma`` the Cramér-Rao bound of the joint problem of this data set."""
    if state.sigma is None:
        raise ValueError("finish() needs a state that has been through fuse()")
    idx = problem.index
    infl = _chi2_inflation(state.residual_sums)
    used_ch = np.bincount(problem.channel, minlength=idx.n_channels)
    targets_ch = np.array([np.unique(problem.track[problem.channel == c]).size for c in range(idx.n_channels)])
    sensors = []
    for c, (sensor, channel) in enumerate(problem.channels):
        terms = {name: _term(state, N_TERMS * c + k, infl[c]) for k, name in enumerate(RADAR_TERMS)}
        chi2 = state.residual_sums[c, RS["chi2"]]
        dof = _chi2_dof(state.residual_sums)[c]
        sensors.append(ChannelResult(
            sensor=sensor, channel=channel, plots=int(problem.channel_plots[c]), targets=int(targets_ch[c]),
            terms=terms, noise={"range_m": float(state.noise[c, 0]), "azimuth_deg": float(state.noise[c, 1])},
            extra={"plots_used": int(used_ch[c]),
                   "plots_excluded": {r: int(v[c]) for r, v in problem.excluded.items()},
                   "chi2_per_dof": float(chi2 / dof) if dof > 0 else None}))
    targets = []
    by_label: dict[str, TargetResult] = {}
    modes_used = delay_modes_of_tracks(problem)
    mode_infl = [max([infl[c] for c in range(idx.n_channels) if problem.channel_mode[c] == m] or [1.0])
                 for m in (0, 1)]
    for j, label in enumerate(problem.tracks):
        terms = {}
        for m, name in ((0, "ssr_transponder_delay_m"), (1, "modes_transponder_delay_m")):
            if modes_used[j, m]:
                terms[name] = _term(state, int(idx.delay(j, m)), mode_infl[m])
        target = TargetResult(target=str(label), address=problem.track_address[j] or None,
                              mode3a=problem.track_mode3a[j] or None, terms=terms,
                              extra={"plots": int(problem.track_start[j + 1] - problem.track_start[j])})
        targets.append(target)
        by_label[str(label)] = target
    time_reference = "mean radar channel time bias = 0"
    cells: list[CellResult] = []
    aux = problem.aux
    if aux is not None:
        active = state.active
        if idx.n_adsb:
            cols = np.asarray(idx.adsb_time(np.arange(idx.n_adsb)))
            own = np.flatnonzero(active[cols])
            if own.size:
                time_reference = "fleet-mean ADS-B latency = 0 (GPS time)"
                est = state.x[cols[own]]
                sig = state.sigma[cols[own]]
                mad = 1.4826 * np.median(np.abs(est - np.median(est))) if own.size > 2 else float(np.std(est))
                spread = float(np.sqrt(max(mad ** 2 - np.mean(sig ** 2), 0.0)))
                for j in own:
                    by_label[str(problem.tracks[j])].terms["adsb_time_bias_s"] = _term(state, int(cols[j]))
                # aircraft with ADS-B but no straight segment: the fleet value (zero by the time reference)
                # with the fleet's spread as sigma (paper 3.6–3.7)
                for label in aux.adsb_labels:
                    target = by_label.get(str(label))
                    if target is None:
                        target = TargetResult(target=str(label), extra={"plots": 0})
                        targets.append(target)
                        by_label[str(label)] = target
                    if "adsb_time_bias_s" not in target.terms:
                        target.terms["adsb_time_bias_s"] = Term(estimate=0.0, sigma=spread, crlb_sigma=None,
                                                                observable=False)
                n_adsb_rows = int((aux.kind == 0).sum())
                for sensor, count in aux.adsb_reports.items():
                    sensors.append(ChannelResult(
                        sensor=sensor, channel="adsb", plots=count, targets=int(aux.adsb_labels.size),
                        terms={"time_bias_s": Term(estimate=0.0, sigma=0.0, crlb_sigma=0.0, observable=False)},
                        extra={"plots_used": n_adsb_rows, "noise_scale": float(state.aux_noise[0]),
                               "fleet_spread_s": spread, "time_reference": time_reference}))
        for w, sensor in enumerate(problem.recording.setup.wam):
            if sensor.id not in aux.wam_reports:
                continue
            rows = aux.wam == w
            sensors.append(ChannelResult(
                sensor=sensor.id, channel="wam", plots=aux.wam_reports[sensor.id],
                targets=int(np.unique(aux.track[rows]).size), terms={"time_bias_s": _term(state, int(idx.wam_time(w)))},
                extra={"plots_used": int(rows.sum()), "noise_m": float(state.aux_noise[1]),
                       "cells": int((aux.cell_sensor == w).sum())}))
        if idx.n_cells:
            centres = (aux.cell_ij + 0.5) * aux.cell_size[:, None]
            lat_c, lon_c = problem.plane.to_geodetic(centres)
            for k in range(idx.n_cells):
                cells.append(CellResult(
                    sensor=problem.recording.setup.wam[int(aux.cell_sensor[k])].id,
                    cell=(int(aux.cell_ij[k, 0]), int(aux.cell_ij[k, 1])), center_lat_deg=float(lat_c[k]),
                    center_lon_deg=float(lon_c[k]), plots=int(aux.cell_reports[k]),
                    terms={"x_bias_m": _term(state, int(idx.cell(k, 0))),
                           "y_bias_m": _term(state, int(idx.cell(k, 1)))}))
    association = getattr(problem, "association", None)
    diagnostics = {"mode": problem.options.mode, "iterations": state.iteration, "history": state.history,
                   "timings_s": state.timings, "plots_used": problem.n_plots,
                   "segments": int(problem.segment_track.shape[0]), "aircraft": int(idx.n_tracks),
                   "time_reference": time_reference}
    if state.time_shift_s:
        diagnostics["radar_frame_shift_s"] = state.time_shift_s
    if association is not None:
        diagnostics["association"] = association.to_json()
        diagnostics["reassociation_changed_rows"] = getattr(problem, "reassociation_changes", None)
    return EstimationReport(sensors=sensors, targets=targets, cells=cells, diagnostics=diagnostics)


def estimate(recording: Recording, options: EstimationOptions | dict | None = None,
             progress: ProgressFn | None = None, n_chunks: int = 1) -> EstimationReport:
    """The whole staged estimation of ``recording`` (one process)."""
    report_progress = progress or (lambda stage, fraction: None)
    t0 = _time.perf_counter()
    report_progress("prepare", 0.0)
    problem = prepare(recording, options)
    t_prep = _time.perf_counter() - t0
    state = initial_state(problem)
    while not state.done:
        report_progress("radar_track", state.progress)
        t1 = _time.perf_counter()
        parts = [track_pass(problem, state, chunk) for chunk in track_chunks(problem, n_chunks)]
        dt = _time.perf_counter() - t1
        report_progress("radar_sensor", state.progress)
        state = fuse(problem, state, parts)
        state.timings["radar_track"] = state.timings.get("radar_track", 0.0) + dt
    state.timings["prepare"] = t_prep
    report_progress("report", 1.0)
    return finish(problem, state)


def correct(recording: Recording, report: EstimationReport, associate: bool = True
            ) -> dict[str, dict[str, np.ndarray]]:
    """Corrected columns of every table from the report's estimates (rows in the order of ``recording``).

    Per-aircraft terms follow the ``track`` labels; rows without one are associated first unless
    ``associate`` is False (the recording is then taken as already associated).

    Radar:

    range_corrected = (range − ΔR − ΔR_j) / (1 + K); azimuth_corrected solves
    azimuth = a + Δθ + Δθ₁ sin a + Δθ₂ cos a for a (fixed point); time_corrected = time − Δt.
    Rows of channels or aircraft without an estimate keep the terms that exist (others count as 0).
    """
    out: dict[str, dict[str, np.ndarray]] = {}
    if associate:
        recording, _ = associated(recording)
    plots = recording.radar
    if plots is None:
        return out
    n = len(plots)
    theta = np.zeros((n, N_TERMS))
    for s in report.sensors:
        if s.channel not in ("psr", "ssr", "modes"):
            continue
        sel = (plots.sensor == s.sensor) & (plots.channel == s.channel)
        theta[sel] = [s.terms[name].estimate if name in s.terms else 0.0 for name in RADAR_TERMS]
    delay = np.zeros(n)
    for t in report.targets:
        sel = plots.track == t.target
        for ch, name in (("ssr", "ssr_transponder_delay_m"), ("modes", "modes_transponder_delay_m")):
            if name in t.terms:
                m = sel & (plots.channel == ch)
                delay[m] = t.terms[name].estimate
    rng = (plots.range_m - theta[:, 0] - delay) / (1.0 + theta[:, 1])
    a = plots.azimuth_deg - theta[:, 2]
    for _ in range(3):
        ar = np.radians(a)
        a = plots.azimuth_deg - theta[:, 2] - theta[:, 3] * np.sin(ar) - theta[:, 4] * np.cos(ar)
    out["radar"] = {"range_m_corrected": rng, "azimuth_deg_corrected": np.mod(a, 360.0),
                    "time_corrected": plots.time - theta[:, 5]}
    if recording.adsb is not None and len(recording.adsb):
        out["adsb"] = _corrected_adsb(recording, report)
    if recording.wam is not None and len(recording.wam):
        out["wam"] = _corrected_wam(recording, report)
    return out


def _corrected_adsb(recording: Recording, report: EstimationReport) -> dict[str, np.ndarray]:
    """time_corrected = time − Δt_j: the instant whose position the report carries."""
    tab = recording.adsb
    delay = np.zeros(len(tab))
    for t in report.targets:
        term = t.terms.get("adsb_time_bias_s")
        if term is not None:
            delay[tab.track == t.target] = term.estimate
    return {"time_corrected": tab.time - delay}


def _corrected_wam(recording: Recording, report: EstimationReport) -> dict[str, np.ndarray]:
    """Position minus the bias of its cell (observable cells), time minus the WAM time bias."""
    from estimator import geodesy
    from estimator.problem import wam_cells

    tab = recording.wam
    plane = geodesy.StereographicPlane(*recording.setup.projection_center)
    xy = plane.to_plane(tab.lat_deg, tab.lon_deg)
    time_c = tab.time.copy()
    for sensor in recording.setup.wam:
        rows = tab.sensor == sensor.id
        row = next((s for s in report.sensors if s.sensor == sensor.id and s.channel == "wam"), None)
        if row is not None:
            time_c[rows] = tab.time[rows] - row.terms["time_bias_s"].estimate
        cells = wam_cells(xy, sensor.cell_size_m)
        for c in report.cells:
            if c.sensor != sensor.id or not c.terms["x_bias_m"].observable:
                continue
            m = rows & (cells[:, 0] == c.cell[0]) & (cells[:, 1] == c.cell[1])
            xy[m, 0] -= c.terms["x_bias_m"].estimate
            xy[m, 1] -= c.terms["y_bias_m"].estimate
    lat, lon = plane.to_geodetic(xy)
    return {"lat_deg_corrected": lat, "lon_deg_corrected": lon, "time_corrected": time_c}


__all__ = ["State", "prepare", "initial_state", "track_chunks", "track_pass", "fuse", "finish", "estimate",
           "correct", "associated"]

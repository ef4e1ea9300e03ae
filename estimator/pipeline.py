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
from estimator.problem import MODE_NONE, N_TERMS, RadarProblem
from estimator.problem import prepare as _prepare
from estimator.radar_sensor import FusionResult, fuse_radar
from estimator.radar_track import RESIDUAL_COLUMNS, RS, TrackPart
from estimator.radar_track import track_pass as _track_pass
from estimator.results import ChannelResult, EstimationReport, TargetResult, Term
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


def prepare(recording: Recording, options: EstimationOptions | dict | None = None) -> RadarProblem:
    if not isinstance(options, EstimationOptions):
        options = EstimationOptions.from_dict(options)
    return _prepare(recording, options)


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


def track_pass(problem: RadarProblem, state: State, chunk: np.ndarray) -> TrackPart:
    return _track_pass(problem, state.x, state.noise, state.segment_velocity, chunk)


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


def fuse(problem: RadarProblem, state: State, parts: list[TrackPart]) -> State:
    """Sensor and target stages on the parts of one pass, noise update, convergence bookkeeping."""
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
    done = it >= problem.options.iterations
    timings = dict(state.timings)
    timings["radar_sensor"] = timings.get("radar_sensor", 0.0) + _time.perf_counter() - t0
    history = state.history + [{"iteration": it, "max_step_sigma": norm_step,
                                "chi2_per_dof": float(residual_sums[:, RS["chi2"]].sum()
                                                      / max(_chi2_dof(residual_sums).sum(), 1.0))}]
    return replace(state, iteration=it, x=result.x, noise=noise, segment_velocity=velocity, done=done,
                   stage="report" if done else "radar_track", progress=it / problem.options.iterations,
                   sigma=result.sigma, observable=result.observable, active=result.active,
                   theta_cov=result.theta_cov, residual_sums=residual_sums, timings=timings, history=history)


def _chi2_inflation(residual_sums: np.ndarray) -> np.ndarray:
    """(C,) sqrt(max(1, χ²/dof)) per channel: widens sigmas where residuals exceed the noise model."""
    dof = _chi2_dof(residual_sums)
    ratio = np.where(dof > 0, residual_sums[:, RS["chi2"]] / np.maximum(dof, 1.0), 1.0)
    return np.sqrt(np.maximum(ratio, 1.0))


def finish(problem: RadarProblem, state: State) -> EstimationReport:
    """The report of the final state: channel terms, noise, targets' transponder delays."""
    if state.sigma is None:
        raise ValueError("finish() needs a state that has been through fuse()")
    idx = problem.index
    infl = _chi2_inflation(state.residual_sums)
    used_ch = np.bincount(problem.channel, minlength=idx.n_channels)
    targets_ch = np.array([np.unique(problem.track[problem.channel == c]).size for c in range(idx.n_channels)])
    sensors = []
    for c, (sensor, channel) in enumerate(problem.channels):
        terms = {}
        for k, name in enumerate(RADAR_TERMS):
            i = N_TERMS * c + k
            terms[name] = Term(estimate=float(state.x[i]), sigma=float(state.sigma[i] * infl[c]),
                               crlb_sigma=float(state.sigma[i]), observable=bool(state.observable[i]))
        chi2 = state.residual_sums[c, RS["chi2"]]
        dof = _chi2_dof(state.residual_sums)[c]
        sensors.append(ChannelResult(
            sensor=sensor, channel=channel, plots=int(problem.channel_plots[c]), targets=int(targets_ch[c]),
            terms=terms, noise={"range_m": float(state.noise[c, 0]), "azimuth_deg": float(state.noise[c, 1])},
            extra={"plots_used": int(used_ch[c]),
                   "plots_excluded": {r: int(v[c]) for r, v in problem.excluded.items()},
                   "chi2_per_dof": float(chi2 / dof) if dof > 0 else None}))
    targets = []
    modes_used = np.zeros((idx.n_tracks, 2), dtype=bool)
    mode_p = problem.channel_mode[problem.channel]
    for m in (0, 1):
        modes_used[np.unique(problem.track[mode_p == m]), m] = True
    mode_infl = [max([infl[c] for c in range(idx.n_channels) if problem.channel_mode[c] == m] or [1.0])
                 for m in (0, 1)]
    for j, label in enumerate(problem.tracks):
        terms = {}
        for m, name in ((0, "ssr_transponder_delay_m"), (1, "modes_transponder_delay_m")):
            if modes_used[j, m]:
                i = int(idx.delay(j, m))
                terms[name] = Term(estimate=float(state.x[i]), sigma=float(state.sigma[i] * mode_infl[m]),
                                   crlb_sigma=float(state.sigma[i]), observable=bool(state.observable[i]))
        targets.append(TargetResult(target=str(label), address=problem.track_address[j] or None,
                                    mode3a=problem.track_mode3a[j] or None, terms=terms,
                                    extra={"plots": int(problem.track_start[j + 1] - problem.track_start[j])}))
    diagnostics = {"iterations": state.iteration, "history": state.history, "timings_s": state.timings,
                   "plots_used": problem.n_plots, "segments": int(problem.segment_track.shape[0]),
                   "aircraft": int(idx.n_tracks)}
    return EstimationReport(sensors=sensors, targets=targets, cells=[], diagnostics=diagnostics)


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


def correct(recording: Recording, report: EstimationReport) -> dict[str, dict[str, np.ndarray]]:
    """Corrected columns of the radar table from the report's estimates.

    range_corrected = (range − ΔR − ΔR_j) / (1 + K); azimuth_corrected solves
    azimuth = a + Δθ + Δθ₁ sin a + Δθ₂ cos a for a (fixed point); time_corrected = time − Δt.
    Rows of channels or aircraft without an estimate keep the terms that exist (others count as 0).
    """
    out: dict[str, dict[str, np.ndarray]] = {}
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
    return out


__all__ = ["State", "prepare", "initial_state", "track_chunks", "track_pass", "fuse", "finish", "estimate",
           "correct", "MODE_NONE"]

"""The one composition of the stages (paper Fig. 1), used by the CLI, the workers and the benchmarks.

Chunked form — what :func:`run` does in one process and the workers do as Celery steps::

    problem = prepare(recording, options)        # estimator.preparation: association rounds, projection, segmentation
    state = initial_state(problem)
    while not state.done:
        parts = [track_pass(problem, state, chunk) for chunk in track_chunks(problem, n_chunks)]
        state = fuse(problem, state, parts)       # sensor + target stages, noise update
    outcome = conclude(problem, state)           # report, labelled recording, corrected columns

The workers conclude in parts, in parallel: ``conclude(problem, state, corrected=False, figures=True)`` and, per
table, ``corrected_table(problem, state, table)``, which gives the columns of ``conclude`` to the bit.

Passes of the radar phase (Gauss–Newton, each followed by correction and re-projection):

1. track stage (3.2; :mod:`estimator.track_stage`): per aircraft, batch track bias information on
   corrected, re-projected plots — the part that runs in parallel chunks;
2. sensor stage (3.3) and target stage (3.4): exact information fusion of all aircraft with the
   transponder delays as parameters (:mod:`estimator.sensor_fusion`);
3. noise: channel range/azimuth noise re-estimated from the residuals (paper Table 1) and fed back
   into the next pass's weights.

In ``staged`` mode the ``adsb_wam`` phase follows: ADS-B and WAM track stages (3.5, 3.8) on the
bias-corrected radar data and their sensor stages (3.6, 3.9), with the aircraft's transponder delays (3.4)
taken again on all of its data (:func:`~estimator.sensor_fusion.fuse_adsb_wam_staged`); in ``joint`` mode
every sensor is in the radar phase's passes.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import scipy.stats

from estimator.adsb_reference import AdsbComparison, adsb_comparison
from estimator.atmosphere import AtmosphereSolution, height_model
from estimator.correction import correct
from estimator.day_from_radar import day_step, estimates_from_radar, problem_at, reference_day
from estimator.heights import CONVENTION, HeightModel
from estimator.options import EstimationOptions
from estimator.problem import N_TERMS, Problem
from estimator.preparation import PREPARING_SHARE, PREPARING_STEPS, associated, has_unlabelled_rows, prepare
from estimator.preparation import assignment_changes as _assignment_changes
from estimator.reporting import build_report
from estimator.results import EstimationReport
from estimator.sensor_fusion import FusionResult, fuse_adsb_wam_staged, fuse_radar, prior_sigmas, time_columns
from estimator.state import State
from estimator.track_stage import RESIDUAL_COLUMNS, RS, TrackPart, chi2_dof
from estimator.track_stage import track_pass as _track_pass
from estimator.types import RadarTerm, Recording

ProgressFn = Callable[[str, float, str], None]
"""``progress(stage, fraction, step)``: the stage running (``preparing``, ``radar_track``, ``adsb_wam``,
``report``, ``figures``, ``correcting``), the fraction of the whole estimation done (0–1, never decreasing:
:data:`PREPARING_SHARE`, then the passes, then :data:`CONCLUDING_SHARE`) and what the stage is doing now
(e.g. ``association: local_tracks``; empty when the stage has no steps)."""

CONCLUDING_SHARE = 0.05
"""Share of the report, figure data and correction at the end."""


def pass_progress(fraction: float) -> float:
    """The estimation's progress at ``fraction`` (0–1) of its Gauss–Newton passes."""
    return PREPARING_SHARE + (1.0 - PREPARING_SHARE - CONCLUDING_SHARE) * min(max(float(fraction), 0.0), 1.0)


MIN_NOISE_PLOTS = 30
"""Fewest residuals of a channel for its noise to be re-estimated."""


def initial_state(problem: Problem) -> State:
    return State(
        iteration=0,
        x=np.zeros(problem.index.size),
        noise=problem.prior_noise.copy(),
        segment_velocity=problem.segment_velocity.copy(),
        segment_position=problem.segment_position.copy(),
        progress=PREPARING_SHARE,
    )


def pass_step(problem: Problem, state: State) -> str:
    """What the next pass of ``state`` is, for progress reports (``radar pass 2 of 3``)."""
    if state.stage == "adsb_wam":
        return f"ADS-B/WAM pass {state.adsb_wam_iteration + 1} of {ADSB_WAM_ITERATIONS}"
    return f"radar pass {state.iteration + 1} of {problem.options.iterations}"


def track_chunks(problem: Problem, n_chunks: int) -> list[np.ndarray]:
    """Aircraft indices split into at most ``n_chunks`` chunks of about equal plot counts."""
    T = problem.index.n_tracks
    n_chunks = max(1, min(int(n_chunks), T))
    plots = np.diff(problem.track_start)
    cum = np.cumsum(plots)
    total = cum[-1] if T else 0
    bounds = np.searchsorted(cum, np.linspace(0, total, n_chunks + 1)[1:-1], side="left")
    edges = np.unique(np.r_[0, bounds + 1, T])
    return [np.arange(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _uses_adsb_wam(problem: Problem, state: State) -> bool:
    return problem.adsb_wam is not None and (problem.options.mode == "joint" or state.phase == "adsb_wam")


def on_day(problem: Problem, state: State) -> Problem:
    """``problem`` with the heights of the day ``state`` has estimated from the radar geometry
    (:mod:`estimator.day_from_radar`); ``problem`` itself otherwise."""
    return problem_at(problem, state.day, state.day_covariance)


def track_pass(problem: Problem, state: State, chunk: np.ndarray) -> TrackPart:
    """The track-level work of one pass for the aircraft ``chunk`` (what workers run in parallel)."""
    return _track_pass_on(on_day(problem, state), state, chunk)


def _track_pass_on(problem: Problem, state: State, chunk: np.ndarray) -> TrackPart:
    """:func:`track_pass` on ``problem``'s heights as they are."""
    adsb_wam_noise = state.adsb_wam_noise if _uses_adsb_wam(problem, state) else None
    return _track_pass(
        problem,
        state.x,
        state.noise,
        state.segment_velocity,
        chunk,
        adsb_wam_noise=adsb_wam_noise,
        segment_position=state.segment_position,
        rejected=state.segment_rejected,
    )


def segment_kinematics(state: State, parts: list[TrackPart]) -> tuple[np.ndarray, np.ndarray]:
    """(S,2) velocities and (S,2) positions of the segments after a pass: the parts' fits where they have
    them, the state's elsewhere."""
    velocity, position = state.segment_velocity.copy(), state.segment_position.copy()
    for part in parts:
        velocity[part.segments] = part.segment_velocity
        position[part.segments] = part.segment_position
    return velocity, position


GOF_PASS = 1
"""The goodness-of-fit test judges the residuals of the pass after this many fused passes (the first pass's
residuals still carry the uncorrected biases)."""


def rejected_segments(problem: Problem, state: State, parts: list[TrackPart]) -> np.ndarray | None:
    """(S,) bool: segments left out from now on — those rejected before, and at pass :data:`GOF_PASS` those
    whose residuals fail the serial-correlation test (:mod:`estimator.goodness_of_fit`)."""
    alpha = problem.options.gof_significance
    if alpha <= 0 or state.iteration != GOF_PASS or state.phase != "radar":
        return state.segment_rejected
    rejected = (
        np.zeros(problem.segment_track.shape[0], dtype=bool)
        if state.segment_rejected is None
        else state.segment_rejected.copy()
    )
    z_max = float(scipy.stats.norm.isf(alpha / 2))
    chi2_max = float(scipy.stats.chi2.isf(alpha / 2, 2))
    for part in parts:
        if part.segment_gof_z is not None:
            rejected[part.segments] |= (part.segment_gof_z > z_max) | (part.segment_curvature > chi2_max)
    return rejected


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


ADSB_WAM_ITERATIONS = 3
"""Gauss–Newton passes of the staged ADS-B/WAM stages (noise scales re-estimated in between)."""


def _updated_adsb_wam_noise(adsb_wam_noise: np.ndarray, parts: list[TrackPart]) -> tuple[np.ndarray, np.ndarray]:
    """ADS-B noise scale and WAM sigma scaled by sqrt(χ²/dof) of their residuals."""
    sums = sum((p.adsb_wam_sums for p in parts if p.adsb_wam_sums is not None), np.zeros((2, 3)))
    out = adsb_wam_noise.copy()
    for k in (0, 1):
        if sums[k, 2] >= MIN_NOISE_PLOTS and sums[k, 1] > 0:
            out[k] = adsb_wam_noise[k] * np.sqrt(sums[k, 0] / sums[k, 1])
    return out, sums


def _fuse_adsb_wam(problem: Problem, state: State, parts: list[TrackPart]) -> State:
    """Staged ADS-B/WAM sensor stages (3.6, 3.9) with the radar estimate fixed, then the contract's time
    reference."""
    t0 = _time.perf_counter()
    x_radar_frame = state.x.copy()
    x_radar_frame[time_columns(problem)] += state.time_shift_s  # undo the previous shift
    it = state.adsb_wam_iteration + 1
    done = it >= ADSB_WAM_ITERATIONS
    # the joint bound only for the report, after the last pass (the states between keep the radar phase's)
    result = fuse_adsb_wam_staged(problem, x_radar_frame, parts, state.theta_cov, state.radar_sigma, joint_bound=done)
    adsb_wam_noise, adsb_wam_sums = _updated_adsb_wam_noise(state.adsb_wam_noise, parts)
    velocity, position = segment_kinematics(state, parts)
    nt, nr = N_TERMS * problem.index.n_channels, problem.index.radar_size
    observable = result.observable.copy()
    observable[:nt] = state.radar_observable[:nt]  # the channel terms are the radar stage's
    observable[nt:nr] |= state.radar_observable[nt:nr]  # the delays' data only grew
    timings = dict(state.timings)
    timings["adsb_wam"] = timings.get("adsb_wam", 0.0) + _time.perf_counter() - t0
    history = state.history + [{"stage": "adsb_wam", "iteration": it, "adsb_wam_noise": adsb_wam_noise.tolist()}]
    return replace(
        state,
        x=result.x,
        sigma=result.sigma,
        crlb=result.crlb if result.crlb is not None else state.crlb,
        observable=observable,
        active=result.active | state.active,
        adsb_wam_noise=adsb_wam_noise,
        adsb_wam_sums=adsb_wam_sums,
        adsb_wam_iteration=it,
        done=done,
        time_shift_s=result.shift_s,
        segment_velocity=velocity,
        segment_position=position,
        stage="report" if done else "adsb_wam",
        progress=pass_progress(0.9 + 0.1 * it / ADSB_WAM_ITERATIONS),
        timings=timings,
        history=history,
    )


def atmosphere_sensitivity(problem: Problem, state: State, result: FusionResult) -> np.ndarray | None:
    """(P, k) M = S L: response of the final radar-phase estimate to a 1-sigma change of each estimated
    atmosphere direction (L Lᵀ = Σθ, the height model's covariance), or None when nothing is estimated.

    By finite differences of the final pass rather than analytically: every plot's height moves by
    ∂h/∂θ · L (the analytic gradient of :mod:`estimator.heights`, so the perturbation is exact to first
    order), the same track pass (plots re-projected, segment kinematics re-fitted, same weights and
    rejections) and sensor/target fusion run from the same estimate, and the change of the solution is
    the column. This reuses the one composition of the stages, so the projection's ∂(x,y)/∂h, the segment
    elimination, the delays and the constraints all enter exactly as they do in the estimate; one extra
    pass per estimated parameter (≤ 3) is the cost. The problem is linear in these small height changes
    (a 1-sigma change moves plots by metres), so one-sided differences are accurate."""
    sol = problem.atmosphere
    if sol is None or not sol.estimated or problem.n_plots == 0:
        return None
    w, V = np.linalg.eigh(sol.covariance)
    L = V * np.sqrt(np.maximum(w, 0.0))
    D = sol.gradient(problem.pressure_altitude_m) @ L  # (n, k) height change of each plot, metres
    chunk = np.arange(problem.index.n_tracks)
    cols = []
    for k in range(D.shape[1]):
        moved = replace(problem, height_m=problem.height_m + D[:, k])
        x_k = fuse_radar(moved, state.x, [track_pass(moved, state, chunk)]).x
        cols.append(x_k - result.x)
    return np.column_stack(cols)


def with_atmosphere_uncertainty(result: FusionResult, M: np.ndarray | None) -> FusionResult:
    """The fusion result with the height model's uncertainty added (first-order propagation
    Σβ += S Σθ Sᵀ = M Mᵀ, M of :func:`atmosphere_sensitivity`) to the sigmas, the channel-term covariance
    and the bound (the bound of the problem with the atmosphere as an estimated nuisance)."""
    if M is None:
        return result
    add = np.einsum("ik,ik->i", M, M)
    nt = result.theta_cov.shape[0]
    crlb = None if result.crlb is None else np.sqrt(result.crlb**2 + add)
    return replace(
        result,
        sigma=np.sqrt(result.sigma**2 + add),
        theta_cov=result.theta_cov + M[:nt] @ M[:nt].T,
        crlb=crlb,
    )


def profile_of_day(problem: Problem, state: State) -> tuple[float, np.ndarray]:
    """Φ and β̂ (P,) of :mod:`estimator.day_from_radar` for ``problem``'s (trial) heights: one track pass
    and fusion from the state's estimate give β̂, a second track pass at β̂ its fit's χ² (plots and
    ADS-B/WAM reports), to which the parameters' prior terms are added."""
    every = np.arange(problem.index.n_tracks)
    fused = fuse_radar(problem, state.x, [_track_pass_on(problem, state, every)])
    part = _track_pass_on(problem, replace(state, x=fused.x), every)
    chi2 = float(part.residual_sums[:, RS["chi2"]].sum())
    if part.adsb_wam_sums is not None:
        chi2 += float(part.adsb_wam_sums[:, 0].sum())
    a = fused.active
    prior = prior_sigmas(problem)
    return chi2 + float(np.sum((fused.x[a] / prior[a]) ** 2)), fused.x


def _with_day_step(problem: Problem, state: State, result: FusionResult, final: bool):
    """The radar fusion ``result`` moved by one joint step of the day (:func:`estimator.day_from_radar.
    day_step`): β + B δθ, and on the final pass Cov(β) += B Σθ Bᵀ. Returns (result, day, covariance)."""
    assert problem.atmosphere is not None
    day = state.day if state.day is not None else reference_day(problem.atmosphere)
    step = day_step(problem, day, lambda moved: profile_of_day(moved, state))
    result = replace(result, x=result.x + step.sensitivity @ step.delta)
    if final:
        w, V = np.linalg.eigh(step.covariance)
        result = with_atmosphere_uncertainty(result, step.sensitivity @ (V * np.sqrt(np.maximum(w, 0.0))))
    return result, day + step.delta, step.covariance


def fuse(problem: Problem, state: State, parts: list[TrackPart]) -> State:
    """Sensor and target stages on the parts of one pass, noise update, convergence bookkeeping."""
    if state.phase == "adsb_wam":
        return _fuse_adsb_wam(on_day(problem, state), state, parts)
    t0 = _time.perf_counter()
    final = state.iteration + 1 >= problem.options.iterations
    result: FusionResult = fuse_radar(on_day(problem, state), state.x, parts)
    day, day_covariance = state.day, state.day_covariance
    if estimates_from_radar(problem):
        result, day, day_covariance = _with_day_step(problem, state, result, final)
    elif final:
        result = with_atmosphere_uncertainty(result, atmosphere_sensitivity(problem, state, result))
    velocity, position = segment_kinematics(state, parts)
    residual_sums = np.zeros((problem.index.n_channels, len(RESIDUAL_COLUMNS)))
    for part in parts:
        residual_sums += part.residual_sums
    # residuals of the first pass still contain the uncorrected biases: noise from later passes only
    noise = state.noise
    if problem.options.estimate_noise and state.iteration >= 1:
        noise = _updated_noise(state.noise, residual_sums)
    it = state.iteration + 1
    determined = result.active & (result.sigma > 0)
    norm_step = float(np.max(np.abs(result.step[determined]) / result.sigma[determined])) if determined.any() else 0.0
    adsb_wam_noise, adsb_wam_sums = state.adsb_wam_noise, state.adsb_wam_sums
    if _uses_adsb_wam(problem, state) and state.iteration >= 1:
        adsb_wam_noise, adsb_wam_sums = _updated_adsb_wam_noise(state.adsb_wam_noise, parts)
    done = it >= problem.options.iterations
    phase = state.phase
    staged_adsb_wam = done and problem.adsb_wam is not None and problem.options.mode == "staged"
    if staged_adsb_wam:
        done, phase = False, "adsb_wam"
    timings = dict(state.timings)
    timings["radar_sensor"] = timings.get("radar_sensor", 0.0) + _time.perf_counter() - t0
    history = state.history + [
        {
            "iteration": it,
            "max_step_sigma": norm_step,
            "chi2_per_dof": float(residual_sums[:, RS["chi2"]].sum() / max(chi2_dof(residual_sums).sum(), 1.0)),
        }
        | ({} if day is None else {"day": [float(v) for v in day]})
    ]
    stage = "report" if done else ("adsb_wam" if staged_adsb_wam else "radar_track")
    progress = pass_progress(
        it
        / problem.options.iterations
        * (0.9 if problem.adsb_wam is not None and problem.options.mode == "staged" else 1.0)
    )
    return replace(
        state,
        iteration=it,
        x=result.x,
        noise=noise,
        segment_velocity=velocity,
        segment_position=position,
        segment_rejected=rejected_segments(problem, state, parts),
        done=done,
        stage=stage,
        progress=progress,
        phase=phase,
        sigma=result.sigma,
        observable=result.observable,
        active=result.active,
        theta_cov=result.theta_cov,
        residual_sums=residual_sums,
        first_residual_sums=(residual_sums if state.first_residual_sums is None else state.first_residual_sums),
        timings=timings,
        history=history,
        radar_sigma=result.sigma.copy(),
        radar_observable=result.observable.copy(),
        crlb=result.crlb,
        adsb_wam_noise=adsb_wam_noise,
        adsb_wam_sums=adsb_wam_sums,
        day=day,
        day_covariance=day_covariance,
    )


@dataclass
class Outcome:
    """What a whole estimation returns: the report, the recording as associated (its labels are the ones
    the report's targets name), and the corrected columns of every table (``None`` when not asked for)."""

    report: EstimationReport
    recording: Recording
    corrected: dict[str, dict[str, np.ndarray]] | None = None
    association: object | None = None  # AssociationReport when unlabelled rows were associated
    figures: dict | None = None  # bounded plot data of the HTML report (estimator.figures), when asked for


def finish(problem: Problem, state: State, comparison: AdsbComparison | None = None) -> EstimationReport:
    """The report of the final state (:func:`estimator.reporting.build_report`); ``comparison``: the radar −
    ADS-B differences when already made (:func:`estimator.adsb_reference.adsb_comparison`)."""
    return build_report(on_day(problem, state), state, comparison)


def corrected_table(problem: Problem, state: State, table: str) -> dict[str, np.ndarray] | None:
    """The corrected columns of one table (``radar``, ``adsb``, ``wam``) of ``problem.recording`` at the final
    ``state``, made on its own (a worker's part of a job's conclusion spread over workers): the columns
    :func:`conclude` gives for that table, to the bit, from a report of the same terms (its accuracy against
    ADS-B, which no correction reads, left out). None when the recording has no rows in that table."""
    problem = on_day(problem, state)
    rows = getattr(problem.recording, table)
    if rows is None or not len(rows):
        return None
    report = build_report(problem, state, AdsbComparison.none(problem.n_plots))
    return correct(problem.recording, report, tables=(table,))[table]


def concluded_report(
    problem: Problem,
    state: State,
    progress: Callable[[str, float], None] | None = None,
    figures: bool = True,
) -> tuple[EstimationReport, list[dict] | None]:
    """The report of the final ``state`` and, when ``figures``, the figure data's radar − ADS-B section
    (:func:`estimator.figures.adsb_reference`): the two users of the radar − ADS-B comparison, which is made
    once for both (a worker's report part of a job's conclusion; :func:`conclude` in one process).
    ``problem`` is taken on the day of ``state`` here (:func:`on_day`)."""
    return _report_on_day(on_day(problem, state), state, progress, figures)


def _report_on_day(
    problem: Problem, state: State, progress: Callable[[str, float], None] | None, figures: bool
) -> tuple[EstimationReport, list[dict] | None]:
    """:func:`concluded_report` of a ``problem`` on the day of ``state`` already."""
    step = progress or (lambda step, fraction: None)
    step("ADS-B comparison", 0.0)
    comparison = adsb_comparison(problem, state)
    step("bias tables", 0.9)
    report = build_report(problem, state, comparison)
    adsb = None
    if figures:
        from estimator.figures import adsb_reference

        adsb = adsb_reference(problem, state, comparison)
    return report, adsb


def figure_residual_spans(problem: Problem) -> list[tuple[int, int]]:
    """The plot ranges of the figure data's residual pass (:func:`estimator.figures.residual_chunks`), which
    workers make in parallel (:func:`figure_residuals`)."""
    from estimator.figures import residual_chunks

    return residual_chunks(problem)


def figure_residuals(problem: Problem, state: State, chunk: int) -> dict[str, np.ndarray]:
    """Chunk ``chunk`` of the figure data's residual pass at the final ``state`` (a worker's part of a job's
    conclusion): the arrays of :func:`estimator.figures.chunk_residuals`, to the bit those :func:`conclude`
    makes."""
    from estimator.figures import chunk_residuals

    problem = on_day(problem, state)
    return chunk_residuals(problem, state, figure_residual_spans(problem)[chunk])


def concluded_figures(
    problem: Problem,
    state: State,
    report: EstimationReport | dict | None,
    *,
    adsb: list[dict] | None,
    residuals: list | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> dict:
    """The HTML report's figure data of the final ``state`` (:func:`estimator.figures.figure_data`) from the
    radar − ADS-B section of :func:`concluded_report` and, when made by workers, the residual chunks of
    :func:`figure_residuals` (in order); the residuals are made here when ``residuals`` is None. ``problem``
    is taken on the day of ``state`` here (:func:`on_day`)."""
    from estimator.figures import figure_data

    return figure_data(on_day(problem, state), state, report, progress=progress, residuals=residuals, adsb=adsb)


CONCLUDING_STEPS = {"report": 0.2, "figures": 0.4, "correcting": 0.2}
"""Shares of :data:`CONCLUDING_SHARE` in :func:`conclude` (measured on a day of traffic: the radar − ADS-B
comparison and the figures' residuals are the long parts); what remains is the caller's (a worker storing the
corrected tables)."""


def conclude(
    problem: Problem, state: State, corrected: bool = True, progress: ProgressFn | None = None, figures: bool = False
) -> Outcome:
    """The end of every estimation (CLI, workers, benchmarks): report, then the corrected columns of the
    recording as associated by :func:`prepare`, and the HTML report's figure data when ``figures``.

    ``progress`` follows each part: stage ``report`` (steps ``ADS-B comparison``, ``bias tables``), ``figures``
    (``residuals: chunk i of n``, ...), ``correcting`` (``radar table``, ``adsb table``, ``wam table``), the
    fraction moving through the first 80% of :data:`CONCLUDING_SHARE`."""
    report_progress = progress or (lambda stage, fraction, step: None)
    problem = on_day(problem, state)
    start = {}
    at = 1.0 - CONCLUDING_SHARE
    for stage, share in CONCLUDING_STEPS.items():
        start[stage] = (at, share * CONCLUDING_SHARE)
        at += share * CONCLUDING_SHARE

    def tell(stage: str) -> Callable[[str, float], None]:
        begin, width = start[stage]
        return lambda step, fraction: report_progress(stage, begin + width * min(max(fraction, 0.0), 1.0), step)

    report_step = tell("report")
    report, adsb = _report_on_day(problem, state, report_step, figures)  # the problem is on the day already
    figure_data = None
    if figures:
        from estimator.figures import figure_data as make_figures

        figure_data = make_figures(problem, state, report, adsb=adsb, progress=tell("figures"))
    columns = None
    if corrected:
        columns = correct(problem.recording, report, progress=tell("correcting"))
    return Outcome(
        report=report,
        recording=problem.recording,
        corrected=columns,
        association=problem.association,
        figures=figure_data,
    )


def run(
    recording: Recording,
    options: EstimationOptions | dict | None = None,
    progress: ProgressFn | None = None,
    n_chunks: int = 1,
    corrected: bool = True,
    figures: bool = False,
) -> Outcome:
    """The whole staged estimation of ``recording`` in one process: the chunked form of the module
    docstring, chunk by chunk."""
    report_progress = progress or (lambda stage, fraction, step: None)
    t0 = _time.perf_counter()
    report_progress("preparing", 0.0, "")
    problem = prepare(recording, options, progress=progress)
    t_prep = _time.perf_counter() - t0
    state = initial_state(problem)
    while not state.done:
        report_progress(state.stage, state.progress, pass_step(problem, state))
        t1 = _time.perf_counter()
        parts = [track_pass(problem, state, chunk) for chunk in track_chunks(problem, n_chunks)]
        dt = _time.perf_counter() - t1
        state = fuse(problem, state, parts)
        state.timings["radar_track"] = state.timings.get("radar_track", 0.0) + dt
    state.timings["prepare"] = t_prep
    return conclude(problem, state, corrected=corrected, progress=progress, figures=figures)


def estimate(
    recording: Recording,
    options: EstimationOptions | dict | None = None,
    progress: ProgressFn | None = None,
    n_chunks: int = 1,
) -> EstimationReport:
    """The report of the whole staged estimation of ``recording`` (:func:`run` without corrections)."""
    return run(recording, options, progress=progress, n_chunks=n_chunks, corrected=False).report


__all__ = [
    "State",
    "Outcome",
    "prepare",
    "initial_state",
    "track_chunks",
    "track_pass",
    "fuse",
    "finish",
    "conclude",
    "corrected_table",
    "run",
    "estimate",
    "correct",
    "associated",
]

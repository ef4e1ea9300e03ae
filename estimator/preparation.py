"""The preparation of an estimation problem (paper Fig. 1, before the first pass), in rounds that workers spread.

::

    plan       = plan_of(recording, options)                          # what the rounds need of the whole
    atmosphere = plan.atmosphere                                      # height_model(recording, options.atmosphere)
    windows    = plan.windows                                         # [] when no row needs associating
    parts      = [associate_part(recording, options, atmosphere, w) for w in windows]            # in parallel
    first      = first_round(recording, options, atmosphere, parts)  # stitched labels + first radar estimate
    parts2     = [associate_part(recording, options, atmosphere, w, first.offsets) for w in windows]  # parallel
    labels     = second_round(recording, first, parts2)               # re-associated labels (kept if changed)
    problem    = problem_of(labels, options, atmosphere)              # projection, heights, segmentation

:func:`prepare` runs these rounds in one process (the CLI, and the workers for a recording of one window);
the workers run each :func:`associate_part` as its own task and the rounds' serial steps once all its parts
are in (:mod:`worker.jobs`), so the two are the same composition and give the same problem. A task that
has read only its window's rows (:func:`recording.read_stored_window`) associates them with
:func:`associate_rows`, the same association on rows it need not take from the whole recording. A recording of
one window (shorter than ``association_window_s``) is associated in one piece, as
:func:`estimator.association.associate` does.

The first estimate (two Gauss–Newton passes of the staged radar phase on the first labels, on the radar plots
of a sample of whole aircraft: :func:`first_estimate_sample`) gives per radar channel its time bias and
range/azimuth biases (:class:`Offsets`), which steer the re-association; the second labels are kept when they
change any assignment (:func:`assignment_changes`).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from estimator.association.options import AssociationOptions
from estimator.association.report import AssociationReport
from estimator.association.windows import Window, WindowLabels
from estimator.atmosphere import AtmosphereSolution, height_model
from estimator.encoding import factorize, factorize_pairs
from estimator.heights import CONVENTION, HeightModel
from estimator.options import EstimationOptions
from estimator.problem import Problem
from estimator.problem import prepare as _prepare
from estimator.sensor_fusion import fuse_radar
from estimator.track_stage import track_pass as _track_pass
from estimator.types import RadarPlots, RadarTerm, Recording

ProgressFn = Callable[[str, float, str], None]

PREPARING_SHARE = 0.25
"""Share of the preparation (association, first estimate, re-association, projection, segmentation) in a
job's progress: measured on the ``full`` scenario, unlabelled, the preparation takes about a quarter of the
run."""

PREPARING_STEPS = {"association": 0.25, "first_estimate": 0.3, "reassociation": 0.25, "segmentation": 0.2}
"""Shares of the preparation's steps (``full``, unlabelled: 1.1 s, 1.3 s, 1.1 s, 0.8 s of 4.4 s)."""

Tell = Callable[[str], Callable[[str, float], None]]
"""``tell(step)(detail, fraction_of_step)``: progress of one of :data:`PREPARING_STEPS`."""


def has_unlabelled_rows(recording: Recording) -> bool:
    return any(
        t is not None and len(t) and bool((t.track == "").any())
        for t in (recording.radar, recording.adsb, recording.wam)
    )


def association_options(options: EstimationOptions) -> AssociationOptions:
    """The association's gates (defaults) with the windows of ``options.association_window_s``."""
    return AssociationOptions(window_s=options.association_window_s)


def associated(
    recording: Recording,
    height_model: HeightModel = CONVENTION,
    progress: Callable[[str, float], None] | None = None,
    options: AssociationOptions | None = None,
):
    """``(recording with every associable row labelled, association report or None)``.

    Rows without ``track`` are associated (:func:`estimator.association.associate`, Mode C heights through
    ``height_model``, telling ``progress(step, fraction)`` how far it is); a recording whose rows all carry
    labels is returned as it is. Deterministic, so every worker gets the same labels."""
    if not has_unlabelled_rows(recording):
        return recording, None
    from estimator.association import associate

    result = associate(recording, options, height_model=height_model, progress=progress)
    return result.recording, result.report


def preparing_progress(progress: ProgressFn | None, options: EstimationOptions, unlabelled: bool) -> Tell:
    """``tell(step)(detail, fraction_of_step)`` reports ``("preparing", overall fraction, "step: detail")``
    to ``progress``, the steps being those of :data:`PREPARING_STEPS` that this preparation runs."""
    steps = [name for name in PREPARING_STEPS if unlabelled or name == "segmentation"]
    if not options.reassociate:
        steps = [name for name in steps if name not in ("first_estimate", "reassociation")]
    weights = np.array([PREPARING_STEPS[name] for name in steps])
    start = dict(zip(steps, np.r_[0.0, np.cumsum(weights)[:-1]] / weights.sum()))
    share = dict(zip(steps, weights / weights.sum()))

    def tell(step: str) -> Callable[[str, float], None]:
        def report(detail: str, fraction: float) -> None:
            if progress is not None and step in start:
                done = start[step] + share[step] * min(max(float(fraction), 0.0), 1.0)
                progress("preparing", PREPARING_SHARE * done, f"{step.replace('_', ' ')}: {detail}")

        return report

    return tell


# --------------------------------------------------------------------------------------------------
# The rounds
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Offsets:
    """What the first estimate tells the re-association, per radar channel ``(sensor, channel)``: the time
    bias ``time`` (s) and ``position`` = (range bias m, azimuth bias deg), subtracted from its plots."""

    time: dict[tuple[str, str], float]
    position: dict[tuple[str, str], tuple[float, float]]

    def to_json(self) -> str:
        return json.dumps([[s, c, self.time[(s, c)], *self.position[(s, c)]] for s, c in self.time], allow_nan=False)

    @classmethod
    def from_json(cls, text: str) -> "Offsets":
        rows = json.loads(text)
        return cls(
            time={(str(s), str(c)): float(t) for s, c, t, _, _ in rows},
            position={(str(s), str(c)): (float(r), float(a)) for s, c, _, r, a in rows},
        )


@dataclass(frozen=True)
class Labels:
    """Labels of a round: ``recording`` with ``track`` filled, the association ``report``, the ``offsets``
    of the first estimate (first round with re-association next; else None) and ``changes``, the rows whose
    assignment the re-association changed (second round; None before)."""

    recording: Recording
    report: AssociationReport | None
    offsets: Offsets | None = None
    changes: int | None = None


@dataclass(frozen=True)
class Plan:
    """What the rounds need of the whole recording before any window is associated: the association
    ``windows`` (:func:`association_windows`; ``[]`` when no row needs associating) and the height model
    ``atmosphere`` (:func:`estimator.atmosphere.height_model` of the ``atmosphere`` option). Plain data, so a
    worker that made it can store it for the window tasks, which then need only their own rows."""

    windows: list[Window]
    atmosphere: AtmosphereSolution


PLAN_COLUMNS: dict[str, tuple[str, ...]] = {
    "radar": ("time", "track"),
    "adsb": ("time", "track", "address", "flight_level", "geometric_height_m"),
    "wam": ("time", "track", "address", "flight_level", "geometric_height_m"),
}
"""The columns of each table that :func:`plan_of` reads: the stamps (the windows), the labels (whether any row
needs associating; an aircraft's height samples) and the ADS-B/WAM pressure and geometric heights with the
addresses (:func:`estimator.atmosphere.height_samples`). A plan made of a recording holding only these (the
others missing) equals the plan of the whole recording; a worker reads only them for it (on the unlabelled day
of 6.65 M rows a process that reads them and makes the plan peaks at 0.64 GB, against 1.19 GB reading every
column: ``python -m bench.bench_serial_steps``)."""


FIRST_ROUND_COLUMNS: dict[str, tuple[str, ...]] = {
    "radar": ("time", "track", "sensor", "channel"),
    "adsb": ("time", "track"),
    "wam": ("time", "track"),
}
"""The columns of each table that the first round's serial step reads before its first estimate: the windows'
labels stitch on the stamps and labels (:func:`estimator.association.windows.stitch`) and the first estimate's
aircraft are chosen by their labels, stamps and channels (:func:`first_estimate_rows`); only those plots are
then read whole (``radar_rows`` of :func:`first_round`)."""

RadarRows = Callable[[np.ndarray], RadarPlots]
"""``radar_rows(rows)``: the rows (m,) ascending of a recording's radar table, every column."""

STITCH_COLUMNS: dict[str, tuple[str, ...]] = {t: ("time", "track") for t in ("radar", "adsb", "wam")}
"""The columns of each table that the rounds' stitches and their comparison read: the windows' labels are joined
by the rows they share, the new aircraft named in the order of their first stamp and the input labels kept
(:func:`estimator.association.windows.stitch`), and the two rounds compared by their labels
(:func:`compared`). Labels made on a recording holding only these (the others missing) are those of the whole
recording; :func:`with_tracks` puts them on it. The workers' last serial step stitches on these alone and reads
the recording whole only after the windows' labels are let go (:mod:`worker.preparation`)."""


def plan_of(recording: Recording, options: EstimationOptions) -> Plan:
    """The :class:`Plan` of ``recording`` under ``options`` (of its :data:`PLAN_COLUMNS` alone)."""
    return Plan(association_windows(recording, options), height_model(recording, options.atmosphere))


def association_windows(recording: Recording, options: EstimationOptions) -> list[Window]:
    """The windows of the association rounds (:func:`estimator.association.windows.association_windows`);
    ``[]`` when no row needs associating (``options.associate`` off, or every row labelled)."""
    if not (options.associate and has_unlabelled_rows(recording)):
        return []
    from estimator.association.windows import association_windows as windows_of

    return windows_of(recording, association_options(options))


def associate_part(
    recording: Recording,
    options: EstimationOptions,
    atmosphere: AtmosphereSolution,
    window: Window,
    offsets: Offsets | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> WindowLabels:
    """The association of one window (:func:`estimator.association.windows.associate_window`), steered by
    the first estimate's ``offsets`` in the second round: :func:`associate_rows` on the window's rows."""
    from estimator.association.windows import window_part

    part, rows = window_part(recording, window)
    return associate_rows(part, rows, options, atmosphere, window, offsets, progress)


def associate_rows(
    part: Recording,
    rows: dict[str, np.ndarray],
    options: EstimationOptions,
    atmosphere: AtmosphereSolution,
    window: Window,
    offsets: Offsets | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> WindowLabels:
    """:func:`associate_part` of a window whose rows are read already: ``part`` holds the rows ``window``
    reads of each table and ``rows[table]`` (m,) int64 their indices into the whole table
    (:func:`estimator.association.windows.associate_window_part`; a worker reads them from storage with
    :func:`recording.read_stored_window`); the same labels as :func:`associate_part` on the whole recording."""
    from estimator.association.windows import associate_window_part

    return associate_window_part(
        part,
        rows,
        window,
        association_options(options),
        offsets.time if offsets is not None else None,
        position_offsets=offsets.position if offsets is not None else None,
        height_model=atmosphere.model,
        progress=progress,
    )


def stitched(recording: Recording, options: EstimationOptions, parts: list[WindowLabels]):
    """The association result of all windows' ``parts`` (:func:`estimator.association.windows.stitch`)."""
    from estimator.association.windows import stitch

    return stitch(recording, parts, association_options(options))


def first_round(
    recording: Recording,
    options: EstimationOptions,
    atmosphere: AtmosphereSolution,
    parts: list[WindowLabels],
    tell: Tell | None = None,
    radar_rows: RadarRows | None = None,
) -> Labels:
    """The first labels (``parts`` stitched) and, when ``options.reassociate``, the offsets of the first
    estimate on them (:func:`first_estimate_offsets`). With re-association next, ``recording`` may hold only
    :data:`FIRST_ROUND_COLUMNS` and ``radar_rows`` give the first estimate's plots whole (the labels are then
    of those columns alone: the second round labels the recording again)."""
    first = stitched(recording, options, parts)
    offsets = None
    if options.reassociate:
        offsets = first_estimate_offsets(
            first.recording,
            options,
            atmosphere,
            tell("first_estimate") if tell is not None else None,
            radar_rows=radar_rows,
        )
    return Labels(first.recording, first.report, offsets)


def second_round(recording: Recording, options: EstimationOptions, first: Labels, parts: list[WindowLabels]) -> Labels:
    """The re-associated labels (``parts`` stitched) when they change any assignment of ``first``'s, else
    ``first``'s; ``changes`` the rows whose aircraft changed."""
    second = stitched(recording, options, parts)
    return compared(first, second.recording, second.report)


def compared(first: Labels, recording: Recording, report: AssociationReport) -> Labels:
    """The second association (``recording``, ``report``) against the first: kept when it changes anything."""
    changed = sum(
        assignment_changes(getattr(first.recording, t).track, getattr(recording, t).track)
        for t in ("radar", "adsb", "wam")
        if getattr(first.recording, t) is not None
    )
    if changed:
        return Labels(recording, report, first.offsets, changed)
    return Labels(first.recording, first.report, first.offsets, 0)


def with_tracks(labels: Labels, recording: Recording) -> Labels:
    """``labels`` on ``recording``: its tables with the ``track`` column of ``labels.recording``'s (labels made
    on a recording of the same rows holding only :data:`STITCH_COLUMNS`), every other column ``recording``'s.
    The tables share their arrays with ``recording`` (nothing is copied); a table present in one and not the
    other, or of another length, is a ValueError (not the same recording)."""
    tables = {}
    for t in ("radar", "adsb", "wam"):
        table, labelled = getattr(recording, t), getattr(labels.recording, t)
        if table is None and labelled is None:
            continue
        if table is None or labelled is None or len(table) != len(labelled):
            n = [None if x is None else len(x) for x in (labelled, table)]
            raise ValueError(f"the {t} table: labels of {n[0]} rows for a table of {n[1]}")
        tables[t] = table.replace(track=labelled.track)
    return replace(labels, recording=replace(recording, **tables))


def problem_of(labels: Labels, options: EstimationOptions, atmosphere: AtmosphereSolution) -> Problem:
    """The problem of the labelled recording (:func:`estimator.problem.prepare`), with its association's
    report and re-association count."""
    problem = _prepare(labels.recording, options, atmosphere)
    problem.association = labels.report
    problem.reassociation_changes = labels.changes
    return problem


def prepare(
    recording: Recording, options: EstimationOptions | dict | None = None, progress: ProgressFn | None = None
) -> Problem:
    """The estimation problem of ``recording``; the height model first (:func:`estimator.atmosphere.
    height_model`: it needs no association), then unlabelled rows are associated (``problem.recording``
    is then the associated recording, ``problem.association`` its report), in the rounds of the module
    docstring.

    ``progress`` is told ``("preparing", fraction, step)`` after each step (:data:`PREPARING_STEPS`, the
    association's own steps within them), with ``fraction`` in ``[0, PREPARING_SHARE]``."""
    if not isinstance(options, EstimationOptions):
        options = EstimationOptions.from_dict(options)
    plan = plan_of(recording, options)
    windows, atmosphere = plan.windows, plan.atmosphere
    tell = preparing_progress(progress, options, bool(windows))
    if len(windows) > 1:
        labels = _windowed_rounds(recording, options, atmosphere, windows, tell)
    elif windows:
        labels = _rounds(recording, options, atmosphere, tell)
    else:
        labels = Labels(recording, None)
    problem = problem_of(labels, options, atmosphere)
    tell("segmentation")("projection and segmentation", 1.0)
    return problem


def _windowed_rounds(
    recording: Recording, options: EstimationOptions, atmosphere: AtmosphereSolution, windows: list[Window], tell: Tell
) -> Labels:
    """Both rounds, window by window in this process (what the workers spread)."""

    def parts_of(step: str, offsets: Offsets | None) -> list[WindowLabels]:
        out = []
        for w in windows:
            out.append(associate_part(recording, options, atmosphere, w, offsets))
            tell(step)(f"window {w.index + 1} of {len(windows)}", (w.index + 1) / len(windows))
        return out

    first = first_round(recording, options, atmosphere, parts_of("association", None), tell)
    if first.offsets is None:
        return first
    return second_round(recording, options, first, parts_of("reassociation", first.offsets))


def _rounds(recording: Recording, options: EstimationOptions, atmosphere: AtmosphereSolution, tell: Tell) -> Labels:
    """Both rounds on a recording of one window: the association in one piece, as before windows."""
    association = association_options(options)
    labelled, report = associated(recording, atmosphere.model, progress=tell("association"), options=association)
    if not options.reassociate:
        return Labels(labelled, report)
    first = Labels(labelled, report, first_estimate_offsets(labelled, options, atmosphere, tell("first_estimate")))
    from estimator.association import associate

    offsets = first.offsets
    assert offsets is not None
    second = associate(
        recording,
        association,
        offsets.time,
        position_offsets=offsets.position,
        height_model=atmosphere.model,
        progress=tell("reassociation"),
    )
    return compared(first, second.recording, second.report)


FIRST_ESTIMATE_PLOTS = 500_000
"""At most about this many radar plots enter the first estimate (:func:`first_estimate_sample`).

The first estimate only steers the re-association, whose gates are hundreds of metres and seconds wide; on a
sample of 500,000 plots its biases are within a few metres and milliseconds of the whole recording's (measured
on a day of 2,015 flights: see README), while it costs a fraction of the whole's projection, segmentation and
two passes. Recordings of fewer plots (every scenario of the paper's size) enter whole, as before."""

FIRST_ESTIMATE_CHANNEL_PLOTS = 20_000
"""Each radar channel keeps at least this many of its plots in the first estimate's sample (all, if fewer)."""


def first_estimate_rows(
    labelled: Recording,
    max_plots: int = FIRST_ESTIMATE_PLOTS,
    channel_plots: int = FIRST_ESTIMATE_CHANNEL_PLOTS,
) -> np.ndarray:
    """The rows (m,) ascending of ``labelled.radar`` that the first estimate is made on: the labelled radar
    plots of a sample of whole aircraft (chosen by their ``track``, ``time``, ``sensor`` and ``channel`` alone:
    :data:`FIRST_ROUND_COLUMNS`).

    With ``n`` labelled plots over ``T`` aircraft (ordered by their first plot) and ``n > max_plots``, every
    ``m``-th aircraft is taken, ``m = ⌈n / max_plots⌉``, so that the sample spreads over the whole recording;
    then a channel left with fewer than ``min(n_c, channel_plots)`` of its ``n_c`` plots gets its further
    aircraft, in order, until it has them. ``n ≤ max_plots``: every aircraft. Deterministic (labels and times
    only)."""
    radar = labelled.radar
    assert radar is not None
    rows = np.flatnonzero(radar.track != "")
    if rows.size > max_plots:
        names, aircraft = factorize(radar.track[rows])
        first = np.full(names.size, np.inf)
        np.minimum.at(first, aircraft, radar.time[rows])
        rank = np.empty(names.size, dtype=np.int64)
        rank[np.argsort(first, kind="stable")] = np.arange(names.size)  # aircraft by first appearance
        pairs, channel = factorize_pairs(radar.sensor[rows], radar.channel[rows])  # each plot's (sensor, channel)
        counts = np.bincount(rank[aircraft] * len(pairs) + channel, minlength=names.size * len(pairs))
        counts = counts.reshape(names.size, len(pairs))  # (aircraft by first appearance, channel)
        kept = np.arange(names.size) % int(np.ceil(rows.size / max_plots)) == 0  # by first appearance
        for c in range(len(pairs)):
            need = min(int(counts[:, c].sum()), channel_plots) - int(counts[kept, c].sum())
            if need > 0:
                candidates = np.flatnonzero(~kept & (counts[:, c] > 0))
                taken = np.searchsorted(np.cumsum(counts[candidates, c]), need) + 1
                kept[candidates[:taken]] = True
        rows = rows[kept[rank[aircraft]]]
    return rows


def first_estimate_sample(
    labelled: Recording,
    max_plots: int = FIRST_ESTIMATE_PLOTS,
    channel_plots: int = FIRST_ESTIMATE_CHANNEL_PLOTS,
    radar_rows: RadarRows | None = None,
) -> Recording:
    """The recording the first estimate is made on: the radar plots :func:`first_estimate_rows` names, with
    their labels, without the ADS-B and WAM reports (the staged radar phase does not use them, paper Fig. 1).
    ``radar_rows(rows)``: those rows of the radar table with every column, for a ``labelled`` that holds only
    :data:`FIRST_ROUND_COLUMNS` (a worker reads them from storage); default ``labelled.radar.take``."""
    radar = labelled.radar
    assert radar is not None
    rows = first_estimate_rows(labelled, max_plots, channel_plots)
    plots = radar.take(rows) if radar_rows is None else radar_rows(rows).replace(track=radar.track[rows])
    return Recording(setup=labelled.setup, radar=plots)


def first_estimate_offsets(
    labelled: Recording,
    options: EstimationOptions,
    atmosphere: AtmosphereSolution,
    tell: Callable[[str, float], None] | None = None,
    max_plots: int = FIRST_ESTIMATE_PLOTS,
    channel_plots: int = FIRST_ESTIMATE_CHANNEL_PLOTS,
    radar_rows: RadarRows | None = None,
) -> Offsets:
    """The :class:`Offsets` of a first radar estimate of ``labelled`` (two Gauss–Newton passes of the staged
    radar phase) on :func:`first_estimate_sample`'s plots (``max_plots``, ``channel_plots``, ``radar_rows``).
    Its problem is dropped on return, so that the second association does not hold it."""
    if tell is not None:
        tell("projection and segmentation", 0.0)
    sample = first_estimate_sample(labelled, max_plots, channel_plots, radar_rows)
    quick = _prepare(sample, replace(options, mode="staged"), atmosphere)
    del sample
    x = np.zeros(quick.index.size)
    velocity, position = quick.segment_velocity, quick.segment_position
    tracks = np.arange(quick.index.n_tracks)
    for k in range(2):
        if tell is not None:
            tell(f"radar pass {k + 1} of 2", (k + 1) / 3)
        part = _track_pass(quick, x, quick.prior_noise, velocity, tracks, segment_position=position)
        x = fuse_radar(quick, x, [part]).x
        velocity, position = velocity.copy(), position.copy()
        velocity[part.segments] = part.segment_velocity
        position[part.segments] = part.segment_position
    theta = x[: quick.index.n_channels * len(RadarTerm)].reshape(-1, len(RadarTerm))
    if tell is not None:
        tell("radar pass 2 of 2", 1.0)
    return Offsets(
        time={key: float(theta[c, RadarTerm.TIME_BIAS]) for c, key in enumerate(quick.channels)},
        position={
            key: (float(theta[c, RadarTerm.RANGE_BIAS]), float(theta[c, RadarTerm.AZIMUTH_BIAS]))
            for c, key in enumerate(quick.channels)
        },
    )


def assignment_changes(first: np.ndarray, second: np.ndarray) -> int:
    """Rows whose aircraft differs between two labellings of the same rows (labels are arbitrary names:
    each first-pass aircraft is matched to the second-pass label most of its rows carry)."""
    both = (first != "") & (second != "")
    changed = int(np.sum((first != "") != (second != "")))
    if both.any():
        pairs, counts = np.unique(
            np.char.add(np.char.add(first[both].astype(str), "\x1f"), second[both].astype(str)), return_counts=True
        )
        owner = np.array([p.split("\x1f")[0] for p in pairs])
        best: dict[str, int] = {}
        for o, c in zip(owner, counts):
            best[o] = max(best.get(o, 0), int(c))
        changed += int(both.sum()) - sum(best.values())
    return changed


__all__ = [
    "FIRST_ESTIMATE_CHANNEL_PLOTS",
    "FIRST_ROUND_COLUMNS",
    "FIRST_ESTIMATE_PLOTS",
    "PLAN_COLUMNS",
    "PREPARING_SHARE",
    "PREPARING_STEPS",
    "RadarRows",
    "Labels",
    "Offsets",
    "Plan",
    "associate_part",
    "associate_rows",
    "associated",
    "association_options",
    "association_windows",
    "assignment_changes",
    "first_estimate_offsets",
    "first_estimate_rows",
    "first_estimate_sample",
    "first_round",
    "has_unlabelled_rows",
    "plan_of",
    "prepare",
    "problem_of",
    "second_round",
]

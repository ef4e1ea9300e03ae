"""The association driver: :func:`associate` runs the steps of :mod:`estimator.association` in order.

1. rows on the plane (:func:`~estimator.association.rows.collect_rows`); statuses start as ``labelled``
   (input label), ``no_position`` or, provisionally, ``no_gate``;
2. local tracks and encounters (:func:`~estimator.association.tracks.track_ids`), smoothed strands
   (:func:`~estimator.association.tracks.strands_from_ids`);
3. candidate pairs and link tests (:func:`~estimator.association.links.link_tests`); swapped strands cut
   (:func:`~estimator.association.swaps.split_swaps`) and, if any, strands and links made again;
4. aircraft: (a) labels and addresses, (b) codes to aircraft, (c) Mode A/C-only aircraft, (d) continuity
   (:mod:`estimator.association.clusters`), too-short aircraft dissolved;
5. plot-level gates for the rows still without aircraft (:func:`~estimator.association.gates.gate_plots`);
6. statuses settled (a row in no aircraft keeps its reason, else ``clutter_or_primary_only`` for PSR,
   ``too_short`` for a dissolved strand, ``no_gate``), labels named and written, report
   (:mod:`estimator.association.report`).

Seconds per step are in ``AssociationReport.timings``. A recording spanning more than
``AssociationOptions.window_s`` is associated in time windows with overlap and stitched
(:mod:`estimator.association.windows`); steps 1-6 are then :func:`label_rows` on each window's rows.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from estimator.association import swaps
from estimator.association.clusters import (
    Clusters,
    aircraft_of_strands,
    join_codes_to_aircraft,
    join_continuity,
    join_labels_and_addresses,
    join_modeac,
)
from estimator.association.gates import gate_plots
from estimator.association.grid import make_grid
from estimator.association.links import link_tests
from estimator.association.options import AssociationOptions
from estimator.association.report import (
    R_AMBIGUOUS,
    R_ASSOCIATED,
    R_CLUTTER,
    R_LABELLED,
    R_NO_GATE,
    R_NO_POSITION,
    R_TOO_SHORT,
    AssociationResult,
    aircraft_names,
    build_report,
    output_tables,
)
from estimator.association.rows import KIND_PSR, Rows, channel_arrays, collect_rows
from estimator.association.tracks import strands_from_ids, track_ids
from estimator.heights import CONVENTION, HeightModel
from estimator.types import Recording

__all__ = ["STEP_SHARES", "LabelledRows", "Laps", "associate", "label_rows"]

STEP_SHARES = {
    "project": 0.28,
    "local_tracks": 0.52,
    "link_tests": 0.12,
    "addresses": 0.002,
    "codes_to_aircraft": 0.002,
    "modeac_aircraft": 0.002,
    "continuity": 0.004,
    "plot_gates": 0.06,
    "output": 0.01,
}
"""Share of each step in the association's time (measured on the ``full`` scenario, seed 1, unlabelled: 1.1 s
in all on a 2-core machine, compiled kernels cached); it only scales the progress reported."""

STEP_DONE = dict(zip(STEP_SHARES, np.cumsum(list(STEP_SHARES.values())) / sum(STEP_SHARES.values())))
"""Fraction of the association done after each step."""


def associate(
    recording: Recording,
    options: AssociationOptions | None = None,
    time_offsets: dict[tuple[str, str], float] | None = None,
    *,
    position_offsets: dict[tuple[str, str], tuple[float, float]] | None = None,
    height_model: HeightModel = CONVENTION,
    progress: Callable[[str, float], None] | None = None,
) -> AssociationResult:
    """Group the unlabelled rows of ``recording`` into aircraft (:mod:`estimator.association` for the method).

    ``time_offsets``: seconds subtracted from the stamps of a sensor, keyed ``(sensor, channel)`` with
    channel ``psr``/``ssr``/``modes`` for radars, ``adsb``/``wam`` for those sensors (e.g. the estimated
    radar time biases); ``position_offsets``: ``(range_bias_m, azimuth_bias_deg)`` subtracted from a radar
    channel's plots. Both only steer the association; the returned tables keep the input values.
    ``height_model``: how Mode C flight levels become heights (:mod:`estimator.atmosphere`).

    Returns an :class:`~estimator.association.report.AssociationResult`: the tables with ``track`` filled
    for every associated row (rows labelled in the input keep their label; new aircraft get ``A0001``,
    ``A0002``, ... in order of first appearance, skipping labels already used), the per-row status and
    the report.

    ``progress(step, fraction)`` is called after each step with the step's name and the fraction of the
    association done (:data:`STEP_SHARES`); for a recording of several windows
    (:func:`~estimator.association.windows.association_windows`) the step is ``window i of n: step``, then
    ``stitch``.
    """
    options = options or AssociationOptions()
    if not isinstance(options, AssociationOptions):
        raise TypeError("options must be an AssociationOptions")
    from estimator.association import windows  # windows imports this module

    parts = windows.association_windows(recording, options)
    if len(parts) > 1:
        return windows.associate_windowed(
            recording,
            parts,
            options,
            time_offsets,
            position_offsets=position_offsets,
            height_model=height_model,
            progress=progress,
        )
    lap = Laps(progress)
    labelled = label_rows(recording, options, time_offsets, position_offsets, height_model, lap)
    new_rec, status_by_table = output_tables(
        recording, labelled.rows, labelled.row_cluster, labelled.names, labelled.status
    )
    report = build_report(labelled.rows, labelled.status, labelled.names, labelled.C, options)
    lap("output")
    report.timings = lap.timings
    return AssociationResult(recording=new_rec, report=report, status=status_by_table)


class Laps:
    """Seconds per step (``timings``), measured from one call to the next; ``progress(step, fraction)`` is
    told after each step with the fraction of the association done (:data:`STEP_DONE`)."""

    def __init__(self, progress: Callable[[str, float], None] | None = None) -> None:
        self.timings: dict[str, float] = {}
        self.progress = progress
        self.clock = _time.perf_counter()

    def __call__(self, name: str) -> None:
        now = _time.perf_counter()
        self.timings[name] = round(now - self.clock, 4)
        self.clock = now
        if self.progress is not None:
            self.progress(name, STEP_DONE[name])


@dataclass(frozen=True)
class LabelledRows:
    """Steps 1-6 of the driver on one recording: ``rows`` (:class:`~estimator.association.rows.Rows`, n rows),
    ``row_cluster`` (n,) int64 aircraft index in ``0..C-1`` of every row (-1 none; rows labelled in the input
    carry their label's aircraft when it has strands), ``status`` (n,) int8 :data:`REASONS` index,
    ``names`` (C,) the label of each aircraft (:func:`~estimator.association.report.aircraft_names`)."""

    rows: Rows
    row_cluster: np.ndarray
    status: np.ndarray
    names: list[str]
    C: int


def label_rows(
    recording: Recording,
    options: AssociationOptions,
    time_offsets: dict[tuple[str, str], float] | None,
    position_offsets: dict[tuple[str, str], tuple[float, float]] | None,
    height_model: HeightModel,
    lap: Callable[[str], None],
) -> LabelledRows:
    """Steps 1-6 of the module docstring on ``recording`` (everything but the output tables and the report;
    ``lap(step)`` is called after each step up to ``plot_gates``)."""
    rows = collect_rows(recording, options, time_offsets, position_offsets, height_model)
    cha = channel_arrays(rows)
    lap("project")
    n = rows.n
    status = np.full(n, R_NO_GATE, dtype=np.int8)
    status[rows.lab >= 0] = R_LABELLED
    free = (rows.lab < 0) & rows.ok
    status[(rows.lab < 0) & ~rows.ok] = R_NO_POSITION
    fallback = np.full(n, R_NO_GATE, dtype=np.int8)  # reason if a row ends in no aircraft
    fallback[rows.kind == KIND_PSR] = R_CLUTTER

    sid, zone = track_ids(rows, free, options, cha)
    status[zone] = R_AMBIGUOUS
    st = strands_from_ids(rows, sid, options)
    lap("local_tracks")

    grid = make_grid(rows, options)
    lk = link_tests(st, cha, grid, options)
    new_sid = swaps.split_swaps(rows, st, lk, sid, cha, options)
    if new_sid is not None:
        st = strands_from_ids(rows, new_sid, options)
        lk = link_tests(st, cha, grid, options)
    lap("link_tests")

    uf = Clusters(st, cha.rev, lk)
    join_labels_and_addresses(st, lk, uf, options)
    lap("addresses")
    ambiguous_strand, anchored = join_codes_to_aircraft(st, lk, uf, options)
    lap("codes_to_aircraft")
    join_modeac(st, lk, uf, anchored, ambiguous_strand)
    lap("modeac_aircraft")
    join_continuity(st, uf, cha, options, ambiguous_strand)
    lap("continuity")

    strand_cluster, C, too_short_strand = aircraft_of_strands(st, uf, ambiguous_strand, options)
    S = st.size
    row_cluster = np.full(n, -1, dtype=np.int64)
    strand_of_row = np.repeat(np.arange(S, dtype=np.int64), st.n)
    row_cluster[st.srow] = strand_cluster[strand_of_row]
    amb_rows = st.srow[ambiguous_strand[strand_of_row]] if S else np.zeros(0, np.int64)
    short_rows = st.srow[too_short_strand[strand_of_row]] if S else np.zeros(0, np.int64)
    status[amb_rows[rows.lab[amb_rows] < 0]] = R_AMBIGUOUS
    fallback[short_rows] = R_TOO_SHORT

    query = free & (row_cluster < 0) & ~zone
    query[amb_rows] = False
    qi_rows = np.flatnonzero(query)
    if C and qi_rows.size:
        gate_plots(rows, st, cha, grid, lk.okey, lk.ostr, strand_cluster, C, qi_rows, row_cluster, status, options)
    lap("plot_gates")

    assigned = free & (row_cluster >= 0)
    status[assigned] = R_ASSOCIATED
    left = free & (row_cluster < 0) & (status == R_NO_GATE)
    status[left] = fallback[left]
    names = aircraft_names(rows, st, strand_cluster, row_cluster, C)
    return LabelledRows(rows=rows, row_cluster=row_cluster, status=status, names=names, C=C)

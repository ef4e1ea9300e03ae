"""What the association did: row statuses, the labels of the aircraft, and the account per channel.

Every row ends with one status of :data:`REASONS` (an int8 index, ``R_*`` below); the report counts them
per virtual sensor (:class:`ChannelAssociation`) so that ``rows = labelled + associated + sum(left_out)``
holds for every channel. Aircraft made here are named ``A0001``, ``A0002``, ... in order of their first
row's time, skipping labels already present in the input (:func:`aircraft_names`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimator.association.options import AssociationOptions
from estimator.association.rows import TABLES, Rows
from estimator.association.tracks import Strands
from estimator.types import Recording

__all__ = [
    "REASONS",
    "R_ASSOCIATED",
    "R_LABELLED",
    "R_NO_GATE",
    "R_AMBIGUOUS",
    "R_CLUTTER",
    "R_TOO_SHORT",
    "R_NO_POSITION",
    "ChannelAssociation",
    "AssociationReport",
    "AssociationResult",
    "aircraft_names",
    "build_report",
    "gate_summary",
    "output_tables",
]

REASONS: tuple[str, ...] = (
    "associated",
    "labelled",
    "no_gate",
    "ambiguous",
    "clutter_or_primary_only",
    "too_short",
    "no_position",
)
"""Status of a row after :func:`estimator.association.associate` (``AssociationResult.status`` holds
indices into this tuple).

``associated``: given a label here; ``labelled``: labelled in the input (kept); the others are left out:
``no_gate`` (in no aircraft's gate), ``ambiguous`` (in several without a clear winner, conflicting
with another row of the same sensor and scan, or inside an encounter of two same-code aircraft),
``clutter_or_primary_only`` (a primary plot near no
secondary-built trajectory), ``too_short`` (a local track too short to form an aircraft and in no gate),
``no_position`` (missing or impossible range/azimuth/position)."""

R_ASSOCIATED, R_LABELLED, R_NO_GATE, R_AMBIGUOUS, R_CLUTTER, R_TOO_SHORT, R_NO_POSITION = range(7)
"""Indices into :data:`REASONS`."""


@dataclass
class ChannelAssociation:
    """Row account of one virtual sensor: ``left_out`` maps a reason of :data:`REASONS` to a row count."""

    table: str
    sensor: str
    channel: str
    rows: int
    labelled: int
    associated: int
    left_out: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "table": self.table,
            "sensor": self.sensor,
            "channel": self.channel,
            "rows": self.rows,
            "labelled": self.labelled,
            "associated": self.associated,
            "left_out": dict(self.left_out),
        }


@dataclass
class AssociationReport:
    """What the association did: per table and channel, rows associated and left out (with reasons)."""

    channels: list[ChannelAssociation] = field(default_factory=list)
    aircraft: int = 0
    """Aircraft (labels) in the output tables."""
    new_aircraft: int = 0
    """Of those, aircraft with a label made here."""
    gates: dict[str, float] = field(default_factory=dict)
    """Gate thresholds used (chi-square values, tolerances)."""
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds per step."""
    windows: dict[str, float | int] | None = None
    """The stitching of an association in time windows (:func:`estimator.association.windows.stitch`, more
    than one window): ``windows``, ``window_s``, ``overlap_s``; ``joins`` (pairs of neighbouring windows'
    aircraft joined), ``joins_refused`` (mutual majorities of two different input labels, kept apart);
    ``overlap_rows`` (rows of the overlaps in an aircraft in both windows) and ``overlap_rows_apart`` (of
    those, rows whose two aircraft were not joined: where the windows disagree at their borders). None for an
    association in one piece."""

    def table(self, name: str) -> dict[str, Any]:
        """Totals of one table: ``rows``, ``labelled``, ``associated`` and ``left_out`` by reason."""
        rows = [c for c in self.channels if c.table == name]
        out: dict[str, Any] = {
            "rows": sum(c.rows for c in rows),
            "labelled": sum(c.labelled for c in rows),
            "associated": sum(c.associated for c in rows),
            "left_out": {},
        }
        for c in rows:
            for k, v in c.left_out.items():
                out["left_out"][k] = out["left_out"].get(k, 0) + v
        return out

    def channel(self, table: str, sensor: str, channel: str) -> ChannelAssociation:
        """The account of one channel (``KeyError`` if it has no rows)."""
        for c in self.channels:
            if (c.table, c.sensor, c.channel) == (table, sensor, channel):
                return c
        raise KeyError((table, sensor, channel))

    def to_json(self) -> dict[str, Any]:
        return {
            "channels": [c.to_json() for c in self.channels],
            "tables": {t: self.table(t) for t in TABLES if any(c.table == t for c in self.channels)},
            "aircraft": self.aircraft,
            "new_aircraft": self.new_aircraft,
            "gates": dict(self.gates),
            "timings": dict(self.timings),
            "windows": None if self.windows is None else dict(self.windows),
        }

    def summary(self) -> str:
        """A plain-text table of the account."""
        reasons = [r for r in REASONS[2:]]
        head = f"{'table':6} {'sensor':8} {'channel':7} {'rows':>9} {'labelled':>9} {'assoc.':>9} " + " ".join(
            f"{r:>12}" for r in reasons
        )
        lines = [head]
        for c in self.channels:
            lines.append(
                f"{c.table:6} {c.sensor:8} {c.channel:7} {c.rows:9d} {c.labelled:9d} {c.associated:9d} "
                + " ".join(f"{c.left_out.get(r, 0):12d}" for r in reasons)
            )
        lines.append(f"aircraft: {self.aircraft} ({self.new_aircraft} new)")
        return "\n".join(lines)


@dataclass
class AssociationResult:
    """``recording``: the input with the ``track`` columns filled; ``report``: the account;
    ``status``: per table, the :data:`REASONS` index of every row (int8, shape (n,))."""

    recording: Recording
    report: AssociationReport
    status: dict[str, np.ndarray] = field(default_factory=dict)


def aircraft_names(rows: Rows, st: Strands, strand_cluster: np.ndarray, row_cluster: np.ndarray, C: int) -> list[str]:
    """Label of every aircraft: its input label, else ``A0001``, ... by first time (skipping used labels)."""
    c_lab = np.full(C, -1, dtype=np.int64)
    vs = np.flatnonzero(strand_cluster >= 0)
    np.maximum.at(c_lab, strand_cluster[vs], st.lab[vs])
    first = np.full(C, np.inf)
    sel = row_cluster >= 0
    np.minimum.at(first, row_cluster[sel], rows.t[sel])
    fresh = new_names(set(rows.labels))
    names = [""] * C
    for c in np.argsort(first, kind="stable").tolist():
        names[c] = rows.labels[c_lab[c]] if c_lab[c] >= 0 else next(fresh)
    return names


def new_names(used: set[str]):
    """``A0001``, ``A0002``, ... in order, skipping the labels in ``used`` (names of aircraft made here)."""
    k = 0
    while True:
        k += 1
        name = f"A{k:04d}"
        if name not in used:
            yield name


def gate_summary(options: AssociationOptions) -> dict[str, float]:
    """The gate thresholds and tolerances of ``options`` as the report lists them (``AssociationReport.gates``)."""
    return {
        "plot_and_link_chi2": options.gate,
        "track_chi2": options.track_gate,
        "gate_probability": options.gate_probability,
        "noise_scale": options.noise_scale,
        "range_bias_bound_m": options.range_bias_m,
        "azimuth_bias_bound_deg": options.azimuth_bias_deg,
        "time_bias_bound_s": options.time_bias_s,
        "adsb_time_bias_bound_s": options.adsb_time_bias_s,
        "wam_bias_bound_m": options.wam_bias_m,
        "bias_bound_sigmas": options.bias_bound_sigmas,
        "height_gate_m": options.height_gate_m,
        "link_min_fraction": options.link_min_fraction,
    }


def build_report(
    rows: Rows, status: np.ndarray, names: list[str], C: int, options: AssociationOptions
) -> AssociationReport:
    """The account: status counts (n,) per channel with rows, the number of aircraft (input labels and the
    ``names`` of the ``C`` aircraft made or extended here) and the gates used. Timings are set by the caller."""
    nch = len(rows.channels)
    counts = np.bincount(rows.ch * len(REASONS) + status, minlength=nch * len(REASONS)).reshape(nch, len(REASONS))
    chans = []
    for ci, c in enumerate(rows.channels):
        row = counts[ci]
        total = int(row.sum())
        if total == 0:
            continue
        chans.append(
            ChannelAssociation(
                table=c.table,
                sensor=c.sensor,
                channel=c.channel,
                rows=total,
                labelled=int(row[R_LABELLED]),
                associated=int(row[R_ASSOCIATED]),
                left_out={REASONS[r]: int(row[r]) for r in range(2, len(REASONS)) if row[r]},
            )
        )
    labels_out = set(rows.labels) | set(names)
    gates = gate_summary(options)
    return AssociationReport(
        channels=chans,
        aircraft=len(labels_out),
        new_aircraft=sum(1 for nm in names if nm not in set(rows.labels)),
        gates=gates,
    )


def output_tables(
    recording: Recording, rows: Rows, row_cluster: np.ndarray, names: list[str], status: np.ndarray
) -> tuple[Recording, dict[str, np.ndarray]]:
    """The input tables with ``track`` set to ``names[row_cluster]`` on every unlabelled row of an aircraft
    (``row_cluster`` (n,), -1 none), and the status (n,) cut per table."""
    out = {}
    status_by_table = {}
    for tname in TABLES:
        tbl = getattr(recording, tname)
        if tbl is None:
            continue
        if len(tbl) == 0:
            out[tname] = tbl
            status_by_table[tname] = np.zeros(0, dtype=np.int8)
            continue
        o = rows.table_offset[tname]
        m = len(tbl)
        rc = row_cluster[o : o + m]
        track = np.asarray(tbl.track)
        width = max(track.dtype.itemsize // 4, max((len(s) for s in names), default=1), 1)
        new = track.astype(f"<U{width}")
        sel = (rows.lab[o : o + m] < 0) & (rc >= 0)
        if sel.any():
            new[sel] = np.asarray(names, dtype=f"<U{width}")[rc[sel]]
        out[tname] = tbl.replace(track=new)
        status_by_table[tname] = status[o : o + m].copy()
    new_rec = Recording(
        setup=recording.setup,
        radar=out.get("radar", recording.radar),
        adsb=out.get("adsb", recording.adsb),
        wam=out.get("wam", recording.wam),
    )
    return new_rec, status_by_table

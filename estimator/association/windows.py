"""Association in time windows with overlap, stitched across the window borders (bounded memory, parallel).

A recording spanning more than ``AssociationOptions.window_s`` is cut into core windows ``[start, end)``
(:func:`association_windows`); each window is associated on its own sub-recording, the rows of ``[start -
window_overlap_s, end + window_overlap_s)`` (:func:`associate_window`, the driver's steps unchanged), and the
windows' labels are put together (:func:`stitch`). A recording shorter than one window is one window and
:func:`estimator.association.associate` runs exactly as without windows.

The three functions are the API of a fan-out: each :func:`associate_window` may run as its own task on
another host and return its :class:`WindowLabels` (plain arrays, no object dtype: the service stores them as
its artifacts, without pickle), and one task :func:`stitch` them. Stable names and fields:

* ``Window(index, start, end, lo, hi)``: core ``[start, end)`` (s, the input's ``time`` stamps), rows read
  ``[lo, hi)``; window 0 also reads (and its core holds) the rows without a finite time;
* ``WindowLabels(window, rows, aircraft, status, core, channel, aircraft_label, timings)``: per table name
  (``radar``, ``adsb``, ``wam``, those with rows in the window) arrays of shape (m,) for the m rows read:
  ``rows`` int64 indices into the full table (ascending), ``aircraft`` int64 local aircraft id (-1 none),
  ``status`` int8 index into :data:`~estimator.association.report.REASONS`, ``core`` bool (row in the core),
  ``channel`` int16 index into :func:`window_channels`; ``aircraft_label`` (A,) fixed-width unicode: the
  input label a local aircraft carries ("" none); ``timings`` seconds per driver step;
* ``stitch(recording, parts, options) -> AssociationResult``, as :func:`~estimator.association.associate`.

Stitching (:func:`stitch`). Every row takes the label and status of the window whose core holds its time, so
each row is decided, and counted, exactly once. Local aircraft of all windows are nodes of one union-find:

1. aircraft carrying the same input label are one aircraft (labels are global);
2. for each pair of neighbouring windows ``w, w+1``, the rows read by both (the overlap around their border)
   give counts ``n_ab`` of shared rows labelled ``a`` in ``w`` and ``b`` in ``w+1``. ``a`` and ``b`` are one
   aircraft when ``n_ab >= MIN_SHARED_ROWS`` and each is the other's best partner (largest ``n_ab``, ties to
   the lower id): a mutual majority. A conflict, one local aircraft sharing rows with two of the other
   window (one window split what the other joined), joins only the best pair; the other aircraft stays
   apart (its core rows keep a label of their own). A join of two different input labels is refused.

Aircraft made here are named ``A0001``, ... in order of their first core row's input time, skipping input
labels, as :func:`~estimator.association.report.aircraft_names` does. The report's per-channel counts are
summed over core rows (``rows = labelled + associated + sum(left_out)`` per channel and table), ``aircraft``
and ``new_aircraft`` are those of the stitched tables and ``timings`` the windows' seconds per step summed
(plus ``stitch``); ``windows`` accounts for the stitching: joins made and refused, and the overlap rows whose two
windows' aircraft stayed apart (where the windows disagree at their borders).

Memory: one window's sub-recording and its association at a time; the whole recording is only read for its
stamps (one boolean mask per table and window) and written once, at the end, as the output tables.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from estimator.association.driver import STEP_DONE, Laps, label_rows
from estimator.association.options import AssociationOptions
from estimator.association.report import (
    REASONS,
    R_LABELLED,
    R_ASSOCIATED,
    AssociationReport,
    AssociationResult,
    ChannelAssociation,
    gate_summary,
    new_names,
)
from estimator.association.rows import TABLES
from estimator.heights import CONVENTION, HeightModel
from estimator.types import Recording, SensorSetup

__all__ = [
    "MIN_SHARED_ROWS",
    "Window",
    "WindowLabels",
    "association_windows",
    "associate_window",
    "associate_window_part",
    "window_part",
    "window_rows",
    "stitch",
    "window_channels",
    "associate_windowed",
]

MIN_SHARED_ROWS = 3
"""Fewest overlap rows two local aircraft of neighbouring windows must share to be joined."""


@dataclass(frozen=True)
class Window:
    """Core ``[start, end)`` (seconds, input stamps) of window ``index``; rows of ``[lo, hi)`` are read."""

    index: int
    start: float
    end: float
    lo: float
    hi: float


@dataclass
class WindowLabels:
    """The association of one window as plain arrays (module docstring); per table, every array is (m,)."""

    window: Window
    rows: dict[str, np.ndarray] = field(default_factory=dict)
    aircraft: dict[str, np.ndarray] = field(default_factory=dict)
    status: dict[str, np.ndarray] = field(default_factory=dict)
    core: dict[str, np.ndarray] = field(default_factory=dict)
    channel: dict[str, np.ndarray] = field(default_factory=dict)
    aircraft_label: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype="<U1"))
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def n_aircraft(self) -> int:
        """Local aircraft (A)."""
        return int(self.aircraft_label.shape[0])


def window_channels(setup: SensorSetup) -> list[tuple[str, str, str]]:
    """``(table, sensor, channel)`` of every virtual sensor, in the order of
    :func:`estimator.association.rows.collect_rows` (``WindowLabels.channel`` indexes this list)."""
    out = [("radar", r.id, c) for r in setup.radars for c in r.channels]
    out += [("adsb", a.id, "adsb") for a in setup.adsb]
    out += [("wam", w.id, "wam") for w in setup.wam]
    return out


def _tables(recording: Recording) -> dict[str, object]:
    return {t: getattr(recording, t) for t in TABLES if getattr(recording, t) is not None}


def association_windows(recording: Recording, options: AssociationOptions | None = None) -> list[Window]:
    """The core windows covering the recording's finite stamps ``[t0, t1]``: ``ceil((t1 - t0) / window_s)``
    windows (at least one) of ``window_s`` seconds from ``t0``, the last one stretched past ``t1``; each reads
    ``window_overlap_s`` beyond both ends of its core."""
    options = options or AssociationOptions()
    t0, t1 = math.inf, -math.inf
    for tbl in _tables(recording).values():
        t = np.asarray(tbl.time, dtype=np.float64)  # type: ignore[attr-defined]
        t = t[np.isfinite(t)]
        if t.size:
            t0, t1 = min(t0, float(t.min())), max(t1, float(t.max()))
    if not math.isfinite(t0):
        return [Window(0, -math.inf, math.inf, -math.inf, math.inf)]
    n = max(1, math.ceil((t1 - t0) / options.window_s))
    if n == 1:
        return [Window(0, -math.inf, math.inf, -math.inf, math.inf)]
    ov = options.window_overlap_s
    out = []
    for i in range(n):
        start = t0 + i * options.window_s
        end = (
            t0 + (i + 1) * options.window_s if i < n - 1 else max(t0 + n * options.window_s, np.nextafter(t1, math.inf))
        )
        out.append(Window(i, float(start), float(end), float(start - ov), float(end + ov)))
    return out


def _read(t: np.ndarray, window: Window) -> np.ndarray:
    """Mask (n,) of the stamps read by ``window`` (window 0 also takes the non-finite ones)."""
    sel = (t >= window.lo) & (t < window.hi)
    if window.index == 0:
        sel |= ~np.isfinite(t)
    return sel


def _in_core(t: np.ndarray, window: Window) -> np.ndarray:
    sel = (t >= window.start) & (t < window.end)
    if window.index == 0:
        sel |= ~np.isfinite(t)
    return sel


def window_rows(recording: Recording, window: Window) -> dict[str, np.ndarray]:
    """Per table with rows, the int64 indices (m,), ascending, of the rows ``window`` reads (its
    ``[lo, hi)``; window 0 also the rows without a finite time)."""
    return {
        name: np.flatnonzero(_read(np.asarray(tbl.time, dtype=np.float64), window)).astype(np.int64)  # type: ignore[attr-defined]
        for name, tbl in _tables(recording).items()
    }


def window_part(recording: Recording, window: Window) -> tuple[Recording, dict[str, np.ndarray]]:
    """``(part, index)``: the sub-recording of the rows ``window`` reads and their :func:`window_rows`."""
    index = window_rows(recording, window)
    sub = {name: getattr(recording, name).take(rows) for name, rows in index.items()}
    return Recording(setup=recording.setup, **sub), index


def associate_window(
    recording: Recording,
    window: Window,
    options: AssociationOptions | None = None,
    time_offsets: dict[tuple[str, str], float] | None = None,
    *,
    position_offsets: dict[tuple[str, str], tuple[float, float]] | None = None,
    height_model: HeightModel = CONVENTION,
    progress: Callable[[str, float], None] | None = None,
) -> WindowLabels:
    """The association of the rows ``recording`` has in ``[window.lo, window.hi)`` alone (the driver's steps on
    that sub-recording; the arguments as for :func:`estimator.association.associate`), as plain arrays:
    :func:`associate_window_part` on the rows of :func:`window_rows`."""
    part, index = window_part(recording, window)
    return associate_window_part(
        part,
        index,
        window,
        options,
        time_offsets,
        position_offsets=position_offsets,
        height_model=height_model,
        progress=progress,
    )


def associate_window_part(
    part: Recording,
    index: dict[str, np.ndarray],
    window: Window,
    options: AssociationOptions | None = None,
    time_offsets: dict[tuple[str, str], float] | None = None,
    *,
    position_offsets: dict[tuple[str, str], tuple[float, float]] | None = None,
    height_model: HeightModel = CONVENTION,
    progress: Callable[[str, float], None] | None = None,
) -> WindowLabels:
    """:func:`associate_window` of a window whose rows are read already: ``part`` holds exactly the rows
    ``window`` reads of each table, in the table's order, and ``index[table]`` (m,) their indices into the
    whole table (:func:`window_rows`), so a worker may read only its window's rows from storage."""
    options = options or AssociationOptions()
    sub = _tables(part)
    if set(index) != set(sub) or any(len(sub[n]) != len(index[n]) for n in index):  # type: ignore[arg-type]
        raise ValueError("associate_window_part: the part's tables and the row indices do not match")
    out = WindowLabels(window=window)
    if not any(len(i) for i in index.values()):
        return out
    lap = Laps(progress)
    lab = label_rows(part, options, time_offsets, position_offsets, height_model, lap)
    rows = lab.rows
    used = set(rows.labels)
    out.aircraft_label = np.array([nm if nm in used else "" for nm in lab.names] or [""], dtype=np.str_)[: lab.C]
    if out.aircraft_label.dtype.itemsize == 0:
        out.aircraft_label = out.aircraft_label.astype("<U1")
    for name, idx in index.items():
        if name not in rows.table_offset:
            continue
        o, m = rows.table_offset[name], idx.size
        out.rows[name] = idx
        out.aircraft[name] = lab.row_cluster[o : o + m].copy()
        out.status[name] = lab.status[o : o + m].copy()
        out.core[name] = _in_core(np.asarray(sub[name].time, dtype=np.float64), window)  # type: ignore[attr-defined]
        out.channel[name] = rows.ch[o : o + m].astype(np.int16)
    lap("output")
    out.timings = lap.timings
    return out


class _UnionFind:
    """Union-find of the local aircraft of all windows, refusing to join two different input labels."""

    def __init__(self, labels: np.ndarray) -> None:
        self.parent = np.arange(labels.shape[0], dtype=np.int64)
        self.label = labels.tolist()

    def find(self, a: int) -> int:
        p = self.parent
        root = a
        while p[root] != root:
            root = int(p[root])
        while p[a] != root:
            p[a], a = root, int(p[a])
        return root

    def union(self, a: int, b: int) -> bool:
        ra, rb = self.find(a), self.find(b)
        if ra == rb:
            return True
        la, lb = self.label[ra], self.label[rb]
        if la and lb and la != lb:
            return False
        ra, rb = min(ra, rb), max(ra, rb)
        self.parent[rb] = ra
        self.label[ra] = la or lb
        return True


def _shared_pairs(left: WindowLabels, right: WindowLabels) -> np.ndarray:
    """``(k, 3)`` int64 ``[a, b, n_ab]``: local aircraft ``a`` of ``left`` and ``b`` of ``right`` sharing
    ``n_ab`` rows read by both windows (both rows in an aircraft)."""
    pa, pb = [], []
    for name in left.rows.keys() & right.rows.keys():
        _, il, ir = np.intersect1d(left.rows[name], right.rows[name], assume_unique=True, return_indices=True)
        a, b = left.aircraft[name][il], right.aircraft[name][ir]
        both = (a >= 0) & (b >= 0)
        pa.append(a[both])
        pb.append(b[both])
    if not pa:
        return np.zeros((0, 3), dtype=np.int64)
    a, b = np.concatenate(pa), np.concatenate(pb)
    nb = max(right.n_aircraft, 1)
    key, count = np.unique(a * nb + b, return_counts=True)
    return np.stack([key // nb, key % nb, count], axis=1).astype(np.int64)


def _mutual_best(pairs: np.ndarray) -> np.ndarray:
    """The rows of ``pairs`` (k, 3) ``[a, b, n]`` where ``b`` is ``a``'s largest ``n`` and ``a`` is ``b``'s
    (ties to the lower id) and ``n >= MIN_SHARED_ROWS``."""
    if pairs.shape[0] == 0:
        return pairs
    a, b, n = pairs[:, 0], pairs[:, 1], pairs[:, 2]
    oa = np.lexsort((b, -n, a))
    best_a = np.zeros(pairs.shape[0], dtype=bool)
    best_a[oa[np.r_[True, a[oa][1:] != a[oa][:-1]]]] = True
    ob = np.lexsort((a, -n, b))
    best_b = np.zeros(pairs.shape[0], dtype=bool)
    best_b[ob[np.r_[True, b[ob][1:] != b[ob][:-1]]]] = True
    return pairs[best_a & best_b & (n >= MIN_SHARED_ROWS)]


def stitch(
    recording: Recording, parts: list[WindowLabels], options: AssociationOptions | None = None
) -> AssociationResult:
    """One :class:`~estimator.association.report.AssociationResult` of ``recording`` from the labels of its
    windows (``parts``, one per window of :func:`association_windows`, any order); rules in the module
    docstring. Raises :class:`ValueError` if a row is in no window's core or in two."""
    clock = _time.perf_counter()
    options = options or AssociationOptions()
    parts = sorted(parts, key=lambda p: p.window.index)
    offset = np.cumsum([0] + [p.n_aircraft for p in parts])
    labels = np.concatenate([p.aircraft_label.astype(np.str_) for p in parts] + [np.zeros(0, "<U1")])
    uf = _UnionFind(labels)
    by_label: dict[str, int] = {}
    for node, lab in enumerate(labels.tolist()):
        if lab:
            uf.union(by_label.setdefault(lab, node), node)
    joins = refused = 0
    shared = []
    for k in range(len(parts) - 1):
        pairs = _shared_pairs(parts[k], parts[k + 1])
        shared.append((k, pairs))
        for a, b, _n in _mutual_best(pairs).tolist():
            if uf.union(int(offset[k] + a), int(offset[k + 1] + b)):
                joins += 1
            else:
                refused += 1
    root = np.array([uf.find(i) for i in range(labels.shape[0])], dtype=np.int64)
    overlap = apart = 0
    for k, pairs in shared:  # rows of the overlaps whose two aircraft ended apart, by any rule
        together = root[offset[k] + pairs[:, 0]] == root[offset[k + 1] + pairs[:, 1]]
        overlap += int(pairs[:, 2].sum())
        apart += int(pairs[~together, 2].sum())

    tables = _tables(recording)
    node_of: dict[str, np.ndarray] = {}
    status_of: dict[str, np.ndarray] = {}
    channel_of: dict[str, np.ndarray] = {}
    first = np.full(labels.shape[0], np.inf)
    for name, tbl in tables.items():
        m = len(tbl)  # type: ignore[arg-type]
        node_of[name] = np.full(m, -1, dtype=np.int64)
        status_of[name] = np.full(m, -1, dtype=np.int8)
        channel_of[name] = np.zeros(m, dtype=np.int16)
        seen = np.zeros(m, dtype=np.int8)
        for k, p in enumerate(parts):
            if name not in p.rows:
                continue
            c = p.core[name]
            idx = p.rows[name][c]
            seen[idx] += 1
            loc = p.aircraft[name][c]
            node_of[name][idx] = np.where(loc >= 0, root[np.maximum(loc, 0) + offset[k]], -1)
            status_of[name][idx] = p.status[name][c]
            channel_of[name][idx] = p.channel[name][c]
        if m and (seen != 1).any():
            i = int(np.flatnonzero(seen != 1)[0])
            raise ValueError(f"{name} table, row {i}: in {int(seen[i])} window cores, expected 1")
        t = np.asarray(tbl.time, dtype=np.float64)  # type: ignore[attr-defined]
        sel = node_of[name] >= 0
        np.minimum.at(first, node_of[name][sel], np.where(np.isfinite(t[sel]), t[sel], np.inf))

    # names: input label of the aircraft, else A0001, ... by first core row (skipping the input's labels)
    input_labels: set[str] = set()
    for tbl in tables.values():
        track = np.asarray(tbl.track)  # type: ignore[attr-defined]
        input_labels.update(np.unique(track[track != ""]).tolist())
    present = np.zeros(labels.shape[0], dtype=bool)
    for nodes in node_of.values():
        present[nodes[nodes >= 0]] = True
    names = [""] * labels.shape[0]
    fresh = new_names(input_labels)
    for r in np.flatnonzero(present)[np.argsort(first[present], kind="stable")].tolist():
        names[r] = uf.label[r] or next(fresh)
    made = [names[r] for r in np.flatnonzero(present).tolist()]
    name_of = np.array(names or [""], dtype=np.str_)

    out_tables = {}
    for name, tbl in tables.items():
        track = np.asarray(tbl.track)  # type: ignore[attr-defined]
        width = max(track.dtype.itemsize // 4, max((len(s) for s in made), default=1), 1)
        new = track.astype(f"<U{width}")
        sel = (track == "") & (node_of[name] >= 0)
        if sel.any():
            new[sel] = name_of[node_of[name][sel]]
        out_tables[name] = tbl.replace(track=new)  # type: ignore[attr-defined]
    new_rec = Recording(setup=recording.setup, **out_tables)  # type: ignore[arg-type]

    report = _report(recording.setup, status_of, channel_of, input_labels, made, options)
    timings: dict[str, float] = {}
    for p in parts:
        for step, sec in p.timings.items():
            timings[step] = round(timings.get(step, 0.0) + sec, 4)
    timings["stitch"] = round(_time.perf_counter() - clock, 4)
    report.timings = timings
    if len(parts) > 1:
        report.windows = {
            "windows": len(parts),
            "window_s": float(options.window_s),
            "overlap_s": float(options.window_overlap_s),
            "joins": joins,
            "joins_refused": refused,
            "overlap_rows": overlap,
            "overlap_rows_apart": apart,
        }
    return AssociationResult(recording=new_rec, report=report, status=status_of)


def _report(
    setup: SensorSetup,
    status: dict[str, np.ndarray],
    channel: dict[str, np.ndarray],
    input_labels: set[str],
    names: list[str],
    options: AssociationOptions,
) -> AssociationReport:
    """The account of the stitched rows: status counts per channel (as
    :func:`~estimator.association.report.build_report`), aircraft of the stitched tables."""
    chans = window_channels(setup)
    R = len(REASONS)
    counts = np.zeros((len(chans), R), dtype=np.int64)
    for name in status:
        if status[name].size:
            counts += np.bincount(channel[name].astype(np.int64) * R + status[name], minlength=len(chans) * R).reshape(
                len(chans), R
            )
    out = []
    for (table, sensor, ch), row in zip(chans, counts):
        if row.sum() == 0:
            continue
        out.append(
            ChannelAssociation(
                table=table,
                sensor=sensor,
                channel=ch,
                rows=int(row.sum()),
                labelled=int(row[R_LABELLED]),
                associated=int(row[R_ASSOCIATED]),
                left_out={REASONS[r]: int(row[r]) for r in range(2, R) if row[r]},
            )
        )
    return AssociationReport(
        channels=out,
        aircraft=len(input_labels | set(names)),
        new_aircraft=sum(1 for nm in names if nm not in input_labels),
        gates=gate_summary(options),
    )


def associate_windowed(
    recording: Recording,
    windows: list[Window],
    options: AssociationOptions,
    time_offsets: dict[tuple[str, str], float] | None = None,
    *,
    position_offsets: dict[tuple[str, str], tuple[float, float]] | None = None,
    height_model: HeightModel = CONVENTION,
    progress: Callable[[str, float], None] | None = None,
) -> AssociationResult:
    """:func:`associate_window` on each of ``windows`` in turn, in this process, then :func:`stitch`;
    ``progress`` is told ``("window i of n: step", fraction of the whole)`` after each step, then ``stitch``."""
    n = len(windows)
    parts = []
    for w in windows:

        def tell(step: str, _fraction: float, i: int = w.index) -> None:
            if progress is not None:
                progress(f"window {i + 1} of {n}: {step}", (i + STEP_DONE[step]) / (n + 0.01))

        parts.append(
            associate_window(
                recording,
                w,
                options,
                time_offsets,
                position_offsets=position_offsets,
                height_model=height_model,
                progress=tell,
            )
        )
    result = stitch(recording, parts, options)
    if progress is not None:
        progress("stitch", 1.0)
    return result

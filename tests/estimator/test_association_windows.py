"""Association in time windows with overlap, stitched across the borders (estimator.association.windows).

- a recording shorter than one window is one window and associated exactly as without windows; one window
  through associate_window and stitch gives the same result too;
- a multi-hour unlabelled recording in half-hour windows: rows whose aircraft differs from the whole
  association (matched as pipeline._assignment_changes does) <= 0.5 % (measured: 0 of 643,590 rows), the
  same aircraft with the same rows each, every aircraft crossing a border under one label, every row
  counted once in the report;
- the bias estimates of the two labellings agree within 0.01 sigma (small_full in 300 s windows; the full
  scenario in 1800 s windows is marked slow);
- the stitching rules on hand-made windows: mutual majority, a conflict joins only the best pair, two
  input labels are never joined;
- WindowLabels are plain arrays (no object dtype), and windows associated separately stitch to the whole run.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import estimator
from estimator.association import (
    REASONS,
    AssociationOptions,
    Window,
    WindowLabels,
    associate,
    associate_window,
    association_windows,
    stitch,
)
from estimator.association.report import R_ASSOCIATED, R_NO_GATE
from estimator.association.windows import associate_window_part, window_channels, window_rows
from estimator.pipeline import _assignment_changes
from simulator import simulate

TABLES = ("radar", "adsb", "wam")
WHOLE = AssociationOptions(window_s=1e9)


def _tables(rec):
    return [t for t in TABLES if getattr(rec, t) is not None]


def _same_result(a, b) -> None:
    """Identical tracks, statuses and reports (timings left out)."""
    for t in _tables(a.recording):
        ta, tb = getattr(a.recording, t).track, getattr(b.recording, t).track
        assert ta.dtype == tb.dtype and np.array_equal(ta, tb), t
        assert a.status[t].dtype == b.status[t].dtype and np.array_equal(a.status[t], b.status[t]), t
    ja, jb = a.report.to_json(), b.report.to_json()
    ja.pop("timings")
    jb.pop("timings")
    assert json.dumps(ja, sort_keys=True) == json.dumps(jb, sort_keys=True)


def _changed(a, b) -> tuple[int, int]:
    """(rows whose aircraft differs between the two results, rows)."""
    changed = sum(
        _assignment_changes(getattr(a.recording, t).track, getattr(b.recording, t).track) for t in _tables(a.recording)
    )
    return changed, sum(len(getattr(a.recording, t)) for t in _tables(a.recording))


def _assert_every_row_counted(result) -> None:
    rep = result.report
    for t in _tables(result.recording):
        tot = rep.table(t)
        assert tot["rows"] == len(getattr(result.recording, t)) == result.status[t].size
        assert tot["rows"] == tot["labelled"] + tot["associated"] + sum(tot["left_out"].values()), t
        counts = np.bincount(result.status[t], minlength=len(REASONS))
        assert tot["associated"] == counts[R_ASSOCIATED]
    for c in rep.channels:
        assert c.rows == c.labelled + c.associated + sum(c.left_out.values())


def test_a_short_recording_is_one_window_and_associated_as_before():
    rec = simulate("small_full", 2, labels=False).recording
    assert len(association_windows(rec)) == 1
    default = associate(rec)
    _same_result(default, associate(rec, WHOLE))
    # the one window through associate_window and stitch: the same result again
    (window,) = association_windows(rec)
    _same_result(default, stitch(rec, [associate_window(rec, window)]))
    _assert_every_row_counted(default)


@pytest.fixture(scope="module")
def hours5():
    """~200 flights over 5 h (copies of the full scenario with their own addresses), unlabelled; the
    whole association and one in 1800 s windows (10 windows, 9 borders)."""
    from bench.bench_association import replicate

    rec, truth, _ = replicate("full", 1, 200, 5.0)
    options = AssociationOptions(window_s=1800.0, window_overlap_s=900.0)
    return rec, associate(rec, WHOLE), associate(rec, options), association_windows(rec, options)


def test_windows_of_a_multi_hour_recording_give_the_whole_association(hours5):
    rec, whole, windowed, windows = hours5
    assert len(windows) == 10
    changed, rows = _changed(whole, windowed)
    assert changed <= 0.005 * rows, (changed, rows)
    assert windowed.report.aircraft == whole.report.aircraft == windowed.report.new_aircraft

    def rows_per_aircraft(result):
        tr = np.concatenate([getattr(result.recording, t).track for t in _tables(rec)])
        return np.sort(np.unique(tr[tr != ""], return_counts=True)[1])

    assert np.array_equal(rows_per_aircraft(whole), rows_per_aircraft(windowed))
    # every aircraft of the whole association that crosses a border has one label in the windowed one
    time = np.concatenate([getattr(rec, t).time for t in _tables(rec)])
    a = np.concatenate([getattr(whole.recording, t).track for t in _tables(rec)])
    b = np.concatenate([getattr(windowed.recording, t).track for t in _tables(rec)])
    borders = np.array([w.start for w in windows[1:]])
    crossing = 0
    for label in np.unique(a[a != ""]):
        sel = a == label
        t0, t1 = time[sel].min(), time[sel].max()
        if not ((borders > t0) & (borders < t1)).any():
            continue
        crossing += 1
        labels, counts = np.unique(b[sel], return_counts=True)
        assert labels.size == 1 and labels[0] != "", (label, dict(zip(labels.tolist(), counts.tolist())))
    assert crossing >= 50
    _assert_every_row_counted(windowed)
    # the stitching's account: at least one join per crossing aircraft and border, few rows apart
    account = windowed.report.windows
    assert account["windows"] == 10 and whole.report.windows is None
    assert account["joins"] >= crossing and account["joins_refused"] == 0
    assert 0 <= account["overlap_rows_apart"] <= 0.01 * account["overlap_rows"]
    assert set(windowed.report.timings) >= {"project", "local_tracks", "plot_gates", "output", "stitch"}


def _bias_differences(whole, windowed) -> float:
    """Largest |estimate difference| / sigma over every sensor term (radar channels, ADS-B, WAM) and WAM cell
    term of the estimates of the two labellings (terms fixed by a convention, sigma 0, must be equal)."""
    opts = {"associate": False, "reassociate": False}
    ra = estimator.estimate(whole.recording, opts)
    rb = estimator.estimate(windowed.recording, opts)
    pairs = []
    for s in ra.sensors:
        other = rb.channel(s.sensor, s.channel)
        pairs += [(term, other.terms[name]) for name, term in s.terms.items()]
    cells = {(c.sensor, c.cell): c for c in rb.cells}
    assert len(cells) == len(ra.cells)
    for c in ra.cells:
        pairs += [(term, cells[(c.sensor, c.cell)].terms[name]) for name, term in c.terms.items()]
    worst = 0.0
    for a, b in pairs:
        if a.sigma > 0:
            worst = max(worst, abs(b.estimate - a.estimate) / a.sigma)
        else:
            assert abs(b.estimate - a.estimate) <= 1e-9
    return worst


def test_bias_estimates_of_windowed_and_whole_labels_agree():
    rec = simulate("small_full", 3, labels=False).recording
    options = AssociationOptions(window_s=300.0, window_overlap_s=150.0)
    assert len(association_windows(rec, options)) == 3
    whole, windowed = associate(rec, WHOLE), associate(rec, options)
    assert _bias_differences(whole, windowed) <= 0.01


@pytest.mark.slow
def test_bias_estimates_of_the_full_scenario_in_windows_agree():
    rec = simulate("full", 1, labels=False).recording
    options = AssociationOptions(window_s=1800.0, window_overlap_s=900.0)
    assert len(association_windows(rec, options)) == 3
    whole, windowed = associate(rec, WHOLE), associate(rec, options)
    changed, rows = _changed(whole, windowed)
    assert changed <= 0.005 * rows
    assert _bias_differences(whole, windowed) <= 0.01


def _hand_made(labels0=("", ""), labels1=("", "")):
    """Twenty radar rows at t = 0..19 s; window 0 core [0, 10) reads [0, 15), window 1 core [10, 20) reads
    [5, 20). Window 0 holds all its rows in aircraft 0; window 1 holds rows 5-10 in aircraft 0 (6 shared
    rows) and rows 11-19 in aircraft 1 (4 shared)."""
    sim = simulate("small", 1, labels=False)
    radar = sim.recording.radar.take(np.arange(20))
    radar = radar.replace(time=np.arange(20, dtype=np.float64), track=np.full(20, "", dtype="<U1"))
    rec = dataclasses.replace(sim.recording, radar=radar)
    w0, w1 = Window(0, 0.0, 10.0, 0.0, 15.0), Window(1, 10.0, 20.0, 5.0, 20.0)

    def part(window, rows, aircraft, labels):
        rows = np.asarray(rows, dtype=np.int64)
        return WindowLabels(
            window=window,
            rows={"radar": rows},
            aircraft={"radar": np.asarray(aircraft, dtype=np.int64)},
            status={"radar": np.full(rows.size, R_ASSOCIATED, dtype=np.int8)},
            core={"radar": (rows >= window.start) & (rows < window.end)},
            channel={"radar": np.zeros(rows.size, dtype=np.int16)},
            aircraft_label=np.array(labels, dtype=np.str_),
            timings={"project": 1.0},
        )

    p0 = part(w0, range(15), [0] * 15, labels0)
    p1 = part(w1, range(5, 20), [0] * 6 + [1] * 9, labels1)
    return rec, p0, p1


def test_stitching_joins_mutual_majorities_only():
    rec, p0, p1 = _hand_made()
    res = stitch(rec, [p1, p0])
    track = res.recording.radar.track
    # window 0's aircraft and window 1's aircraft 0 are one (mutual best, 6 shared rows); window 1's aircraft
    # 1 shares 4 rows with window 0's aircraft, whose best is another: the conflict leaves it apart
    assert track.tolist() == ["A0001"] * 11 + ["A0002"] * 9
    assert res.report.aircraft == res.report.new_aircraft == 2
    assert res.report.timings["project"] == 2.0 and "stitch" in res.report.timings
    # the account of the stitching: one join; of the 10 overlap rows, the 4 of the aircraft left apart
    windows = res.report.to_json()["windows"]
    assert windows["windows"] == 2 and windows["joins"] == 1 and windows["joins_refused"] == 0
    assert (windows["overlap_rows"], windows["overlap_rows_apart"]) == (10, 4)
    (c,) = res.report.channels  # the hand-made rows are all of channel 0 of window_channels
    assert (c.table, c.sensor, c.channel) == window_channels(rec.setup)[0] and c.rows == c.associated == 20
    # two input labels are never joined; an input label is kept and given to the rows of its aircraft
    rec, p0, p1 = _hand_made(labels0=("X", ""), labels1=("Y", ""))
    res = stitch(rec, [p0, p1])
    assert res.recording.radar.track.tolist() == ["X"] * 10 + ["Y"] + ["A0001"] * 9
    windows = res.report.windows
    assert (windows["joins"], windows["joins_refused"], windows["overlap_rows_apart"]) == (0, 1, 10)
    # a part's row in no core, or in two: refused
    rec, p0, p1 = _hand_made()
    p1.core["radar"][:] = True
    with pytest.raises(ValueError, match="window cores"):
        stitch(rec, [p0, p1])


def test_unassociated_rows_keep_their_status_of_the_core_window():
    rec, p0, p1 = _hand_made()
    p1.aircraft["radar"][-3:] = -1
    p1.status["radar"][-3:] = R_NO_GATE
    res = stitch(rec, [p0, p1])
    assert res.recording.radar.track[-3:].tolist() == ["", "", ""]
    assert res.status["radar"][-3:].tolist() == [R_NO_GATE] * 3
    _assert_every_row_counted(res)


def test_window_labels_are_plain_arrays_and_stitch_from_separate_runs(hours5):
    """What a window task hands on is plain data (no object arrays: workers store it without pickle), and
    windows associated each on their own stitch to the whole run's result."""
    rec, _, windowed, windows = hours5
    options = AssociationOptions(window_s=1800.0, window_overlap_s=900.0)
    parts = [associate_window(rec, w, options) for w in windows]
    for part in parts:
        assert part.aircraft_label.dtype.kind == "U"
        for name in ("rows", "aircraft", "status", "core", "channel"):
            assert all(not a.dtype.hasobject for a in getattr(part, name).values()), name
    assert parts[0].rows["radar"].size > 0 and parts[0].n_aircraft > 0
    _same_result(windowed, stitch(rec, parts, options))


def _widened(table):
    """The table with its text columns in a wider unicode dtype (as rows read from storage may come)."""
    return table.replace(**{c: v.astype("<U40") for c in table.columns() if (v := getattr(table, c)).dtype.kind == "U"})


def test_a_window_read_apart_gives_the_labels_of_the_whole_recordings_window(hours5):
    """associate_window_part on a window's rows read on their own (their indices into the whole tables given)
    equals associate_window on the whole recording, array for array; rows and indices that do not match are
    refused."""
    rec, _, _, windows = hours5
    options = AssociationOptions(window_s=1800.0, window_overlap_s=900.0)
    for w in (windows[0], windows[4], windows[-1]):
        index = window_rows(rec, w)
        part = estimator.Recording(setup=rec.setup, **{t: _widened(getattr(rec, t).take(i)) for t, i in index.items()})
        got, want = associate_window_part(part, index, w, options), associate_window(rec, w, options)
        assert got.window == want.window and np.array_equal(got.aircraft_label, want.aircraft_label)
        for name in ("rows", "aircraft", "status", "core", "channel"):
            a, b = getattr(got, name), getattr(want, name)
            assert a.keys() == b.keys() and all(np.array_equal(a[t], b[t]) for t in a), name
    bad = dict(index, radar=index["radar"][1:])
    with pytest.raises(ValueError, match="do not match"):
        associate_window_part(part, bad, windows[-1], options)


def test_windows_cover_the_recording_and_progress_runs_through_them():
    rec = simulate("small_full", 2, labels=False).recording
    options = AssociationOptions(window_s=300.0, window_overlap_s=150.0)
    windows = association_windows(rec, options)
    assert [w.index for w in windows] == [0, 1, 2]
    for a, b in zip(windows, windows[1:]):
        assert a.end == b.start and b.lo == b.start - 150.0 and a.hi == a.end + 150.0
    t = np.concatenate([getattr(rec, name).time for name in _tables(rec)])
    assert windows[0].start == t.min() and windows[-1].end > t.max()
    calls: list[tuple[str, float]] = []
    associate(rec, options, progress=lambda step, fraction: calls.append((step, fraction)))
    steps = [s for s, _ in calls]
    assert steps[0] == "window 1 of 3: project" and steps[-2] == "window 3 of 3: output" and steps[-1] == "stitch"
    fractions = [f for _, f in calls]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    with pytest.raises(ValueError, match="window_overlap_s"):
        AssociationOptions(window_s=600.0, window_overlap_s=301.0)


def test_input_labels_are_kept_across_windows():
    """Half the aircraft keep their input labels (all their rows), the others' rows are blanked: the windowed
    association keeps every input label on its rows, gives the blanked rows the labels of the whole
    association's aircraft (matched) and never a new name to a labelled aircraft."""
    sim = simulate("small_full", 1)
    rec = sim.recording
    labels = np.unique(np.concatenate([getattr(rec, t).track for t in _tables(rec)]))
    keep = set(labels[labels != ""][::2].tolist())
    blank = {}
    for t in _tables(rec):
        tr = getattr(rec, t).track
        blank[t] = getattr(rec, t).replace(track=np.where(np.isin(tr, list(keep)), tr, ""))
    rec = dataclasses.replace(rec, **blank)
    options = AssociationOptions(window_s=300.0, window_overlap_s=150.0)
    whole, windowed = associate(rec, WHOLE), associate(rec, options)
    for t in _tables(rec):
        given = getattr(rec, t).track
        assert np.array_equal(getattr(windowed.recording, t).track[given != ""], given[given != ""])
        assert (windowed.status[t][given != ""] == REASONS.index("labelled")).all()
    changed, rows = _changed(whole, windowed)
    assert changed <= 0.005 * rows
    assert windowed.report.aircraft == whole.report.aircraft
    assert windowed.report.new_aircraft == whole.report.new_aircraft == windowed.report.aircraft - len(keep)
    _assert_every_row_counted(windowed)


def _changes_by_counting(first: np.ndarray, second: np.ndarray) -> int:
    """The count of :func:`assignment_changes` by direct tallies of the label pairs (the reference)."""
    from collections import Counter

    one_side = sum((a != "") != (b != "") for a, b in zip(first, second))
    pairs = Counter((a, b) for a, b in zip(first, second) if a != "" and b != "")
    best: dict[str, int] = {}
    for (a, _), n in pairs.items():
        best[a] = max(best.get(a, 0), n)
    return one_side + sum(pairs.values()) - sum(best.values())


def test_assignment_changes_count_rows_that_changed_aircraft():
    from estimator.preparation import assignment_changes

    rng = np.random.default_rng(11)
    first = np.array([f"A{k:03d}" for k in rng.integers(0, 300, 20_000)])
    renamed = np.char.add("second-", first)  # the same aircraft under other names: nothing changed
    assert assignment_changes(first, renamed) == 0
    moved = renamed.copy()
    rows = np.flatnonzero(first == first[0])[:5]
    moved[rows] = renamed[first != first[0]][0]  # five rows of one aircraft given to another
    assert assignment_changes(first, moved) == 5
    noisy = moved.copy()
    noisy[rng.choice(noisy.size, 700, replace=False)] = ""  # rows left unassociated the second time
    first_gaps = first.copy()
    first_gaps[rng.choice(first.size, 300, replace=False)] = ""
    shuffled = np.where(rng.random(first.size) < 0.02, rng.permutation(noisy), noisy)
    for a, b in ((first, noisy), (first_gaps, shuffled), (shuffled, first_gaps)):
        assert assignment_changes(a, b) == _changes_by_counting(a, b)


def _same_fields(a, b) -> None:
    """Equal dataclasses, arrays element for element (nan equal to nan)."""
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if dataclasses.is_dataclass(x):
            _same_fields(x, y)
        elif isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y, f.name


def _only(rec, columns: dict[str, tuple[str, ...]]):
    """``rec`` with only ``columns`` of each table; the others missing (nan, "")."""

    def blank(value: np.ndarray) -> np.ndarray:
        return np.full(value.shape, np.nan) if value.dtype.kind == "f" else np.full(value.shape, "")

    tables = {t: getattr(rec, t) for t in TABLES}
    return dataclasses.replace(
        rec,
        **{
            t: tbl.replace(**{c: blank(getattr(tbl, c)) for c in tbl.columns() if c not in columns[t]})
            for t, tbl in tables.items()
        },
    )


def test_the_plan_of_its_columns_alone_is_the_plan_of_the_whole_recording():
    """``estimator.preparation.PLAN_COLUMNS`` are all that ``plan_of`` reads: a recording holding only them
    (every other column missing, as a worker's column read gives it) has the plan of the whole recording,
    its windows and its height model (estimated from the ADS-B/WAM geometric heights here) alike."""
    from estimator.preparation import PLAN_COLUMNS, plan_of
    from simulator import preset

    sc = dataclasses.replace(preset("small_full"), random_day=True, geometric_heights=True)
    rec = simulate(sc, seed=2).recording
    tables = {}
    for t in TABLES:  # unlabelled, and a second copy 40 min later: two 30 min windows
        tbl = getattr(rec, t).replace(track=np.full(len(getattr(rec, t)), "", dtype="<U8"))
        tables[t] = type(tbl).concat([tbl, tbl.replace(time=tbl.time + 2400.0)])
    whole = dataclasses.replace(rec, **tables)

    held = _only(whole, PLAN_COLUMNS)
    options = estimator.EstimationOptions.from_dict({"association_window_s": 1800.0})
    want, got = plan_of(whole, options), plan_of(held, options)
    assert len(want.windows) == 2 and want.atmosphere.used == "estimate"
    assert got.windows == want.windows
    _same_fields(got.atmosphere, want.atmosphere)
    # the check sees a column the plan needs: without the geometric heights there is no day to estimate
    short = {t: tuple(c for c in PLAN_COLUMNS[t] if c != "geometric_height_m") for t in TABLES}
    blind = _only(whole, short)
    assert plan_of(blind, options).atmosphere.used != "estimate"


def test_both_rounds_stitched_on_their_columns_alone_label_the_whole_recording_as_it_is():
    """``estimator.preparation.STITCH_COLUMNS`` are all that the rounds' stitches and their comparison read:
    both rounds stitched on a recording holding only them (every other column missing, as a worker's column
    read gives it), then put on the whole recording (``with_tracks``), give the labels, report and changed
    rows of the rounds run on the whole recording, to the bit; labels of other rows are refused."""
    from estimator.preparation import STITCH_COLUMNS, Labels, Offsets, associate_part, plan_of
    from estimator.preparation import second_round, stitched, with_tracks
    from simulator import preset

    rec = simulate(preset("small_full"), seed=4).recording
    tables = {}
    for t in TABLES:  # unlabelled, and a second copy 40 min later: two 30 min windows
        tbl = getattr(rec, t).replace(track=np.full(len(getattr(rec, t)), "", dtype="<U8"))
        tables[t] = type(tbl).concat([tbl, tbl.replace(time=tbl.time + 2400.0)])
    whole = dataclasses.replace(rec, **tables)
    options = estimator.EstimationOptions.from_dict({"association_window_s": 1800.0})
    plan = plan_of(whole, options)
    assert len(plan.windows) == 2
    channels = [(s, c) for table, s, c in window_channels(rec.setup) if table == "radar"]
    offsets = Offsets(  # what a first estimate hands on: a time bias and range/azimuth biases per channel
        time={k: 3.0 * (i % 3 - 1) for i, k in enumerate(channels)},
        position={k: (2500.0 * (i % 2), 1.5 * (i % 3 - 1)) for i, k in enumerate(channels)},
    )
    parts1 = [associate_part(whole, options, plan.atmosphere, w) for w in plan.windows]
    parts2 = [associate_part(whole, options, plan.atmosphere, w, offsets) for w in plan.windows]

    def rounds(recording):
        first = stitched(recording, options, parts1)
        return second_round(recording, options, Labels(first.recording, first.report, offsets), parts2)

    want = rounds(whole)
    held = _only(whole, STITCH_COLUMNS)
    got = with_tracks(rounds(held), whole)
    assert want.changes and want.changes == got.changes  # the rounds differ: the comparison is exercised
    for t in TABLES:
        assert (getattr(want.recording, t).track != "").mean() > 0.3  # labels to carry over
        _same_fields(getattr(got.recording, t), getattr(want.recording, t))
    assert got.recording.radar.range_m is whole.radar.range_m  # the whole recording's columns, not copies

    def account(labels: Labels) -> str:
        doc = labels.report.to_json()
        doc.pop("timings")  # seconds of this run
        return json.dumps(doc, sort_keys=True)

    assert account(got) == account(want)
    # the labels of a recording whose rows are not these are refused
    shorter = dataclasses.replace(whole, radar=whole.radar.take(np.arange(len(whole.radar) - 1)))
    with pytest.raises(ValueError, match="radar table"):
        with_tracks(got, shorter)
    with pytest.raises(ValueError, match="adsb table"):
        with_tracks(got, dataclasses.replace(whole, adsb=None))

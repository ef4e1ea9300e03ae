"""The first estimate that steers the re-association (:mod:`estimator.preparation`): its sample of whole
aircraft, and its offsets on the sample against the whole recording's and the simulated truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from estimator.atmosphere import height_model
from estimator.options import EstimationOptions
from estimator.preparation import (
    FIRST_ESTIMATE_PLOTS,
    associated,
    association_options,
    first_estimate_offsets,
    first_estimate_sample,
)
from simulator import simulate


@pytest.fixture(scope="module")
def labelled():
    """The ``full`` scenario (radars, ADS-B, WAM), associated from unlabelled rows, and its truth."""
    sim = simulate("full", 2, labels=False)
    options = EstimationOptions()
    atmosphere = height_model(sim.recording, options.atmosphere)
    rec, _ = associated(sim.recording, atmosphere.model, options=association_options(options))
    return rec, options, atmosphere, sim.truth.to_dict()


def _channels(table) -> np.ndarray:
    return np.char.add(np.char.add(table.sensor.astype(str), "/"), table.channel.astype(str))


def test_a_recording_within_the_budget_enters_whole_without_its_reports(labelled):
    rec, *_ = labelled
    assert len(rec.radar) < FIRST_ESTIMATE_PLOTS and rec.adsb is not None and rec.wam is not None
    sample = first_estimate_sample(rec)
    assert sample.adsb is None and sample.wam is None and sample.setup is rec.setup
    rows = np.flatnonzero(rec.radar.track != "")
    assert np.array_equal(sample.radar.time, rec.radar.time[rows])
    assert np.array_equal(sample.radar.track, rec.radar.track[rows])
    assert np.array_equal(sample.radar.range_m, rec.radar.range_m[rows])


def test_a_sample_is_of_whole_aircraft_spread_over_the_recording(labelled):
    rec, *_ = labelled
    n = int((rec.radar.track != "").sum())
    budget = n // 4
    sample = first_estimate_sample(rec, budget, channel_plots=0)
    names, counts = np.unique(rec.radar.track[rec.radar.track != ""], return_counts=True)
    kept, kept_counts = np.unique(sample.radar.track, return_counts=True)
    assert np.array_equal(kept_counts, counts[np.searchsorted(names, kept)])  # every plot of a kept aircraft
    stride = -(-n // budget)  # every ⌈n / budget⌉-th aircraft in order of its first plot
    assert stride in (4, 5)
    first = {a: rec.radar.time[rec.radar.track == a].min() for a in names}
    order = sorted(names, key=lambda a: (first[a], list(names).index(a)))
    assert sorted(kept) == sorted(order[::stride])
    assert 0.1 * n < len(sample.radar) < 0.4 * n


def test_every_channel_keeps_its_share(labelled):
    rec, *_ = labelled
    n = int((rec.radar.track != "").sum())
    floor = 3000
    sample = first_estimate_sample(rec, n // 20, channel_plots=floor)
    whole = dict(zip(*np.unique(_channels(rec.radar.take(np.flatnonzero(rec.radar.track != ""))), return_counts=True)))
    kept = dict(zip(*np.unique(_channels(sample.radar), return_counts=True)))
    for channel, count in whole.items():
        assert kept.get(channel, 0) >= min(count, floor), channel
    thin = first_estimate_sample(rec, n // 20, channel_plots=0)
    assert len(thin.radar) < len(sample.radar)


def test_offsets_on_a_sample_steer_as_the_whole_recording_does(labelled):
    """On a fifth of the aircraft the offsets stay within what the re-association's gates cannot tell apart:
    time biases within 30 ms, range biases within 40 m, azimuth biases within 0.02° of the whole recording's
    (measured on seeds 0–2: at most 13 ms, 25 m, 0.01°). Against the simulated truth (time biases up to their
    common shift, which radar data alone leave free): within 30 ms (whole) and 50 ms (sample), azimuth biases
    within 0.01° (measured on seeds 0–2: 12 and 36 ms, 0.006°)."""
    rec, options, atmosphere, truth = labelled
    n = int((rec.radar.track != "").sum())
    whole = first_estimate_offsets(rec, options, atmosphere, max_plots=10 * n)
    part = first_estimate_offsets(rec, options, atmosphere, max_plots=n // 4, channel_plots=0)
    assert whole != part
    true = {(s["sensor"], s["channel"]): s for s in truth["sensors"]}
    keys = list(whole.time)
    for key in keys:
        assert abs(part.time[key] - whole.time[key]) < 0.03, key
        assert abs(part.position[key][0] - whole.position[key][0]) < 40.0, key
        assert abs(part.position[key][1] - whole.position[key][1]) < 0.02, key
    for offsets, tolerance in ((whole, 0.03), (part, 0.05)):
        error = np.array([offsets.time[k] - true[k]["time_bias_s"] for k in keys])
        assert np.abs(error - error.mean()).max() < tolerance
        assert max(abs(offsets.position[k][1] - true[k]["azimuth_bias_deg"]) for k in keys) < 0.01


def test_the_first_round_on_its_columns_alone_gives_the_whole_recordings_offsets():
    """``first_round`` on a recording holding only ``FIRST_ROUND_COLUMNS`` (the others missing, as a worker's
    column read gives it), its sample's plots read whole through ``radar_rows``, gives the offsets of the
    whole recording to the bit (its sample is every plot: the recording is within the budget), and the labels
    of the whole; the rows asked for are the sample's, ascending. Without ``radar_rows`` the missing columns
    would enter the estimate."""
    from estimator.association.windows import associate_window, association_windows
    from estimator.preparation import FIRST_ROUND_COLUMNS, first_estimate_rows, first_round

    sim = simulate("small_full", 4, labels=False)
    rec = sim.recording
    options = EstimationOptions()
    atmosphere = height_model(rec, options.atmosphere)
    windows = association_windows(rec, association_options(options))
    parts = [associate_window(rec, w, association_options(options), height_model=atmosphere.model) for w in windows]

    def blank(value: np.ndarray) -> np.ndarray:
        return np.full(value.shape, np.nan) if value.dtype.kind == "f" else np.full(value.shape, "")

    held = dataclasses.replace(
        rec,
        **{
            t: getattr(rec, t).replace(
                **{c: blank(getattr(getattr(rec, t), c)) for c in getattr(rec, t).columns() if c not in cols}
            )
            for t, cols in FIRST_ROUND_COLUMNS.items()
        },
    )
    asked: list[np.ndarray] = []

    def radar_rows(rows: np.ndarray):
        asked.append(rows)
        return rec.radar.take(rows)

    want = first_round(rec, options, atmosphere, parts)
    got = first_round(held, options, atmosphere, parts, radar_rows=radar_rows)
    assert got.offsets == want.offsets and got.offsets is not None
    assert len(asked) == 1 and np.all(np.diff(asked[0]) > 0)
    np.testing.assert_array_equal(asked[0], first_estimate_rows(want.recording))
    for t in FIRST_ROUND_COLUMNS:
        np.testing.assert_array_equal(getattr(got.recording, t).track, getattr(want.recording, t).track)
    blind = first_estimate_offsets(got.recording, options, atmosphere)  # no reader: ranges and azimuths missing
    assert blind != want.offsets

"""The track pass in batches of aircraft (bounded memory): the same blocks, fits and scores as in one batch, and the
same estimate end to end."""

from __future__ import annotations

import numpy as np
import pytest

import estimator
from bench.bench_memory import report_numbers
from estimator import track_stage
from estimator.pipeline import initial_state, prepare
from simulator import simulate

ONE_BATCH = 10**12


@pytest.fixture(scope="module")
def recording():
    return simulate("small_full", seed=3).recording


@pytest.fixture(scope="module")
def problem(recording):
    return prepare(recording, None)


@pytest.mark.parametrize("reports", [False, True])
@pytest.mark.parametrize("order", ["ascending", "shuffled"])
def test_batches_give_the_part_of_one_batch(problem, reports, order):
    """In ascending order of aircraft (what track_chunks gives) the part is the one-batch part to the bit but
    for the segments' scores; shuffled, the per-channel sums differ in the last bits only."""
    state = initial_state(problem)
    rng = np.random.default_rng(0)
    tracks = np.arange(problem.index.n_tracks)
    if order == "shuffled":  # the part lists aircraft in ascending order all the same
        tracks = rng.permutation(tracks)
    rejected = np.zeros(problem.segment_track.shape[0], dtype=bool)
    rejected[rng.choice(rejected.size, rejected.size // 10, replace=False)] = True
    args = (problem, state.x, state.noise, state.segment_velocity, tracks)
    kwargs = dict(
        adsb_wam_noise=state.adsb_wam_noise if reports else None,
        segment_position=state.segment_position,
        rejected=rejected,
        track_biases=True,
    )
    one = track_stage.track_pass(*args, **kwargs, max_rows=ONE_BATCH)
    rows = problem.n_plots + (problem.adsb_wam.n if reports else 0)
    max_rows = rows // 7
    batched = track_stage.track_pass(*args, **kwargs, max_rows=max_rows)
    assert len(track_stage._row_batches(problem, tracks, reports, max_rows)) >= 7
    assert [b.track for b in batched.blocks] == [b.track for b in one.blocks]
    for a, b in zip(batched.blocks, one.blocks):
        assert np.array_equal(a.index, b.index) and np.array_equal(a.channels, b.channels)
        for name in ("info", "vector", "beta_info", "beta_vector"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for name in ("segments", "segment_velocity", "segment_position"):
        assert np.array_equal(getattr(batched, name), getattr(one, name)), name
    for name in ("segment_gof_z", "segment_curvature"):  # batched linear algebra: the last bits may differ
        np.testing.assert_allclose(getattr(batched, name), getattr(one, name), rtol=1e-12, atol=1e-12)
    assert batched.plots == one.plots
    assert np.array_equal(batched.adsb_wam_sums, one.adsb_wam_sums)
    if order == "ascending":
        assert np.array_equal(batched.residual_sums, one.residual_sums)
    else:
        np.testing.assert_allclose(batched.residual_sums, one.residual_sums, rtol=1e-12, atol=1e-9)


def test_one_aircraft_above_the_budget_is_a_batch_of_its_own(problem):
    state = initial_state(problem)
    tracks = np.arange(problem.index.n_tracks)
    batches = track_stage._row_batches(problem, tracks, False, 1)
    assert [b.tolist() for b, _ in batches] == [[j] for j in tracks]
    part = track_stage.track_pass(problem, state.x, state.noise, state.segment_velocity, tracks, max_rows=1)
    one = track_stage.track_pass(problem, state.x, state.noise, state.segment_velocity, tracks, max_rows=ONE_BATCH)
    assert [b.track for b in part.blocks] == [b.track for b in one.blocks]
    assert np.array_equal(part.segment_velocity, one.segment_velocity)


@pytest.mark.parametrize("mode", ["staged", "joint"])
def test_estimate_in_batches_is_the_estimate_in_one(recording, monkeypatch, mode):
    """The whole estimation (association, first estimate, passes, report) with the track passes in batches of
    a few aircraft equals the one-batch run to 1e-9 relative."""
    monkeypatch.setattr(track_stage, "TRACK_PASS_ROWS", ONE_BATCH)
    one = estimator.run(recording, {"mode": mode}, corrected=False).report.to_json()
    monkeypatch.setattr(track_stage, "TRACK_PASS_ROWS", 3000)
    batched = estimator.run(recording, {"mode": mode}, corrected=False).report.to_json()
    a, b = dict(report_numbers(batched)), dict(report_numbers(one))
    assert a.keys() == b.keys()
    differ = [k for k in b if a[k] != b[k] and not (np.isnan(a[k]) and np.isnan(b[k]))]
    worst = max((abs(a[k] - b[k]) / max(abs(b[k]), 1e-300) for k in differ), default=0.0)
    assert worst <= 1e-9, (worst, differ[:5])  # measured: no number differs at all


def test_track_biases_only_on_request(problem):
    """The blocks carry the aircraft's own β information only when asked; their joint information is the same
    to the bit either way, and the part without it is smaller (what travels between workers)."""
    state = initial_state(problem)
    tracks = np.arange(problem.index.n_tracks)
    args = (problem, state.x, state.noise, state.segment_velocity, tracks)
    kwargs = dict(adsb_wam_noise=state.adsb_wam_noise, segment_position=state.segment_position)
    lean = track_stage.track_pass(*args, **kwargs)
    full = track_stage.track_pass(*args, **kwargs, track_biases=True)
    assert all(b.beta_info is None and b.beta_vector is None for b in lean.blocks)
    for a, b in zip(lean.blocks, full.blocks, strict=True):
        assert b.beta_info.shape == (6 * b.channels.size, 6 * b.channels.size)
        assert np.array_equal(a.info, b.info) and np.array_equal(a.vector, b.vector)

    def block_bytes(part):
        return sum(v.nbytes for b in part.blocks for v in vars(b).values() if isinstance(v, np.ndarray))

    assert block_bytes(lean) < 0.6 * block_bytes(full)

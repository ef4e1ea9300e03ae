"""Mapping ADS-B/WAM reports to the radar segments of their aircraft, against a brute-force reference."""

import numpy as np

from estimator.problem import assign_to_segments


def test_assign_to_segments_matches_brute_force():
    rng = np.random.default_rng(7)
    S, T = 400, 50
    seg_track = np.sort(rng.integers(0, T, S))
    segment = np.repeat(np.arange(S), 6)
    start0 = seg_track * 1e5 + (np.arange(S) % 40) * 200.0  # windows of one track do not overlap
    time = start0[segment] + np.tile(np.linspace(0.0, 150.0, 6), S)
    seg = rng.integers(0, S, 30000)
    tr = np.where(rng.random(30000) < 0.9, seg_track[seg], rng.integers(-1, T, 30000))
    tt = start0[seg] + rng.uniform(-30.0, 180.0, 30000)
    got = assign_to_segments(seg_track, segment, time, tr, tt)
    start = np.full(S, np.inf)
    end = np.full(S, -np.inf)
    np.minimum.at(start, segment, time)
    np.maximum.at(end, segment, time)
    ref = np.full(tr.size, -1)
    for i in range(tr.size):
        c = np.flatnonzero((seg_track == tr[i]) & (start <= tt[i]) & (tt[i] <= end))
        if c.size:
            ref[i] = c[np.argmax(start[c])]
    assert (ref >= 0).sum() > 15000 and (ref < 0).sum() > 1000
    np.testing.assert_array_equal(got, ref)


def test_a_plot_of_an_undeclared_channel_is_named():
    """Plots naming a (sensor, channel) pair that sensors.json does not declare are refused by name."""
    import pytest

    from estimator.problem import prepare
    from simulator import simulate

    rec = simulate("small", 1).recording
    channel = rec.radar.channel.astype("<U8").copy()
    channel[np.flatnonzero(rec.radar.sensor == "RA")[:3]] = "modes"
    assert "modes" not in rec.setup.radar("RA").channels
    with pytest.raises(ValueError, match="sensor 'RA' channel 'modes', which sensors.json does not declare"):
        prepare(rec.__class__(setup=rec.setup, radar=rec.radar.replace(channel=channel)))


def _assert_same_problem(a, b) -> None:
    """Every array and count of two problems equal, dtypes and shapes included (recording, options and the
    solution objects aside)."""
    import dataclasses

    skip = {"recording", "options", "plane", "geometries", "atmosphere", "association"}

    def same(x, y, where: str) -> None:
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, where
            np.testing.assert_array_equal(x, y, err_msg=where, strict=True)
        elif dataclasses.is_dataclass(x):
            for f in dataclasses.fields(x):
                if f.name not in skip:
                    same(getattr(x, f.name), getattr(y, f.name), f"{where}.{f.name}")
        elif isinstance(x, dict):
            assert sorted(x) == sorted(y), where
            for k in x:
                same(x[k], y[k], f"{where}[{k}]")
        else:
            assert x == y, where

    same(a, b, "problem")


def test_prepare_in_chunks_of_whole_aircraft_is_all_aircraft_at_once_to_the_bit():
    """The projection and segmentation run per chunk of whole aircraft: every chunk size (one plot per chunk,
    so that every aircraft is a chunk of its own; a few aircraft per chunk; one chunk) gives the same problem,
    ADS-B and WAM reports and WAM cells included."""
    from estimator.problem import aircraft_chunks, prepare
    from simulator import simulate

    rec = simulate("small_full", 3).recording
    whole = prepare(rec, plots_per_chunk=1 << 62)
    assert whole.adsb_wam is not None and whole.adsb_wam.cell_sensor.size > 0
    assert whole.excluded["outside_segment"].sum() > 0  # chunks count their plots outside a segment too
    for size in (1, 700, 2_000):
        labelled = np.sort(rec.radar.track[rec.radar.track != ""])
        assert len(aircraft_chunks(labelled, size)) > 1
        _assert_same_problem(prepare(rec, plots_per_chunk=size), whole)


def test_aircraft_chunks_are_whole_aircraft_within_their_size():
    from estimator.problem import aircraft_chunks

    rng = np.random.default_rng(11)
    track = np.sort(rng.integers(0, 40, 3_000))
    track[:600] = -1  # one aircraft larger than a chunk
    track.sort()
    starts = set(np.flatnonzero(np.r_[True, track[1:] != track[:-1]]).tolist())
    for size in (1, 50, 599, 601, 1_000, 10_000):
        spans = aircraft_chunks(track, size)
        assert spans[0][0] == 0 and spans[-1][1] == track.size
        assert all(b0 == a1 for (_, b0), (a1, _) in zip(spans[:-1], spans[1:]))
        for a, b in spans:
            assert a in starts and a < b
            assert b - a <= size or track[a] == track[b - 1]  # larger only when one aircraft is
        assert len(spans) <= 2 * track.size // size + 2  # chunks are filled: two in a row hold more than size
    assert aircraft_chunks(track[:0], 10) == [(0, 0)]


def test_second_difference_noise_recovers_the_plot_noise_of_straight_tracks():
    """Straight tracks at constant speed sampled every 4 s, the plane noise J·e with e ~ N(0, diag(30², 50²))
    and J = [[2, 0.3], [0, 0.5]]: the robust second-difference estimate of σ(e) is (30, 50) within 4 % (about
    30,000 triplets per channel; the MAD's standard error is about 1 %); the triplets of aircraft taken apart
    give the same noise to the bit, in any order."""
    from estimator.problem import noise_of_second_differences, second_difference_noise, second_differences

    rng = np.random.default_rng(5)
    T, n = 60, 500
    t = np.tile(np.arange(n) * 4.0, T)
    track = np.repeat(np.arange(T), n)
    channel = np.repeat(np.arange(T) % 2, n)
    v = rng.uniform(-250, 250, (T, 2))
    sigma = np.array([30.0, 50.0])
    J = np.broadcast_to(np.array([[2.0, 0.3], [0.0, 0.5]]), (T * n, 2, 2)).copy()
    e = rng.normal(size=(T * n, 2)) * sigma
    xy = v[track] * t[:, None] + rng.uniform(-1e5, 1e5, (T, 2))[track] + np.einsum("nij,nj->ni", J, e)
    period = np.full(2, 4.0)
    fallback = np.full((2, 2), 99.0)
    noise, counts = second_difference_noise(track, channel, t, xy, J, period, fallback)
    assert counts.tolist() == [30 * (n - 2)] * 2
    np.testing.assert_allclose(noise, np.tile(sigma, (2, 1)), rtol=0.04)
    c, u = second_differences(track, channel, t, xy, J, period)
    half = track < T // 2
    c1, u1 = second_differences(track[half], channel[half], t[half], xy[half], J[half], period)
    c2, u2 = second_differences(track[~half], channel[~half], t[~half], xy[~half], J[~half], period)
    np.testing.assert_array_equal(np.concatenate([c1, c2]), c)
    np.testing.assert_array_equal(np.concatenate([u1, u2]), u)
    shuffled = rng.permutation(c.size)
    again, _ = noise_of_second_differences(c[shuffled], u[shuffled], fallback)
    np.testing.assert_array_equal(again, noise)
    few, few_counts = noise_of_second_differences(c[:10], u[:10], fallback)
    assert few_counts.tolist() == [10, 0] and (few == fallback).all()  # too few triplets: the fallback

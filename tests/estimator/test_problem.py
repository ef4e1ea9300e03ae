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

"""Tests of estimator.segmentation: constant-velocity segments of synthetic radar tracks.

Scenario (built here with numpy only, seeded): straight legs at constant velocity joined by constant-rate
turns (1-3 deg/s, 120-250 m/s, 30-120 deg of heading change), sampled by 2-3 radar channels (rotation periods
4-12 s, detection probability 0.95) with range-like anisotropic noise (50-80 m along the line of sight,
80-120 m across it) and a constant position offset of 50-300 m per channel. Truth is known per plot, so the
tests measure:

- no segment holds plots of two different legs (never spans a turn);
- plots of a segment that lie inside a turn: how far inside (s) and how far the true position is from the
  straight line of the adjacent leg, in units of the plot's noise (sqrt(d^T R^-1 d));
- coverage of each leg by segments (fraction of the leg's duration);
- on straight tracks, the rate of splits against the significance, with an independent numpy oracle of the
  whole-track chi-square test (S2);
- exclusion of a 1 m/s^2 acceleration of 30 s, splitting at gaps, the reason codes (a short leg between two
  turns, a channel with too few plots, a stretch isolated by gaps);
- that the threshold follows the noise: a 1.2 deg curve within the noise is one segment, the same curve with
  ten times smaller noise is not;
- invariance to epoch times / far-off coordinates and to plot order, segment_tracks = per-track calls.

The measured numbers are printed (``pytest -s``) and quoted next to the assertions' tolerances. The first
run compiles the numba kernels (about 20-30 s on a shared machine, then cached in ``__pycache__``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from estimator.segmentation import (
    GAP,
    IN_SEGMENT,
    MANOEUVRE,
    REASON_NAMES,
    TOO_FEW_PLOTS,
    TOO_SHORT,
    SegmentationOptions,
    SegmentLabels,
    segment_track,
    segment_tracks,
)

EPOCH = 1.78e9  # s, a realistic UNIX time
FAR = np.array([3.2e5, -2.1e5])  # m, a realistic offset of the plane coordinates


# ----------------------------------------------------------------------------------------------------------
# Synthetic trajectories and radar sampling
# ----------------------------------------------------------------------------------------------------------


def heading_vector(h):
    return np.array([math.sin(h), math.cos(h)])  # heading clockwise from north, x east, y north


class Trajectory:
    """Legs and constant-rate turns at constant speed. ``phases``: dicts with kind 'leg' / 'turn', t0, t1,
    p0 (position at t0), heading at t0, speed, turn rate w (rad/s, turns only)."""

    def __init__(self, phases):
        self.phases = phases
        self.t_end = phases[-1]["t1"]
        self.legs = [ph for ph in phases if ph["kind"] == "leg"]

    @classmethod
    def random(
        cls, rng, n_legs=4, leg_s=(100.0, 300.0), rate_dps=(1.0, 3.0), speed=(120.0, 250.0), turn_deg=(30.0, 120.0)
    ):
        v = rng.uniform(*speed)
        h = rng.uniform(0, 2 * np.pi)
        p = rng.uniform(-80e3, 80e3, 2)
        t = 0.0
        phases = []
        for i in range(n_legs):
            L = rng.uniform(*leg_s)
            phases.append(dict(kind="leg", t0=t, t1=t + L, p0=p.copy(), h=h, v=v))
            p = p + v * L * heading_vector(h)
            t += L
            if i < n_legs - 1:
                w = math.radians(rng.uniform(*rate_dps)) * rng.choice([-1.0, 1.0])
                T = math.radians(rng.uniform(*turn_deg)) / abs(w)
                phases.append(dict(kind="turn", t0=t, t1=t + T, p0=p.copy(), h=h, v=v, w=w))
                h1 = h + w * T
                p = p + v / w * np.array([math.cos(h) - math.cos(h1), math.sin(h1) - math.sin(h)])
                h, t = h1, t + T
        return cls(phases)

    def position(self, t):
        """True positions (n, 2), leg index per time (-1 in turns)."""
        out = np.zeros((t.size, 2))
        leg = np.full(t.size, -1)
        li = 0
        for ph in self.phases:
            m = (t >= ph["t0"]) & (t < ph["t1"]) if ph is not self.phases[-1] else (t >= ph["t0"])
            tau = t[m] - ph["t0"]
            if ph["kind"] == "leg":
                out[m] = ph["p0"] + ph["v"] * tau[:, None] * heading_vector(ph["h"])
                leg[m] = li
                li += 1
            else:
                w, h0 = ph["w"], ph["h"]
                h = h0 + w * tau
                out[m] = ph["p0"] + ph["v"] / w * np.column_stack([np.cos(h0) - np.cos(h), np.sin(h) - np.sin(h0)])
        return out, leg

    def leg_line(self, leg, t):
        """Position on the (extended) straight line of leg ``leg`` at times t, (n, 2)."""
        ph = self.legs[leg]
        return ph["p0"] + ph["v"] * (t - ph["t0"])[:, None] * heading_vector(ph["h"])


def sample(rng, position, t_end, n_channels=None, p_detect=0.95, offsets=(50.0, 300.0), noise_scale=1.0):
    """Radar plots of ``position(t) -> (p (n, 2), label (n,))`` over [0, t_end); noise sigmas times
    ``noise_scale``.

    Returns dict with t (n,), xy (n, 2) measured (offset + noise), cov (n, 2, 2), channel (n,), truth (n, 2),
    label (n,), sigma_max (n,) (largest noise sigma of the plot).
    """
    n_channels = n_channels or int(rng.integers(2, 4))
    ts, cs = [], []
    for c in range(n_channels):
        period = rng.uniform(4.0, 12.0)
        tt = np.arange(rng.uniform(0.0, period), t_end, period)
        tt = tt[rng.random(tt.size) < p_detect]
        ts.append(tt)
        cs.append(np.full(tt.size, c))
    t = np.concatenate(ts)
    channel = np.concatenate(cs)
    order = np.argsort(t, kind="stable")
    t, channel = t[order], channel[order]
    truth, label = position(t)
    sites = rng.uniform(-150e3, 150e3, (n_channels, 2))
    sig_r = rng.uniform(50.0, 80.0, n_channels) * noise_scale
    sig_c = rng.uniform(80.0, 120.0, n_channels) * noise_scale
    ang = rng.uniform(0, 2 * np.pi, n_channels)
    offset = rng.uniform(*offsets, n_channels)[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    d = truth - sites[channel]
    u = d / np.linalg.norm(d, axis=1)[:, None]  # line of sight
    nrm = np.column_stack([u[:, 1], -u[:, 0]])
    cov = (sig_r[channel] ** 2)[:, None, None] * u[:, :, None] * u[:, None, :] + (sig_c[channel] ** 2)[
        :, None, None
    ] * nrm[:, :, None] * nrm[:, None, :]
    noise = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.standard_normal((t.size, 2)))
    return dict(
        t=t,
        xy=truth + offset[channel] + noise,
        cov=cov,
        channel=channel,
        truth=truth,
        label=label,
        sigma_max=sig_c[channel],
    )


def straight(rng, duration, speed=(120.0, 250.0)):
    v = rng.uniform(*speed) * heading_vector(rng.uniform(0, 2 * np.pi))
    p0 = rng.uniform(-80e3, 80e3, 2)
    return (lambda t: (p0 + t[:, None] * v, np.zeros(t.size, dtype=int))), v


def mahalanobis(d, cov):
    return np.sqrt(np.einsum("ni,ni->n", d, np.linalg.solve(cov, d[..., None])[..., 0]))


def coverage(res: SegmentLabels, t0, t1, offset=0.0):
    """Fraction of [t0, t1] covered by segment spans."""
    a = np.maximum(res.t_start - offset, t0)
    b = np.minimum(res.t_end - offset, t1)
    return float(np.sum(np.maximum(b - a, 0.0)) / (t1 - t0))


def oracle_chi2(t, xy, cov, channel):
    """(S2) by independent weighted least squares (numpy lstsq) of one CV line per channel: chi2, dof."""
    chi2, dof = 0.0, 0
    for c in np.unique(channel):
        m = channel == c
        n = int(m.sum())
        tau = t[m] - t[m].mean()
        L = np.linalg.cholesky(np.linalg.inv(cov[m]))  # W = L L^T; whitened rows L^T
        H = np.zeros((n, 2, 4))
        H[:, 0, 0] = H[:, 1, 1] = 1.0
        H[:, 0, 2] = H[:, 1, 3] = tau
        LT = np.transpose(L, (0, 2, 1))
        A = np.einsum("nij,njk->nik", LT, H).reshape(2 * n, 4)
        b = np.einsum("nij,nj->ni", LT, xy[m] - xy[m].mean(axis=0)).reshape(2 * n)
        sol = np.linalg.lstsq(A, b, rcond=None)[0]
        chi2 += float(np.sum((A @ sol - b) ** 2))
        dof += 2 * n - 4
    return chi2, dof


# ----------------------------------------------------------------------------------------------------------
# Turning tracks
# ----------------------------------------------------------------------------------------------------------

N_TURNING = 80


@pytest.fixture(scope="module")
def turning():
    """N_TURNING tracks of 4 legs / 3 turns, segmented in one segment_tracks call (shuffled plot order,
    epoch times and far-off plane coordinates)."""
    rng = np.random.default_rng(20240611)
    tracks, parts = [], []
    for i in range(N_TURNING):
        trj = Trajectory.random(rng)
        s = sample(rng, trj.position, trj.t_end)
        s["track"] = np.full(s["t"].size, 100 + 7 * i)
        s["channel"] = s["channel"] + 10 * (i % 4)  # channel ids shared across tracks
        tracks.append(trj)
        parts.append(s)
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    perm = rng.permutation(cat["t"].size)
    cat = {k: v[perm] for k, v in cat.items()}
    res = segment_tracks(cat["track"], cat["t"] + EPOCH, cat["xy"] + FAR, cat["cov"], cat["channel"])
    return tracks, cat, res


def test_turning_tracks_segments_lie_in_legs_and_cover_them(turning):
    tracks, cat, res = turning
    n_in_turn = 0
    worst_inside = 0.0  # s inside a turn
    worst_dev = 0.0  # true deviation from the adjacent leg's line, in noise sigmas
    cover = []
    for i, trj in enumerate(tracks):
        mt = cat["track"] == 100 + 7 * i
        t = cat["t"][mt]
        seg = res.segment[mt]
        label = cat["label"][mt]
        truth = cat["truth"][mt]
        cov = cat["cov"][mt]
        for s in np.unique(seg[seg >= 0]):
            m = seg == s
            legs = np.unique(label[m & (label >= 0)])
            assert legs.size == 1, f"track {i}: segment {s} spans legs {legs}"
            inside = m & (label < 0)
            if inside.any():
                leg = int(legs[0])
                ph = trj.legs[leg]
                dt = np.where(t[inside] >= ph["t1"], t[inside] - ph["t1"], ph["t0"] - t[inside])
                dev = mahalanobis(truth[inside] - trj.leg_line(leg, t[inside]), cov[inside])
                n_in_turn += int(inside.sum())
                worst_inside = max(worst_inside, float(dt.max()))
                worst_dev = max(worst_dev, float(dev.max()))
        track_res = res.t_start[res.track == 100 + 7 * i], res.t_end[res.track == 100 + 7 * i]
        for ph in trj.legs:
            a = np.maximum(track_res[0] - EPOCH, ph["t0"])
            b = np.minimum(track_res[1] - EPOCH, ph["t1"])
            cover.append(float(np.sum(np.maximum(b - a, 0.0)) / (ph["t1"] - ph["t0"])))
    cover = np.array(cover)
    frac85 = float(np.mean(cover >= 0.85))
    print(
        f"\nturning tracks: {N_TURNING} tracks, {cover.size} legs of 100-300 s, {res.n_segments} segments; "
        f"leg coverage mean {cover.mean():.3f}, 5th percentile {np.percentile(cover, 5):.3f}, "
        f"min {cover.min():.3f}, fraction of legs covered >= 85 %: {frac85:.3f}; "
        f"plots of segments inside turns: {n_in_turn} of {int((res.segment >= 0).sum())}, "
        f"at most {worst_inside:.2f} s inside, deviation at most {worst_dev:.2f} sigma"
    )
    # measured (seed above): mean 0.96, >= 85 % for 0.97 of the legs, <= 3 s inside a turn, <= 0.3 sigma
    assert cover.mean() >= 0.93
    assert frac85 >= 0.92
    assert cover.min() >= 0.5
    assert worst_inside <= 5.0
    assert worst_dev <= 0.75


def test_turning_tracks_labels_are_consistent(turning):
    tracks, cat, res = turning
    seg, reason = res.segment, res.reason
    assert np.all((seg >= 0) == (reason == IN_SEGMENT))
    assert set(np.unique(reason)) <= set(range(len(REASON_NAMES)))
    # the turns themselves are manoeuvres: the plots at least 10 s inside a turn are never in a segment and
    # mostly carry the manoeuvre reason
    deep = np.zeros(seg.size, dtype=bool)
    t = cat["t"]
    for i, trj in enumerate(tracks):
        mt = cat["track"] == 100 + 7 * i
        for ph in trj.phases:
            if ph["kind"] == "turn" and ph["t1"] - ph["t0"] > 20.0:
                deep |= mt & (t > ph["t0"] + 10.0) & (t < ph["t1"] - 10.0)
    assert not np.any(seg[deep] >= 0)
    share = float(np.mean(reason[deep] == MANOEUVRE))
    print(f"\nplots >= 10 s inside turns: {int(deep.sum())}, labelled manoeuvre: {share:.3f}")
    assert share >= 0.9
    # per segment summaries: spans, counts, track ids, chi2/dof near 1
    for s in range(res.n_segments):
        m = seg == s
        assert res.n_plots[s] == m.sum()
        assert res.t_start[s] == pytest.approx(cat["t"][m].min() + EPOCH, abs=1e-6)
        assert res.t_end[s] == pytest.approx(cat["t"][m].max() + EPOCH, abs=1e-6)
        assert np.all(cat["track"][m] == res.track[s])
        assert res.t_end[s] - res.t_start[s] >= 60.0
    assert np.all(np.diff(res.track) >= 0)
    same = np.diff(res.track) == 0
    assert np.all(np.diff(res.t_start)[same] > 0)
    ratio = res.chi2 / res.dof
    print(f"segment chi2/dof: mean {ratio.mean():.3f}, max {ratio.max():.3f}")
    assert abs(ratio.mean() - 1.0) < 0.05


def test_segment_velocity_is_the_leg_velocity(turning):
    tracks, cat, res = turning
    z2 = []
    for s in range(res.n_segments):
        m = res.segment == s
        i = (res.track[s] - 100) // 7
        leg = int(np.unique(cat["label"][m & (cat["label"] >= 0)])[0])
        ph = tracks[i].legs[leg]
        e = res.velocity[s] - ph["v"] * heading_vector(ph["h"])
        z2.append(float(e @ np.linalg.solve(res.velocity_cov[s], e)))
    z2 = np.array(z2)
    print(f"\nvelocity: mean normalised squared error {z2.mean():.2f} (2 expected), max {z2.max():.1f}")
    # chi2(2) per segment: mean 2 within 4 standard errors (sd of chi2(2) is 2)
    assert abs(z2.mean() - 2.0) < 4 * 2.0 / math.sqrt(z2.size) + 0.3
    assert np.mean(z2 > stats.chi2.isf(0.01, 2)) < 0.05


# ----------------------------------------------------------------------------------------------------------
# Straight tracks: false splits
# ----------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def straight_tracks():
    rng = np.random.default_rng(77)
    parts, velocity = [], []
    for i in range(2000):
        pos, v = straight(rng, 300.0)
        s = sample(rng, pos, 300.0)
        s["track"] = np.full(s["t"].size, i)
        parts.append(s)
        velocity.append(v)
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    oracle = np.array([oracle_chi2(p["t"], p["xy"], p["cov"], p["channel"]) for p in parts])
    return cat, oracle, np.array(velocity)


@pytest.mark.parametrize("alpha", [0.05, 0.01])
def test_straight_tracks_false_split_rate(straight_tracks, alpha):
    cat, oracle, _ = straight_tracks
    N = oracle.shape[0]
    res = segment_tracks(
        cat["track"], cat["t"], cat["xy"], cat["cov"], cat["channel"], SegmentationOptions(significance=alpha)
    )
    n_seg = np.bincount(res.track, minlength=N)
    split = n_seg != 1
    rejected = oracle[:, 0] > stats.chi2.isf(alpha, oracle[:, 1])  # the whole-track test (S2), oracle
    manoeuvre = np.bincount(cat["track"][res.reason == MANOEUVRE], minlength=N) > 0
    sd = math.sqrt(alpha * (1 - alpha) / N)
    print(
        f"\nalpha {alpha}: whole-track test rejects {rejected.mean():.4f}, tracks split {split.mean():.4f}, "
        f"tracks with plots labelled manoeuvre {manoeuvre.mean():.4f}, plots left out {(res.segment < 0).mean():.5f}"
    )
    # the test (S2) is calibrated: rejection rate = alpha within 4 binomial sd
    assert abs(rejected.mean() - alpha) < 4 * sd
    # a split needs (S2) to reject and the merge test to reject too: rate <= alpha (+ 3 sd);
    # measured 0.6-0.7 alpha
    assert split.mean() <= alpha + 3 * sd
    assert np.sum(split & ~rejected) <= 0.001 * N
    # manoeuvre labels need (S2) to reject, or one of the two Bonferroni-bounded onset tests (S4): <= 3 alpha
    assert manoeuvre.mean() <= 3 * alpha + 3 * sd
    # unsplit tracks: the reported statistic equals the oracle's
    one = (
        ~split
        & ~manoeuvre
        & (np.bincount(res.track, weights=res.n_plots, minlength=N) == np.bincount(cat["track"], minlength=N))
    )
    sid = np.full(N, -1)
    sid[res.track] = np.arange(res.n_segments)
    idx = np.flatnonzero(one)
    np.testing.assert_allclose(res.chi2[sid[idx]], oracle[idx, 0], rtol=1e-8)
    np.testing.assert_array_equal(res.dof[sid[idx]], oracle[idx, 1])


def test_straight_tracks_default_significance(straight_tracks):
    cat, oracle, velocity = straight_tracks
    N = oracle.shape[0]
    res = segment_tracks(cat["track"], cat["t"] + EPOCH, cat["xy"] + FAR, cat["cov"], cat["channel"])
    n_seg = np.bincount(res.track, minlength=N)
    print(f"\nalpha 1e-3: tracks split {np.mean(n_seg != 1):.4f}, plots used {(res.segment >= 0).mean():.5f}")
    assert np.sum(n_seg != 1) <= 8  # expected <= 2 (alpha N); Poisson(2) exceeds 8 with p ~ 2e-4
    # velocity of the whole-track segments against truth: normalised squared error ~ chi2(2)
    one = np.flatnonzero(n_seg == 1)
    sid = np.full(N, -1)
    sid[res.track] = np.arange(res.n_segments)
    e = res.velocity[sid[one]] - velocity[one]
    z2 = np.einsum("ni,ni->n", e, np.linalg.solve(res.velocity_cov[sid[one]], e[..., None])[..., 0])
    print(f"velocity normalised squared error mean {z2.mean():.3f} (2 expected)")
    assert abs(z2.mean() - 2.0) < 4 * 2.0 / math.sqrt(z2.size)


def test_channel_offsets_need_per_channel_lines():
    """Offsets of 300 m between channels: one straight segment, though one line for all channels fails."""
    rng = np.random.default_rng(3)
    pos, _ = straight(rng, 400.0)
    s = sample(rng, pos, 400.0, n_channels=3, offsets=(299.0, 300.0))
    res = segment_track(s["t"], s["xy"], s["cov"], s["channel"])
    assert res.n_segments == 1 and np.all(res.segment == 0)
    pooled_chi2, pooled_dof = oracle_chi2(s["t"], s["xy"], s["cov"], np.zeros(s["t"].size, dtype=int))
    assert pooled_chi2 > stats.chi2.isf(1e-6, pooled_dof)


# ----------------------------------------------------------------------------------------------------------
# Acceleration, gaps, reasons
# ----------------------------------------------------------------------------------------------------------


def test_gentle_acceleration_is_excluded():
    """Speed +1 m/s^2 during 30 s in the middle of a straight 430 s track: two segments, one on each side."""
    ta, tb, acc, t_end = 200.0, 230.0, 1.0, 430.0
    worst_inside, worst_dev, cov_before, cov_after = 0.0, 0.0, [], []
    for seed in range(40):
        rng = np.random.default_rng(1000 + seed)
        v0 = rng.uniform(120.0, 220.0)
        u = heading_vector(rng.uniform(0, 2 * np.pi))
        p0 = rng.uniform(-80e3, 80e3, 2)

        def along(t):
            ramp = np.clip(t - ta, 0.0, tb - ta)
            return v0 * t + 0.5 * acc * ramp**2 + acc * (tb - ta) * np.clip(t - tb, 0.0, None)

        def pos(t):
            return p0 + along(t)[:, None] * u, np.where(t < ta, 0, np.where(t >= tb, 1, -1))

        s = sample(rng, pos, t_end)
        res = segment_track(s["t"], s["xy"], s["cov"], s["channel"])
        assert res.n_segments == 2, f"seed {seed}: {res.n_segments} segments"
        for k in range(2):
            m = res.segment == k
            labels = np.unique(s["label"][m])
            assert set(labels) <= {-1, k}, f"seed {seed}: segment {k} has labels {labels}"
            inside = m & (s["label"] < 0)
            if inside.any():
                t = s["t"][inside]
                line = v0 * t if k == 0 else v0 * t + 0.5 * acc * (tb - ta) ** 2 + acc * (tb - ta) * (t - tb)
                dev = mahalanobis((along(t) - line)[:, None] * u, s["cov"][inside])
                worst_inside = max(worst_inside, float(np.max(t - ta if k == 0 else tb - t)))
                worst_dev = max(worst_dev, float(dev.max()))
        cov_before.append(coverage(res, 0.0, ta))
        cov_after.append(coverage(res, tb, t_end))
    print(
        f"\nacceleration: at most {worst_inside:.2f} s of the 30 s ramp in a segment (deviation at most "
        f"{worst_dev:.2f} sigma); coverage before mean {np.mean(cov_before):.3f} min {np.min(cov_before):.3f},"
        f" after mean {np.mean(cov_after):.3f} min {np.min(cov_after):.3f}"
    )
    # measured: <= 9 s of the ramp (its first/last seconds deviate by < 0.75 sigma), coverage ~0.95
    assert worst_inside <= 11.0
    assert worst_dev <= 0.9
    assert min(cov_before) >= 0.75 and min(cov_after) >= 0.75


def test_gaps_split_segments():
    rng = np.random.default_rng(11)
    pos, _ = straight(rng, 600.0)
    s = sample(rng, pos, 600.0, n_channels=2)
    t = s["t"]
    # a 60 s gap (> max_gap_s = 40 s) at 150-210 s, a 20 s hole (consecutive plots < 40 s apart) at
    # 300-320 s, and a 35 s stretch isolated by gaps at 440-475 s
    keep = ~((t > 150) & (t < 210)) & ~((t > 300) & (t < 320)) & ~((t > 400) & (t < 440)) & ~((t > 475) & (t < 520))
    s = {k: v[keep] for k, v in s.items()}
    t = s["t"]
    res = segment_track(t, s["xy"], s["cov"], s["channel"], SegmentationOptions(max_gap_s=40.0))
    assert res.n_segments == 3
    np.testing.assert_array_less(res.t_end[0], 150.0 + 1e-9)
    assert res.t_start[1] > 210.0 and 320.0 < res.t_end[1] <= 400.0  # the 20 s hole does not split
    assert res.t_start[2] > 520.0
    isolated = (t > 440) & (t < 475)
    assert np.all(res.reason[isolated] == GAP) and np.all(res.segment[isolated] == -1)
    # a whole track shorter than min_duration_s
    short = t < 50.0
    r2 = segment_track(t[short], s["xy"][short], s["cov"][short], s["channel"][short])
    assert r2.n_segments == 0 and np.all(r2.reason == TOO_SHORT)


def test_channel_with_too_few_plots():
    rng = np.random.default_rng(5)
    pos, _ = straight(rng, 300.0)
    s = sample(rng, pos, 300.0, n_channels=3, p_detect=1.0)
    for n_keep, expected in ((5, TOO_FEW_PLOTS), (7, TOO_FEW_PLOTS), (8, IN_SEGMENT)):
        c2 = np.flatnonzero(s["channel"] == 2)
        keep = np.ones(s["t"].size, dtype=bool)
        keep[c2[n_keep:]] = False  # channel 2 keeps its first n_keep plots only
        sub = {k: v[keep] for k, v in s.items()}
        res = segment_track(sub["t"], sub["xy"], sub["cov"], sub["channel"], SegmentationOptions(min_plots=8))
        assert res.n_segments == 1
        m2 = sub["channel"] == 2
        assert np.all(res.reason[m2] == expected)
        assert np.all((res.segment[m2] == 0) == (expected == IN_SEGMENT))
        assert np.all(res.segment[~m2] == 0)
        assert res.n_plots[0] == int((~m2).sum()) + (n_keep if expected == IN_SEGMENT else 0)


def test_short_leg_between_turns_is_too_short():
    """A 45 s straight leg between two 60 deg turns at 3 deg/s: never a segment, reported as too short."""
    shares = []
    for seed in range(20):
        rng = np.random.default_rng(300 + seed)
        v, h, p, t = 180.0, rng.uniform(0, 2 * np.pi), np.zeros(2), 0.0
        phases = []
        for L, turn_deg in ((200.0, 60.0), (45.0, -60.0), (200.0, None)):
            phases.append(dict(kind="leg", t0=t, t1=t + L, p0=p.copy(), h=h, v=v))
            p, t = p + v * L * heading_vector(h), t + L
            if turn_deg is not None:
                w = math.radians(3.0) * math.copysign(1.0, turn_deg)
                T = abs(math.radians(turn_deg) / w)
                phases.append(dict(kind="turn", t0=t, t1=t + T, p0=p.copy(), h=h, v=v, w=w))
                h1 = h + w * T
                p = p + v / w * np.array([math.cos(h) - math.cos(h1), math.sin(h1) - math.sin(h)])
                h, t = h1, t + T
        trj = Trajectory(phases)
        s = sample(rng, trj.position, trj.t_end)
        res = segment_track(s["t"], s["xy"], s["cov"], s["channel"])
        middle = s["label"] == 1
        assert np.all(res.segment[middle] == -1)
        assert res.n_segments == 2
        shares.append(np.mean(res.reason[middle] == TOO_SHORT))
    print(f"\nshort leg: share of its plots labelled too_short: mean {np.mean(shares):.3f}")
    assert np.mean(shares) >= 0.8  # measured 0.9; the rest: manoeuvre at its ends, or too few plots


def test_threshold_follows_the_noise():
    """A 120 s path turning at 0.01 deg/s (1.2 deg in all, 63 m of sagitta at 200 m/s) fits one CV line
    within noise of 50-120 m, but not within ten times smaller noise: the test is in units of the noise,
    not a heading-change limit."""
    used = {1.0: [], 0.1: []}
    for seed in range(20):
        for scale in used:
            rng = np.random.default_rng(500 + seed)
            w = math.radians(0.01)
            trj = Trajectory([dict(kind="turn", t0=0.0, t1=120.0, p0=np.zeros(2), h=1.0, v=200.0, w=w)])
            s = sample(rng, trj.position, 120.0, n_channels=3, p_detect=1.0, noise_scale=scale)
            res = segment_track(s["t"], s["xy"], s["cov"], s["channel"])
            used[scale].append(np.mean(res.segment >= 0) if res.n_segments <= 1 else 0.0)
    print(
        f"\nslow turn, share of plots in one segment: noise x1 mean {np.mean(used[1.0]):.3f} "
        f"(all plots in {np.mean(np.array(used[1.0]) == 1.0):.2f} of the tracks), "
        f"noise x0.1 mean {np.mean(used[0.1]):.3f}"
    )
    assert np.mean(np.array(used[1.0]) == 1.0) >= 0.85  # measured 0.95 (once the start was cut by (S4))
    assert np.mean(used[1.0]) >= 0.95
    assert max(used[0.1]) == 0.0


def test_segment_tracks_equals_per_track_calls(turning):
    tracks, cat, res = turning
    for i in range(0, N_TURNING, 9):
        tid = 100 + 7 * i
        m = cat["track"] == tid
        one = segment_track(cat["t"][m], cat["xy"][m], cat["cov"][m], cat["channel"][m])
        ids = np.flatnonzero(res.track == tid)
        expected = np.where(one.segment >= 0, ids[0] + one.segment, -1)
        np.testing.assert_array_equal(res.segment[m], expected)
        np.testing.assert_array_equal(res.reason[m], one.reason)
        np.testing.assert_allclose(res.t_start[ids] - EPOCH, one.t_start, atol=1e-6)
        np.testing.assert_allclose(res.velocity[ids], one.velocity, rtol=1e-7, atol=1e-7)
    assert np.unique(res.segment[res.segment >= 0]).size == res.n_segments


@pytest.mark.parametrize("threads", [2, 3, 7])
def test_segment_tracks_in_threads_is_one_thread_to_the_bit(turning, monkeypatch, threads):
    """The compiled core on groups of whole aircraft in threads (a small ``PLOTS_PER_THREAD`` so that the
    fixture's tracks split into ``threads`` groups) gives every output array of one thread, to the bit."""
    import estimator.segmentation.core as core

    _, cat, one = turning
    monkeypatch.setattr(core, "PLOTS_PER_THREAD", cat["t"].size // threads)
    many = segment_tracks(cat["track"], cat["t"] + EPOCH, cat["xy"] + FAR, cat["cov"], cat["channel"], threads=threads)
    assert one.n_segments > 3 * threads
    for name in SegmentLabels.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(many, name), getattr(one, name), err_msg=name)


def test_translation_invariance_large_coordinates():
    """Epoch times and far-off coordinates give the same result as small ones (no cancellation)."""
    rng = np.random.default_rng(9)
    trj = Trajectory.random(rng)
    s = sample(rng, trj.position, trj.t_end)
    a = segment_track(s["t"], s["xy"] - s["xy"][0], s["cov"], s["channel"])
    b = segment_track(s["t"] + EPOCH, s["xy"] + FAR, s["cov"], s["channel"] + 40)
    np.testing.assert_array_equal(a.segment, b.segment)
    np.testing.assert_array_equal(a.reason, b.reason)
    np.testing.assert_allclose(a.velocity, b.velocity, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(a.chi2, b.chi2, rtol=1e-6)  # epoch times carry 2.4e-7 s of rounding
    np.testing.assert_allclose(b.t_start - EPOCH, a.t_start, atol=1e-6)


# ----------------------------------------------------------------------------------------------------------
# Input checks
# ----------------------------------------------------------------------------------------------------------


def test_bad_input_is_named():
    t = np.arange(20.0) * 5.0
    xy = np.column_stack([t * 200.0, t * 0.0])
    cov = np.tile(np.diag([60.0**2, 100.0**2]), (20, 1, 1))
    ch = np.zeros(20, dtype=int)
    bad_t = t.copy()
    bad_t[3] = np.nan
    with pytest.raises(ValueError, match="t row 3"):
        segment_track(bad_t, xy, cov, ch)
    bad_cov = cov.copy()
    bad_cov[7] = np.diag([1.0, -1.0])
    with pytest.raises(ValueError, match="cov row 7 is not positive definite"):
        segment_track(t, xy, bad_cov, ch)
    bad_cov = cov.copy()
    bad_cov[4, 0, 1] = 10.0
    with pytest.raises(ValueError, match="cov row 4 is not symmetric"):
        segment_track(t, xy, bad_cov, ch)
    with pytest.raises(ValueError, match="xy must have shape"):
        segment_track(t, xy[:-1], cov, ch)
    with pytest.raises(ValueError, match="channel must be integer"):
        segment_track(t, xy, cov, ch.astype(float))
    with pytest.raises(ValueError, match="significance"):
        SegmentationOptions(significance=0.0)
    with pytest.raises(ValueError, match="min_plots"):
        SegmentationOptions(min_plots=2)
    empty = segment_track(np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0, dtype=int))
    assert empty.n_segments == 0 and empty.segment.shape == (0,)

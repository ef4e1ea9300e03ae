"""Association of unlabelled recordings (estimator.association) against simulator truth and closed forms.

- purity and completeness per channel (definitions in :func:`scores`) on unlabelled simulator output with
  clutter, reused and changing Mode 3/A codes, a close same-code pair and a same-height crossing, and on
  labelled output whose labels were blanked here, with clutter and code reuse added here;
- an address in two places at once becomes two aircraft; corrupted addresses are left out;
- input labels are kept and extended; the report accounts for every row;
- time offsets: a radar stamped 3 s late associates badly until the offset is passed;
- the building blocks against independent references: the RTS smoother equals a dense batch least
  squares, Hermite interpolation is exact on a cubic, the bias tolerance has the stated closed form, the
  link test's d^2 equals a hand computation, the tracker survives turns and separates a close pair.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter, defaultdict

import numpy as np
import pytest
import scipy.linalg
from scipy.stats import chi2

import estimator
from estimator.association import REASONS, AssociationOptions, associate
from estimator.association import gates, kalman, links, swaps, tracks, trajectory
from estimator.association.rows import KIND_ADSB, KIND_SSR, ChannelArrays
from estimator.association.tracks import Strands, TrackerModel, TrackRows
from estimator.association.trajectory import GateModel
from estimator.types import RadarPlots, Recording
from simulator import simulate

TABLES = ("radar", "adsb", "wam")


# --------------------------------------------------------------------------------------------
# metric
# --------------------------------------------------------------------------------------------


def scores(recording: Recording, truth: dict[str, np.ndarray]) -> dict[str, tuple[float, float, int]]:
    """Purity and completeness per channel ``sensor/channel`` of the associated ``recording``.

    Over all tables: the *owner* of an assigned label is the true aircraft holding most of its rows; the
    *label* of a true aircraft is the assigned label holding most of its rows. Per channel:
    purity = (associated rows whose label's owner is their own true aircraft) / (associated rows) —
    clutter rows that were associated count as impure; completeness = (rows of true aircraft carrying
    their aircraft's label) / (rows of true aircraft). Returns ``{channel: (purity, completeness, n)}``.
    """
    by_label: dict[str, Counter] = defaultdict(Counter)
    by_truth: dict[str, Counter] = defaultdict(Counter)
    tables = []
    for t in TABLES:
        tbl = getattr(recording, t)
        if tbl is None:
            continue
        assigned = tbl.track.tolist()
        tr = truth[t].tolist()
        chan = (
            [f"{s}/{c}" for s, c in zip(tbl.sensor.tolist(), tbl.channel.tolist())]
            if t == "radar"
            else [f"{s}/{t}" for s in tbl.sensor.tolist()]
        )
        for a, x in zip(assigned, tr):
            if a:
                by_label[a][x] += 1
                if x:
                    by_truth[x][a] += 1
        tables.append((chan, assigned, tr))
    owner = {a: c.most_common(1)[0][0] for a, c in by_label.items()}
    label = {x: c.most_common(1)[0][0] for x, c in by_truth.items()}
    acc: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0, 0])
    for chan, assigned, tr in tables:
        for c, a, x in zip(chan, assigned, tr):
            v = acc[c]
            if a:
                v[0] += 1
                v[1] += int(x != "" and owner[a] == x)
            if x:
                v[2] += 1
                v[3] += int(a != "" and label.get(x) == a)
    return {c: (v[1] / v[0] if v[0] else math.nan, v[3] / v[2] if v[2] else math.nan, v[2]) for c, v in acc.items()}


def assert_scores(sc: dict, secondary: float = 0.99, primary: float = 0.97) -> None:
    for c, (p, comp, n) in sc.items():
        need = primary if c.endswith("/psr") else secondary
        assert p >= need, f"{c}: purity {p:.4f} < {need}"
        assert comp >= need, f"{c}: completeness {comp:.4f} < {need}"


def blank(rec: Recording) -> Recording:
    out = {}
    for t in TABLES:
        tbl = getattr(rec, t)
        out[t] = None if tbl is None else tbl.replace(track=np.full(len(tbl), "", dtype="<U1"))
    return Recording(setup=rec.setup, **out)


def add_clutter(rec: Recording, truth: np.ndarray, per_scan: float, rng: np.random.Generator):
    """False PSR plots uniform in area within 250 km of each PSR radar, uniform in time."""
    radar = rec.radar
    t0, t1 = float(radar.time.min()), float(radar.time.max())
    parts, labs = [radar], [truth]
    for site in rec.setup.radars:
        if "psr" not in site.channels:
            continue
        m = int(per_scan * (t1 - t0) / site.rotation_period_s)
        r = 250e3 * np.sqrt(rng.uniform(0.004, 1.0, m))
        parts.append(
            RadarPlots(
                time=rng.uniform(t0, t1, m),
                sensor=np.full(m, site.id),
                channel=np.full(m, "psr"),
                range_m=r,
                azimuth_deg=rng.uniform(0, 360, m),
                flight_level=np.full(m, np.nan),
                mode3a=np.full(m, "", "<U4"),
                address=np.full(m, "", "<U6"),
                track=np.full(m, "", "<U1"),
            )
        )
        labs.append(np.full(m, "", dtype=truth.dtype))
    return dataclasses.replace(rec, radar=RadarPlots.concat(parts)), np.concatenate(labs)


# --------------------------------------------------------------------------------------------
# end to end on the simulator
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_full():
    sim = simulate("small_full", 1, labels=False)
    return sim, associate(sim.recording)


@pytest.mark.parametrize("seed", [1, 2])
def test_unlabelled_simulator_output_meets_purity_and_completeness(seed, small_full):
    sim, res = small_full if seed == 1 else (None, None)
    if sim is None:
        sim = simulate("small_full", seed, labels=False)
        res = associate(sim.recording)
    assert all(np.all(getattr(sim.recording, t).track == "") for t in TABLES)
    sc = scores(res.recording, sim.truth_labels)
    assert_scores(sc)
    assert set(sc) == {"RA/psr", "RA/ssr", "RB/ssr", "RB/modes", "ADSB/adsb", "WAM/wam"}
    # every true aircraft became exactly one label
    assert res.report.aircraft == len(sim.truth.targets)
    # clutter is left out as such
    clutter = sim.truth_labels["radar"] == ""
    st = res.status["radar"][clutter]
    assert np.mean(st == REASONS.index("clutter_or_primary_only")) > 0.98


def test_hard_cases_of_the_simulator(small_full):
    sim, res = small_full
    rec = res.recording
    tags = {t.target: t for t in sim.truth.targets}
    label_of = {}
    for t in TABLES:
        tbl = getattr(rec, t)
        for x in np.unique(sim.truth_labels[t]):
            if x:
                a = tbl.track[(sim.truth_labels[t] == x) & (tbl.channel != "psr" if t == "radar" else True)]
                label_of.setdefault(x, set()).update(np.unique(a).tolist())
    # secondary rows of every aircraft carry one label, different aircraft different labels
    for x, labs in label_of.items():
        assert len(labs) == 1 and "" not in labs, (x, labs)
    owners = Counter(next(iter(v)) for v in label_of.values())
    assert max(owners.values()) == 1
    # the cases are really there: a squawk change, the same-code close pair, reused codes, a crossing
    assert any(t.mode3a_changes for t in sim.truth.targets)
    close = [x for x, t in tags.items() if "close_pair" in t.tags]
    assert len(close) == 2 and tags[close[0]].mode3a == tags[close[1]].mode3a
    assert sum("crossing" in t.tags for t in tags.values()) == 2
    changed = next(x for x, t in tags.items() if t.mode3a_changes)
    codes = np.unique(rec.radar.mode3a[(sim.truth_labels["radar"] == changed) & (rec.radar.mode3a != "")])
    assert codes.size == 2


def test_blanked_paper_with_clutter_code_reuse_and_squawk_change():
    """Labels blanked here; codes collapsed onto three values, one squawk change and clutter added here."""
    rng = np.random.default_rng(7)
    sim = simulate("paper", 2)
    rec = sim.recording
    truth = rec.radar.track.copy()
    pool = np.array(["7000", "2000", "1234"])
    targets = [t.target for t in sim.truth.targets]
    new_code = dict(zip(targets, pool[rng.integers(0, 3, len(targets))].tolist()))
    code = np.array([new_code[x] for x in truth.tolist()], dtype="<U4")
    ac = next(t for t in sim.truth.targets if t.transponder == "ssr" and t.t_end - t.t_start > 1500)
    t_change = sim.truth.epoch_s + 0.5 * (ac.t_start + ac.t_end)
    code[(truth == ac.target) & (rec.radar.time > t_change)] = "4567"
    radar = rec.radar.replace(mode3a=np.where(rec.radar.mode3a != "", code, ""))
    rec, truth = add_clutter(dataclasses.replace(rec, radar=radar), truth, 20.0, rng)
    res = associate(blank(rec))
    sc = scores(res.recording, {"radar": truth})
    assert_scores(sc)
    assigned = res.recording.radar.track[(truth == ac.target) & (res.recording.radar.channel != "psr")]
    assert np.unique(assigned).size == 1 and assigned[0] != ""
    assert res.report.aircraft == len(targets)


def test_address_in_two_places_is_split_and_corrupted_addresses_left_out():
    rng = np.random.default_rng(3)
    sim = simulate("paper", 1)
    rec = blank(sim.recording)
    truth = sim.recording.radar.track
    ms = [t for t in sim.truth.targets if t.transponder == "modes"]
    a, b = max(
        ((p, q) for i, p in enumerate(ms) for q in ms[i + 1 :]),
        key=lambda pq: min(pq[0].t_end, pq[1].t_end) - max(pq[0].t_start, pq[1].t_start),
    )
    assert min(a.t_end, b.t_end) - max(a.t_start, b.t_start) > 600.0
    address = rec.radar.address.copy()
    address[(truth == b.target) & (address != "")] = a.address
    coded = np.flatnonzero(address != "")
    bad = rng.choice(coded, 40, replace=False)
    address[bad] = [f"{v:06X}" for v in rng.integers(0x100000, 0x200000, bad.size)]
    res = associate(dataclasses.replace(rec, radar=rec.radar.replace(address=address)))
    out = res.recording.radar
    la = Counter(out.track[(truth == a.target) & (out.channel != "psr")].tolist()).most_common(1)[0][0]
    lb = Counter(out.track[(truth == b.target) & (out.channel != "psr")].tolist()).most_common(1)[0][0]
    assert la and lb and la != lb
    assert_scores(scores(res.recording, {"radar": truth}))
    # the corrupted plots are not given to another aircraft
    got = out.track[bad]
    owner = {lab: Counter(truth[out.track == lab].tolist()).most_common(1)[0][0] for lab in np.unique(got) if lab}
    wrong = [i for i, g in zip(bad, got) if g and owner[g] != truth[i]]
    assert not wrong
    assert np.all(np.isin(res.status["radar"][bad], [REASONS.index(r) for r in ("no_gate", "too_short", "associated")]))


def test_input_labels_are_kept_and_extended():
    sim = simulate("small_full", 2, labels=True)
    rec = sim.recording
    keep_targets = {t.target for t in sim.truth.targets[::2]}
    # keep labels only on the ADS-B and WAM rows of half the aircraft
    tables = {}
    for t in TABLES:
        tbl = getattr(rec, t)
        keep = np.isin(tbl.track, list(keep_targets)) if t != "radar" else np.zeros(len(tbl), dtype=bool)
        tables[t] = tbl.replace(track=np.where(keep, tbl.track, ""))
    res = associate(Recording(setup=rec.setup, **tables))
    for t in TABLES:
        before = tables[t].track
        after = getattr(res.recording, t).track
        assert np.array_equal(after[before != ""], before[before != ""])
        assert np.all(res.status[t][before != ""] == REASONS.index("labelled"))
    radar = res.recording.radar
    truth = sim.truth_labels["radar"]
    checked = 0
    for x in keep_targets:
        times = np.concatenate([tables[t].time[tables[t].track == x] for t in ("adsb", "wam")])
        if times.size == 0:
            continue
        # the aircraft's secondary radar plots while it has labelled rows carry that label
        sel = (truth == x) & (radar.channel != "psr") & (radar.time >= times.min()) & (radar.time <= times.max())
        if sel.sum():
            checked += 1
            assert np.mean(radar.track[sel] == x) >= 0.99, x
    assert checked >= 3
    new = set(np.unique(radar.track).tolist()) - keep_targets - {""}
    assert all(n.startswith("A") for n in new)
    assert_scores(scores(res.recording, sim.truth_labels))


def test_report_accounts_for_every_row(small_full):
    sim, res = small_full
    rep = res.report
    for c in rep.channels:
        assert c.rows == c.labelled + c.associated + sum(c.left_out.values())
        assert set(c.left_out) <= set(REASONS[2:])
        tbl = getattr(sim.recording, c.table)
        sel = (tbl.sensor == c.sensor) & ((tbl.channel == c.channel) if c.table == "radar" else True)
        st = res.status[c.table][sel]
        assert c.rows == sel.sum()
        assert c.associated == np.sum(st == REASONS.index("associated"))
        for r, k in c.left_out.items():
            assert k == np.sum(st == REASONS.index(r))
    for t in TABLES:
        tot = rep.table(t)
        tbl = getattr(res.recording, t)
        assert tot["rows"] == len(tbl)
        assert tot["associated"] == np.sum(tbl.track != "")
    js = rep.to_json()
    assert js["aircraft"] == rep.aircraft and js["gates"]["plot_and_link_chi2"] == pytest.approx(chi2.ppf(0.999, 2))
    assert "clutter_or_primary_only" in rep.summary()


def test_time_offsets_realign_a_late_radar():
    sim = simulate("small_full", 3, labels=False)
    rec = sim.recording
    late = rec.radar.sensor == "RB"
    shifted = dataclasses.replace(
        rec, radar=rec.radar.replace(time=np.where(late, rec.radar.time + 3.0, rec.radar.time))
    )
    bad = scores(associate(shifted).recording, sim.truth_labels)
    good_res = associate(shifted, time_offsets={("RB", "ssr"): 3.0, ("RB", "modes"): 3.0})
    good = scores(good_res.recording, sim.truth_labels)
    assert min(bad["RB/ssr"][:2] + bad["RB/modes"][:2]) < 0.9  # 3 s at ~200 m/s is far outside the tolerance
    assert_scores(good)
    assert np.array_equal(good_res.recording.radar.time, shifted.radar.time)  # output keeps the input stamps
    with pytest.raises(ValueError, match="time_offsets"):
        associate(rec, time_offsets={("RX", "ssr"): 1.0})


def test_position_offsets_realign_a_radar_with_a_large_range_error():
    sim = simulate("small_full", 2, labels=False)
    rec = sim.recording
    sel = (rec.radar.sensor == "RB") & (rec.radar.channel == "ssr")
    moved = dataclasses.replace(
        rec, radar=rec.radar.replace(range_m=np.where(sel, rec.radar.range_m + 800.0, rec.radar.range_m))
    )
    bad = scores(associate(moved).recording, sim.truth_labels)
    good = scores(associate(moved, position_offsets={("RB", "ssr"): (800.0, 0.0)}).recording, sim.truth_labels)
    assert bad["RB/ssr"][1] < 0.9  # 800 m is four times the tolerated 200 m
    assert_scores(good)


def test_input_errors_name_table_row_and_column():
    sim = simulate("small", 1, labels=False)
    rec = sim.recording
    addr = rec.radar.address.copy()
    i = int(np.flatnonzero(addr != "")[5])
    addr[i] = "12G456"
    with pytest.raises(ValueError, match=f"radar table, row {i}, column address"):
        associate(dataclasses.replace(rec, radar=rec.radar.replace(address=addr)))
    code = rec.radar.mode3a.copy()
    j = int(np.flatnonzero(code != "")[3])
    code[j] = "7809"
    with pytest.raises(ValueError, match=f"radar table, row {j}, column mode3a"):
        associate(dataclasses.replace(rec, radar=rec.radar.replace(mode3a=code)))
    sensor = rec.radar.sensor.astype("<U4").copy()
    sensor[2] = "RZ"
    with pytest.raises(ValueError, match="row 2, columns sensor/channel"):
        associate(dataclasses.replace(rec, radar=rec.radar.replace(sensor=sensor)))
    with pytest.raises(ValueError, match="unknown association option"):
        AssociationOptions.from_dict({"gate_probabilty": 0.01})
    with pytest.raises(ValueError, match="link_min_fraction"):
        AssociationOptions(link_min_fraction=0.3, cannot_link_fraction=0.5)


def test_estimate_on_associated_tables_matches_the_labelled_run():
    sim = simulate("small", 4)
    rep_l = estimator.estimate(sim.recording)
    res = associate(blank(sim.recording))
    rep_a = estimator.estimate(res.recording)
    for ct in sim.truth.sensors:
        a, b = rep_a.channel(ct.sensor, ct.channel), rep_l.channel(ct.sensor, ct.channel)
        for k, term in b.terms.items():
            assert abs(a.terms[k].estimate - term.estimate) <= 0.3 * term.sigma + 1e-12, (ct.sensor, ct.channel, k)


# --------------------------------------------------------------------------------------------
# building blocks against closed forms
# --------------------------------------------------------------------------------------------


_PER_STRAND = ("ch", "kind", "t0", "t1", "n", "addr", "code", "lab")
_INTEGER = ("srow", "ch", "kind", "n", "addr", "code", "lab", "rcode")


def _strands(**given: np.ndarray) -> Strands:
    """Strands holding the ``given`` arrays, every other field zero (per strand (S,), per row (N,) or (N, 3))."""
    S, N = given["sptr"].size - 1, given["t"].size
    fill = {}
    for f in Strands._fields:
        if f not in given:
            shape = (S,) if f in _PER_STRAND else ((N, 3) if f in ("cov", "op", "ov") else (N,))
            fill[f] = np.zeros(shape, dtype=np.int64 if f in _INTEGER else np.float64)
    return Strands(**given, **fill)


def _channels(**given: np.ndarray) -> ChannelArrays:
    """ChannelArrays holding the ``given`` arrays (C,), every other field zero."""
    C = next(iter(given.values())).size
    return ChannelArrays(**given, **{f: np.zeros(C) for f in ChannelArrays._fields if f not in given})


def _ca_matrices(dt: float, q: float):
    F = np.zeros((6, 6))
    Q = np.zeros((6, 6))
    kalman.motion_model(dt, 3, q, F, Q)
    return F, Q


def test_rts_smoother_equals_dense_batch_least_squares():
    """Smoothed means/covariances = the stacked Gaussian least squares of prior, dynamics and plots."""
    rng = np.random.default_rng(11)
    n = 9
    t = np.cumsum(rng.uniform(2.0, 8.0, n))
    x = 1000.0 + 150.0 * t + rng.normal(0, 80, n)
    y = -500.0 + 40.0 * t + 0.2 * t * t + rng.normal(0, 80, n)
    cov = np.column_stack([rng.uniform(3e3, 9e3, n), rng.uniform(-1e3, 1e3, n), rng.uniform(3e3, 9e3, n)])
    q, sv0, sa0 = 2.0, 300.0, 20.0
    st = _strands(sptr=np.array([0, n]), t=t, x=x, y=y, cov=cov)
    kalman.smooth_strands(st, 3, q, sv0, sa0)
    out = [st.ox, st.oy, st.ovx, st.ovy, st.op, st.ov]
    # dense batch: unknowns X_0..X_{n-1} (6 each); prior on X_0, dynamics residuals, measurements
    d = 6 * n
    rows, rhs, w = [], [], []
    H = np.zeros((2, 6))
    H[0, 0] = H[1, 3] = 1.0
    P0 = np.diag([1e10, sv0**2, sa0**2, 1e10, sv0**2, sa0**2])
    m0 = np.zeros(6)
    m0[0], m0[3] = x[0], y[0]
    J = np.zeros((6, d))
    J[:, :6] = np.eye(6)
    rows.append(J), rhs.append(m0), w.append(np.linalg.inv(P0))
    for k in range(1, n):
        F, Q = _ca_matrices(t[k] - t[k - 1], q)
        J = np.zeros((6, d))
        J[:, 6 * k : 6 * k + 6] = np.eye(6)
        J[:, 6 * (k - 1) : 6 * k] = -F
        rows.append(J), rhs.append(np.zeros(6)), w.append(np.linalg.inv(Q))
    for k in range(n):
        J = np.zeros((2, d))
        J[:, 6 * k : 6 * k + 6] = H
        R = np.array([[cov[k, 0], cov[k, 1]], [cov[k, 1], cov[k, 2]]])
        rows.append(J), rhs.append(np.array([x[k], y[k]])), w.append(np.linalg.inv(R))
    info = sum(J.T @ W @ J for J, W in zip(rows, w))
    vec = sum(J.T @ W @ r for J, W, r in zip(rows, w, rhs))
    sol = scipy.linalg.solve(info, vec, assume_a="pos")
    Pall = np.linalg.inv(info)
    for k in range(n):
        assert out[0][k] == pytest.approx(sol[6 * k], abs=1e-6)
        assert out[1][k] == pytest.approx(sol[6 * k + 3], abs=1e-6)
        assert out[2][k] == pytest.approx(sol[6 * k + 1], abs=1e-7)
        assert out[3][k] == pytest.approx(sol[6 * k + 4], abs=1e-7)
        Pk = Pall[6 * k : 6 * k + 6, 6 * k : 6 * k + 6]
        np.testing.assert_allclose(out[4][k], [Pk[0, 0], Pk[0, 3], Pk[3, 3]], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(out[5][k], [Pk[1, 1], Pk[1, 4], Pk[4, 4]], rtol=1e-6, atol=1e-8)


def test_hermite_interpolation_is_exact_on_a_cubic_and_extrapolation_is_linear():
    t = np.array([0.0, 5.0, 12.0, 20.0])
    cx = (100.0, 200.0, -3.0, 0.05)
    cy = (-50.0, 80.0, 1.5, -0.02)

    def pos(c, s):
        return c[0] + c[1] * s + c[2] * s * s + c[3] * s**3

    def vel(c, s):
        return c[1] + 2 * c[2] * s + 3 * c[3] * s * s

    n = t.size
    op = np.tile([100.0, 10.0, 200.0], (n, 1))
    ov = np.tile([4.0, 0.5, 9.0], (n, 1))
    st = _strands(
        sptr=np.array([0, n]),
        t=t,
        ox=pos(cx, t),
        oy=pos(cy, t),
        ovx=vel(cx, t),
        ovy=vel(cy, t),
        op=op,
        ov=ov,
        h=np.full(n, 3000.0),
    )
    o = AssociationOptions()

    def model(ext, qi, amax):
        return GateModel(ext=ext, qi=qi, amax=amax, g2=o.gate, hgate=o.height_gate_m)

    res = np.zeros(8)
    for tq in (1.0, 7.3, 15.0, 19.9):
        assert trajectory.eval_trajectory(0, tq, st, model(20.0, 0.0, 0.0), res)
        assert res[0] == pytest.approx(pos(cx, tq), abs=1e-9)
        assert res[1] == pytest.approx(pos(cy, tq), abs=1e-9)
        assert res[4] == pytest.approx(100.0) and res[7] == 3000.0
    # beyond the end: x + v dt, P + dt^2 Pv + q |dt|^3 / 3 + (a dt^2 / 4)^2
    dt = 6.0
    assert trajectory.eval_trajectory(0, t[-1] + dt, st, model(20.0, 3.0, 10.0), res)
    assert res[0] == pytest.approx(pos(cx, t[-1]) + vel(cx, t[-1]) * dt)
    assert res[4] == pytest.approx(100.0 + dt * dt * 4.0 + 3.0 * dt**3 / 3 + (0.25 * 10.0 * dt * dt) ** 2)
    assert res[5] == pytest.approx(10.0 + dt * dt * 0.5)
    assert not trajectory.eval_trajectory(0, t[-1] + 20.5, st, model(20.0, 3.0, 10.0), res)


def test_bias_tolerance_closed_form():
    out = np.zeros(3)
    # radar at (1000, 2000), target due east-north-east
    px, py = 1000.0 + 30e3, 2000.0 + 40e3
    sr, sa = 100.0, math.radians(0.1)
    trajectory.bias_tolerance(1, 1000.0, 2000.0, sr, sa, 0.0, px, py, out)
    e = np.array([0.6, 0.8])
    c = np.array([0.8, -0.6])
    g = 50e3
    expect = sr**2 * np.outer(e, e) + (g * sa) ** 2 * np.outer(c, c)
    np.testing.assert_allclose(out, [expect[0, 0], expect[0, 1], expect[1, 1]], rtol=1e-12)
    trajectory.bias_tolerance(4, 0.0, 0.0, 0.0, 0.0, 50.0, px, py, out)
    np.testing.assert_allclose(out, [2500.0, 0.0, 2500.0])
    trajectory.bias_tolerance(3, 0.0, 0.0, 0.0, 0.0, 50.0, px, py, out)
    np.testing.assert_allclose(out, 0.0)


def test_link_test_d2_matches_hand_computation():
    """One radar row against a straight ADS-B strand: d^2 = d^T (R + P + B + s_t^2 v v^T)^-1 d."""
    # strand 0: ADS-B, straight line at 200 m/s east; strand 1: one radar row
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 10.0])
    n0 = 5
    ox = np.r_[200.0 * t[:n0], 0.0]
    oy = np.r_[np.full(n0, 50e3), 0.0]
    ovx = np.r_[np.full(n0, 200.0), 0.0]
    ovy = np.zeros(6)
    op = np.tile([25.0, 0.0, 25.0], (6, 1))
    ov = np.tile([1.0, 0.0, 1.0], (6, 1))
    sptr = np.array([0, n0, 6])
    # the radar row at t=2 (index 5 in strand order is strand 1; give it t=2)
    tt = t.copy()
    tt[5] = 2.0
    rx = np.r_[ox[:n0], 400.0 + 300.0]
    ry = np.r_[oy[:n0], 50e3 - 200.0]
    rcov = np.tile([0.0, 0.0, 0.0], (6, 1))
    rcov[5] = [90.0**2, 0.0, 400.0**2]
    h = np.full(6, 9000.0)
    s_ch = np.array([1, 0])
    ch_kind = np.array([KIND_SSR, KIND_ADSB])
    ch_sx = np.array([0.0, 0.0])
    ch_sy = np.array([0.0, 0.0])
    ch_sr = np.array([100.0, 0.0])
    ch_sa = np.array([math.radians(0.1), 0.0])
    ch_sp = np.zeros(2)
    ch_st = np.array([0.5, 0.75])
    g2 = chi2.ppf(0.999, 2)
    st = _strands(sptr=sptr, t=tt, x=rx, y=ry, cov=rcov, h=h, ch=s_ch, ox=ox, oy=oy, ovx=ovx, ovy=ovy, op=op, ov=ov)
    cha = _channels(kind=ch_kind, sx=ch_sx, sy=ch_sy, sr=ch_sr, sa=ch_sa, sp=ch_sp, st=ch_st)
    gm = GateModel(ext=20.0, qi=0.0, amax=0.0, g2=g2, hgate=120.0)
    pn, pin, psc = links.pair_tests(np.array([1]), np.array([0]), st, cha, gm, 40)
    d = np.array([300.0, -200.0])
    row = np.array([700.0, 50e3 - 200.0])  # the radar's tolerance is taken at the row's measured position
    e = row / np.hypot(*row)
    c = np.array([e[1], -e[0]])
    B = 100.0**2 * np.outer(e, e) + (np.hypot(*row) * math.radians(0.1)) ** 2 * np.outer(c, c)
    S = np.diag([90.0**2, 400.0**2]) + np.diag([25.0, 25.0]) + B + (0.5**2 + 0.75**2) * np.diag([200.0**2, 0])
    d2 = d @ np.linalg.solve(S, d)
    assert pn[0] == 1 and pin[0] == int(d2 <= g2)
    assert psc[0] == pytest.approx(min(d2, g2) if d2 <= g2 else g2, rel=1e-9)
    assert d2 < g2  # inside: 300 m along track is covered by the time-bias tolerance


def _radar_track(t, x, y, sig_r=90.0, sig_c=300.0, seed=0):
    rng = np.random.default_rng(seed)
    r = np.hypot(x, y)
    ux, uy = x / r, y / r
    e1, e2 = rng.normal(0, sig_r, t.size), rng.normal(0, sig_c, t.size)
    xm, ym = x + ux * e1 - uy * e2, y + uy * e1 + ux * e2
    s_r, s_c = 1.5 * sig_r, 1.5 * sig_c
    cov = np.column_stack(
        [s_r**2 * ux**2 + s_c**2 * uy**2, (s_r**2 - s_c**2) * ux * uy, s_r**2 * uy**2 + s_c**2 * ux**2]
    )
    return xm, ym, cov


def test_tracker_follows_turns_and_separates_a_close_same_code_pair():
    o = AssociationOptions()
    period = 12.0
    t = np.arange(0.0, 600.0, period)
    # a 3 deg/s turn through 180 degrees at 250 m/s, 150 km from the radar
    w = np.radians(3.0)
    tt = np.clip(t - 150.0, 0.0, math.pi / w)
    x = 150e3 + 250.0 * np.where(t < 150.0, t, 150.0 + np.sin(w * tt) / w - (t - 150.0 - tt))
    y = 250.0 * np.where(t < 150.0, 0.0, (1 - np.cos(w * tt)) / w)
    xm, ym, cov = _radar_track(t, x, y)
    n = t.size
    model = TrackerModel(
        gate=o.track_gate,
        q=o.track_process_noise,
        sv0=160.0,
        amax=o.max_acceleration_mps2,
        hgate=o.height_gate_m,
        vrate=o.vertical_rate_mps,
        amb=o.track_ambiguity_margin,
    )

    def track_rows(t, x, y, h, cov):
        m = t.size
        return TrackRows(
            t=t,
            x=x,
            y=y,
            h=h,
            cov=cov,
            revisit=np.full(m, period / 2),
            max_gap=np.full(m, 3.5 * period),
            recent=np.full(m, 1.5 * period),
        )

    out = np.full(n, -1, np.int64)
    k, _ = tracks.track_groups(
        np.arange(n), np.array([0, n]), track_rows(t, xm, ym, np.full(n, 9000.0), cov), model, out
    )
    assert k == 1
    # two aircraft 2.5 km apart side by side, same code, 1000 ft apart in height
    x2 = np.r_[100e3 + 140.0 * t, 100e3 + 140.0 * t]
    y2 = np.r_[np.full(n, 60e3), np.full(n, 62.5e3)]
    t2 = np.r_[t, t + 0.05]
    o2 = np.argsort(t2, kind="stable")
    xm, ym, cov = _radar_track(t2, x2, y2, seed=2)
    h2 = np.r_[np.full(n, 65 * 30.48), np.full(n, 75 * 30.48)]
    out = np.full(2 * n, -1, np.int64)
    k, _ = tracks.track_groups(o2, np.array([0, 2 * n]), track_rows(t2, xm, ym, h2, cov), model, out)
    assert k == 2
    assert np.unique(out[:n]).size == 1 and np.unique(out[n:]).size == 1 and out[0] != out[n]


def test_ground_arc_and_gates_follow_the_stated_statistics():
    o = AssociationOptions()
    assert o.gate == pytest.approx(-2.0 * math.log(o.gate_probability))  # chi2 with 2 dof: exp(-g/2) = p
    assert o.track_gate == pytest.approx(-2.0 * math.log(o.track_gate_probability))
    # ground arc on the sphere: law of cosines
    rho, hs, h, r = 6.37e6, 700.0, 9000.0, 150e3
    phi = math.acos(((rho + hs) ** 2 + (rho + h) ** 2 - r * r) / (2 * (rho + hs) * (rho + h)))
    assert gates.ground_arc(r, hs, rho, h) == pytest.approx(rho * phi, rel=1e-9)
    assert math.isnan(gates.ground_arc(5000.0, hs, rho, 9000.0))


def _same_code_crossing(angle_deg: float, seed: int):
    from simulator import presets

    a, b = presets.crossing_pair(
        (60_000.0, 10_000.0),
        400.0,
        250.0,
        (60.0, 60.0 + angle_deg),
        (200.0, 200.0),
        350.0,
        dt_s=0.0,
        transponders=("ssr", "ssr"),
        tag="same_code_crossing",
    )
    base = presets.paper()
    sc = dataclasses.replace(
        base,
        scripted=(dataclasses.replace(a, mode3a="7000"), dataclasses.replace(b, mode3a="7000")),
        duration_s=1200.0,
        fleet=dataclasses.replace(base.fleet, n_aircraft=6, flight_duration_s=(1200.0, 1200.0)),
    )
    return simulate(sc, seed, labels=False)


def _mixed_labels(sim, res) -> float:
    """Largest share of the second aircraft in a label carrying secondary rows of the crossing pair."""
    tl = sim.truth_labels["radar"]
    out = res.recording.radar
    pair = [t.target for t in sim.truth.targets if "same_code_crossing" in t.tags]
    sec = (out.channel != "psr") & np.isin(tl, pair) & (out.track != "")
    worst = 0.0
    for lab in np.unique(out.track[sec]):
        c = Counter(tl[sec & (out.track == lab)].tolist())
        worst = max(worst, min(c.get(pair[0], 0), c.get(pair[1], 0)) / sum(c.values()))
    return worst


def test_same_code_crossing_at_one_height_never_mixes_the_two(monkeypatch):
    """Two Mode A/C aircraft squawking 7000 at FL250 through one point at one time, 25 degrees apart."""
    sim = _same_code_crossing(25.0, 1)
    res = associate(sim.recording)
    assert _mixed_labels(sim, res) <= 0.01
    tl = sim.truth_labels["radar"]
    pair = [t.target for t in sim.truth.targets if "same_code_crossing" in t.tags]
    sec = (res.recording.radar.channel != "psr") & np.isin(tl, pair)
    assert np.mean(res.recording.radar.track[sec] != "") > 0.9  # split at the encounter, not dropped
    # without the encounter rule and the swap repair the tracker's swaps mix them
    monkeypatch.setattr(swaps, "split_swaps", lambda *args, **kw: None)
    res = associate(sim.recording, AssociationOptions(track_ambiguity_margin=0.0))
    assert _mixed_labels(sim, res) > 0.1

"""Step 1: local tracks ("strands") within one virtual sensor, and their smoothed trajectories.

Within one virtual sensor (radar channel, ADS-B or WAM sensor), rows are grouped by identity — the ICAO
address when present, else the Mode 3/A code, else nothing — and each group is tracked by a
nearest-neighbour constant-velocity Kalman tracker (:func:`track_groups`). Inside one sensor every bias is
common, so the gate is on noise only: innovation ``nu = z - H x_pred`` with
``S = H P_pred H^T + R + sigma_man^2 I`` (``sigma_man = a_max dt^2 / 4`` covers a manoeuvre of
acceleration ``a_max`` at 2 sigma), accepted when ``nu^T S^-1 nu <= chi2_2(1 - p_track)``, Mode C within
``height_gate_m + vertical_rate_mps * dt`` of the track's extrapolated height, and at most one row per
antenna scan (``dt >= rotation_period / 2``). Competing tracks are ranked by ``nu^T S^-1 nu + ln det S``
(twice the negative log-likelihood, up to a constant). An address seen in two places at once thus gives
two strands (one per place), never one.

A row that fits two confirmed same-identity tracks with costs closer than ``track_ambiguity_margin`` is
an *encounter* (two same-code aircraft too close to tell apart, e.g. crossing at one height): both
tracks end there, and in every sensor the same-code strands passing within ``ENCOUNTER_RADIUS_M`` of it
lose their rows within one scan of it (reported ``ambiguous``) and are cut there
(:func:`cut_at_encounters`), so that no strand carries, or bridges, two aircraft. A swap that no tracker
noticed is cut afterwards from the other sensors' evidence (:mod:`estimator.association.swaps`).

Each strand is then smoothed by a Rauch-Tung-Striebel smoother on a nearly-constant-acceleration model
(:func:`estimator.association.kalman.smooth_strands`), which gives the trajectory ``x(t)`` and its
covariance ``P(t)`` used by every later gate (:mod:`estimator.association.trajectory`).

The tracker reads its rows as one :class:`TrackRows` and its constants as one :class:`TrackerModel`.
:class:`Strands` holds, per strand (S,), its channel, kind, time span, row count, address, code and input
label, and per strand row (N, strand after strand, each sorted by time; strand ``s`` is rows
``sptr[s]:sptr[s+1]``) the measured and the smoothed positions with their covariances; it is the one
structure every later kernel reads (a named tuple of arrays, which numba passes as it is).
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import NamedTuple

import numpy as np
from numba import njit

from estimator.association.kalman import motion_model, predict, smooth_strands, update
from estimator.association.options import AssociationOptions
from estimator.association.rows import KIND_PSR, ChannelArrays, Rows

__all__ = [
    "TrackRows",
    "TrackerModel",
    "tracker_model",
    "track_groups",
    "Strands",
    "track_ids",
    "ENCOUNTER_RADIUS_M",
    "cut_at_encounters",
    "strands_from_ids",
]


class TrackRows(NamedTuple):
    """The rows as the local tracker sees them, every array (n,) (``cov`` (n, 3), ``[xx, xy, yy]``).

    ``t, x, y, h, cov``: time, plane position, Mode C height (nan: none) and noise; ``revisit``: shortest
    interval of two rows of one track (half a scan); ``max_gap``: a track silent longer ends; ``recent``: a
    track updated within this is *confirmed* for the encounter test.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    h: np.ndarray
    cov: np.ndarray
    revisit: np.ndarray
    max_gap: np.ndarray
    recent: np.ndarray


class TrackerModel(NamedTuple):
    """Constants of the local tracker (module docstring): ``gate`` on ``nu^T S^-1 nu``, white-acceleration
    density ``q`` (m^2/s^3), initial velocity sigma ``sv0`` (m/s), manoeuvre ``amax`` (m/s^2), height gate
    ``hgate`` (m) and vertical rate ``vrate`` (m/s), encounter margin ``amb`` on the cost."""

    gate: float
    q: float
    sv0: float
    amax: float
    hgate: float
    vrate: float
    amb: float


def tracker_model(options: AssociationOptions) -> TrackerModel:
    """:class:`TrackerModel` of ``options`` (initial velocity sigma ``max_speed_mps / 2.5``)."""
    return TrackerModel(
        gate=float(options.track_gate),
        q=float(options.track_process_noise),
        sv0=float(options.max_speed_mps / 2.5),
        amax=float(options.max_acceleration_mps2),
        hgate=float(options.height_gate_m),
        vrate=float(options.vertical_rate_mps),
        amb=float(options.track_ambiguity_margin),
    )


@njit(cache=True)
def _drop_live(k, na, X, P, tl, hl, ht, hd, nu, sid):
    """Remove live track ``k`` of the ``na`` live ones (the last takes its place); returns the new count."""
    na -= 1
    if k != na:
        X[k] = X[na]
        P[k] = P[na]
        tl[k] = tl[na]
        hl[k] = hl[na]
        ht[k] = ht[na]
        hd[k] = hd[na]
        nu[k] = nu[na]
        sid[k] = sid[na]
    return na


@njit(cache=True)
def track_groups(order, gstart, rows, model, out):
    """Nearest-neighbour constant-velocity tracking of each identity group (module docstring).

    ``order``: row indices sorted by (group, time); group g is ``order[gstart[g]:gstart[g+1]]``;
    ``rows``: :class:`TrackRows`; ``model``: :class:`TrackerModel`. A row that fits two confirmed tracks
    (two rows or more, both updated within ``recent``) whose costs differ by less than ``amb`` is an
    ambiguous encounter of two same-identity aircraft: both tracks end there and the row starts a new one,
    so that no track carries two aircraft (a stale track next to a fresh one is a lost track of the same
    aircraft, not an encounter). Writes the local track id of every row to ``out`` (n,); returns the
    number of ids and the rows at which ambiguous encounters were found.
    """
    t, x, y, h, cov = rows.t, rows.x, rows.y, rows.h, rows.cov
    revisit, max_gap, recent = rows.revisit, rows.max_gap, rows.recent
    gate, q, sv0, amax = model.gate, model.q, model.sv0, model.amax
    hgate, vrate, amb = model.hgate, model.vrate, model.amb
    cap = 16
    X = np.zeros((cap, 4))
    P = np.zeros((cap, 4, 4))
    tl = np.zeros(cap)
    hl = np.zeros(cap)
    ht = np.zeros(cap)
    hd = np.zeros(cap)
    nu = np.zeros(cap, dtype=np.int64)
    sid = np.zeros(cap, dtype=np.int64)
    F = np.zeros((4, 4))
    Q = np.zeros((4, 4))
    T = np.zeros((4, 4))
    Xp = np.zeros(4)
    Pp = np.zeros((4, 4))
    K0 = np.zeros(4)
    K1 = np.zeros(4)
    enc = np.empty(16, dtype=np.int64)
    ne = 0
    nxt = 0
    for g in range(gstart.shape[0] - 1):
        na = 0
        for ii in range(gstart[g], gstart[g + 1]):
            i = order[ii]
            ti = t[i]
            r00 = cov[i, 0]
            r01 = cov[i, 1]
            r11 = cov[i, 2]
            best = -1
            bcost = np.inf
            second = -1
            scost = np.inf
            k = 0
            while k < na:
                dt = ti - tl[k]
                if dt > max_gap[i]:
                    na = _drop_live(k, na, X, P, tl, hl, ht, hd, nu, sid)
                    continue
                if dt < revisit[i]:
                    k += 1
                    continue
                if not np.isnan(h[i]) and not np.isnan(hl[k]):
                    dth = ti - ht[k]
                    if abs(h[i] - (hl[k] + hd[k] * dth)) > hgate + vrate * dth:
                        k += 1
                        continue
                motion_model(dt, 2, q, F, Q)
                predict(X[k], P[k], F, Q, 4, Xp, Pp, T)
                man = 0.25 * amax * dt * dt
                man2 = man * man
                a = Pp[0, 0] + r00 + man2
                b = Pp[0, 2] + r01
                c = Pp[2, 2] + r11 + man2
                det = a * c - b * b
                if det > 0.0:
                    nx = x[i] - Xp[0]
                    ny = y[i] - Xp[2]
                    d2 = (c * nx * nx - 2.0 * b * nx * ny + a * ny * ny) / det
                    if d2 <= gate:
                        cost = d2 + math.log(det)
                        if cost < bcost:
                            if best >= 0 and nu[best] >= 2 and ti - tl[best] <= recent[i]:
                                second = best
                                scost = bcost
                            bcost = cost
                            best = k
                        elif nu[k] >= 2 and dt <= recent[i] and cost < scost:
                            second = k
                            scost = cost
                k += 1
            if best >= 0 and second >= 0 and nu[best] >= 2 and ti - tl[best] <= recent[i] and scost - bcost < amb:
                # ambiguous encounter: end both tracks (the higher index first), start afresh
                if ne == enc.shape[0]:
                    enc = np.concatenate((enc, np.empty(ne, dtype=np.int64)))
                enc[ne] = i
                ne += 1
                for kk in (max(best, second), min(best, second)):
                    na = _drop_live(kk, na, X, P, tl, hl, ht, hd, nu, sid)
                best = -1
            if best >= 0:
                k = best
                dt = ti - tl[k]
                motion_model(dt, 2, q, F, Q)
                predict(X[k], P[k], F, Q, 4, Xp, Pp, T)
                update(Xp, Pp, x[i], y[i], r00, r01, r11, 2, 4, X[k], P[k], K0, K1)
                if not np.isnan(h[i]):
                    if not np.isnan(hl[k]) and ti - ht[k] > 0.5:
                        rate = (h[i] - hl[k]) / (ti - ht[k])
                        hd[k] = 0.5 * hd[k] + 0.5 * rate
                    hl[k] = h[i]
                    ht[k] = ti
                tl[k] = ti
                nu[k] += 1
                out[i] = sid[k]
            else:
                if na == cap:
                    cap2 = 2 * cap
                    X2 = np.zeros((cap2, 4))
                    P2 = np.zeros((cap2, 4, 4))
                    X2[:cap] = X
                    P2[:cap] = P
                    X, P = X2, P2
                    tl = np.concatenate((tl, np.zeros(cap)))
                    hl = np.concatenate((hl, np.zeros(cap)))
                    ht = np.concatenate((ht, np.zeros(cap)))
                    hd = np.concatenate((hd, np.zeros(cap)))
                    nu = np.concatenate((nu, np.zeros(cap, dtype=np.int64)))
                    sid = np.concatenate((sid, np.zeros(cap, dtype=np.int64)))
                    cap = cap2
                k = na
                X[k, 0] = x[i]
                X[k, 1] = 0.0
                X[k, 2] = y[i]
                X[k, 3] = 0.0
                for a_ in range(4):
                    for b_ in range(4):
                        P[k, a_, b_] = 0.0
                P[k, 0, 0] = r00
                P[k, 0, 2] = r01
                P[k, 2, 0] = r01
                P[k, 2, 2] = r11
                P[k, 1, 1] = sv0 * sv0
                P[k, 3, 3] = sv0 * sv0
                tl[k] = ti
                hl[k] = h[i]
                ht[k] = ti
                hd[k] = 0.0
                nu[k] = 1
                sid[k] = nxt
                out[i] = nxt
                nxt += 1
                na += 1
    return nxt, enc[:ne]


class Strands(NamedTuple):
    """Local tracks and their smoothed trajectories, the structure every later kernel reads.

    Per strand (S,): ``sptr`` (S + 1,) row offsets, channel ``ch``, ``kind``, first/last time ``t0, t1``,
    row count ``n``, ``addr`` (-1 none), ``code`` (>= 0 one code, -1 none, -2 several), input label
    ``lab`` (-1 none). Per strand row (N,), strand ``s`` being rows ``sptr[s]:sptr[s+1]`` sorted by time:
    global row ``srow``, time ``t``, measured position ``x, y`` and noise ``cov`` (N, 3), Mode C height
    ``h``, code ``rcode``; smoothed position ``ox, oy``, velocity ``ovx, ovy`` and their covariances
    ``op``, ``ov`` (N, 3), ``[xx, xy, yy]``.
    """

    srow: np.ndarray
    sptr: np.ndarray
    ch: np.ndarray
    kind: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    n: np.ndarray
    addr: np.ndarray
    code: np.ndarray
    lab: np.ndarray
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    cov: np.ndarray
    h: np.ndarray
    rcode: np.ndarray
    ox: np.ndarray
    oy: np.ndarray
    ovx: np.ndarray
    ovy: np.ndarray
    op: np.ndarray
    ov: np.ndarray

    @property
    def size(self) -> int:
        """Number of strands S."""
        return int(self.ch.shape[0])


def track_ids(
    rows: Rows, free: np.ndarray, options: AssociationOptions, cha: ChannelArrays
) -> tuple[np.ndarray, np.ndarray]:
    """Local track id of every row (-1: none): the tracker's ids for the unlabelled secondary rows
    (single-row tracks dropped, their rows are gated one by one later; encounters cut out,
    :func:`cut_at_encounters`), then one id per (label, channel) for the labelled rows. Returns the ids
    and the mask of the encounter rows."""
    n = rows.n
    secondary = rows.ok & ~rows.needs_h & (rows.kind != KIND_PSR)
    idx = np.flatnonzero(free & secondary)
    ident = np.where(rows.addr >= 0, rows.addr, np.where(rows.code >= 0, (1 << 24) + rows.code, (1 << 24) + 4096))
    gkey = rows.ch * (1 << 25) + ident
    order = idx[np.lexsort((rows.t[idx], gkey[idx]))]
    gs = gkey[order]
    gstart = np.flatnonzero(np.r_[True, gs[1:] != gs[:-1]]) if order.size else np.zeros(0, dtype=np.int64)
    gstart = np.r_[gstart, order.size].astype(np.int64)
    tr = TrackRows(
        t=rows.t,
        x=rows.x,
        y=rows.y,
        h=rows.h,
        cov=rows.cov,
        revisit=cha.rev[rows.ch],
        max_gap=np.maximum(3.5 * cha.period[rows.ch], options.max_extrapolation_s),
        recent=np.maximum(1.5 * cha.period[rows.ch], 3.0),
    )
    sid = np.full(n, -1, dtype=np.int64)
    n_local = 0
    enc = np.zeros(0, dtype=np.int64)
    if order.size:
        n_local, enc = track_groups(order.astype(np.int64), gstart, tr, tracker_model(options), sid)
    zone = np.zeros(n, dtype=bool)
    if enc.size:
        n_local, zone = cut_at_encounters(rows, sid, enc, n_local, cha, options)
    counts = np.bincount(sid[sid >= 0], minlength=n_local)
    if counts.size:  # single-row local tracks carry no kinematics: released
        sid[(sid >= 0) & (counts[np.maximum(sid, 0)] == 1)] = -1
    lab_rows = np.flatnonzero((rows.lab >= 0) & secondary)
    if lab_rows.size:
        lk = rows.lab[lab_rows] * len(rows.channels) + rows.ch[lab_rows]
        _, linv = np.unique(lk, return_inverse=True)
        sid[lab_rows] = n_local + linv
    return sid, zone


ENCOUNTER_RADIUS_M = 3000.0
"""Distance from an ambiguous encounter within which every same-code local track is cut (:func:`cut_at_encounters`)."""


def cut_at_encounters(
    rows: Rows, sid: np.ndarray, enc: np.ndarray, n_local: int, cha: ChannelArrays, options: AssociationOptions
) -> tuple[int, np.ndarray]:
    """Take encounters out of every same-code local track (module docstring).

    An encounter found by one sensor's tracker at row ``e`` (two same-code aircraft too close to tell
    apart) marks the local tracks of that code, in every sensor, with a row within half a scan (at least
    3 s) of ``t_e``, within ``ENCOUNTER_RADIUS_M`` of its position and ``height_gate_m`` of its height.
    Their rows within the longest rotation period of any encounter time form the encounter zone: they
    leave the tracks (``sid = -1``) and are reported ``ambiguous``; the rows before and after each zone
    become separate tracks, so that nothing bridges two aircraft. Address groups are never cut (an
    address names one aircraft). In place on ``sid``; returns the new number of ids and the zone mask.
    """
    zone = np.zeros(rows.n, dtype=bool)
    code_rows = np.flatnonzero((sid >= 0) & (rows.addr < 0) & (rows.code >= 0))
    if code_rows.size == 0:
        return n_local, zone
    order = code_rows[np.lexsort((rows.t[code_rows], rows.code[code_rows]))]
    t_ref = float(rows.t[order].min())
    w = max(0.5 * float(cha.period.max()), 3.0)
    span = float(rows.t[order].max()) - t_ref + 4.0 * w + 1.0
    keys = rows.code[order].astype(np.float64) * span + (rows.t[order] - t_ref)
    cut_times: dict[int, list[float]] = defaultdict(list)
    for i in enc.tolist():
        if rows.addr[i] >= 0 or rows.code[i] < 0:
            continue
        k0 = rows.code[i] * span + (rows.t[i] - t_ref)
        lo, hi = np.searchsorted(keys, k0 - w), np.searchsorted(keys, k0 + w)
        near = order[lo:hi]
        d = np.hypot(rows.x[near] - rows.x[i], rows.y[near] - rows.y[i])
        dh = np.abs(rows.h[near] - rows.h[i])
        near = near[(d <= ENCOUNTER_RADIUS_M) & ~(dh > options.height_gate_m)]
        for s in np.unique(sid[near]).tolist():
            cut_times[s].append(float(rows.t[i]))
    if not cut_times:
        return n_local, zone
    half = float(cha.period.max())
    affected = np.flatnonzero(np.isin(sid, np.array(list(cut_times))))
    affected = affected[np.lexsort((rows.t[affected], sid[affected]))]
    bounds = np.flatnonzero(np.r_[True, sid[affected][1:] != sid[affected][:-1], True])
    for g0, g1 in zip(bounds[:-1], bounds[1:]):
        rr = affected[g0:g1]
        times = np.unique(cut_times[int(sid[rr[0]])])
        tt = rows.t[rr]
        j = np.clip(np.searchsorted(times, tt), 1, times.size) - 1
        near_t = np.minimum(np.abs(tt - times[j]), np.abs(tt - times[np.minimum(j + 1, times.size - 1)]))
        z = near_t <= half
        zone[rr[z]] = True
        sid[rr[z]] = -1
        piece = np.cumsum(np.r_[0, np.diff(z.astype(np.int64)) == -1])  # a new piece after each zone
        for k in range(1, int(piece.max()) + 1):
            sel = (piece == k) & ~z
            if sel.any():
                sid[rr[sel]] = n_local
                n_local += 1
    return n_local, zone


def strands_from_ids(rows: Rows, sid: np.ndarray, options: AssociationOptions) -> Strands:
    """Strands of the rows with ``sid >= 0`` (ids compacted, rows sorted by time), smoothed."""
    have = np.flatnonzero(sid >= 0)
    _, compact = np.unique(sid[have], return_inverse=True)
    order = np.lexsort((rows.t[have], compact))
    srow = have[order]
    sc = compact[order]
    S = int(sc[-1]) + 1 if sc.size else 0
    sptr = np.r_[0, np.cumsum(np.bincount(sc, minlength=S))].astype(np.int64)
    first = sptr[:-1]
    last = sptr[1:] - 1
    t = rows.t[srow]
    code_r = rows.code[srow]
    if S:
        cmin = np.minimum.reduceat(np.where(code_r >= 0, code_r, 1 << 30), first)
        cmax = np.maximum.reduceat(code_r, first)
        s_code = np.where(cmax < 0, -1, np.where(cmin == cmax, cmin, -2)).astype(np.int64)
        s_addr = np.maximum.reduceat(rows.addr[srow], first).astype(np.int64)
        s_lab = np.maximum.reduceat(rows.lab[srow], first).astype(np.int64)
        s_ch, s_kind, t0, t1 = rows.ch[srow[first]], rows.kind[srow[first]], t[first], t[last]
    else:
        s_code = s_addr = s_lab = s_ch = s_kind = np.zeros(0, dtype=np.int64)
        t0 = t1 = np.zeros(0)
    st = Strands(
        srow=srow,
        sptr=sptr,
        ch=s_ch,
        kind=s_kind,
        t0=t0,
        t1=t1,
        n=np.diff(sptr),
        addr=s_addr,
        code=s_code,
        lab=s_lab,
        t=t,
        x=rows.x[srow],
        y=rows.y[srow],
        cov=np.ascontiguousarray(rows.cov[srow]),
        h=rows.h[srow],
        rcode=code_r,
        ox=np.empty(srow.size),
        oy=np.empty(srow.size),
        ovx=np.empty(srow.size),
        ovy=np.empty(srow.size),
        op=np.empty((srow.size, 3)),
        ov=np.empty((srow.size, 3)),
    )
    if S:
        smooth_strands(st, 3, float(options.smoother_process_noise), 300.0, 20.0)
    return st

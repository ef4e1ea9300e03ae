"""Step 2: the link test of two strands of different sensors (can they be one aircraft?).

Candidate pairs come from the search grid (:mod:`estimator.association.grid`), restricted to strands of
different channels overlapping in time (up to ``max_extrapolation_s``) and of compatible identity
(:func:`pair_identity`: class 0 same ICAO address, 1 an address against a strand without one whose code
it squawks, 2 equal Mode 3/A codes, 3 kinematics only, a side without code; different addresses or two
input labels are never tested).

For two strands that overlap in time, the rows ``z_k`` of the sparser one (fewer rows per second) are
compared with the other's trajectory (:func:`row_test`): ``d_k = z_k - x(t_k)``,
``S_k = R_k + P(t_k) + B_1 + B_2 + (s_t1^2 + s_t2^2) v v^T``, where ``R_k`` is the row's noise (the
``sensors.json`` prior times ``noise_scale``), ``B`` the bias tolerance of each sensor at that position
(:func:`estimator.association.trajectory.bias_tolerance`: radar range and azimuth bias along the radial
and cross-radial directions, WAM ``wam_bias_m``, ADS-B none) and ``s_t`` the time-bias tolerance (radar
time bias, ADS-B latency, WAM time bias) acting along the velocity ``v``. Each tolerance is a zero-mean
Gaussian whose ``bias_bound_sigmas`` sigma (2 by default) is the declared bound: biases up to ~200 m,
0.2 deg and 1 s pass. A row is inside the gate when ``d_k^T S_k^-1 d_k <= g = chi2_2(1 - p_gate)`` (and
both Mode C heights, if present, agree to ``height_gate_m``).

At most ``max_link_points`` rows, evenly spread over the overlap, are compared (:func:`pair_tests`). A
pair *passes* when at least ``link_min_points`` rows were compared and a fraction ``>= link_min_fraction``
of them lies inside the gate (a correct pair fails a row with probability ``p_gate`` plus manoeuvre
outliers); it *conflicts* (cannot be one aircraft) when at least three rows were compared and fewer than
``cannot_link_fraction`` lie inside. The pair's score is the mean of ``min(d_k^2, g)``.

The kernels read the strands (:class:`~estimator.association.tracks.Strands`), the channels
(:class:`~estimator.association.rows.ChannelArrays`) and the gate constants
(:class:`~estimator.association.trajectory.GateModel`) as three structures; the results of all pairs are
collected in :class:`Links`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from estimator.association.grid import Grid, candidate_pairs, strand_occupancy
from estimator.association.options import AssociationOptions
from estimator.association.rows import ChannelArrays
from estimator.association.tracks import Strands
from estimator.association.trajectory import bias_tolerance, gate_model, search_sorted, trajectory_at

__all__ = [
    "row_test",
    "overlap_rows",
    "pair_tests",
    "pair_profiles",
    "strand_has_code",
    "pair_identity",
    "Links",
    "link_tests",
]


@njit(cache=True)
def row_test(j, a, b, st, cha, gm, res, ba, bb):
    """Row ``j`` (strand-row index) of strand ``a`` against the trajectory of strand ``b`` of ``st``
    (:class:`~estimator.association.tracks.Strands`; channels ``cha``, :class:`ChannelArrays`; ``gm``,
    :class:`GateModel`): -1 not covered, else ``d^2 = d^T S^-1 d`` with
    ``S = R_j + P_b(t_j) + B_a + B_b + (s_ta^2 + s_tb^2) v v^T``, or ``+inf`` when both heights are known
    and differ by more than ``hgate``. ``res`` (8,), ``ba``, ``bb`` (3,) are scratch."""
    if not trajectory_at(
        b, st.t[j], st.sptr, st.t, st.ox, st.oy, st.ovx, st.ovy, st.op, st.ov, st.h, gm.ext, gm.qi, gm.amax, res
    ):
        return -1.0
    rx, ry, rcov, rh = st.x, st.y, st.cov, st.h
    ca = st.ch[a]
    cb = st.ch[b]
    st2 = cha.st[ca] * cha.st[ca] + cha.st[cb] * cha.st[cb]
    bias_tolerance(cha.kind[ca], cha.sx[ca], cha.sy[ca], cha.sr[ca], cha.sa[ca], cha.sp[ca], rx[j], ry[j], ba)
    bias_tolerance(cha.kind[cb], cha.sx[cb], cha.sy[cb], cha.sr[cb], cha.sa[cb], cha.sp[cb], res[0], res[1], bb)
    vx = res[2]
    vy = res[3]
    s00 = rcov[j, 0] + res[4] + ba[0] + bb[0] + st2 * vx * vx
    s01 = rcov[j, 1] + res[5] + ba[1] + bb[1] + st2 * vx * vy
    s11 = rcov[j, 2] + res[6] + ba[2] + bb[2] + st2 * vy * vy
    det = s00 * s11 - s01 * s01
    if det <= 0.0:
        return -1.0
    if not np.isnan(rh[j]) and not np.isnan(res[7]) and abs(rh[j] - res[7]) > gm.hgate:
        return np.inf
    dx = rx[j] - res[0]
    dy = ry[j] - res[1]
    return (s11 * dx * dx - 2.0 * s01 * dx * dy + s00 * dy * dy) / det


@njit(cache=True)
def overlap_rows(a, b, st, ext):
    """Rows ``[i0, i1)`` of strand ``a`` within the span of strand ``b`` widened by ``ext``."""
    sptr, t = st.sptr, st.t
    lo = sptr[a]
    hi = sptr[a + 1]
    i0 = search_sorted(t, t[sptr[b]] - ext, lo, hi)
    i1 = search_sorted(t, t[sptr[b + 1] - 1] + ext + 1e-9, lo, hi)
    return i0, i1


@njit(cache=True)
def pair_tests(pa, pb, st, cha, gm, max_points):
    """Rows of strand ``pa[p]`` against the trajectory of strand ``pb[p]`` (module docstring), pairs (P,).

    Returns ``(n, inside, score)`` (P,): rows compared (at most ``max_points``, evenly spread over the
    overlap), rows inside the gate (:func:`row_test` ``<= g2``), and the sum of ``min(d^2, g2)`` (``g2`` for
    a row outside).
    """
    g2 = gm.g2
    P = pa.shape[0]
    out_n = np.zeros(P, dtype=np.int64)
    out_in = np.zeros(P, dtype=np.int64)
    out_score = np.zeros(P)
    res = np.zeros(8)
    ba = np.zeros(3)
    bb = np.zeros(3)
    for p in range(P):
        a = pa[p]
        b = pb[p]
        i0, i1 = overlap_rows(a, b, st, gm.ext)
        m = i1 - i0
        if m <= 0:
            continue
        stride = (m + max_points - 1) // max_points
        n = 0
        nin = 0
        sc = 0.0
        for j in range(i0, i1, stride):
            d2 = row_test(j, a, b, st, cha, gm, res, ba, bb)
            if d2 < 0.0:
                continue
            n += 1
            if d2 <= g2:
                nin += 1
                sc += d2
            else:
                sc += g2
        out_n[p] = n
        out_in[p] = nin
        out_score[p] = sc
    return out_n, out_in, out_score


@njit(cache=True)
def pair_profiles(pa, pb, st, cha, gm):
    """Every overlapping row of strand ``pa[p]`` against strand ``pb[p]``: ``(ptr (P+1,), row (N,), flag (N,))``
    with flag 1 inside the gate, 0 outside, -1 not covered; pair p's rows are ``ptr[p]:ptr[p+1]``."""
    P = pa.shape[0]
    ptr = np.zeros(P + 1, dtype=np.int64)
    for p in range(P):
        i0, i1 = overlap_rows(pa[p], pb[p], st, gm.ext)
        ptr[p + 1] = ptr[p] + max(i1 - i0, 0)
    row = np.empty(ptr[P], dtype=np.int64)
    flag = np.empty(ptr[P], dtype=np.int8)
    res = np.zeros(8)
    ba = np.zeros(3)
    bb = np.zeros(3)
    for p in range(P):
        i0, i1 = overlap_rows(pa[p], pb[p], st, gm.ext)
        k = ptr[p]
        for j in range(i0, i1):
            d2 = row_test(j, pa[p], pb[p], st, cha, gm, res, ba, bb)
            row[k] = j
            flag[k] = -1 if d2 < 0.0 else (1 if d2 <= gm.g2 else 0)
            k += 1
    return ptr, row, flag


@njit(cache=True)
def strand_has_code(s, code, t0, t1, sptr, t, s_code, scode):
    """Whether strand ``s`` has no code information in ``[t0, t1]`` or squawks ``code`` there. Arrays of
    :class:`~estimator.association.tracks.Strands`: ``sptr``, ``t``, ``s_code`` = ``code`` (S,), ``scode`` =
    ``rcode`` (N,) (called per pair: arrays rather than the named tuple)."""
    if s_code[s] >= 0:
        return s_code[s] == code
    if s_code[s] == -1:
        return True
    lo = sptr[s]
    hi = sptr[s + 1]
    i0 = search_sorted(t, t0, lo, hi)
    seen = False
    for j in range(i0, hi):
        if t[j] > t1:
            break
        if scode[j] >= 0:
            seen = True
            if scode[j] == code:
                return True
    return not seen


@njit(cache=True)
def pair_identity(pa, pb, st, margin):
    """Identity class of each strand pair (P,): -1 incompatible/skip, 0 same address, 1 address vs no
    address (code compatible within the overlap widened by ``margin`` s), 2 equal codes, 3 kinematic only
    (a side without code)."""
    s_addr, s_code, s_lab, s_t0, s_t1 = st.addr, st.code, st.lab, st.t0, st.t1
    sptr, t, scode = st.sptr, st.t, st.rcode
    n = pa.shape[0]
    out = np.empty(n, dtype=np.int64)
    for p in range(n):
        a = pa[p]
        b = pb[p]
        if s_lab[a] >= 0 and s_lab[b] >= 0:
            out[p] = -1
            continue
        if s_addr[a] >= 0 and s_addr[b] >= 0:
            out[p] = 0 if s_addr[a] == s_addr[b] else -1
            continue
        t0 = max(s_t0[a], s_t0[b]) - margin
        t1 = min(s_t1[a], s_t1[b]) + margin
        if s_addr[a] >= 0 or s_addr[b] >= 0:
            w = a if s_addr[a] >= 0 else b
            o = b if w == a else a
            if s_code[o] >= 0 and not strand_has_code(w, s_code[o], t0, t1, sptr, t, s_code, scode):
                out[p] = -1
            elif s_code[o] == -2:
                out[p] = -1 if s_lab[o] < 0 else 1
            else:
                out[p] = 1
            continue
        ca = s_code[a]
        cb = s_code[b]
        if ca >= 0 and cb >= 0:
            out[p] = 2 if ca == cb else -1
        elif ca == -1 or cb == -1:
            out[p] = 3
        else:
            # a labelled strand with several codes against a code strand
            w = a if ca == -2 else b
            o = b if w == a else a
            if s_code[o] >= 0 and not strand_has_code(w, s_code[o], t0, t1, sptr, t, s_code, scode):
                out[p] = -1
            else:
                out[p] = 2
    return out


@dataclass(frozen=True)
class Links:
    """Tested strand pairs (P,): strands ``a < b``, identity class, rows side, compared rows, rows inside,
    score; and the grid occupancy of the strands."""

    okey: np.ndarray
    ostr: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    cls: np.ndarray
    ra: np.ndarray
    rb: np.ndarray
    n: np.ndarray
    inside: np.ndarray
    score: np.ndarray
    passes: np.ndarray
    """``n >= link_min_points`` and ``inside >= link_min_fraction n``."""
    conflicts: np.ndarray
    """``n >= 3`` and ``inside < cannot_link_fraction n``: never one aircraft."""
    mean: np.ndarray
    """``score / max(n, 1)``."""


def link_tests(st: Strands, cha: ChannelArrays, grid: Grid, options: AssociationOptions) -> Links:
    """Candidate pairs from the grid, their identity class, and the link test of each compatible pair."""
    S = st.size
    ext = options.max_extrapolation_s
    okey, ostr = strand_occupancy(st, grid)
    pa, pb = candidate_pairs(okey, ostr, grid, max(S, 1))
    keep = (st.ch[pa] != st.ch[pb]) & (np.minimum(st.t1[pa], st.t1[pb]) - np.maximum(st.t0[pa], st.t0[pb]) >= -ext)
    pa, pb = pa[keep], pb[keep]
    cls = pair_identity(pa, pb, st, 60.0)
    keep = cls >= 0
    pa, pb, cls = pa[keep], pb[keep], cls[keep]
    rate = st.n / np.maximum(st.t1 - st.t0, 1.0)
    swap = rate[pb] < rate[pa]
    ra, rb = np.where(swap, pb, pa), np.where(swap, pa, pb)
    pn, pin, psc = pair_tests(ra, rb, st, cha, gate_model(options), options.max_link_points)
    return Links(
        okey=okey,
        ostr=ostr,
        pa=pa,
        pb=pb,
        cls=cls,
        ra=ra,
        rb=rb,
        n=pn,
        inside=pin,
        score=psc,
        passes=(pn >= options.link_min_points) & (pin >= options.link_min_fraction * pn),
        conflicts=(pn >= 3) & (pin < options.cannot_link_fraction * pn),
        mean=psc / np.maximum(pn, 1),
    )

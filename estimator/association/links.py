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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from estimator.association.grid import Grid, candidate_pairs, strand_occupancy
from estimator.association.options import AssociationOptions
from estimator.association.tracks import Strands
from estimator.association.trajectory import bias_tolerance, eval_trajectory, search_sorted

__all__ = ["row_test", "overlap_rows", "pair_tests", "pair_profiles", "strand_has_code", "pair_identity", "Links",
           "link_tests"]


@njit(cache=True)
def row_test(j, a, b, sptr, st, rx, ry, rcov, rh, s_ch, ch_kind, ch_sx, ch_sy, ch_sr, ch_sa, ch_sp, ch_st,
             ox, oy, ovx, ovy, op, ov, ext, qi, amax, g2, hgate, res, ba, bb):
    """Row ``j`` of strand ``a`` against the trajectory of strand ``b``: -1 not covered, else
    ``d^2 = d^T S^-1 d`` with ``S = R_j + P_b(t_j) + B_a + B_b + (s_ta^2 + s_tb^2) v v^T``, or ``+inf`` when
    both heights are known and differ by more than ``hgate``."""
    if not eval_trajectory(b, st[j], sptr, st, ox, oy, ovx, ovy, op, ov, rh, ext, qi, amax, res):
        return -1.0
    ca = s_ch[a]
    cb = s_ch[b]
    st2 = ch_st[ca] * ch_st[ca] + ch_st[cb] * ch_st[cb]
    bias_tolerance(ch_kind[ca], ch_sx[ca], ch_sy[ca], ch_sr[ca], ch_sa[ca], ch_sp[ca], rx[j], ry[j], ba)
    bias_tolerance(ch_kind[cb], ch_sx[cb], ch_sy[cb], ch_sr[cb], ch_sa[cb], ch_sp[cb], res[0], res[1], bb)
    vx = res[2]
    vy = res[3]
    s00 = rcov[j, 0] + res[4] + ba[0] + bb[0] + st2 * vx * vx
    s01 = rcov[j, 1] + res[5] + ba[1] + bb[1] + st2 * vx * vy
    s11 = rcov[j, 2] + res[6] + ba[2] + bb[2] + st2 * vy * vy
    det = s00 * s11 - s01 * s01
    if det <= 0.0:
        return -1.0
    if not np.isnan(rh[j]) and not np.isnan(res[7]) and abs(rh[j] - res[7]) > hgate:
        return np.inf
    dx = rx[j] - res[0]
    dy = ry[j] - res[1]
    return (s11 * dx * dx - 2.0 * s01 * dx * dy + s00 * dy * dy) / det


@njit(cache=True)
def overlap_rows(a, b, sptr, st, ext):
    """Rows ``[i0, i1)`` of strand ``a`` within the span of strand ``b`` widened by ``ext``."""
    lo = sptr[a]
    hi = sptr[a + 1]
    i0 = search_sorted(st, st[sptr[b]] - ext, lo, hi)
    i1 = search_sorted(st, st[sptr[b + 1] - 1] + ext + 1e-9, lo, hi)
    return i0, i1


@njit(cache=True)
def pair_tests(pa, pb, sptr, st, rx, ry, rcov, rh, s_ch, ch_kind, ch_sx, ch_sy, ch_sr, ch_sa, ch_sp, ch_st,
               ox, oy, ovx, ovy, op, ov, ext, qi, amax, g2, hgate, max_points, out_n, out_in, out_score):
    """Rows of strand ``pa[p]`` against the trajectory of strand ``pb[p]`` (module docstring).

    For each pair: ``out_n`` rows compared (at most ``max_points``, evenly spread over the overlap),
    ``out_in`` inside the gate (:func:`row_test` ``<= g2``), ``out_score`` = sum of ``min(d^2, g2)``
    (``g2`` for a row outside).
    """
    res = np.zeros(8)
    ba = np.zeros(3)
    bb = np.zeros(3)
    for p in range(pa.shape[0]):
        a = pa[p]
        b = pb[p]
        out_n[p] = 0
        out_in[p] = 0
        out_score[p] = 0.0
        i0, i1 = overlap_rows(a, b, sptr, st, ext)
        m = i1 - i0
        if m <= 0:
            continue
        stride = (m + max_points - 1) // max_points
        n = 0
        nin = 0
        sc = 0.0
        for j in range(i0, i1, stride):
            d2 = row_test(j, a, b, sptr, st, rx, ry, rcov, rh, s_ch, ch_kind, ch_sx, ch_sy, ch_sr, ch_sa, ch_sp,
                          ch_st, ox, oy, ovx, ovy, op, ov, ext, qi, amax, g2, hgate, res, ba, bb)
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


@njit(cache=True)
def pair_profiles(pa, pb, sptr, st, rx, ry, rcov, rh, s_ch, ch_kind, ch_sx, ch_sy, ch_sr, ch_sa, ch_sp, ch_st,
                  ox, oy, ovx, ovy, op, ov, ext, qi, amax, g2, hgate):
    """Every overlapping row of strand ``pa[p]`` against strand ``pb[p]``: ``(ptr (P+1,), row (N,), flag (N,))``
    with flag 1 inside the gate, 0 outside, -1 not covered; pair p's rows are ``ptr[p]:ptr[p+1]``."""
    P = pa.shape[0]
    ptr = np.zeros(P + 1, dtype=np.int64)
    for p in range(P):
        i0, i1 = overlap_rows(pa[p], pb[p], sptr, st, ext)
        ptr[p + 1] = ptr[p] + max(i1 - i0, 0)
    row = np.empty(ptr[P], dtype=np.int64)
    flag = np.empty(ptr[P], dtype=np.int8)
    res = np.zeros(8)
    ba = np.zeros(3)
    bb = np.zeros(3)
    for p in range(P):
        i0, i1 = overlap_rows(pa[p], pb[p], sptr, st, ext)
        k = ptr[p]
        for j in range(i0, i1):
            d2 = row_test(j, pa[p], pb[p], sptr, st, rx, ry, rcov, rh, s_ch, ch_kind, ch_sx, ch_sy, ch_sr, ch_sa,
                          ch_sp, ch_st, ox, oy, ovx, ovy, op, ov, ext, qi, amax, g2, hgate, res, ba, bb)
            row[k] = j
            flag[k] = -1 if d2 < 0.0 else (1 if d2 <= g2 else 0)
            k += 1
    return ptr, row, flag


@njit(cache=True)
def strand_has_code(s, code, t0, t1, sptr, st, s_code, scode):
    """Whether strand ``s`` has no code information in ``[t0, t1]`` or squawks ``code`` there."""
    if s_code[s] >= 0:
        return s_code[s] == code
    if s_code[s] == -1:
        return True
    lo = sptr[s]
    hi = sptr[s + 1]
    i0 = search_sorted(st, t0, lo, hi)
    seen = False
    for j in range(i0, hi):
        if st[j] > t1:
            break
        if scode[j] >= 0:
            seen = True
            if scode[j] == code:
                return True
    return not seen


@njit(cache=True)
def pair_identity(pa, pb, s_addr, s_code, s_lab, s_t0, s_t1, sptr, st, scode, margin):
    """Identity class of each strand pair: -1 incompatible/skip, 0 same address, 1 address vs no address
    (code compatible), 2 equal codes, 3 kinematic only (a side without code)."""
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
            if s_code[o] >= 0 and not strand_has_code(w, s_code[o], t0, t1, sptr, st, s_code, scode):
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
            if s_code[o] >= 0 and not strand_has_code(w, s_code[o], t0, t1, sptr, st, s_code, scode):
                out[p] = -1
            else:
                out[p] = 2
    return out


def kernel_args(st: Strands, cha: dict, options: AssociationOptions) -> tuple:
    """Common arguments of :func:`pair_tests` / :func:`pair_profiles` after the pair arrays."""
    return (st.sptr, st.t, st.x, st.y, st.cov, st.h, st.ch, cha["kind"], cha["sx"], cha["sy"], cha["sr"], cha["sa"],
            cha["sp"], cha["st"], st.ox, st.oy, st.ovx, st.ovy, st.op, st.ov, options.max_extrapolation_s,
            options.interpolation_process_noise, options.max_acceleration_mps2, options.gate, options.height_gate_m)


@dataclass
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


def link_tests(st: Strands, cha: dict, grid: "Grid", options: AssociationOptions) -> Links:
    """Candidate pairs from the grid, their identity class, and the link test of each compatible pair."""
    S = st.size
    ext = options.max_extrapolation_s
    okey, ostr = strand_occupancy(st, grid)
    pa, pb = candidate_pairs(okey, ostr, grid, max(S, 1))
    keep = (st.ch[pa] != st.ch[pb]) & (np.minimum(st.t1[pa], st.t1[pb]) - np.maximum(st.t0[pa], st.t0[pb]) >= -ext)
    pa, pb = pa[keep], pb[keep]
    cls = pair_identity(pa, pb, st.addr, st.code, st.lab, st.t0, st.t1, st.sptr, st.t, st.rcode, 60.0)
    keep = cls >= 0
    pa, pb, cls = pa[keep], pb[keep], cls[keep]
    rate = st.n / np.maximum(st.t1 - st.t0, 1.0)
    swap = rate[pb] < rate[pa]
    ra, rb = np.where(swap, pb, pa), np.where(swap, pa, pb)
    pn = np.zeros(pa.size, dtype=np.int64)
    pin = np.zeros(pa.size, dtype=np.int64)
    psc = np.zeros(pa.size)
    args = kernel_args(st, cha, options)
    pair_tests(ra, rb, *args, options.max_link_points, pn, pin, psc)
    return Links(okey=okey, ostr=ostr, pa=pa, pb=pb, cls=cls, ra=ra, rb=rb, n=pn, inside=pin, score=psc,
                 passes=(pn >= options.link_min_points) & (pin >= options.link_min_fraction * pn),
                 conflicts=(pn >= 3) & (pin < options.cannot_link_fraction * pn), mean=psc / np.maximum(pn, 1))

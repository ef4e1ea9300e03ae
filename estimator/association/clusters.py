"""Step 2a-2d: strands joined into aircraft under constraints, in order of trust.

A union-find over strands (:class:`Clusters`) refuses any merge that would give one aircraft two strands
of one channel overlapping by more than half a scan (one aircraft gives one row per scan), two different
input labels or ICAO addresses, or a pair whose link test conflicts (:mod:`estimator.association.links`).

a. rows with an ICAO address (Mode S radar, ADS-B, WAM): strands of one address are joined when they pass,
   best mean score first, or, not overlapping, when the gap can be flown at ``max_speed_mps`` (plus 3 km),
   shortest gap first; strands of one input label are joined unconditionally
   (:func:`join_labels_and_addresses`). An address in two places at once therefore becomes two aircraft.
b. Mode 3/A strands (SSR, WAM without address) join the aircraft built in (a) (and the aircraft of rows
   labelled in the input) when their code is that aircraft's code at that time (from its Mode S/WAM
   replies; an aircraft without code information accepts any code) and the test aggregated over the
   aircraft's strands passes (summed compared rows ``n``, rows inside, score; no conflict). Several
   passing aircraft: the best is taken only if the difference of the two mean ``d^2``, times the smaller
   ``n``, reaches ``ambiguity_margin`` (a log-likelihood ratio of ``margin / 2``), else the strand is left
   out as ``ambiguous`` (:func:`join_codes_to_aircraft`).
c. remaining Mode 3/A strands (Mode A/C-only aircraft) are joined among themselves by passing pairs of
   equal code (strands without code by kinematics alone), best score first, with the same constraints
   (:func:`join_modeac`). Codes shared by many aircraft (7000, 2000, reuse) are separated by position,
   velocity and Mode C.
d. continuity: an aircraft that ends and one that starts within ``continuity_gap_s`` (a squawk change, a
   coverage gap) are joined when each one's end/start state, extrapolated to the other, is inside a
   ``chi2_2`` gate with the bias tolerances and a manoeuvre term, the cubic path joining them needs a
   plausible acceleration, heights agree, and the pairing is mutual and unique; two aircraft that met at
   an encounter are re-paired only when one pairing is clearly more likely (:func:`join_continuity`).

Aircraft with fewer than ``min_aircraft_rows`` rows or shorter than ``min_aircraft_duration_s`` are
dissolved (``too_short``; :func:`aircraft_of_strands`).
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from estimator.association.links import Links
from estimator.association.options import AssociationOptions
from estimator.association.rows import KIND_MODES, ChannelArrays
from estimator.association.tracks import Strands
from estimator.association.trajectory import bias_tolerance_np, eval_trajectories, gate_model

__all__ = [
    "Clusters",
    "join_labels_and_addresses",
    "join_codes_to_aircraft",
    "join_modeac",
    "join_continuity",
    "aircraft_of_strands",
]


class Clusters:
    """Union-find of strands; a merge is refused when the two clusters would hold two strands of one
    channel overlapping by more than half a scan (one aircraft gives one row per scan; an edge overlap
    of half a scan is left to a cut made one row off), two different input labels or addresses, or a
    pair that failed the link test."""

    def __init__(self, st: Strands, rev: np.ndarray, lk: Links | None = None):
        """Every strand alone; ``rev`` (channels,) half a scan per channel; the conflicting pairs of ``lk``
        can never be in one cluster."""
        self.parent = list(range(st.size))
        self.members: dict[int, list[int]] = {}
        self.cannot: dict[int, set[int]] = defaultdict(set)
        self.ch = st.ch.tolist()
        self.t0 = st.t0.tolist()
        self.t1 = st.t1.tolist()
        self.rev = rev.tolist()
        self.lab = {i: int(v) for i, v in enumerate(st.lab) if v >= 0}
        self.addr = {i: int(v) for i, v in enumerate(st.addr) if v >= 0}
        if lk is not None:
            for a, b in zip(lk.pa[lk.conflicts].tolist(), lk.pb[lk.conflicts].tolist()):
                self.cannot[a].add(b)
                self.cannot[b].add(a)

    def find(self, i: int) -> int:
        """Root of strand ``i`` (path compression)."""
        p = self.parent
        r = i
        while p[r] != r:
            r = p[r]
        while p[i] != r:
            p[i], i = r, p[i]
        return r

    def group(self, r: int) -> list[int]:
        """Strands of the cluster of root ``r``."""
        return self.members.get(r, [r])

    def conflict(self, ra: int, rb: int) -> bool:
        """Whether the clusters of roots ``ra`` and ``rb`` cannot be one aircraft (class docstring)."""
        la, lb = self.lab.get(ra, -1), self.lab.get(rb, -1)
        if la >= 0 and lb >= 0 and la != lb:
            return True
        aa, ab = self.addr.get(ra, -1), self.addr.get(rb, -1)
        if aa >= 0 and ab >= 0 and aa != ab:
            return True
        A, B = self.group(ra), self.group(rb)
        if len(A) > len(B):
            A, B = B, A
        bset = set(B)
        for i in A:
            if self.cannot.get(i) and not self.cannot[i].isdisjoint(bset):
                return True
            ci = self.ch[i]
            for j in B:
                if self.ch[j] == ci and min(self.t1[i], self.t1[j]) - max(self.t0[i], self.t0[j]) > self.rev[ci]:
                    return True
        return False

    def union(self, a: int, b: int, force: bool = False) -> bool:
        """Join the clusters of strands ``a`` and ``b`` unless they conflict (``force``: regardless);
        returns whether they are one cluster now."""
        ra, rb = self.find(a), self.find(b)
        if ra == rb:
            return True
        if not force and self.conflict(ra, rb):
            return False
        A, B = self.group(ra), self.group(rb)
        if len(A) < len(B):
            ra, rb, A, B = rb, ra, B, A
        self.parent[rb] = ra
        self.members[ra] = A + B
        self.members.pop(rb, None)
        if rb in self.lab and ra not in self.lab:
            self.lab[ra] = self.lab[rb]
        if rb in self.addr and ra not in self.addr:
            self.addr[ra] = self.addr[rb]
        return True

    def roots(self) -> np.ndarray:
        """Root of every strand (S,)."""
        return np.array([self.find(i) for i in range(len(self.parent))], dtype=np.int64)


def _agg(keys: np.ndarray, *values: np.ndarray):
    """Group ``values`` by ``keys`` (n,): distinct keys and per-key sums."""
    u, inv = np.unique(keys, return_inverse=True)
    return (u, *[np.bincount(inv, weights=v.astype(np.float64), minlength=u.size) for v in values])


def _d2(dx, dy, sxx, sxy, syy):
    """``d^T S^-1 d`` of 2-D residuals ``d = (dx, dy)`` and covariances ``[[sxx, sxy], [sxy, syy]]`` (n,);
    ``inf`` where ``S`` is not positive definite."""
    det = sxx * syy - sxy * sxy
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(det > 0, (syy * dx * dx - 2 * sxy * dx * dy + sxx * dy * dy) / det, np.inf)


def _last_finite(h: np.ndarray, lo: int, hi: int, from_end: bool) -> float:
    """Last (``from_end``) or first finite value of ``h[lo:hi]``; nan if none."""
    seg = h[lo:hi]
    f = np.flatnonzero(np.isfinite(seg))
    if f.size == 0:
        return math.nan
    return float(seg[f[-1]] if from_end else seg[f[0]])


def join_labels_and_addresses(st: Strands, lk: Links, uf: Clusters, options: AssociationOptions) -> None:
    """Step (a), in place on ``uf``: strands of one input label, passing pairs of one address (best mean
    score first), then same-address strands that do not overlap when the gap can be flown."""
    S = st.size
    pa, pb, cls, ppass, pmean = lk.pa, lk.pb, lk.cls, lk.passes, lk.mean
    if S:
        lab_idx = np.flatnonzero(st.lab >= 0)
        for lab in np.unique(st.lab[lab_idx]):
            mem = lab_idx[st.lab[lab_idx] == lab].tolist()
            for j in mem[1:]:
                uf.union(mem[0], j, force=True)
    sel = np.flatnonzero((cls == 0) & ppass)
    for p in sel[np.argsort(pmean[sel], kind="stable")].tolist():
        uf.union(int(pa[p]), int(pb[p]))
    # same address, not overlapping: joined when the gap can be flown
    addr_idx = np.flatnonzero(st.addr >= 0)
    weak = []
    if addr_idx.size:
        order = addr_idx[np.lexsort((st.t0[addr_idx], st.addr[addr_idx]))]
        bounds = np.flatnonzero(np.r_[True, st.addr[order][1:] != st.addr[order][:-1], True])
        end_x, end_y = st.ox[st.sptr[1:] - 1], st.oy[st.sptr[1:] - 1]
        beg_x, beg_y = st.ox[st.sptr[:-1]], st.oy[st.sptr[:-1]]
        for g0, g1 in zip(bounds[:-1], bounds[1:]):
            grp = order[g0:g1].tolist()
            if len(grp) < 2:
                continue
            for ii, i in enumerate(grp):
                for j in grp[ii + 1 :]:
                    a, b = (i, j) if st.t1[i] <= st.t0[j] else ((j, i) if st.t1[j] <= st.t0[i] else (None, None))
                    if a is None:
                        continue
                    gap = st.t0[b] - st.t1[a]
                    dist = math.hypot(beg_x[b] - end_x[a], beg_y[b] - end_y[a])
                    if dist <= options.max_speed_mps * gap + 3000.0:
                        weak.append((gap, a, b))
    for _, a, b in sorted(weak):
        uf.union(a, b)


def join_codes_to_aircraft(
    st: Strands, lk: Links, uf: Clusters, options: AssociationOptions
) -> tuple[np.ndarray, np.ndarray]:
    """Step (b), in place on ``uf``: each loose Mode 3/A strand joins the one anchored aircraft (address or
    input label) it passes against, aggregated over that aircraft's strands, if no other comes close.

    Returns ``(ambiguous (S,), anchored (S,))``: strands left out as ambiguous (two aircraft within
    ``ambiguity_margin``, or the join refused), and strands in an anchored aircraft before this step.
    """
    S = st.size
    pa, pb, pn, pin, psc, pcannot = lk.pa, lk.pb, lk.n, lk.inside, lk.score, lk.conflicts
    roots = uf.roots()
    anchored_root = np.zeros(S, dtype=bool)
    anchored_root[roots[(st.addr >= 0) | (st.lab >= 0)]] = True
    anchored = anchored_root[roots] if S else np.zeros(0, dtype=bool)
    loose = (st.addr < 0) & (st.lab < 0)
    ambiguous_strand = np.zeros(S, dtype=bool)
    a_is = loose[pa] & ~anchored[pa] & anchored[pb]
    b_is = loose[pb] & ~anchored[pb] & anchored[pa]
    selp = np.flatnonzero((a_is | b_is) & (pn > 0))
    if selp.size:
        s_side = np.where(a_is[selp], pa[selp], pb[selp])
        o_side = np.where(a_is[selp], pb[selp], pa[selp])
        key = s_side * S + roots[o_side]
        u, sn, sin_, ssc, scan = _agg(key, pn[selp], pin[selp], psc[selp], pcannot[selp])
        us, ur = u // S, u % S
        ok = (sn >= options.link_min_points) & (sin_ >= options.link_min_fraction * sn) & (scan == 0)
        mean = ssc / np.maximum(sn, 1)
        cand: dict[int, list[tuple[float, float, int]]] = defaultdict(list)
        for s, r, m_, n_ in zip(us[ok].tolist(), ur[ok].tolist(), mean[ok].tolist(), sn[ok].tolist()):
            cand[s].append((m_, n_, r))
        for s in sorted(cand, key=lambda s: -int(st.n[s])):
            c = sorted(cand[s])
            if len(c) >= 2 and (c[1][0] - c[0][0]) * min(c[0][1], c[1][1]) < options.ambiguity_margin:
                ambiguous_strand[s] = True
                continue
            if not uf.union(s, c[0][2]):
                ambiguous_strand[s] = True
    return ambiguous_strand, anchored


def join_modeac(st: Strands, lk: Links, uf: Clusters, anchored: np.ndarray, ambiguous_strand: np.ndarray) -> None:
    """Step (c), in place on ``uf``: loose strands still alone join by passing pairs of equal code (class 2)
    before kinematic-only pairs (class 3), best mean score first."""
    S = st.size
    pa, pb, cls = lk.pa, lk.pb, lk.cls
    loose = (st.addr < 0) & (st.lab < 0)
    roots = uf.roots()
    joined = np.zeros(S, dtype=bool)
    if S:
        sizes = np.bincount(roots, minlength=S)
        joined = sizes[roots] > 1
    free_s = loose & ~joined & ~ambiguous_strand & ~anchored
    both = free_s[pa] & free_s[pb] & lk.passes & ((cls == 2) | (cls == 3))
    sel = np.flatnonzero(both)
    for p in sel[np.lexsort((lk.mean[sel], cls[sel]))].tolist():
        uf.union(int(pa[p]), int(pb[p]))


def aircraft_of_strands(
    st: Strands, uf: Clusters, ambiguous_strand: np.ndarray, options: AssociationOptions
) -> tuple[np.ndarray, int, np.ndarray]:
    """Aircraft index of every strand after (a)-(d): ``(strand_cluster (S,), C, too_short (S,))``.

    An aircraft (a root of ``uf`` over its non-ambiguous strands) is kept when it holds an input label or
    at least ``min_aircraft_rows`` rows over at least ``min_aircraft_duration_s``; kept aircraft are
    numbered ``0..C-1`` in root order, others' strands get ``-1`` and ``too_short``.
    """
    S = st.size
    roots = uf.roots() if S else np.zeros(0, dtype=np.int64)
    valid_strand = ~ambiguous_strand
    if S:
        rr = np.where(valid_strand, roots, S)
        c_rows = np.bincount(rr, weights=st.n, minlength=S + 1)[:S]
        c_t0 = np.full(S + 1, np.inf)
        c_t1 = np.full(S + 1, -np.inf)
        np.minimum.at(c_t0, rr, st.t0)
        np.maximum.at(c_t1, rr, st.t1)
        c_lab = np.full(S + 1, -1, dtype=np.int64)
        np.maximum.at(c_lab, rr, st.lab)
        good_root = (c_lab[:S] >= 0) | (
            (c_rows >= options.min_aircraft_rows) & (c_t1[:S] - c_t0[:S] >= options.min_aircraft_duration_s)
        )
        strand_ok = valid_strand & good_root[roots]
        too_short_strand = valid_strand & ~good_root[roots]
    else:
        strand_ok = too_short_strand = np.zeros(0, dtype=bool)
    cl_roots, s_cl = np.unique(roots[strand_ok], return_inverse=True) if S else (np.zeros(0, np.int64), None)
    strand_cluster = np.full(S, -1, dtype=np.int64)
    strand_cluster[strand_ok] = s_cl
    return strand_cluster, int(cl_roots.size), too_short_strand


def join_continuity(
    st: Strands, uf: Clusters, cha: ChannelArrays, options: AssociationOptions, ambiguous_strand: np.ndarray
) -> None:
    """Join aircraft across a short gap (module docstring), in place on ``uf``.

    For an aircraft A ending at ``t_A`` and B starting at ``t_B`` (``-overlap <= D = t_B - t_A <=
    continuity_gap_s``, overlap = longest rotation period + 2 s):

    * position: A's smoothed end state extrapolated by ``D`` (for ``D <= 0``: A's trajectory at ``t_B``)
      must match B's start state, ``d^2 = (p_B - p_A - v_A D)^T S^-1 (...) <= g`` with ``S = P_A + D^2 P_vA
      + (a_max D^2 / 4)^2 I + P_B`` plus both sensors' bias tolerances and time-bias terms;
    * velocity: ``(v_B - v_A)^T (P_vA + P_vB + ((a_max |D| / 2)^2 + 25) I)^-1 (...) <= g``;
    * for a gap (``D > 1 s``) the cubic path joining the two states must be flyable: its end
      accelerations ``a_0 = (6 dp - D (4 v_A + 2 v_B)) / D^2`` and ``a_1 = -(6 dp - D (2 v_A + 4 v_B)) /
      D^2`` (``dp = p_B - p_A``) each satisfy ``a^T (C_a + (a_max / bias_bound_sigmas)^2 I)^-1 a <= g``,
      ``C_a`` propagated from the states' covariances and the bias tolerances;
    * heights within ``height_gate_m + vertical_rate_mps |D|``.

    Mutual, unique matches are joined. Two aircraft that ended and two that began at an encounter, with
    all four joins passing, are joined by the pairing whose summed cost (position ``d^2`` plus the
    cubic's end accelerations under ``typical_acceleration_mps2``) is lower by ``ambiguity_margin``;
    otherwise they stay apart.
    """
    S = st.size
    if S < 2:
        return
    roots = uf.roots()
    valid = ~ambiguous_strand
    idx = np.flatnonzero(valid)
    if idx.size < 2:
        return
    o = idx[np.lexsort((st.t0[idx], roots[idx]))]
    rr = roots[o]
    starts = np.flatnonzero(np.r_[True, rr[1:] != rr[:-1]])
    R = rr[starts]
    first = o[starts]
    o2 = idx[np.lexsort((-st.t1[idx], roots[idx]))]
    rr2 = roots[o2]
    last = o2[np.flatnonzero(np.r_[True, rr2[1:] != rr2[:-1]])]
    t_beg = st.t0[first]
    t_end = st.t1[last]
    has_addr = np.array([uf.addr.get(int(r), -1) >= 0 for r in R], dtype=bool)
    has_lab = np.array([uf.lab.get(int(r), -1) >= 0 for r in R], dtype=bool)
    radar_periods = cha.period[cha.kind <= KIND_MODES]
    overlap = (float(radar_periods.max()) if radar_periods.size else 1.0) + 2.0
    gap = options.continuity_gap_s
    ob = np.argsort(t_beg, kind="stable")
    lo = np.searchsorted(t_beg[ob], t_end - overlap, side="left")
    hi = np.searchsorted(t_beg[ob], t_end + gap, side="right")
    A_list, B_list = [], []
    for a in range(R.size):
        for kb in range(lo[a], hi[a]):
            b = ob[kb]
            if b == a or t_beg[b] <= t_beg[a] or t_end[b] <= t_end[a]:
                continue
            if (has_addr[a] and has_addr[b]) or (has_lab[a] and has_lab[b]):
                continue
            A_list.append(a)
            B_list.append(b)
    if not A_list:
        return
    A = np.array(A_list)
    B = np.array(B_list)
    ja = st.sptr[last[A] + 1] - 1
    jb = st.sptr[first[B]]
    D = st.t[jb] - st.t[ja]
    # A's state at its end, or (overlap, D <= 0) A's trajectory at B's start time
    pax, pay, vax, vay = st.ox[ja].copy(), st.oy[ja].copy(), st.ovx[ja].copy(), st.ovy[ja].copy()
    pxx, pxy, pyy = st.op[ja, 0].copy(), st.op[ja, 1].copy(), st.op[ja, 2].copy()
    ovl = D <= 0.0
    if ovl.any():
        ok_e, res = eval_trajectories(last[A][ovl], st.t[jb][ovl], st, gate_model(options))
        ii = np.flatnonzero(ovl)[ok_e]
        pax[ii], pay[ii], vax[ii], vay[ii] = res[ok_e, 0], res[ok_e, 1], res[ok_e, 2], res[ok_e, 3]
        pxx[ii], pxy[ii], pyy[ii] = res[ok_e, 4], res[ok_e, 5], res[ok_e, 6]
        Dx = np.where(ovl, 0.0, D)
    else:
        Dx = D
    px = pax + vax * Dx
    py = pay + vay * Dx
    man2 = (0.25 * options.max_acceleration_mps2 * Dx * Dx) ** 2
    ca, cb = st.ch[last[A]], st.ch[first[B]]
    bax, bay, bayy = bias_tolerance_np(
        cha.kind[ca], cha.sx[ca], cha.sy[ca], cha.sr[ca], cha.sa[ca], cha.sp[ca], st.ox[jb], st.oy[jb]
    )
    bbx, bby, bbyy = bias_tolerance_np(
        cha.kind[cb], cha.sx[cb], cha.sy[cb], cha.sr[cb], cha.sa[cb], cha.sp[cb], st.ox[jb], st.oy[jb]
    )
    bxx, bxy, byy = bax + bbx, bay + bby, bayy + bbyy
    st2 = cha.st[ca] ** 2 + cha.st[cb] ** 2
    sxx = pxx + Dx * Dx * st.ov[ja, 0] + man2 + st.op[jb, 0] + bxx + st2 * vax * vax
    sxy = pxy + Dx * Dx * st.ov[ja, 1] + st.op[jb, 1] + bxy + st2 * vax * vay
    syy = pyy + Dx * Dx * st.ov[ja, 2] + man2 + st.op[jb, 2] + byy + st2 * vay * vay
    g2 = options.gate
    d2p = _d2(st.ox[jb] - px, st.oy[jb] - py, sxx, sxy, syy)
    vm = (0.5 * options.max_acceleration_mps2 * np.abs(Dx)) ** 2 + 25.0
    d2v = _d2(
        st.ovx[jb] - vax,
        st.ovy[jb] - vay,
        st.ov[ja, 0] + st.ov[jb, 0] + vm,
        st.ov[ja, 1] + st.ov[jb, 1],
        st.ov[ja, 2] + st.ov[jb, 2] + vm,
    )
    # a gap: the cubic joining the two states needs end accelerations
    # a0 = (6 dp - 2 D (2 vA + vB)) / D^2, a1 = (-6 dp + 2 D (vA + 2 vB)) / D^2, within a_max (2 sigma)
    d2a = np.zeros(D.size)
    cost = np.zeros(D.size)  # -2 log-likelihood of the join under the typical acceleration (2x2 encounters)
    gapm = D > 1.0
    if gapm.any():
        Dg = D[gapm]
        dpx, dpy = (st.ox[jb] - pax)[gapm], (st.oy[jb] - pay)[gapm]
        vAx, vAy, vBx, vBy = vax[gapm], vay[gapm], st.ovx[jb][gapm], st.ovy[jb][gapm]
        sa2 = (options.max_acceleration_mps2 / options.bias_bound_sigmas) ** 2
        st2a = options.typical_acceleration_mps2**2
        pcx = pxx[gapm] + st.op[jb, 0][gapm] + bxx[gapm]
        pcxy = pxy[gapm] + st.op[jb, 1][gapm] + bxy[gapm]
        pcy = pyy[gapm] + st.op[jb, 2][gapm] + byy[gapm]
        for wa, wb, sgn in ((4.0, 2.0, 1.0), (2.0, 4.0, -1.0)):
            ax = sgn * (6.0 * dpx - Dg * (wa * vAx + wb * vBx)) / Dg**2
            ay = sgn * (6.0 * dpy - Dg * (wa * vAy + wb * vBy)) / Dg**2
            k4, kv_a, kv_b = 36.0 / Dg**4, (wa / Dg) ** 2, (wb / Dg) ** 2
            cxx = k4 * pcx + kv_a * st.ov[ja, 0][gapm] + kv_b * st.ov[jb, 0][gapm] + sa2
            cxy = k4 * pcxy + kv_a * st.ov[ja, 1][gapm] + kv_b * st.ov[jb, 1][gapm]
            cyy = k4 * pcy + kv_a * st.ov[ja, 2][gapm] + kv_b * st.ov[jb, 2][gapm] + sa2
            d2a[gapm] = np.maximum(d2a[gapm], _d2(ax, ay, cxx, cxy, cyy))
            cost[gapm] += _d2(ax, ay, cxx - sa2 + st2a, cxy, cyy - sa2 + st2a)
    ha = np.array([_last_finite(st.h, st.sptr[s], st.sptr[s + 1], True) for s in last[A]])
    hb = np.array([_last_finite(st.h, st.sptr[s], st.sptr[s + 1], False) for s in first[B]])
    h_ok = ~(np.isfinite(ha) & np.isfinite(hb)) | (
        np.abs(ha - hb) <= options.height_gate_m + options.vertical_rate_mps * np.abs(D)
    )
    ok = (d2p <= g2) & (d2v <= g2) & (d2a <= g2) & h_ok
    A, B, cost = A[ok], B[ok], (cost + d2p)[ok]
    na = np.bincount(A, minlength=R.size)
    nb = np.bincount(B, minlength=R.size)
    for a, b in zip(A.tolist(), B.tolist()):
        if na[a] == 1 and nb[b] == 1:
            uf.union(int(first[a]), int(first[b]))
    # two aircraft that met (same code, same height): two endings, two beginnings, all four joins possible;
    # take the pairing that is more likely by ambiguity_margin, else leave them apart
    succ: dict[int, dict[int, float]] = defaultdict(dict)
    pred: dict[int, set[int]] = defaultdict(set)
    for a, b, c in zip(A.tolist(), B.tolist(), cost.tolist()):
        succ[a][b] = c
        pred[b].add(a)
    done = set()
    for a1, bs in succ.items():
        if len(bs) != 2 or a1 in done:
            continue
        b1, b2 = sorted(bs)
        if pred[b1] != pred[b2] or len(pred[b1]) != 2:
            continue
        a2 = next(iter(pred[b1] - {a1}))
        if set(succ[a2]) != {b1, b2}:
            continue
        straight = succ[a1][b1] + succ[a2][b2]
        crossed = succ[a1][b2] + succ[a2][b1]
        done.update((a1, a2))
        if abs(straight - crossed) < options.ambiguity_margin:
            continue
        pairs = ((a1, b1), (a2, b2)) if straight < crossed else ((a1, b2), (a2, b1))
        for a, b in pairs:
            uf.union(int(first[a]), int(first[b]))

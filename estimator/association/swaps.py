"""Step 1, repaired from step 2: cutting Mode 3/A local tracks where the tracker swapped two aircraft.

Two same-code aircraft crossing at one height can make a local tracker follow the wrong one after the
crossing without an encounter being declared (the two costs differed by more than
``track_ambiguity_margin``, or the other track was not confirmed then). A swapped strand agrees with
another sensor's strand of one aircraft up to the swap and not after (or the reverse), so the evidence
is in the link tests of :mod:`estimator.association.links`.

For each partly passing pair (``0.15 <= inside / compared < link_min_fraction``, at least
``2 SPLIT_MIN_ROWS`` rows compared) with a code-only side, that side's rows are profiled against the
other's trajectory (:func:`estimator.association.links.pair_profiles`): a sequence ``f_k`` of 1 (inside
the gate) and 0 (outside). With ``c_k`` the cumulative sum, a step after row ``k`` explains
``c_k + (m - k) - (c_m - c_k)`` rows as ``1...1 0...0`` and ``(k - c_k) + (c_m - c_k)`` as
``0...0 1...1``; when the best step explains ``SPLIT_AGREEMENT m`` rows with at least ``SPLIT_MIN_ROWS``
on each side, the strand is cut halfway between the two rows at the step (:func:`split_swaps`), unless its
rows agree with another strand on both sides (then that partner is the swapped one).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from estimator.association.links import Links, pair_profiles
from estimator.association.options import AssociationOptions
from estimator.association.rows import ChannelArrays, Rows
from estimator.association.tracks import Strands
from estimator.association.trajectory import gate_model

__all__ = ["SPLIT_MIN_ROWS", "SPLIT_AGREEMENT", "split_swaps"]


SPLIT_MIN_ROWS = 4
"""Fewest rows on each side of a split of a local track (:func:`split_swaps`)."""
SPLIT_AGREEMENT = 0.9
"""Fraction of a profile that a single in-gate/out-of-gate step must explain for a split."""


def split_swaps(
    rows: Rows, st: Strands, lk: Links, sid: np.ndarray, cha: ChannelArrays, options: AssociationOptions
) -> np.ndarray | None:
    """Cut Mode 3/A local tracks where the tracker swapped two same-code aircraft (a crossing at one height).

    A swapped track agrees with another sensor's track of one aircraft up to the swap and not after (or
    the reverse). For every pair with a code-only strand that neither passes nor is cleanly rejected
    (``0.15 <= inside/compared < link_min_fraction``, at least ``2 SPLIT_MIN_ROWS`` rows compared), each
    side's rows are profiled against the other side's trajectory
    (:func:`~estimator.association.links.pair_profiles`); when one step ``1...1 0...0`` or ``0...0 1...1``
    explains ``SPLIT_AGREEMENT`` of the profile with at least ``SPLIT_MIN_ROWS`` rows on each side, the
    code-only strand is cut between the two rows at the step — unless its rows agree with another strand
    on both sides of the step (at least ``SPLIT_MIN_ROWS`` rows and a fraction ``link_min_fraction`` inside
    on each side): then the partner is the swapped one, not this strand. Returns the new local track ids
    (n,), or ``None`` if nothing is cut.
    """
    if lk.pa.size == 0:
        return None
    loose = (st.addr < 0) & (st.lab < 0)
    frac = lk.inside / np.maximum(lk.n, 1)
    part = (
        (lk.n >= 2 * SPLIT_MIN_ROWS)
        & (frac >= 0.15)
        & (frac < options.link_min_fraction)
        & (loose[lk.pa] | loose[lk.pb])
    )
    if not part.any():
        return None
    a = np.r_[lk.pa[part], lk.pb[part]]
    b = np.r_[lk.pb[part], lk.pa[part]]
    keep = loose[a]
    a, b = a[keep], b[keep]
    ptr, prow, flag = pair_profiles(a, b, st, cha, gate_model(options))
    cuts: dict[int, list[float]] = defaultdict(list)
    for p in range(a.size):
        f = flag[ptr[p] : ptr[p + 1]]
        r = prow[ptr[p] : ptr[p + 1]]
        cov = f >= 0
        f, r = f[cov].astype(np.int64), r[cov]
        m = f.size
        if m < 2 * SPLIT_MIN_ROWS:
            continue
        c = np.r_[0, np.cumsum(f)]
        k = np.arange(SPLIT_MIN_ROWS, m - SPLIT_MIN_ROWS + 1)
        in_out = c[k] + (m - k) - (c[m] - c[k])
        out_in = (k - c[k]) + (c[m] - c[k])
        best = np.maximum(in_out, out_in)
        i = int(np.argmax(best))
        if best[i] >= SPLIT_AGREEMENT * m:
            kk = int(k[i])
            cuts[int(a[p])].append(0.5 * (st.t[r[kk - 1]] + st.t[r[kk]]))
    if not cuts:
        return None
    # a strand consistent with another one on both sides of the step is not the swapped one
    ok_pair = (lk.n >= options.link_min_points) & (lk.inside >= options.link_min_fraction * lk.n)
    o_lo = np.maximum(st.t0[lk.pa], st.t0[lk.pb])
    o_hi = np.minimum(st.t1[lk.pa], st.t1[lk.pb])
    ca, cb, ct = [], [], []
    for i in np.flatnonzero(ok_pair).tolist():
        for s_, o_ in ((int(lk.pa[i]), int(lk.pb[i])), (int(lk.pb[i]), int(lk.pa[i]))):
            for tc in cuts.get(s_, ()):
                if o_lo[i] < tc < o_hi[i]:
                    ca.append(s_)
                    cb.append(o_)
                    ct.append(tc)
    if ca:
        ptr2, prow2, flag2 = pair_profiles(np.array(ca), np.array(cb), st, cha, gate_model(options))
        protected = set()
        for p in range(len(ca)):
            f = flag2[ptr2[p] : ptr2[p + 1]]
            tt = st.t[prow2[ptr2[p] : ptr2[p + 1]]]
            cov_ = f >= 0
            before, after = f[cov_ & (tt < ct[p])], f[cov_ & (tt > ct[p])]
            if (
                before.size >= SPLIT_MIN_ROWS
                and after.size >= SPLIT_MIN_ROWS
                and before.mean() >= options.link_min_fraction
                and after.mean() >= options.link_min_fraction
            ):
                protected.add((ca[p], ct[p]))
        for s_ in list(cuts):
            kept = [tc for tc in cuts[s_] if (s_, tc) not in protected]
            if kept:
                cuts[s_] = kept
            else:
                del cuts[s_]
    if not cuts:
        return None
    new = sid.copy()
    nxt = int(sid.max()) + 1
    for s, times in cuts.items():
        times = np.sort(np.array(times))
        # one cut per cluster of nearby cut times (several partners see the same swap)
        groups = np.split(times, np.flatnonzero(np.diff(times) > 3.0 * cha.period[st.ch[s]]) + 1)
        rr = st.srow[st.sptr[s] : st.sptr[s + 1]]
        tt = rows.t[rr]
        piece = np.searchsorted(np.array([float(np.median(g)) for g in groups]), tt)
        for k in range(1, piece.max() + 1 if piece.size else 1):
            sel = piece == k
            if sel.any():
                new[rr[sel]] = nxt
                nxt += 1
    return new

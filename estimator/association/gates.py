"""Step 3: plot-level gates — primary plots and left-over rows compared one by one with the aircraft nearby.

Primary (PSR) plots, secondary plots without Mode C and rows left over from steps 1-2 are each compared
with every aircraft whose trajectory is nearby: candidates share a (time bucket, grid cell) key of
:mod:`estimator.association.grid` with the row's search box, and an aircraft's trajectory at the row's
time is that of its first strand covering it by source priority (ADS-B, WAM, Mode S, SSR, PSR; then the
most rows). A row with an ICAO address is compared only with aircraft of that address, a row with a Mode
3/A code only with aircraft squawking it then (or without code information).

A plot without height is placed at the nominal height ``hnom``; for a candidate at height ``h_c`` it is
moved along its radial direction ``e`` by ``a(h_c) - a(hnom)``, where the ground arc on the sphere of the
site's mean radius of curvature ``rho`` is (:func:`ground_arc`)
``a(h) = rho * 2 asin(sqrt((r^2 - (h - h_s)^2) / (4 (rho + h_s)(rho + h))))``, and the height's
uncertainty (``height_gate_m / 2``) enters radially, ``(da/dh * height_gate_m / 2)^2 e e^T``. Its search
box is the radial segment of heights ``[0, max_height_m]`` widened by 5 km.

The gate is ``d^T S^-1 d <= g`` with ``S = R + P(t) + B_row + B_traj + (s_t1^2 + s_t2^2) v v^T`` as in the
link test (:func:`gate_rows`). A row inside no gate is left out (``clutter_or_primary_only`` for PSR,
``no_gate`` otherwise); inside two or more gates without a winner by ``plot_ambiguity_margin`` it is
``ambiguous``; a row joining an aircraft that already has a row of that sensor within half a scan is
``ambiguous``, and two plots of one sensor joining one aircraft in the same scan keep the better one only
if it wins by that margin (:func:`gate_plots`).

The kernel :func:`gate_rows` reads the rows to gate as one :class:`PlotQueries`, the aircraft as one
:class:`ClusterIndex`, and the strands, channels, grid and gate constants as their structures.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from estimator.association.grid import Grid
from estimator.association.options import AssociationOptions
from estimator.association.report import R_AMBIGUOUS
from estimator.association.rows import SOURCE_PRIORITY, ChannelArrays, Rows
from estimator.association.tracks import Strands
from estimator.association.trajectory import bias_tolerance, gate_model, height_near, search_sorted, trajectory_at

__all__ = [
    "SEARCH_MARGIN_M",
    "CODE_WINDOW_S",
    "ground_arc",
    "ground_arc_np",
    "PlotQueries",
    "ClusterIndex",
    "strand_code_at",
    "cluster_code_ok",
    "gate_rows",
    "gate_plots",
]

SEARCH_MARGIN_M = 5000.0
"""Margin around a row's search box when looking up candidate aircraft in the grid."""
CODE_WINDOW_S = 60.0
"""Time within which a strand's coded row tells its Mode 3/A code (:func:`strand_code_at`)."""


@njit(cache=True)
def ground_arc(r, hs, rho, h):
    """Ground arc from a site at height ``hs`` to a target at slant range ``r`` and height ``h`` on a sphere
    of radius ``rho``: ``rho * 2 asin(sqrt((r^2 - (h - hs)^2) / (4 (rho + hs)(rho + h))))``; nan if impossible."""
    num = r * r - (h - hs) * (h - hs)
    if num < 0.0:
        return np.nan
    v = num / (4.0 * (rho + hs) * (rho + h))
    if v > 1.0:
        return np.nan
    return rho * 2.0 * math.asin(math.sqrt(v))


def ground_arc_np(r, hs, rho, h):
    """Vectorised :func:`ground_arc` over arrays (n,)."""
    num = r * r - (h - hs) ** 2
    v = num / (4.0 * (rho + hs) * (rho + h))
    with np.errstate(invalid="ignore"):
        return np.where((num >= 0) & (v <= 1), rho * 2.0 * np.arcsin(np.sqrt(np.clip(v, 0, 1))), np.nan)


class PlotQueries(NamedTuple):
    """The rows gated one by one (m,) (``cov`` (m, 3)): time, plane position, Mode C height (nan none),
    noise, radial unit vector ``ux, uy`` from the radar site (0 for ADS-B/WAM), slant range ``rng`` and
    nominal height ``hnom`` (nan unless ``needs``), channel, address and code (-1 none), ``needs`` (placed
    at ``hnom``, moved to the candidate's height), and the search box along the radial direction,
    ``slo``/``shi`` = ground-arc offsets of heights 0 and ``max_height_m`` from ``hnom`` (0 unless
    ``needs``)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    h: np.ndarray
    cov: np.ndarray
    ux: np.ndarray
    uy: np.ndarray
    rng: np.ndarray
    hnom: np.ndarray
    ch: np.ndarray
    addr: np.ndarray
    code: np.ndarray
    needs: np.ndarray
    slo: np.ndarray
    shi: np.ndarray


class ClusterIndex(NamedTuple):
    """The aircraft as the gate kernel reads them: ``key``/``cluster`` (K,) the distinct (grid key,
    aircraft) entries of their strands sorted by key; ``strand`` (V,) their strands grouped by aircraft,
    each group in source priority order (:data:`~estimator.association.rows.SOURCE_PRIORITY`, then most rows
    first), aircraft ``c`` being ``strand[ptr[c]:ptr[c+1]]`` (``ptr`` (C + 1,)); ``addr`` (C,) the
    aircraft's ICAO address (-1 none)."""

    key: np.ndarray
    cluster: np.ndarray
    ptr: np.ndarray
    strand: np.ndarray
    addr: np.ndarray


@njit(cache=True)
def strand_code_at(s, tq, sptr, t, s_code, scode, window):
    """Mode 3/A code of strand ``s`` near ``tq`` (within ``window`` s): -1 unknown; the strand's code or that
    of its nearest coded row. Arrays of :class:`~estimator.association.tracks.Strands`: ``sptr``, ``t``,
    ``s_code`` = ``code`` (S,), ``scode`` = ``rcode`` (N,) (arrays rather than the named tuple: this is
    called per candidate, see :func:`~estimator.association.trajectory.eval_trajectory`)."""
    lo = sptr[s]
    hi = sptr[s + 1]
    if t[lo] - window > tq or t[hi - 1] + window < tq:
        return -1
    if s_code[s] >= 0:
        return s_code[s]
    if s_code[s] == -1:
        return -1
    k = search_sorted(t, tq, lo, hi)
    for off in range(0, 64):
        for j in (k - 1 - off, k + off):
            if lo <= j < hi and scode[j] >= 0 and abs(t[j] - tq) <= window:
                return scode[j]
    return -1


@njit(cache=True)
def cluster_code_ok(c, tq, code, cptr, cstr, sptr, t, s_code, scode, window):
    """True when some strand of aircraft ``c`` (``cstr[cptr[c]:cptr[c+1]]``, :class:`ClusterIndex` ``ptr``
    and ``strand``) squawks ``code`` near ``tq`` (:func:`strand_code_at`), or none has a code there."""
    seen = False
    for kk in range(cptr[c], cptr[c + 1]):
        v = strand_code_at(cstr[kk], tq, sptr, t, s_code, scode, window)
        if v >= 0:
            seen = True
            if v == code:
                return True
    return not seen


@njit(cache=True)
def gate_rows(q, ci, st, cha, grid, gm, search_margin, code_window):
    """Plot-level gate of single rows against the aircraft nearby (module docstring).

    ``q``: :class:`PlotQueries` (m,); ``ci``: :class:`ClusterIndex`; ``st``: the strands; ``cha``: the
    channels; ``grid``: :class:`~estimator.association.grid.Grid`; ``gm``:
    :class:`~estimator.association.trajectory.GateModel`. Candidates: aircraft sharing a (time bucket, grid
    cell) key with the row's search box (the radial segment of heights ``[0, max_height]`` for a row
    without height), widened by ``search_margin`` m. The trajectory is the aircraft's first strand (by
    source priority) covering the row's time. A row without height is moved along its radial direction by
    the ground-arc change to the candidate's height, with the height's uncertainty (``hgate / 2``) added
    radially. A row with an ICAO address is only compared with aircraft of that address, a row with a code
    only with aircraft squawking it within ``code_window`` s (or without code there).

    Returns ``(n, best, d1, d2)`` (m,): gates passed, best aircraft (-1 none), best and second-best ``d^2``.
    """
    sptr, t, sh = st.sptr, st.t, st.h
    ox, oy, ovx, ovy, op, ov = st.ox, st.oy, st.ovx, st.ovy, st.op, st.ov
    s_code, scode = st.code, st.rcode
    ckey, ccl, cptr, cstr, c_addr = ci.key, ci.cluster, ci.ptr, ci.strand, ci.addr
    t_origin, bucket, gx0, gy0, cell = grid.t_origin, grid.bucket, grid.x0, grid.y0, grid.cell
    nx, ny, nb = grid.nx, grid.ny, grid.nb
    ext, qi, amax, g2, hgate = gm.ext, gm.qi, gm.amax, gm.g2, gm.hgate
    res = np.zeros(8)
    ba = np.zeros(3)
    bb = np.zeros(3)
    cand = np.empty(512, dtype=np.int64)
    nq = q.t.shape[0]
    out_n = np.zeros(nq, dtype=np.int64)
    out_best = np.full(nq, -1, dtype=np.int64)
    out_d1 = np.full(nq, np.inf)
    out_d2 = np.full(nq, np.inf)
    for i in range(nq):
        tb = (q.t[i] - t_origin) / bucket
        b0 = int(math.floor(tb))
        b1 = b0 - 1 if tb - b0 < 0.5 else b0 + 1
        xa = q.x[i]
        ya = q.y[i]
        xb = xa
        yb = ya
        if q.needs[i]:
            xa = q.x[i] + q.ux[i] * q.slo[i]
            ya = q.y[i] + q.uy[i] * q.slo[i]
            xb = q.x[i] + q.ux[i] * q.shi[i]
            yb = q.y[i] + q.uy[i] * q.shi[i]
        ix0 = int(math.floor((min(xa, xb) - search_margin - gx0) / cell))
        ix1 = int(math.floor((max(xa, xb) + search_margin - gx0) / cell))
        iy0 = int(math.floor((min(ya, yb) - search_margin - gy0) / cell))
        iy1 = int(math.floor((max(ya, yb) + search_margin - gy0) / cell))
        ix0 = max(ix0, 0)
        iy0 = max(iy0, 0)
        ix1 = min(ix1, nx - 1)
        iy1 = min(iy1, ny - 1)
        nc = 0
        for bk in (b0, b1):
            if bk < 0 or bk >= nb:
                continue
            for ix in range(ix0, ix1 + 1):
                for iy in range(iy0, iy1 + 1):
                    key = (bk * nx + ix) * ny + iy
                    lo = search_sorted(ckey, key, 0, ckey.shape[0])
                    while lo < ckey.shape[0] and ckey[lo] == key:
                        c = ccl[lo]
                        dup = False
                        for u in range(nc):
                            if cand[u] == c:
                                dup = True
                                break
                        if not dup and nc < cand.shape[0]:
                            cand[nc] = c
                            nc += 1
                        lo += 1
        chq = q.ch[i]
        kq = cha.kind[chq]
        for u in range(nc):
            c = cand[u]
            if q.addr[i] >= 0 and q.addr[i] != c_addr[c]:
                continue
            ref = -1
            for kk in range(cptr[c], cptr[c + 1]):
                s = cstr[kk]
                if t[sptr[s]] - ext <= q.t[i] <= t[sptr[s + 1] - 1] + ext:
                    ref = s
                    break
            if ref < 0:
                continue
            if q.code[i] >= 0 and not cluster_code_ok(
                c, q.t[i], q.code[i], cptr, cstr, sptr, t, s_code, scode, code_window
            ):
                continue
            if not trajectory_at(ref, q.t[i], sptr, t, ox, oy, ovx, ovy, op, ov, sh, ext, qi, amax, res):
                continue
            zx = q.x[i]
            zy = q.y[i]
            er2 = 0.0
            if q.needs[i]:
                hc = res[7]
                if np.isnan(hc):
                    for kk in range(cptr[c], cptr[c + 1]):
                        s2 = cstr[kk]
                        lo2 = sptr[s2]
                        hi2 = sptr[s2 + 1]
                        if t[lo2] - ext <= q.t[i] <= t[hi2 - 1] + ext:
                            j2 = min(max(search_sorted(t, q.t[i], lo2, hi2), lo2), hi2 - 1)
                            hc = height_near(j2, lo2, hi2, sh)
                            if not np.isnan(hc):
                                break
                if np.isnan(hc):
                    continue
                hs = cha.alt[chq]
                rho = cha.rho[chq]
                a0 = ground_arc(q.rng[i], hs, rho, q.hnom[i])
                a1 = ground_arc(q.rng[i], hs, rho, hc)
                if np.isnan(a0) or np.isnan(a1):
                    continue
                zx += q.ux[i] * (a1 - a0)
                zy += q.uy[i] * (a1 - a0)
                ap = ground_arc(q.rng[i], hs, rho, hc + 10.0)
                am = ground_arc(q.rng[i], hs, rho, hc - 10.0)
                if not (np.isnan(ap) or np.isnan(am)):
                    dsdh = (ap - am) / 20.0
                    er2 = (dsdh * 0.5 * hgate) ** 2
                else:
                    er2 = (0.5 * hgate) ** 2
            elif not np.isnan(q.h[i]) and not np.isnan(res[7]) and abs(q.h[i] - res[7]) > hgate:
                continue
            cr = st.ch[ref]
            bias_tolerance(kq, cha.sx[chq], cha.sy[chq], cha.sr[chq], cha.sa[chq], cha.sp[chq], zx, zy, ba)
            bias_tolerance(cha.kind[cr], cha.sx[cr], cha.sy[cr], cha.sr[cr], cha.sa[cr], cha.sp[cr], res[0], res[1], bb)
            st2 = cha.st[chq] * cha.st[chq] + cha.st[cr] * cha.st[cr]
            vx = res[2]
            vy = res[3]
            ux = q.ux[i]
            uy = q.uy[i]
            s00 = q.cov[i, 0] + er2 * ux * ux + res[4] + ba[0] + bb[0] + st2 * vx * vx
            s01 = q.cov[i, 1] + er2 * ux * uy + res[5] + ba[1] + bb[1] + st2 * vx * vy
            s11 = q.cov[i, 2] + er2 * uy * uy + res[6] + ba[2] + bb[2] + st2 * vy * vy
            det = s00 * s11 - s01 * s01
            if det <= 0.0:
                continue
            dx = zx - res[0]
            dy = zy - res[1]
            d2 = (s11 * dx * dx - 2.0 * s01 * dx * dy + s00 * dy * dy) / det
            if d2 <= g2:
                out_n[i] += 1
                if d2 < out_d1[i]:
                    out_d2[i] = out_d1[i]
                    out_d1[i] = d2
                    out_best[i] = c
                elif d2 < out_d2[i]:
                    out_d2[i] = d2
    return out_n, out_best, out_d1, out_d2


def gate_plots(
    rows: Rows,
    st: Strands,
    cha: ChannelArrays,
    grid: Grid,
    okey: np.ndarray,
    ostr: np.ndarray,
    strand_cluster: np.ndarray,
    C: int,
    q: np.ndarray,
    row_cluster: np.ndarray,
    status: np.ndarray,
    options: AssociationOptions,
) -> None:
    """Gate the rows ``q`` one by one (module docstring); writes ``row_cluster`` and ``status`` (n,) in place.

    ``okey``/``ostr``: the strands' grid occupancy (:func:`~estimator.association.grid.strand_occupancy`);
    ``strand_cluster`` (S,): aircraft of every strand (-1 none), ``C`` aircraft.
    """
    K = grid.nb * grid.nx * grid.ny
    sel = strand_cluster[ostr] >= 0
    u = np.unique(strand_cluster[ostr[sel]] * K + okey[sel])
    ccl, ckey = u // K, u % K
    o = np.argsort(ckey, kind="stable")
    ccl, ckey = ccl[o], ckey[o]
    vs = np.flatnonzero(strand_cluster >= 0)
    prio = np.array([SOURCE_PRIORITY[k] for k in range(5)], dtype=np.int64)[st.kind[vs]]
    cstr = vs[np.lexsort((-st.n[vs], prio, strand_cluster[vs]))]
    cptr = np.r_[0, np.cumsum(np.bincount(strand_cluster[cstr], minlength=C))].astype(np.int64)
    c_addr = np.full(C, -1, dtype=np.int64)
    np.maximum.at(c_addr, strand_cluster[vs], st.addr[vs])

    ch = rows.ch[q]
    needs = rows.needs_h[q]
    hs, rho = cha.alt[ch], cha.rho[ch]
    rng, hnom = rows.rng[q], rows.hnom[q]
    with np.errstate(invalid="ignore"):
        a_nom = ground_arc_np(rng, hs, rho, hnom)
        a_lo = ground_arc_np(rng, hs, rho, np.zeros_like(rng))
        h_hi = np.minimum(options.max_height_m, hs + 0.999 * rng)
        a_hi = ground_arc_np(rng, hs, rho, h_hi)
    slo = np.where(needs & np.isfinite(a_lo - a_nom), a_lo - a_nom, 0.0)
    shi = np.where(needs & np.isfinite(a_hi - a_nom), a_hi - a_nom, 0.0)
    queries = PlotQueries(
        t=rows.t[q],
        x=rows.x[q],
        y=rows.y[q],
        h=rows.h[q],
        cov=np.ascontiguousarray(rows.cov[q]),
        ux=rows.ux[q],
        uy=rows.uy[q],
        rng=rng,
        hnom=hnom,
        ch=ch,
        addr=rows.addr[q],
        code=rows.code[q],
        needs=needs,
        slo=slo,
        shi=shi,
    )
    ci = ClusterIndex(key=ckey, cluster=ccl, ptr=cptr, strand=cstr, addr=c_addr)
    out_n, out_best, out_d1, out_d2 = gate_rows(
        queries, ci, st, cha, grid, gate_model(options), SEARCH_MARGIN_M, CODE_WINDOW_S
    )
    margin = options.plot_ambiguity_margin
    with np.errstate(invalid="ignore"):
        amb = (out_n >= 2) & (out_d2 - out_d1 < margin)
    take = (out_n >= 1) & ~amb
    status[q[amb]] = R_AMBIGUOUS
    cr, cc, cd = q[take], out_best[take], out_d1[take]
    if cr.size == 0:
        return
    # one row per aircraft, sensor and scan: against the aircraft's own strand rows of that sensor ...
    nch = len(rows.channels)
    rev = cha.rev
    t_min = float(rows.t[rows.ok].min())
    span = float(rows.t[rows.ok].max()) - t_min + 10.0 * float(rev.max()) + 10.0
    srows_ok = strand_cluster[np.repeat(np.arange(st.size), st.n)] >= 0
    sk = (strand_cluster[np.repeat(np.arange(st.size), st.n)][srows_ok] * nch + rows.ch[st.srow[srows_ok]]) * span + (
        st.t[srows_ok] - t_min
    )
    sk = np.sort(sk)
    qk = (cc * nch + rows.ch[cr]) * span + (rows.t[cr] - t_min)
    pos = np.searchsorted(sk, qk)
    near = np.full(cr.size, np.inf)
    for off in (-1, 0):
        j = np.clip(pos + off, 0, max(sk.size - 1, 0))
        if sk.size:
            near = np.minimum(near, np.abs(sk[j] - qk))
    clash = near < rev[rows.ch[cr]]
    status[cr[clash]] = R_AMBIGUOUS
    cr, cc, cd, qk = cr[~clash], cc[~clash], cd[~clash], qk[~clash]
    # ... and against each other
    o = np.argsort(qk, kind="stable")
    cr, cc, cd, qk = cr[o], cc[o], cd[o], qk[o]
    grp_key = cc * nch + rows.ch[cr]
    new = np.r_[True, (grp_key[1:] != grp_key[:-1]) | (np.diff(qk) >= rev[rows.ch[cr]][1:])]
    gid = np.cumsum(new) - 1
    gsize = np.bincount(gid)
    keep = gsize[gid] == 1
    for g in np.flatnonzero(gsize > 1).tolist():
        s0 = int(np.searchsorted(gid, g))
        mem = np.arange(s0, s0 + int(gsize[g]))
        d = cd[mem]
        b = int(np.argmin(d))
        if np.all(np.delete(d, b) - d[b] >= margin):
            keep[mem[b]] = True
    status[cr[~keep]] = R_AMBIGUOUS
    row_cluster[cr[keep]] = cc[keep]

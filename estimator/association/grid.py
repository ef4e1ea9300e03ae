"""Candidate search grid: which strands (and aircraft) can meet, found by sorting instead of all pairs.

The plane and the time axis are cut into cells of ``grid_cell_m`` and buckets of ``grid_bucket_s`` over
the extent of the usable rows (widened by three cells and one bucket). Key of a row at ``(t, x, y)``:
``(b nx + ix) ny + iy`` with ``b = floor((t - t_origin) / bucket)``, ``ix = floor((x - x0) / cell)``,
``iy = floor((y - y0) / cell)``, clipped to the grid.

A strand *occupies* the distinct keys of its measured rows (:func:`strand_occupancy`). Two strands are a
candidate pair when they occupy the same or 8-adjacent cells in one bucket (:func:`candidate_pairs`):
the occupancy list is joined with its 9 shifted copies by one sort-merge (:func:`grid_join`), so the cost
is O(entries log entries) rather than O(S^2).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from estimator.association.options import AssociationOptions
from estimator.association.rows import Rows
from estimator.association.tracks import Strands

__all__ = ["Grid", "make_grid", "strand_occupancy", "candidate_pairs", "grid_join"]


class Grid(NamedTuple):
    """The search grid (module docstring): time origin and bucket (s), plane origin and cell (m), and the
    number of cells along x and y and of buckets. Passed as is to the numba gate kernel."""

    t_origin: float
    bucket: float
    x0: float
    y0: float
    cell: float
    nx: int
    ny: int
    nb: int

    def keys(self, t: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Keys (n,) of positions ``(t, x, y)`` (n,) each, clipped to the grid."""
        b = np.clip(np.floor((t - self.t_origin) / self.bucket).astype(np.int64), 0, self.nb - 1)
        ix = np.clip(np.floor((x - self.x0) / self.cell).astype(np.int64), 0, self.nx - 1)
        iy = np.clip(np.floor((y - self.y0) / self.cell).astype(np.int64), 0, self.ny - 1)
        return (b * self.nx + ix) * self.ny + iy


def make_grid(rows: Rows, options: AssociationOptions) -> Grid:
    """The grid over the usable rows of ``rows``, widened by three cells and one bucket on each side."""
    ok = rows.ok
    if not ok.any():
        return Grid(0.0, float(options.grid_bucket_s), 0.0, 0.0, float(options.grid_cell_m), 1, 1, 1)
    cell = options.grid_cell_m
    x0 = float(np.min(rows.x[ok])) - 3 * cell
    y0 = float(np.min(rows.y[ok])) - 3 * cell
    nx = int((float(np.max(rows.x[ok])) - x0) // cell) + 4
    ny = int((float(np.max(rows.y[ok])) - y0) // cell) + 4
    t0 = float(np.min(rows.t[ok])) - options.grid_bucket_s
    nb = int((float(np.max(rows.t[ok])) - t0) // options.grid_bucket_s) + 3
    return Grid(t0, float(options.grid_bucket_s), x0, y0, float(cell), nx, ny, nb)


def strand_occupancy(st: Strands, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Distinct (key, strand) entries of the strands' rows (measured positions), sorted by key."""
    if st.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    keys = grid.keys(st.t, st.x, st.y)
    strand = np.repeat(np.arange(st.size, dtype=np.int64), st.n)
    K = grid.nb * grid.nx * grid.ny
    u = np.unique(strand * K + keys)
    s, k = u // K, u % K
    o = np.argsort(k, kind="stable")
    return k[o], s[o]


def candidate_pairs(okey: np.ndarray, ostr: np.ndarray, grid: Grid, S: int) -> tuple[np.ndarray, np.ndarray]:
    """Strand pairs ``a < b`` with entries in the same or adjacent cells of one time bucket."""
    if okey.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    iy = okey % grid.ny
    ix = (okey // grid.ny) % grid.nx
    ek, es = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            sel = (ix + dx >= 0) & (ix + dx < grid.nx) & (iy + dy >= 0) & (iy + dy < grid.ny)
            ek.append(okey[sel] + dx * grid.ny + dy)
            es.append(ostr[sel])
    ek = np.concatenate(ek)
    es = np.concatenate(es)
    o = np.argsort(ek, kind="stable")
    pa, pb = grid_join(okey, ostr, ek[o], es[o])
    if pa.size == 0:
        return pa, pb
    u = np.unique(pa * S + pb)
    return u // S, u % S


@njit(cache=True)
def grid_join(okey, ostr, ekey, estr):
    """Sort-merge join of two (key, strand) lists sorted by key: all ``(a, b)``, ``a < b``, sharing a key."""
    cap = max(16, 2 * okey.shape[0])
    oa = np.empty(cap, dtype=np.int64)
    ob = np.empty(cap, dtype=np.int64)
    n = 0
    i = 0
    j = 0
    no = okey.shape[0]
    ne = ekey.shape[0]
    while i < no and j < ne:
        if okey[i] < ekey[j]:
            i += 1
        elif okey[i] > ekey[j]:
            j += 1
        else:
            k = okey[i]
            i2 = i
            while i2 < no and okey[i2] == k:
                i2 += 1
            j2 = j
            while j2 < ne and ekey[j2] == k:
                j2 += 1
            for u in range(i, i2):
                for v in range(j, j2):
                    sa = ostr[u]
                    sb = estr[v]
                    if sa < sb:
                        if n == cap:
                            cap *= 2
                            oa2 = np.empty(cap, dtype=np.int64)
                            ob2 = np.empty(cap, dtype=np.int64)
                            oa2[:n] = oa[:n]
                            ob2[:n] = ob[:n]
                            oa, ob = oa2, ob2
                        oa[n] = sa
                        ob[n] = sb
                        n += 1
            i = i2
            j = j2
    return oa[:n], ob[:n]

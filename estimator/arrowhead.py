"""The joint information of many aircraft and a few shared sensor terms, solved through its arrowhead
structure (the fusion of paper 3.3, 3.6 and 3.9; estimation note 9).

Each aircraft's information block (:class:`estimator.track_stage.TrackBlock`) touches the shared terms (the
radar channel terms θ, the WAM cells, the WAM time biases) and the aircraft's *own* terms (its two
transponder delays and its ADS-B time bias), never the own terms of another aircraft. Ordered as
[shared terms (G) | own terms, aircraft by aircraft (L = T·w)], the information matrix is an arrowhead:

    Λ = [[A, Bᵀ], [B, D]],   A (G,G) dense,  B (L,G) sparse,  D = blockdiag(D_1, …, D_T),  D_t (w,w).

With the Schur complement on the shared terms, Σ = A − Bᵀ D⁻¹ B (G,G), and W = D⁻¹ B (L,G):

    Λ⁻¹ = [[Σ⁻¹, −Σ⁻¹Wᵀ], [−WΣ⁻¹, D⁻¹ + WΣ⁻¹Wᵀ]],

so a solve is  x_g = Σ⁻¹ (b_g − Wᵀ b_o),  x_o = D⁻¹ b_o − W x_g,  and the diagonal of the inverse is
diag Σ⁻¹ on the shared terms and diag D⁻¹ + rowsum(W ∘ WΣ⁻¹) on the own terms. That costs O(G³ + nnz(W)·G)
time and O(G² + nnz(W)) memory where the dense inverse costs O((G+L)³) and O((G+L)²): on a day of 2,000
aircraft G ≈ 220 and L ≈ 6,000; on a week G is the same and L seven times larger.

The sparse information itself (:func:`sparse_information`) is the sum of the aircraft blocks, never a dense
P × P array.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.linalg
import scipy.sparse

from estimator.problem import N_TERMS, ParameterIndex
from estimator.track_stage import TrackPart

ROW_CHUNK_ELEMENTS = 4_000_000
"""Largest dense (rows × G) scratch array of the row-wise sums, in elements (32 MB)."""


def sparse_information(
    size: int, parts: list[TrackPart], params: np.ndarray
) -> tuple[scipy.sparse.csr_array, np.ndarray]:
    """Sum of the aircraft's information blocks restricted to ``params``: Λ (n,n) sparse, η (n,).

    ``params`` (n,) sorted parameter indices; row/column i of the result is parameter ``params[i]``. Entries
    of a block at parameters outside ``params`` are left out. Parts are summed one at a time, so the
    scratch memory is one part's triplets.
    """
    n = int(params.size)
    pos = np.full(size, -1, dtype=np.int64)
    pos[params] = np.arange(n)
    Lam = scipy.sparse.csr_array((n, n))
    eta = np.zeros(n)
    for part in parts:
        if not part.blocks:
            continue
        rows = np.concatenate([np.repeat(pos[b.index], b.index.size) for b in part.blocks])
        cols = np.concatenate([np.tile(pos[b.index], b.index.size) for b in part.blocks])
        vals = np.concatenate([b.info.ravel() for b in part.blocks])
        keep = (rows >= 0) & (cols >= 0)
        Lam = Lam + scipy.sparse.coo_array((vals[keep], (rows[keep], cols[keep])), shape=(n, n)).tocsr()
        vp = np.concatenate([pos[b.index] for b in part.blocks])
        vv = np.concatenate([b.vector for b in part.blocks])
        eta += np.bincount(vp[vp >= 0], weights=vv[vp >= 0], minlength=n)
    return scipy.sparse.csr_array(Lam), eta


def owners(index: ParameterIndex, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n,) aircraft owning each parameter (−1 for a shared term) and (n,) its slot among the aircraft's own
    terms (0 delay ssr, 1 delay modes, 2 ADS-B time bias; −1 for a shared term)."""
    p = np.asarray(params, dtype=np.int64)
    first_delay = N_TERMS * index.n_channels
    owner = np.full(p.size, -1, dtype=np.int64)
    slot = np.full(p.size, -1, dtype=np.int64)
    delay = (p >= first_delay) & (p < index.radar_size)
    owner[delay] = (p[delay] - first_delay) // 2
    slot[delay] = (p[delay] - first_delay) % 2
    adsb = (p >= index.radar_size) & (p < index.radar_size + index.n_adsb)
    owner[adsb] = p[adsb] - index.radar_size
    slot[adsb] = 2
    return owner, slot


@dataclass(frozen=True)
class ArrowheadInformation:
    """A factored symmetric positive definite Λ (n,n) in arrowhead form (see the module docstring).

    ``shared`` (G,) positions of the shared terms; ``own_flat`` (n,) each position's row in the own-term
    ordering (−1 for a shared term); ``d_inv`` (T,w,w) the inverted aircraft blocks (identity on slots an
    aircraft does not use); ``W`` (L,G) = D⁻¹B; ``schur`` the Cholesky factor of Σ (G,G).
    """

    n: int
    shared: np.ndarray
    own: np.ndarray  # (n_own,) positions of the own terms
    own_flat: np.ndarray  # (n_own,) their rows in the (L,) own ordering
    d_inv: np.ndarray
    W: scipy.sparse.csr_array
    schur: tuple[np.ndarray, bool] | None

    @classmethod
    def factor(cls, Lam: scipy.sparse.csr_array, owner: np.ndarray, slot: np.ndarray) -> ArrowheadInformation:
        """Factor Λ (n,n) sparse, with ``owner``/``slot`` (n,) from :func:`owners` (positions in Λ's order).

        Raises ``ValueError`` if the own terms of two aircraft are coupled (Λ is then not an arrowhead).
        """
        n = int(Lam.shape[0])
        shared = np.flatnonzero(owner < 0)
        own = np.flatnonzero(owner >= 0)
        aircraft, t_of = np.unique(owner[own], return_inverse=True)
        slots, s_of = np.unique(slot[own], return_inverse=True)
        T, w = int(aircraft.size), int(slots.size)
        flat = np.full(n, -1, dtype=np.int64)
        flat[own] = t_of * w + s_of
        L = T * w
        Lam = scipy.sparse.csr_array(Lam)
        A = Lam[shared][:, shared].toarray()
        own_rows = Lam[own]
        oo = scipy.sparse.coo_array(own_rows[:, own])
        r, c = flat[own[oo.row]], flat[own[oo.col]]
        if np.any(r // max(w, 1) != c // max(w, 1)):
            raise ValueError("the own terms of two aircraft are coupled: the information is not an arrowhead")
        D = np.zeros((T, w, w))
        np.add.at(D, (r // max(w, 1), r % max(w, 1), c % max(w, 1)), oo.data)
        used = np.zeros((T, w), dtype=bool)
        used[t_of, s_of] = True
        tt, ss = np.nonzero(~used)
        D[tt, ss, ss] = 1.0
        d_inv = np.linalg.inv(D) if T else D
        og = scipy.sparse.coo_array(own_rows[:, shared])
        B = scipy.sparse.csr_array((og.data, (flat[own[og.row]], og.col)), shape=(L, shared.size))
        W = scipy.sparse.csr_array(_block_diagonal(d_inv) @ B)
        schur = None
        if shared.size:
            S = A - (B.T @ W).toarray()
            schur = scipy.linalg.cho_factor(0.5 * (S + S.T), lower=True, check_finite=False)
        return cls(n=n, shared=shared, own=own, own_flat=flat[own], d_inv=d_inv, W=W, schur=schur)

    def _split(self, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,k) → shared rows (G,k), own rows in the (L,k) ordering (zero on unused slots)."""
        bo = np.zeros((self.W.shape[0], b.shape[1]))
        bo[self.own_flat] = b[self.own]
        return b[self.shared], bo

    def _join(self, xg: np.ndarray, xo: np.ndarray) -> np.ndarray:
        x = np.empty((self.n, xo.shape[1]))
        x[self.shared] = xg
        x[self.own] = xo[self.own_flat]
        return x

    def _d_solve(self, bo: np.ndarray) -> np.ndarray:
        """D⁻¹ b_o for (L,k) b_o."""
        T, w = self.d_inv.shape[:2]
        if T * w == 0:
            return bo
        return np.einsum("tij,tjk->tik", self.d_inv, bo.reshape(T, w, -1)).reshape(T * w, -1)

    def _schur_solve(self, bg: np.ndarray) -> np.ndarray:
        if self.schur is None:
            return bg
        return scipy.linalg.cho_solve(self.schur, bg, check_finite=False)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """x = Λ⁻¹ b for b (n,) or (n,k)."""
        b = np.asarray(b, dtype=float)
        b2 = b.reshape(self.n, 1 if b.ndim == 1 else b.shape[1])
        bg, bo = self._split(b2)
        xg = self._schur_solve(bg - self.W.T @ bo)
        xo = self._d_solve(bo) - self.W @ xg
        return self._join(xg, xo).reshape(np.shape(b))

    @cached_property
    def _shared_inverse(self) -> np.ndarray:
        return self._schur_solve(np.eye(self.shared.size))

    def shared_covariance(self) -> np.ndarray:
        """Σ⁻¹ (G,G): the block of Λ⁻¹ on the shared terms, in ``shared`` order (computed once, a copy each
        call)."""
        return self._shared_inverse.copy()

    def inverse_diagonal(self) -> np.ndarray:
        """(n,) diag Λ⁻¹: diag Σ⁻¹ on the shared terms, diag D⁻¹ + rowsum(W ∘ WΣ⁻¹) on the own terms."""
        cov = self._shared_inverse
        do = np.einsum("tii->ti", self.d_inv).reshape(-1) + _rowsum_product(self.W, lambda rows, _: rows @ cov)
        return self._join(np.diag(cov)[:, None], do[:, None])[:, 0]

    def quadratic_diagonal(self, M: scipy.sparse.csr_array) -> np.ndarray:
        """(n,) diag(Λ⁻¹ M Mᵀ Λ⁻¹) for M (n,k) sparse, without forming Λ⁻¹M when k is large.

        With Y = Λ⁻¹M: Y_g = Σ⁻¹(M_g − Wᵀ M_o) (G,k) and Y_o = Z − W Y_g, Z = D⁻¹M_o (L,k) sparse, so
        diag(Y Yᵀ) is rowsum(Y_g²) on the shared terms and rowsum(Z²) + rowsum(W ∘ (W K − 2 Z Y_gᵀ)),
        K = Y_g Y_gᵀ (G,G), on the own terms.
        """
        M = scipy.sparse.csr_array(M)
        perm = np.zeros(self.W.shape[0], dtype=np.int64)
        mask = np.zeros(self.W.shape[0], dtype=bool)
        perm[self.own_flat] = self.own
        mask[self.own_flat] = True
        Mo = scipy.sparse.csr_array(M[perm].multiply(mask[:, None]))
        Mg = M[self.shared].toarray()
        Z = scipy.sparse.csr_array(_block_diagonal(self.d_inv) @ Mo)
        Yg = self._schur_solve(Mg - scipy.sparse.csr_array(self.W.T @ Mo).toarray())
        K = Yg @ Yg.T
        do = np.asarray(Z.multiply(Z).sum(axis=1)).reshape(-1)

        def rows_term(rows: scipy.sparse.csr_array, sl: slice) -> np.ndarray:
            return rows @ K - 2.0 * (Z[sl] @ Yg.T)

        do = do + _rowsum_product(self.W, rows_term)
        return self._join(np.sum(Yg * Yg, axis=1)[:, None], do[:, None])[:, 0]


def _block_diagonal(blocks: np.ndarray) -> scipy.sparse.csr_array:
    """blockdiag(blocks[0], …) (T·w, T·w) for blocks (T,w,w)."""
    T = int(blocks.shape[0])
    if T == 0 or blocks.shape[1] == 0:
        return scipy.sparse.csr_array((0, 0))
    return scipy.sparse.csr_array(scipy.sparse.bsr_array((blocks, np.arange(T), np.arange(T + 1))))


def _rowsum_product(
    W: scipy.sparse.csr_array, dense_rows: Callable[[scipy.sparse.csr_array, slice], np.ndarray]
) -> np.ndarray:
    """(L,) rowsum(W ∘ X), the rows of X (L,G) made ``dense_rows(W[rows], rows)`` a chunk of rows at a time
    (scratch of at most :data:`ROW_CHUNK_ELEMENTS`)."""
    L, G = W.shape
    out = np.zeros(L)
    if L == 0 or G == 0:
        return out
    step = max(1, ROW_CHUNK_ELEMENTS // G)
    for start in range(0, L, step):
        sl = slice(start, min(L, start + step))
        rows = W[sl]
        X = dense_rows(rows, sl)
        out[sl] = np.asarray(rows.multiply(X).sum(axis=1)).reshape(-1)
    return out


@dataclass(frozen=True)
class ConstrainedInverse:
    """P_c = P − P Cᵀ (C P Cᵀ)⁻¹ C P (n,n), P = Λ⁻¹ through ``arrow``: the covariance of the Gaussian (Λ, η)
    subject to q linear constraints C δ = c0 (C (q,n), q small), applied without forming P or P_c.

    With E = P Cᵀ (C P Cᵀ)⁻¹ (n,q): P_c b = P b − E (Cᵀ)ᵀP b, and for M (n,k)
    diag(P_c M Mᵀ P_c) = diag(P M Mᵀ P) − 2 rowsum(E ∘ P M Fᵀ) + rowsum(E F Fᵀ ∘ E),  F = (P Cᵀ)ᵀ M (q,k).
    """

    arrow: ArrowheadInformation
    PC: np.ndarray  # (n,q) P Cᵀ
    E: np.ndarray  # (n,q) P Cᵀ (C P Cᵀ)⁻¹

    @classmethod
    def of(cls, arrow: ArrowheadInformation, C: np.ndarray) -> ConstrainedInverse:
        PC = arrow.solve(C.T).reshape(arrow.n, C.shape[0])
        E = np.linalg.solve(C @ PC, PC.T).T if C.shape[0] else PC
        return cls(arrow=arrow, PC=PC, E=E)

    def solution(self, eta: np.ndarray, C: np.ndarray, c0: np.ndarray) -> np.ndarray:
        """δ (n,) = P η − E (C P η − c0), the maximiser subject to C δ = c0."""
        delta = self.arrow.solve(eta)
        return delta - self.E @ (C @ delta - c0) if C.shape[0] else delta

    def apply(self, b: np.ndarray) -> np.ndarray:
        """P_c b for b (n,) or (n,k)."""
        return self.arrow.solve(b) - self.E @ (self.PC.T @ b)

    def diagonal(self) -> np.ndarray:
        """(n,) diag P_c."""
        return self.arrow.inverse_diagonal() - np.einsum("iq,iq->i", self.E, self.PC)

    def quadratic_diagonal(self, M: scipy.sparse.csr_array) -> np.ndarray:
        """(n,) diag(P_c M Mᵀ P_c) for M (n,k) sparse."""
        M = scipy.sparse.csr_array(M)
        out = self.arrow.quadratic_diagonal(M)
        if self.E.shape[1] == 0:
            return out
        F = np.asarray((M.T @ self.PC).T)  # (q,k)
        PMFt = self.arrow.solve(np.asarray(M @ F.T)).reshape(self.arrow.n, -1)  # (n,q) P M Fᵀ
        return out - 2.0 * np.einsum("iq,iq->i", self.E, PMFt) + np.einsum("iq,iq->i", self.E @ (F @ F.T), self.E)


def constrained_solution(
    arrow: ArrowheadInformation, eta: np.ndarray, C: np.ndarray, c0: np.ndarray, block: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maximiser, marginal variances and one covariance block of the Gaussian (Λ, η) subject to C δ = c0.

    δ = P η − P Cᵀ (C P Cᵀ)⁻¹ (C P η − c0),  P_c = P − P Cᵀ (C P Cᵀ)⁻¹ C P,  P = Λ⁻¹ (through ``arrow``).
    Shapes: η (n,), C (q,n), c0 (q,), ``block`` (b,) positions of shared terms. Returns δ (n,), diag P_c (n,)
    and P_c[block, block] (b,b).
    """
    at = np.searchsorted(arrow.shared, block)
    if block.size and not np.array_equal(arrow.shared[np.minimum(at, arrow.shared.size - 1)], block):
        raise ValueError("the covariance block must be of shared terms")
    pc = ConstrainedInverse.of(arrow, C)
    cov = arrow._shared_inverse[np.ix_(at, at)] - pc.E[block] @ pc.PC[block].T
    return pc.solution(eta, C, c0), pc.diagonal(), 0.5 * (cov + cov.T)


__all__ = [
    "ArrowheadInformation",
    "ConstrainedInverse",
    "constrained_solution",
    "owners",
    "sparse_information",
]

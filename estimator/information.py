"""Information-form track bias estimation (paper section 3.1, batch form).

Over one constant-velocity segment the coupled Kalman filter of eqs. (5)–(17) has no process
noise, so it is recursive weighted least squares of the segment kinematics ``s = (x, y, vx, vy)``
and the stacked bias vectors of the sensors seen (estimation note 1). This module computes the same
solution in information form, vectorised over all plots at once:

for plot k of channel c in segment g, with ``A_k = [I₂, (t_k − t_g) I₂]`` (2×4, eqs. 6 and 10) and the
bias projection ``H_k`` (2×m, eq. 18), the plot contributes

    M_kᵀ W_k M_k   and   M_kᵀ W_k z_k,      M_k = [A_k | H_k],  W_k = R_k⁻¹,

to the information of the group (g, c). Per segment the kinematics are eliminated by the Schur
complement (note 9):

    Λ_g = I_bb − I_bs I_ss⁻¹ I_sb,      η_g = y_b − I_bs I_ss⁻¹ y_s,

which is the information the segment carries about the biases of the channels it contains, with no
prior counted (note 2). Summing Λ_g over the segments of an aircraft gives the aircraft's track bias
information; summing over all aircraft gives the Fisher information of the joint batch problem.
"""

from __future__ import annotations

import numpy as np
from numba import njit

KIN = 4
"""Size of the segment kinematic state (x, y, vx, vy)."""


@njit(cache=True)
def _accumulate(group, dt, H, W, z, n_groups):  # pragma: no cover - compiled
    m = H.shape[2]
    d = KIN + m
    G = np.zeros((n_groups, d, d))
    g = np.zeros((n_groups, d))
    M = np.zeros((2, d))
    WM = np.zeros((2, d))
    for k in range(group.shape[0]):
        q = group[k]
        # M = [I, dt I | H]
        for r in range(2):
            for c in range(d):
                M[r, c] = 0.0
        M[0, 0] = 1.0
        M[1, 1] = 1.0
        M[0, 2] = dt[k]
        M[1, 3] = dt[k]
        for r in range(2):
            for c in range(m):
                M[r, KIN + c] = H[k, r, c]
        w00 = W[k, 0, 0]
        w01 = W[k, 0, 1]
        w11 = W[k, 1, 1]
        for c in range(d):
            WM[0, c] = w00 * M[0, c] + w01 * M[1, c]
            WM[1, c] = w01 * M[0, c] + w11 * M[1, c]
        wz0 = w00 * z[k, 0] + w01 * z[k, 1]
        wz1 = w01 * z[k, 0] + w11 * z[k, 1]
        for a in range(d):
            ma0 = M[0, a]
            ma1 = M[1, a]
            if ma0 == 0.0 and ma1 == 0.0:
                continue
            g[q, a] += ma0 * wz0 + ma1 * wz1
            for b in range(a, d):
                G[q, a, b] += ma0 * WM[0, b] + ma1 * WM[1, b]
    for q in range(n_groups):
        for a in range(d):
            for b in range(a + 1, d):
                G[q, b, a] = G[q, a, b]
    return G, g


def accumulate_group_information(
    group: np.ndarray, dt: np.ndarray, H: np.ndarray, W: np.ndarray, z: np.ndarray, n_groups: int
) -> tuple[np.ndarray, np.ndarray]:
    """Sum ``M_kᵀ W_k M_k`` and ``M_kᵀ W_k z_k`` per group.

    Shapes: group (n,) int in [0, n_groups), dt (n,) seconds from the segment's reference time,
    H (n,2,m), W (n,2,2) symmetric weight (inverse measurement covariance), z (n,2).
    Returns G (n_groups, 4+m, 4+m) and g (n_groups, 4+m), the state ordered (x, y, vx, vy, bias…).
    """
    group = np.ascontiguousarray(group, dtype=np.int64)
    n = group.shape[0]
    if not (dt.shape == (n,) and H.ndim == 3 and H.shape[:2] == (n, 2) and W.shape == (n, 2, 2) and z.shape == (n, 2)):
        raise ValueError("accumulate_group_information: inconsistent shapes")
    if n and (group.min() < 0 or group.max() >= n_groups):
        raise ValueError("group index out of range")
    return _accumulate(
        group,
        np.ascontiguousarray(dt, dtype=np.float64),
        np.ascontiguousarray(H, dtype=np.float64),
        np.ascontiguousarray(W, dtype=np.float64),
        np.ascontiguousarray(z, dtype=np.float64),
        int(n_groups),
    )


def inverse_2x2(R: np.ndarray) -> np.ndarray:
    """Inverse of each symmetric 2×2 matrix. Shape (n,2,2) -> (n,2,2)."""
    a, b, d = R[:, 0, 0], R[:, 0, 1], R[:, 1, 1]
    det = a * d - b * b
    if np.any(~(det > 0)):
        raise ValueError("measurement covariance not positive definite")
    out = np.empty_like(R)
    out[:, 0, 0] = d / det
    out[:, 1, 1] = a / det
    out[:, 0, 1] = out[:, 1, 0] = -b / det
    return out


def eliminate_kinematics(
    I_ss: np.ndarray, I_sb: np.ndarray, I_bb: np.ndarray, y_s: np.ndarray, y_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Schur complement of the segment kinematics (estimation note 9).

    Shapes: I_ss (4,4), I_sb (4,p), I_bb (p,p), y_s (4,), y_b (p,).
    Returns (Λ (p,p), η (p,), K (4,p) = I_ss⁻¹ I_sb, s0 (4,) = I_ss⁻¹ y_s): the bias information with
    the kinematics marginalised, and what is needed to recover ``ŝ(b) = s0 − K b``.
    """
    L = np.linalg.cholesky(I_ss)
    Kc = np.linalg.solve(L, np.column_stack([I_sb, y_s]))
    Ksol = np.linalg.solve(L.T, Kc)
    K, s0 = Ksol[:, :-1], Ksol[:, -1]
    Lam = I_bb - Kc[:, :-1].T @ Kc[:, :-1]
    eta = y_b - Kc[:, :-1].T @ Kc[:, -1]
    return 0.5 * (Lam + Lam.T), eta, K, s0


@njit(cache=True)
def _eliminate_segments(
    G, g, seg_first, seg_last, group_slot, seg_owner, prior_info, prior_vec, n_owner, n_slots, m
):  # pragma: no cover - compiled
    d = KIN + m
    nb = n_slots * m
    Lam = np.zeros((n_owner, nb, nb))
    eta = np.zeros((n_owner, nb))
    s_hat = np.zeros((seg_first.shape[0], KIN))
    P_ss = np.zeros((seg_first.shape[0], KIN, KIN))
    for i in range(seg_first.shape[0]):
        a = seg_first[i]
        b = seg_last[i]
        I_ss = prior_info[i].copy()
        y_s = prior_vec[i].copy()
        for q in range(a, b):
            I_ss += G[q, :KIN, :KIN]
            y_s += g[q, :KIN]
        P = np.linalg.inv(I_ss)
        P = 0.5 * (P + P.T)
        P_ss[i] = P
        s_hat[i] = P @ y_s
        o = seg_owner[i]
        # K_q = P I_s,q (4×m) for every group q of the segment
        for q in range(a, b):
            sq = group_slot[q] * m
            Kq = P @ np.ascontiguousarray(G[q, :KIN, KIN:d])
            for u in range(m):
                eta[o, sq + u] += g[q, KIN + u]
                for k in range(KIN):
                    eta[o, sq + u] -= G[q, KIN + u, k] * s_hat[i, k]
                for v in range(m):
                    Lam[o, sq + u, sq + v] += G[q, KIN + u, KIN + v]
            for r in range(a, b):
                sr = group_slot[r] * m
                # − I_b,r,s K_q  (I_b,r,s = G[r, KIN:, :KIN])
                for u in range(m):
                    for v in range(m):
                        acc = 0.0
                        for k in range(KIN):
                            acc += G[r, KIN + u, k] * Kq[k, v]
                        Lam[o, sr + u, sq + v] -= acc
    return Lam, eta, s_hat, P_ss


def eliminate_segments(
    G: np.ndarray,
    g: np.ndarray,
    seg_first: np.ndarray,
    seg_last: np.ndarray,
    group_slot: np.ndarray,
    seg_owner: np.ndarray,
    n_owner: int,
    n_slots: int,
    prior_info: np.ndarray | None = None,
    prior_vec: np.ndarray | None = None,
):
    """Kinematic elimination of every segment, summed per owner (aircraft) — vectorised ``eliminate_kinematics``.

    Groups ``seg_first[i]:seg_last[i]`` of G (n_groups, 4+m, 4+m), g (n_groups, 4+m) belong to segment i;
    ``group_slot`` (n_groups,) is the group's channel slot within its owner's bias vector (n_slots slots of
    m terms), ``seg_owner`` (S,) the owner of each segment. Optional kinematic priors per segment
    (S,4,4), (S,4) are added to I_ss. Returns Λ (n_owner, n_slots·m, n_slots·m), η (n_owner, n_slots·m)
    (Schur complements, eq. of :func:`eliminate_kinematics`, summed over the owner's segments),
    ŝ (S,4) the kinematics at zero bias correction and P_ss (S,4,4) = I_ss⁻¹.
    """
    S = seg_first.shape[0]
    m = G.shape[1] - KIN
    if prior_info is None:
        prior_info = np.zeros((S, KIN, KIN))
        prior_vec = np.zeros((S, KIN))
    return _eliminate_segments(
        G,
        g,
        np.asarray(seg_first, np.int64),
        np.asarray(seg_last, np.int64),
        np.asarray(group_slot, np.int64),
        np.asarray(seg_owner, np.int64),
        np.ascontiguousarray(prior_info, dtype=np.float64),
        np.ascontiguousarray(prior_vec, dtype=np.float64),
        int(n_owner),
        int(n_slots),
        m,
    )

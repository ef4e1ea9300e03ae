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


def accumulate_group_information(group: np.ndarray, dt: np.ndarray, H: np.ndarray, W: np.ndarray,
                                 z: np.ndarray, n_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """Sum ``M_kᵀ W_k M_k`` and ``M_kᵀ W_k z_k`` per group.

    Shapes: group (n,) int in [0, n_groups), dt (n,) seconds from the segment's reference time,
    H (n,2,m), W (n,2,2) symmetric weight (inverse measurement covariance), z (n,2).
    Returns G (n_groups, 4+m, 4+m) and g (n_groups, 4+m), the state ordered (x, y, vx, vy, bias…).
    """
    group = np.ascontiguousarray(group, dtype=np.int64)
    n = group.shape[0]
    if not (dt.shape == (n,) and H.ndim == 3 and H.shape[:2] == (n, 2) and W.shape == (n, 2, 2)
            and z.shape == (n, 2)):
        raise ValueError("accumulate_group_information: inconsistent shapes")
    if n and (group.min() < 0 or group.max() >= n_groups):
        raise ValueError("group index out of range")
    return _accumulate(group, np.ascontiguousarray(dt, dtype=np.float64),
                       np.ascontiguousarray(H, dtype=np.float64), np.ascontiguousarray(W, dtype=np.float64),
                       np.ascontiguousarray(z, dtype=np.float64), int(n_groups))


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


def eliminate_kinematics(I_ss: np.ndarray, I_sb: np.ndarray, I_bb: np.ndarray, y_s: np.ndarray,
                         y_b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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

"""Information-form accumulation and kinematic elimination against a dense batch least squares."""

import numpy as np

from estimator.information import accumulate_group_information, eliminate_kinematics, inverse_2x2


def _random_spd2(rng, n):
    A = rng.normal(size=(n, 2, 2)) * 50.0
    return A @ np.transpose(A, (0, 2, 1)) + 100.0 * np.eye(2)


def test_accumulate_matches_dense_sums():
    rng = np.random.default_rng(1)
    n, m, groups = 200, 6, 5
    group = rng.integers(0, groups, n)
    dt = rng.uniform(-100, 100, n)
    H = rng.normal(size=(n, 2, m))
    W = inverse_2x2(_random_spd2(rng, n))
    z = rng.normal(size=(n, 2)) * 1e3
    G, g = accumulate_group_information(group, dt, H, W, z, groups)
    for q in range(groups):
        sel = group == q
        M = np.concatenate(
            [np.broadcast_to(np.eye(2), (sel.sum(), 2, 2)), dt[sel, None, None] * np.eye(2), H[sel]], axis=2
        )
        G_ref = np.einsum("nki,nkl,nlj->ij", M, W[sel], M)
        g_ref = np.einsum("nki,nkl,nl->i", M, W[sel], z[sel])
        np.testing.assert_allclose(G[q], G_ref, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(g[q], g_ref, rtol=1e-12, atol=1e-6)


def test_schur_elimination_equals_joint_solution():
    """Marginal of the joint (kinematics + biases) normal equations equals the Schur-reduced solve."""
    rng = np.random.default_rng(2)
    n, m = 120, 6
    dt = np.linspace(-200, 200, n)
    H = rng.normal(size=(n, 2, m)) * np.array([1.0, 1e4, 1e3, 1e3, 1e3, 200.0])
    W = inverse_2x2(_random_spd2(rng, n))
    z = rng.normal(size=(n, 2)) * 100
    G, g = accumulate_group_information(np.zeros(n, dtype=int), dt, H, W, z, 1)
    G, g = G[0], g[0]
    prior = np.diag(np.r_[np.zeros(4), 1.0 / np.array([1e3, 1e-2, 2, 2, 2, 30]) ** 2])
    x_joint = np.linalg.solve(G + prior, g)
    P_joint = np.linalg.inv(G + prior)
    Lam, eta, K, s0 = eliminate_kinematics(G[:4, :4], G[:4, 4:], G[4:, 4:], g[:4], g[4:])
    b = np.linalg.solve(Lam + prior[4:, 4:], eta)
    np.testing.assert_allclose(b, x_joint[4:], rtol=1e-8, atol=1e-10 * np.abs(x_joint[4:]).max())
    np.testing.assert_allclose(np.linalg.inv(Lam + prior[4:, 4:]), P_joint[4:, 4:], rtol=1e-8)
    np.testing.assert_allclose(s0 - K @ b, x_joint[:4], rtol=1e-8, atol=1e-6)

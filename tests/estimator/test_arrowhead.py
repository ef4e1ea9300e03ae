"""The arrowhead solver of the joint information against dense linear algebra, and the fusion stages built
on it against the dense formulas they replace."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse

import estimator
from estimator.arrowhead import (
    ArrowheadInformation,
    ConstrainedInverse,
    constrained_solution,
    owners,
    sparse_information,
)
from estimator.problem import N_TERMS, ParameterIndex
from estimator.sensor_fusion import (
    active_parameters,
    constraint_matrix,
    fuse_adsb_wam_staged,
    fuse_radar,
    prior_sigmas,
)
from simulator import simulate

TOL = 1e-10
FUSION_RTOL = 1e-6
"""Against the dense formulas on a real problem: its information mixes metres, seconds and gains (condition
numbers near 1e9), so the two orders of elimination agree to ~1e-8 relative, not to the bit."""


def _random_arrowhead(rng, shared=7, aircraft=9, width=3, drop=((2, 1),)):
    """A random SPD arrowhead matrix in shuffled order, with its owners and slots; ``drop`` (aircraft, slot)
    pairs are left out of the selection."""
    n = shared + aircraft * width
    J = np.zeros((n, n))
    for t in range(aircraft):
        idx = list(rng.choice(shared, min(4, shared), replace=False)) + [shared + t * width + s for s in range(width)]
        X = rng.normal(size=(12, len(idx)))
        J[np.ix_(idx, idx)] += X.T @ X
    J += 0.1 * np.eye(n)
    owner = np.array([-1] * shared + [t for t in range(aircraft) for _ in range(width)])
    slot = np.array([-1] * shared + [s for _ in range(aircraft) for s in range(width)])
    keep = np.array([i for i in range(n) if (owner[i], slot[i]) not in drop])
    perm = rng.permutation(keep.size)
    keep = keep[perm]
    return J[np.ix_(keep, keep)], owner[keep], slot[keep]


@pytest.mark.parametrize("shared,aircraft", [(7, 9), (0, 5), (6, 0)])
def test_solves_and_inverse_diagonals_equal_dense_algebra(shared, aircraft):
    rng = np.random.default_rng(11 + shared + aircraft)
    J, owner, slot = _random_arrowhead(rng, shared=shared, aircraft=aircraft, drop=((2, 1),) if aircraft else ())
    n = J.shape[0]
    arrow = ArrowheadInformation.factor(scipy.sparse.csr_array(J), owner, slot)
    P = np.linalg.inv(J)
    scale = np.abs(P).max()
    b = rng.normal(size=(n, 3))
    np.testing.assert_allclose(arrow.solve(b), P @ b, rtol=0, atol=TOL * scale * np.abs(b).max() * n)
    np.testing.assert_allclose(arrow.solve(b[:, 0]), P @ b[:, 0], rtol=0, atol=TOL * scale * np.abs(b).max() * n)
    np.testing.assert_allclose(arrow.inverse_diagonal(), np.diag(P), rtol=TOL)
    sh = np.flatnonzero(owner < 0)
    np.testing.assert_allclose(arrow.shared_covariance(), P[np.ix_(sh, sh)], rtol=0, atol=TOL * scale)
    M = scipy.sparse.random(n, 40, density=0.2, random_state=5, format="csr")
    Md = M.toarray()
    np.testing.assert_allclose(arrow.quadratic_diagonal(M), np.diag(P @ Md @ Md.T @ P), rtol=1e-9)


def test_the_row_chunks_do_not_change_the_diagonals(monkeypatch):
    rng = np.random.default_rng(3)
    J, owner, slot = _random_arrowhead(rng, shared=8, aircraft=30)
    M = scipy.sparse.random(J.shape[0], 25, density=0.3, random_state=2, format="csr")
    arrow = ArrowheadInformation.factor(scipy.sparse.csr_array(J), owner, slot)
    whole = arrow.inverse_diagonal(), arrow.quadratic_diagonal(M)
    monkeypatch.setattr("estimator.arrowhead.ROW_CHUNK_ELEMENTS", 8 * 5)  # five rows per chunk
    chunked = arrow.inverse_diagonal(), arrow.quadratic_diagonal(M)
    for a, b in zip(whole, chunked, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-13)


def test_constrained_solution_equals_the_closed_form():
    """δ = Pη − PCᵀ(CPCᵀ)⁻¹(CPη − c0), P_c = P − PCᵀ(CPCᵀ)⁻¹CP, and Cδ = c0."""
    rng = np.random.default_rng(7)
    J, owner, slot = _random_arrowhead(rng)
    n = J.shape[0]
    C, c0, eta = rng.normal(size=(2, n)), rng.normal(size=2), rng.normal(size=n)
    block = np.sort(np.flatnonzero(owner < 0))[:4]
    delta, var, cov = constrained_solution(
        ArrowheadInformation.factor(scipy.sparse.csr_array(J), owner, slot), eta, C, c0, block
    )
    P = np.linalg.inv(J)
    PC = P @ C.T
    S = C @ PC
    Pc = P - PC @ np.linalg.solve(S, PC.T)
    np.testing.assert_allclose(delta, P @ eta - PC @ np.linalg.solve(S, C @ P @ eta - c0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(var, np.diag(Pc), rtol=1e-10)
    np.testing.assert_allclose(cov, Pc[np.ix_(block, block)], rtol=0, atol=1e-12)
    np.testing.assert_allclose(C @ delta, c0, atol=1e-12)
    with pytest.raises(ValueError, match="shared"):
        constrained_solution(
            ArrowheadInformation.factor(scipy.sparse.csr_array(J), owner, slot),
            eta,
            C,
            c0,
            np.flatnonzero(owner >= 0)[:1],
        )


@pytest.mark.parametrize("q", [0, 2])
def test_constrained_inverse_equals_the_closed_form(q):
    """P_c b, diag P_c and diag(P_c M Mᵀ P_c) with P_c = P − PCᵀ(CPCᵀ)⁻¹CP, and the constrained maximiser."""
    rng = np.random.default_rng(17 + q)
    J, owner, slot = _random_arrowhead(rng)
    n = J.shape[0]
    C, c0, eta = rng.normal(size=(q, n)), rng.normal(size=q), rng.normal(size=n)
    pc = ConstrainedInverse.of(ArrowheadInformation.factor(scipy.sparse.csr_array(J), owner, slot), C)
    P = np.linalg.inv(J)
    PC = P @ C.T
    Pc = P - PC @ np.linalg.solve(C @ PC, PC.T) if q else P
    M = scipy.sparse.random(n, 30, density=0.2, random_state=4, format="csr")
    Md, b = M.toarray(), rng.normal(size=(n, 3))
    scale = np.abs(P).max()
    np.testing.assert_allclose(pc.apply(b), Pc @ b, rtol=0, atol=1e-10 * scale * np.abs(b).max() * n)
    np.testing.assert_allclose(pc.diagonal(), np.diag(Pc), rtol=1e-9)
    np.testing.assert_allclose(pc.quadratic_diagonal(M), np.diag(Pc @ Md @ Md.T @ Pc), rtol=1e-8)
    delta = pc.solution(eta, C, c0)
    np.testing.assert_allclose(delta, constrained_solution(pc.arrow, eta, C, c0, np.arange(0))[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(C @ delta, c0, atol=1e-12)


def test_coupled_aircraft_are_refused():
    rng = np.random.default_rng(1)
    J, owner, slot = _random_arrowhead(rng, drop=())
    a, b = np.flatnonzero(owner == 0)[0], np.flatnonzero(owner == 1)[0]
    J[a, b] = J[b, a] = 0.01
    with pytest.raises(ValueError, match="not an arrowhead"):
        ArrowheadInformation.factor(scipy.sparse.csr_array(J), owner, slot)


# --- the fusion stages against the dense formulas they replace -------------------------------------------


def _dense(size, parts):
    Lam, eta = np.zeros((size, size)), np.zeros(size)
    for part in parts:
        for blk in part.blocks:
            Lam[np.ix_(blk.index, blk.index)] += blk.info
            eta[blk.index] += blk.vector
    return Lam, eta


def _dense_constrained(Lam, eta, C, c0):
    P = np.linalg.inv(Lam)
    delta = P @ eta
    PC = P @ C.T
    S = C @ PC
    return delta - PC @ np.linalg.solve(S, C @ delta - c0), P - PC @ np.linalg.solve(S, PC.T)


@pytest.fixture(scope="module", params=["adsb and wam", "adsb only", "wam only"])
def adsb_wam_pass(request):
    """small_full at its first ADS-B/WAM pass: problem, state and the pass's track parts. Without WAM the
    ADS-B/WAM stage has no shared terms; without ADS-B it has no aircraft's own terms."""
    recording = simulate("small_full", 5).recording
    if request.param == "adsb only":
        recording = replace(recording, wam=None)
    elif request.param == "wam only":
        recording = replace(recording, adsb=None)
    problem = estimator.prepare(recording, {"iterations": 2})
    state = estimator.initial_state(problem)
    radar_parts = None
    while state.phase != "adsb_wam":
        radar_parts = [estimator.track_pass(problem, state, c) for c in estimator.track_chunks(problem, 2)]
        before, state = state, estimator.fuse(problem, state, radar_parts)
    parts = [estimator.track_pass(problem, state, c) for c in estimator.track_chunks(problem, 2)]
    return problem, before, radar_parts, state, parts


def test_radar_fusion_equals_the_dense_constrained_gaussian(adsb_wam_pass):
    problem, before, radar_parts, _, _ = adsb_wam_pass
    result = fuse_radar(problem, before.x, radar_parts)
    idx = problem.index
    a = np.flatnonzero(active_parameters(idx.size, radar_parts))
    psig = prior_sigmas(problem)
    Lam, eta = _dense(idx.size, radar_parts)
    C = constraint_matrix(problem, active_parameters(idx.size, radar_parts))
    delta, P = _dense_constrained(
        Lam[np.ix_(a, a)] + np.diag(psig[a] ** -2), eta[a] - before.x[a] / psig[a] ** 2, C[:, a], -C @ before.x
    )
    np.testing.assert_allclose(result.step[a], delta, rtol=0, atol=1e-9 * np.sqrt(np.diag(P)).max())
    np.testing.assert_allclose(result.sigma[a], np.sqrt(np.diag(P)), rtol=FUSION_RTOL)
    nt = N_TERMS * idx.n_channels
    ta = a[a < nt]
    sd = np.sqrt(np.diag(P)[: ta.size])
    got = result.theta_cov[np.ix_(ta, ta)] / np.outer(sd, sd)  # in correlation units
    np.testing.assert_allclose(got, P[: ta.size, : ta.size] / np.outer(sd, sd), rtol=0, atol=FUSION_RTOL)


def test_staged_adsb_wam_fusion_equals_the_dense_consider_covariance(adsb_wam_pass):
    """Free terms f (the aircraft's delays and ADS-B time biases, the WAM terms) under the delay conventions
    C_d: δ_f = P_c e_f + E c0, Cov(f) = P_c + S P_θ Sᵀ with S = −P_c Λ_fθ, the channel terms θ held; the time
    reference shifted to the mean ADS-B latency; and the joint bound; all formed densely here."""
    problem, _, _, state, parts = adsb_wam_pass
    from estimator.sensor_fusion import adsb_columns, time_columns

    x = state.x.copy()
    x[time_columns(problem)] += state.time_shift_s
    result = fuse_adsb_wam_staged(problem, x, parts, state.theta_cov, state.radar_sigma)
    idx = problem.index
    active = active_parameters(idx.size, parts)
    psig = prior_sigmas(problem)
    Lam, eta = _dense(idx.size, parts)
    nt, nr = N_TERMS * idx.n_channels, idx.radar_size
    aux, rad = np.flatnonzero(active[nt:]) + nt, np.flatnonzero(active[:nt])
    C_all = constraint_matrix(problem, active)
    C = C_all[[i for i in range(C_all.shape[0]) if np.any(C_all[i, nt:nr])]]  # the fleet-mean delays
    assert C.shape[0] >= 1 and not np.any(C[:, :nt]) and not np.any(C[:, nr:])
    delta, Pc = _dense_constrained(
        Lam[np.ix_(aux, aux)] + np.diag(psig[aux] ** -2), eta[aux] - x[aux] / psig[aux] ** 2, C[:, aux], -C @ x
    )
    S = -Pc @ Lam[np.ix_(aux, rad)]
    P_r = state.theta_cov[np.ix_(rad, rad)]
    cov_aa, cov_ar = Pc + S @ P_r @ S.T, S @ P_r
    var = state.radar_sigma**2
    var[aux] = np.diag(cov_aa)
    ia = np.searchsorted(aux, adsb_columns(problem, active))
    x_ref = x.copy()
    x_ref[aux] += delta
    np.testing.assert_allclose(C @ x_ref, 0.0, atol=1e-9)  # the delay conventions hold after the step
    shift = 0.0
    if ia.size:  # the time reference: the mean ADS-B latency
        var_mu = cov_aa[np.ix_(ia, ia)].mean()
        shift = x_ref[aux[ia]].mean()
        tcols = time_columns(problem)
        for i in tcols[active[tcols]]:
            c = cov_aa[np.searchsorted(aux, i), ia].mean() if i >= nt else cov_ar[ia, np.searchsorted(rad, i)].mean()
            var[i] += var_mu - 2.0 * c
        x_ref[tcols[active[tcols]]] -= shift
    sig = np.sqrt(np.diag(cov_aa)).max()
    np.testing.assert_allclose(result.x[aux], x_ref[aux], rtol=0, atol=1e-9 * sig)
    np.testing.assert_allclose(result.x[rad], x[rad] - np.where(np.isin(rad, time_columns(problem)), shift, 0.0))
    assert result.shift_s == pytest.approx(shift, abs=1e-9 * sig)
    np.testing.assert_allclose(result.sigma[active], np.sqrt(var[active]), rtol=FUSION_RTOL)
    a = np.flatnonzero(active)
    _, P_joint = _dense_constrained(
        Lam[np.ix_(a, a)] + np.diag(psig[a] ** -2), np.zeros(a.size), C_all[:, a], np.zeros(len(C_all))
    )
    np.testing.assert_allclose(result.crlb[a], np.sqrt(np.diag(P_joint)), rtol=FUSION_RTOL)


def test_sparse_information_keeps_only_the_selection(adsb_wam_pass):
    problem, _, _, _, parts = adsb_wam_pass
    size = problem.index.size
    dense, eta = _dense(size, parts)
    sel = np.flatnonzero(active_parameters(size, parts))[::2]
    Lam, e = sparse_information(size, parts, sel)
    np.testing.assert_allclose(Lam.toarray(), dense[np.ix_(sel, sel)], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(e, eta[sel], rtol=1e-12, atol=1e-12)


def test_owners_follow_the_parameter_layout():
    idx = ParameterIndex(n_channels=3, n_tracks=5, n_adsb=5, n_cells=4, n_wam=2)
    t = np.arange(idx.n_tracks)
    params = np.concatenate(
        [idx.delay(t, 0), idx.delay(t, 1), idx.adsb_time(t), idx.theta(0), [idx.cell(0, 1), idx.wam_time(0)]]
    )
    owner, slot = owners(idx, params)
    np.testing.assert_array_equal(owner, np.concatenate([t, t, t, np.full(N_TERMS + 2, -1)]))
    np.testing.assert_array_equal(
        slot, np.concatenate([np.zeros_like(t), np.ones_like(t), np.full_like(t, 2), np.full(N_TERMS + 2, -1)])
    )

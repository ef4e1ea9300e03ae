"""The paper's rearranged (coupled) Kalman filter, equations (5)-(17) one by one (paper 3.1, Figures 2-3)."""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from estimator.filters.measurements import TrackMeasurements, _prepare
from estimator.filters.models import (
    BiasProjection,
    H_POS,
    _array,
    _check_key,
    _finite_scalar,
    _readonly,
    _symmetric_positive_definite,
    initial_covariance,
    transition_matrix,
)


# ----------------------------------------------------------------------------------------------
# The rearranged (coupled) Kalman filter
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CoupledState:
    """State of the paper's rearranged track bias filter (Figures 2 and 3). Immutable; arrays are read-only.

    ``estimate``: tuple of N vectors; ``estimate[0]`` (4,) = (x, y, vx, vy) of the current segment at
    time ``t``, ``estimate[n]`` (m_n,) = bias vector of sensor ``keys[n - 1]``.
    ``covariance``: tuple of N tuples; ``covariance[i]`` holds ``N - i`` matrices and
    ``covariance[i][j - i] = C_{i,j}`` (m_i, m_j) for ``j >= i``.
    ``keys``: sensor keys in order of first appearance, ``len(keys) == N - 1``.
    ``t``: time (s) of ``estimate[0]``: of the last filtered measurement or of the segment start; ``nan``
    before the first segment.
    ``n_segments``: number of segments started so far.
    """

    estimate: tuple[np.ndarray, ...]
    covariance: tuple[tuple[np.ndarray, ...], ...]
    keys: tuple[Hashable, ...] = ()
    t: float = math.nan
    n_segments: int = 0

    @property
    def n_blocks(self) -> int:
        """N, the length of ``estimate`` (1 + number of sensors)."""
        return len(self.estimate)

    def block(self, key: Hashable) -> int | None:
        """Index ``n`` of ``key`` in ``estimate`` (``n >= 1``), or ``None`` if the sensor is not yet in the state."""
        try:
            return self.keys.index(key) + 1
        except ValueError:
            return None

    def bias_size(self, key: Hashable) -> int:
        """Size ``m`` of the bias vector of the sensor ``key`` (KeyError if unknown)."""
        n = self.block(key)
        if n is None:
            raise KeyError(key)
        return int(self.estimate[n].shape[0])

    def cross_covariance(self, i: int, j: int) -> np.ndarray:
        """``C_{i,j}`` for any ``0 <= i, j < N``: ``covariance[i][j-i]`` or its transpose. Shape (m_i, m_j)."""
        return self.covariance[i][j - i] if i <= j else self.covariance[j][i - j].T


def initial_state() -> CoupledState:
    """The empty filter: no sensor, no segment yet (``estimate[0]`` and ``C_00`` zero until :func:`start_segment`)."""
    return CoupledState(estimate=(_readonly(np.zeros(4)),), covariance=((_readonly(np.zeros((4, 4))),),))


def start_segment(
    state: CoupledState, t0: float, z0: Any, velocity: Any, sigma_pos: float, sigma_vel: float
) -> CoupledState:
    """Start a constant-velocity segment (paper 3.1, eq. 5).

    ``estimate[0] = (z0[0], z0[1], velocity[0], velocity[1])`` at time ``t0``; ``covariance[0][0] = C_00``
    of eq. (5); ``covariance[0][i] = 0`` (4, m_i) for every ``i >= 1``; all bias blocks and their
    covariances unchanged.  ``z0`` (2,) is the horizontal position of the first measurement of the segment,
    ``velocity`` (2,) the rough (monosensor) velocity estimate.  The first measurement is then filtered by
    :func:`update` like every other one (with ``T = 0`` if its time is ``t0``).
    """
    t0 = _finite_scalar("t0", t0)
    z0 = _array("z0", z0, (2,))
    velocity = _array("velocity", velocity, (2,))
    c00 = initial_covariance(sigma_pos, sigma_vel)
    e0 = _readonly(np.concatenate([z0, velocity]))
    row0 = (c00,) + tuple(_readonly(np.zeros((4, e.shape[0]))) for e in state.estimate[1:])
    return CoupledState(
        estimate=(e0,) + state.estimate[1:],
        covariance=(row0,) + state.covariance[1:],
        keys=state.keys,
        t=t0,
        n_segments=state.n_segments + 1,
    )


def add_sensor(state: CoupledState, key: Hashable, prior_cov: Any) -> CoupledState:
    """Append a sensor on first sight (paper 3.1, Figure 3).

    A zero bias vector (m,) is appended to ``estimate``; a zero cross covariance (m_j, m) is appended to
    every existing ``covariance[j]``; a new list ``(C_sensor,)`` is appended to ``covariance``.
    ``prior_cov`` = ``C_sensor`` (m, m), symmetric positive definite.
    """
    key = _check_key(key)
    if state.block(key) is not None:
        raise ValueError(f"sensor {key!r} is already in the state")
    c_sensor = _symmetric_positive_definite(f"prior covariance of sensor {key!r}", prior_cov)
    m = c_sensor.shape[0]
    covariance = tuple(
        row + (_readonly(np.zeros((e.shape[0], m))),) for row, e in zip(state.covariance, state.estimate)
    )
    return CoupledState(
        estimate=state.estimate + (_readonly(np.zeros(m)),),
        covariance=covariance + ((c_sensor,),),
        keys=state.keys + (key,),
        t=state.t,
        n_segments=state.n_segments,
    )


def predict(state: CoupledState, t: float) -> CoupledState:
    """Predict to time ``t`` (eqs. 6-9), ``T = t - state.t >= 0``.

    ``estimate[0] = F estimate[0]`` (7); ``covariance[0][0] = F C_00 F^T`` (8);
    ``covariance[0][j] = F covariance[0][j]`` for ``j >= 1`` (9); biases constant, no process noise.
    """
    t = _finite_scalar("t", t)
    if state.n_segments == 0:
        raise ValueError("no segment started: call start_segment before filtering measurements")
    T = t - state.t
    if T < 0.0:
        raise ValueError(
            f"time {t} is before the filter time {state.t}: measurements of a segment must be in time order"
        )
    F = transition_matrix(T)
    e0 = _readonly(F @ state.estimate[0])
    row0 = state.covariance[0]
    new_row0 = (_readonly(F @ row0[0] @ F.T),) + tuple(_readonly(F @ c) for c in row0[1:])
    return CoupledState(
        estimate=(e0,) + state.estimate[1:],
        covariance=(new_row0,) + state.covariance[1:],
        keys=state.keys,
        t=t,
        n_segments=state.n_segments,
    )


def residual(z: np.ndarray, estimate0: np.ndarray, H_b: np.ndarray | None, bias: np.ndarray | None) -> np.ndarray:
    """``res = x_m - H_pos estimate[0] - H_b estimate[n]`` (eq. 11); the ``H_b`` term dropped if ``H_b`` is None.

    Shapes: ``z`` (2,), ``estimate0`` (4,), ``H_b`` (2, m), ``bias`` (m,) -> (2,).
    """
    res = z - H_POS @ estimate0
    if H_b is not None:
        res = res - H_b @ bias
    return res


def residual_covariance(
    covariance: tuple[tuple[np.ndarray, ...], ...], n: int | None, H_b: np.ndarray | None, R: np.ndarray
) -> np.ndarray:
    """Residual covariance ``S_res`` of eq. (12). Shape (2, 2).

    ``S = H_pos C_00 H_pos^T + H_pos C_{0,n} H_b^T + H_b C_{0,n}^T H_pos^T + H_b C_{n,n} H_b^T + R`` with
    ``C_{0,n} = covariance[0][n]`` and ``C_{n,n} = covariance[n][0]``; without bias terms
    (``n``/``H_b`` None) ``S = H_pos C_00 H_pos^T + R``.
    """
    S = H_POS @ covariance[0][0] @ H_POS.T
    if H_b is not None:
        c0n = covariance[0][n]
        S = S + H_POS @ c0n @ H_b.T + H_b @ c0n.T @ H_POS.T + H_b @ covariance[n][0] @ H_b.T
    return S + R


def cross_covariances(
    covariance: tuple[tuple[np.ndarray, ...], ...], n: int | None, H_b: np.ndarray | None
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The lists ``B[i]`` (2, m_i) and ``BT[i]`` (m_i, 2), ``0 <= i < N``, of eqs. (13)-(14).

    ``B[i] = (H P)[:, block i] = H_pos C_{0,i} + H_b C_{n,i}`` and ``BT[i] = B[i]^T``, written as the paper
    does with the stored blocks:

    * ``i < n`` (13): ``B[i] = H_pos covariance[0][i] + H_b covariance[i][n-i]^T``,
      ``BT[i] = covariance[0][i]^T H_pos^T + covariance[i][n-i] H_b^T``;
    * ``i >= n`` (14): ``B[i] = H_pos covariance[0][i] + H_b covariance[n][i-n]``,
      ``BT[i] = covariance[0][i]^T H_pos^T + covariance[n][i-n]^T H_b^T`` (``covariance[n][i-n]`` is
      ``C_{n,i}``; the printed ``covariance[i][i-n]`` coincides with it only for ``i = n``).

    Here ``covariance[0][i]`` is ``C_{0,i}`` (``C_00`` for ``i = 0``).  Without bias terms only the ``H_pos``
    terms remain.
    """
    N = len(covariance)
    B: list[np.ndarray] = []
    BT: list[np.ndarray] = []
    row0 = covariance[0]
    for i in range(N):
        c0i = row0[i]
        b = H_POS @ c0i
        bt = c0i.T @ H_POS.T
        if H_b is not None:
            if i < n:
                cin = covariance[i][n - i]  # C_{i,n}
                b = b + H_b @ cin.T
                bt = bt + cin @ H_b.T
            else:
                cni = covariance[n][i - n]  # C_{n,i}
                b = b + H_b @ cni
                bt = bt + cni.T @ H_b.T
        B.append(b)
        BT.append(bt)
    return B, BT


def kalman_gains(BT: list[np.ndarray], S: np.ndarray) -> list[np.ndarray]:
    """``K[i] = BT[i] S_res^{-1}`` (eq. 15), each (m_i, 2); computed as ``solve(S^T, BT[i]^T)^T``."""
    return [np.linalg.solve(S.T, bt.T).T for bt in BT]


def updated_blocks(
    estimate: tuple[np.ndarray, ...],
    covariance: tuple[tuple[np.ndarray, ...], ...],
    K: list[np.ndarray],
    B: list[np.ndarray],
    res: np.ndarray,
) -> tuple[tuple[np.ndarray, ...], tuple[tuple[np.ndarray, ...], ...]]:
    """Filtered ``estimate`` and ``covariance`` (eqs. 16-17), as new read-only blocks.

    ``estimate[i] += K[i] res`` (16); ``covariance[i][j] -= K[i] B[i+j]`` for ``0 <= j < N - i`` (17).

    The diagonal blocks ``C_{i,i} = covariance[i][0]`` are then replaced by their symmetric part
    ``(C + C^T) / 2``.  The triangular storage stands for a symmetric matrix, but eqs. (13)-(14) read a
    diagonal block as ``C_{i,i}`` in ``B`` and as ``C_{i,i}^T`` in ``BT``; left alone, the rounding-level
    antisymmetric part of ``C_{0,0}`` is amplified from one update to the next (by ~1e8 over 20-30 plots of
    one segment), which the dense Kalman form does not do.  In exact arithmetic this step changes nothing.
    """
    N = len(estimate)
    new_estimate = tuple(_readonly(estimate[i] + K[i] @ res) for i in range(N))
    new_covariance = []
    for i in range(N):
        row = [covariance[i][j] - K[i] @ B[i + j] for j in range(N - i)]
        row[0] = 0.5 * (row[0] + row[0].T)
        new_covariance.append(tuple(_readonly(c) for c in row))
    return new_estimate, tuple(new_covariance)


def _bias_projection_matrix(H_b: BiasProjection, estimate0: np.ndarray, m: int, key: Hashable) -> np.ndarray:
    """``H_b`` as a (2, m) array: the array itself, or ``H_b(estimate0)`` for a callable."""
    if callable(H_b):
        value = H_b(estimate0.copy())
        return _array(f"H_b({estimate0.tolist()}) of sensor {key!r}", value, (2, m))
    return _array(f"H_b of sensor {key!r}", H_b, (2, m))


def update(
    state: CoupledState, t: float, z: Any, R: Any, key: Hashable | None, H_b: BiasProjection, prior_cov: Any = None
) -> CoupledState:
    """Filter one measurement with the rearranged Kalman filter (paper 3.1, eqs. 6-17).

    Predicts ``state`` to ``t`` (eqs. 6-9); appends the sensor ``key`` with prior ``prior_cov`` (m, m) if
    it is new (``prior_cov`` is ignored for a known sensor); evaluates ``H_b`` (2, m) -- a callable is
    called with the *predicted* ``estimate[0]`` (4,), so the time-bias column of eqs. (18)-(20) can use the
    filter's own velocity (estimation note 7); forms the residual (11), ``S_res`` (12), ``B``/``BT``
    (13)-(14), the gains (15) and the filtered blocks (16)-(17).

    ``z`` (2,) measured horizontal position, ``R`` (2, 2) its covariance (symmetric positive definite).
    ``key=None`` together with ``H_b=None`` is a measurement without bias terms.
    """
    z = _array("z", z, (2,))
    R = _symmetric_positive_definite("R", R, 2)
    if key is None:
        if H_b is not None:
            raise ValueError("a measurement without sensor (key None) must have H_b None")
    else:
        _check_key(key)
        if H_b is None:
            raise ValueError(
                f"measurement of sensor {key!r} has no H_b; use key None for a measurement without bias terms"
            )
        if state.block(key) is None and prior_cov is None:
            raise ValueError(f"sensor {key!r} is new and no prior covariance was given")

    state = predict(state, t)
    n: int | None = None
    Hb: np.ndarray | None = None
    if key is not None:
        if state.block(key) is None:
            state = add_sensor(state, key, prior_cov)
        n = state.block(key)
        Hb = _bias_projection_matrix(H_b, state.estimate[0], state.estimate[n].shape[0], key)

    res = residual(z, state.estimate[0], Hb, state.estimate[n] if n is not None else None)
    S = residual_covariance(state.covariance, n, Hb, R)
    B, BT = cross_covariances(state.covariance, n, Hb)
    K = kalman_gains(BT, S)
    estimate, covariance = updated_blocks(state.estimate, state.covariance, K, B, res)
    return CoupledState(
        estimate=estimate, covariance=covariance, keys=state.keys, t=state.t, n_segments=state.n_segments
    )


def full_state(state: CoupledState) -> tuple[np.ndarray, np.ndarray, tuple[Hashable, ...]]:
    """The dense estimate and covariance: ``x`` (D,), ``P`` (D, D), ``keys``.

    ``D = 4 + sum(m_n)``; ``x = [estimate[0], estimate[1], ..., estimate[N-1]]``; the ``(i, j)`` block of
    ``P`` is ``C_{i,j}`` (``covariance[i][j-i]`` for ``i <= j``, its transpose below the diagonal).
    ``keys[n - 1]`` is the sensor of ``estimate[n]``.
    """
    sizes = [e.shape[0] for e in state.estimate]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    D = int(offsets[-1])
    x = np.concatenate(state.estimate)
    P = np.zeros((D, D))
    N = len(sizes)
    for i in range(N):
        for j in range(i, N):
            c = state.covariance[i][j - i]
            P[offsets[i] : offsets[i + 1], offsets[j] : offsets[j + 1]] = c
            if j > i:
                P[offsets[j] : offsets[j + 1], offsets[i] : offsets[i + 1]] = c.T
    return x, P, state.keys


class CoupledTrackFilter:
    """Stateful convenience wrapper of the pure functions above (the paper's rearranged Kalman filter).

    ``self.state`` is a :class:`CoupledState`; each method replaces it by the returned state.
    """

    def __init__(self, state: CoupledState | None = None) -> None:
        self.state = initial_state() if state is None else state

    def start_segment(
        self, t0: float, z0: Any, velocity: Any, sigma_pos: float, sigma_vel: float
    ) -> "CoupledTrackFilter":
        self.state = start_segment(self.state, t0, z0, velocity, sigma_pos, sigma_vel)
        return self

    def add_sensor(self, key: Hashable, prior_cov: Any) -> "CoupledTrackFilter":
        self.state = add_sensor(self.state, key, prior_cov)
        return self

    def update(
        self, t: float, z: Any, R: Any, key: Hashable | None, H_b: BiasProjection, prior_cov: Any = None
    ) -> "CoupledTrackFilter":
        self.state = update(self.state, t, z, R, key, H_b, prior_cov)
        return self

    def full_state(self) -> tuple[np.ndarray, np.ndarray, tuple[Hashable, ...]]:
        return full_state(self.state)


def run_coupled_filter(
    measurements: TrackMeasurements | Sequence[tuple],
    segments: Any,
    sigma_pos: float,
    sigma_vel: float,
    priors: Mapping[Hashable, Any],
) -> CoupledState:
    """Run the rearranged filter (paper 3.1) over a whole track; returns the final :class:`CoupledState`.

    ``measurements``: a :class:`TrackMeasurements` (then ``segments`` must be None), or a sequence of
    records ``(t, z, R, key, H_b)`` with ``segments = (segment (n,), segment_velocity (S, 2))``.
    ``priors[key]`` = ``C_sensor`` (m, m) of each sensor.  At the first measurement ``k`` of each segment
    ``s``, :func:`start_segment` with ``z0 = z[k]``, ``velocity = segment_velocity[s]`` and eq. (5); then
    every measurement, that first one included, goes through :func:`update`.  ``full_state`` of the result
    gives the last segment's kinematics at the last measurement time and all biases in order of first
    appearance (:func:`sensor_order`).
    """
    tm, priors = _prepare(measurements, segments, sigma_pos, sigma_vel, priors)
    state = initial_state()
    starts = set(tm.segment_starts().tolist())
    for k in range(len(tm)):
        try:
            if k in starts:
                state = start_segment(state, tm.t[k], tm.z[k], tm.segment_velocity[tm.segment[k]], sigma_pos, sigma_vel)
            kk = tm.key[k]
            state = update(
                state, tm.t[k], tm.z[k], tm.R[k], kk, tm.bias_projection(k), priors[kk] if kk is not None else None
            )
        except ValueError as exc:
            raise ValueError(f"measurement {k}: {exc}") from exc
    return state

"""Generic track bias estimator (paper section 3.1) and the independent references it is checked against.

Three implementations of one estimate
-------------------------------------
The track bias estimator of one aircraft estimates, jointly, the kinematic state of the current
constant-velocity segment, ``(x, y, vx, vy)`` on the system stereographic plane, and the bias vector of
every sensor that has fed the track.  Because there is no process noise (eq. 6 has no ``Q``), over the
whole track this is linear weighted least squares with priors (estimation note 1); three codes compute it:

* :func:`update` & co. / :func:`run_coupled_filter` -- the paper's *rearranged* Kalman filter, state
  held as the list ``estimate`` and the triangular list of lists ``covariance`` (Figures 2 and 3),
  equations (5)-(17) implemented one by one.  This is the reference for fidelity to the paper.
* :class:`DenseStackedFilter` / :func:`run_dense_filter` -- a textbook Kalman filter on the dense stacked
  state ``[x, y, vx, vy, biases of sensor 1, biases of sensor 2, ...]``, with dense ``F`` and ``H``.
* :func:`batch_information_solution` -- batch weighted least squares in information form over all
  segments' kinematic states and all biases at once, with the same priors.

For fixed (array) ``H_b`` all three give the same estimate and covariance up to rounding; for a
callable ``H_b`` (evaluated at the filter's own predicted kinematics) the two filters agree.

Notation and shapes
-------------------
``N`` = number of blocks of ``estimate`` (1 kinematic block + one block per sensor seen);
``m_n`` = size of the bias vector of the sensor in block ``n`` (``n >= 1``); ``C_{i,j}`` = cross
covariance of ``estimate[i]`` and ``estimate[j]``, shape ``(m_i, m_j)`` with ``m_0 = 4``; stored, for
``i <= j``, at ``covariance[i][j - i]`` (Figure 3), and ``C_{j,i} = C_{i,j}^T``.  The measurement
model of one plot (eqs. 2-4, 10, 11) is ``z = H_pos estimate[0] + H_b estimate[n] + noise``,
``noise ~ N(0, R)``, ``z`` the horizontal stereographic position (2,), ``R`` (2, 2), ``H_b`` (2, m_n).

Reading of the paper (section 3.1) where it leaves room
--------------------------------------------------------
* **Segment start.** ``estimate[0]`` is set to ``(x, y)`` of the *first measurement of the segment*
  and the rough velocity, ``covariance[0][0] = C_00`` of eq. (5), and ``covariance[0][i] = 0`` for
  every ``i >= 1``; the bias blocks and their covariances are kept.  The paper then says that *each*
  measurement of the segment is processed by the filter ("for each measurement in the constant velocity
  segment ... we must process it"), so the first one is filtered too, with ``T = 0`` (eq. 6 is then
  the identity).  Its position therefore enters twice, once as the prior mean and once as a
  measurement; with ``sigma_pos**2`` well above ``R`` (the paper's "quite big" initial values) the
  effect on the estimate is negligible, and the batch reference uses the same prior so that the three
  implementations agree exactly.  :func:`start_segment` accepts any ``z0``, so a caller who wants an
  independent position prior can supply one.
* **Time of the prediction.** ``T`` of eq. (6) is the time since the previous filtering step, or since
  :func:`start_segment` for the first measurement of a segment.  Times must not decrease within a
  segment.
* **Eq. (14).** As printed it uses ``covariance[i][i-n]`` (that is ``C_{i,2i-n}``); the block the
  Kalman algebra needs, ``(H P)_{:, i} = H_pos C_{0,i} + H_b C_{n,i}`` with ``C_{n,i}`` at
  ``covariance[n][i-n]`` for ``i >= n``, is used here (both agree for ``i = n``).
* **No bias terms.** A measurement whose sensor is already corrected has no ``H_b`` (paper 3.1: "an
  undefined matrix, and all the terms related with it ... must be neglected"): pass ``key=None`` and
  ``H_b=None``; eqs. (11)-(14) then keep only their ``H_pos`` terms.  Such a measurement still updates
  the biases through their correlation with the kinematics.
* **Symmetric diagonal blocks.** After eq. (17) each diagonal block ``covariance[i][0]`` is replaced by its
  symmetric part (see :func:`updated_blocks`): a no-op in exact arithmetic that keeps rounding errors from
  growing (without it the filter drifts from the dense one by ~1e-8 relative within one segment).
* **New sensor.** Appending the sensor (zero estimate, zero cross covariances, prior ``C_sensor``) and
  predicting commute (eq. 9 maps zero blocks to zero), so :func:`update` predicts first and appends
  second.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

__all__ = [
    "H_POS",
    "CoupledState",
    "CoupledTrackFilter",
    "DenseStackedFilter",
    "TrackMeasurements",
    "add_sensor",
    "batch_information_solution",
    "cross_covariances",
    "full_state",
    "initial_covariance",
    "initial_state",
    "kalman_gains",
    "predict",
    "residual",
    "residual_covariance",
    "run_coupled_filter",
    "run_dense_filter",
    "sensor_order",
    "start_segment",
    "transition_matrix",
    "update",
    "updated_blocks",
]

BiasProjection = np.ndarray | Callable[[np.ndarray], np.ndarray] | None
"""``H_b`` of one measurement: a (2, m) array, a callable ``H_b(estimate0 (4,)) -> (2, m)`` evaluated at the
predicted ``estimate[0]``, or ``None`` for a measurement without bias terms."""


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


H_POS: np.ndarray = _readonly(np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]))
"""Position projection matrix of eq. (10), shape (2, 4)."""


# ----------------------------------------------------------------------------------------------
# Input validation
# ----------------------------------------------------------------------------------------------


def _finite_scalar(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number, got {value!r}") from exc
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def _positive_scalar(name: str, value: Any) -> float:
    v = _finite_scalar(name, value)
    if v <= 0.0:
        raise ValueError(f"{name} must be > 0, got {v}")
    return v


def _array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a new read-only float64 array of exactly ``shape``, all finite."""
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array of shape {shape}") from exc
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return _readonly(a)


def _symmetric_positive_definite(name: str, value: Any, m: int | None = None) -> np.ndarray:
    """``value`` as a read-only (m, m) symmetric positive definite matrix (symmetry to 1e-9 relative)."""
    a = np.array(value, dtype=np.float64) if not isinstance(value, np.ndarray) else value
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty square matrix, got shape {np.shape(a)}")
    if m is not None and a.shape != (m, m):
        raise ValueError(f"{name} must have shape {(m, m)}, got {a.shape}")
    a = _array(name, a, a.shape)
    scale = float(np.max(np.abs(a)))
    if np.max(np.abs(a - a.T)) > 1e-9 * scale:
        raise ValueError(f"{name} must be symmetric, got {a.tolist()}")
    try:
        np.linalg.cholesky(a)
    except np.linalg.LinAlgError as exc:
        raise ValueError(f"{name} must be positive definite, got {a.tolist()}") from exc
    return a


def _check_key(key: Any) -> Hashable:
    if key is None:
        raise ValueError("a sensor key must not be None (None marks a measurement without bias terms)")
    try:
        hash(key)
    except TypeError as exc:
        raise ValueError(f"sensor key {key!r} is not hashable") from exc
    return key


# ----------------------------------------------------------------------------------------------
# Equations (5) and (6)
# ----------------------------------------------------------------------------------------------


def initial_covariance(sigma_pos: float, sigma_vel: float) -> np.ndarray:
    """``C_00 = diag(sigma_pos², sigma_pos², sigma_vel², sigma_vel²)``, eq. (5). Shape (4, 4), read-only."""
    sp = _positive_scalar("sigma_pos", sigma_pos)
    sv = _positive_scalar("sigma_vel", sigma_vel)
    return _readonly(np.diag([sp * sp, sp * sp, sv * sv, sv * sv]))


def transition_matrix(T: float) -> np.ndarray:
    """Constant-velocity position prediction matrix ``F`` of eq. (6) for a step ``T`` (s). Shape (4, 4)."""
    T = _finite_scalar("T", T)
    F = np.eye(4)
    F[0, 2] = T
    F[1, 3] = T
    return _readonly(F)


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


def start_segment(state: CoupledState, t0: float, z0: Any, velocity: Any, sigma_pos: float,
                  sigma_vel: float) -> CoupledState:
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
    return CoupledState(estimate=(e0,) + state.estimate[1:], covariance=(row0,) + state.covariance[1:],
                        keys=state.keys, t=t0, n_segments=state.n_segments + 1)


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
    covariance = tuple(row + (_readonly(np.zeros((e.shape[0], m))),)
                       for row, e in zip(state.covariance, state.estimate))
    return CoupledState(estimate=state.estimate + (_readonly(np.zeros(m)),),
                        covariance=covariance + ((c_sensor,),), keys=state.keys + (key,), t=state.t,
                        n_segments=state.n_segments)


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
        raise ValueError(f"time {t} is before the filter time {state.t}: measurements of a segment must be "
                         "in time order")
    F = transition_matrix(T)
    e0 = _readonly(F @ state.estimate[0])
    row0 = state.covariance[0]
    new_row0 = (_readonly(F @ row0[0] @ F.T),) + tuple(_readonly(F @ c) for c in row0[1:])
    return CoupledState(estimate=(e0,) + state.estimate[1:], covariance=(new_row0,) + state.covariance[1:],
                        keys=state.keys, t=t, n_segments=state.n_segments)


def residual(z: np.ndarray, estimate0: np.ndarray, H_b: np.ndarray | None,
             bias: np.ndarray | None) -> np.ndarray:
    """``res = x_m - H_pos estimate[0] - H_b estimate[n]`` (eq. 11); the ``H_b`` term dropped if ``H_b`` is None.

    Shapes: ``z`` (2,), ``estimate0`` (4,), ``H_b`` (2, m), ``bias`` (m,) -> (2,).
    """
    res = z - H_POS @ estimate0
    if H_b is not None:
        res = res - H_b @ bias
    return res


def residual_covariance(covariance: tuple[tuple[np.ndarray, ...], ...], n: int | None,
                        H_b: np.ndarray | None, R: np.ndarray) -> np.ndarray:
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


def cross_covariances(covariance: tuple[tuple[np.ndarray, ...], ...], n: int | None,
                      H_b: np.ndarray | None) -> tuple[list[np.ndarray], list[np.ndarray]]:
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


def updated_blocks(estimate: tuple[np.ndarray, ...], covariance: tuple[tuple[np.ndarray, ...], ...],
                   K: list[np.ndarray], B: list[np.ndarray],
                   res: np.ndarray) -> tuple[tuple[np.ndarray, ...], tuple[tuple[np.ndarray, ...], ...]]:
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


def update(state: CoupledState, t: float, z: Any, R: Any, key: Hashable | None, H_b: BiasProjection,
           prior_cov: Any = None) -> CoupledState:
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
            raise ValueError(f"measurement of sensor {key!r} has no H_b; use key None for a measurement "
                             "without bias terms")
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
    return CoupledState(estimate=estimate, covariance=covariance, keys=state.keys, t=state.t,
                        n_segments=state.n_segments)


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
            P[offsets[i]:offsets[i + 1], offsets[j]:offsets[j + 1]] = c
            if j > i:
                P[offsets[j]:offsets[j + 1], offsets[i]:offsets[i + 1]] = c.T
    return x, P, state.keys


class CoupledTrackFilter:
    """Stateful convenience wrapper of the pure functions above (the paper's rearranged Kalman filter).

    ``self.state`` is a :class:`CoupledState`; each method replaces it by the returned state.
    """

    def __init__(self, state: CoupledState | None = None) -> None:
        self.state = initial_state() if state is None else state

    def start_segment(self, t0: float, z0: Any, velocity: Any, sigma_pos: float,
                      sigma_vel: float) -> "CoupledTrackFilter":
        self.state = start_segment(self.state, t0, z0, velocity, sigma_pos, sigma_vel)
        return self

    def add_sensor(self, key: Hashable, prior_cov: Any) -> "CoupledTrackFilter":
        self.state = add_sensor(self.state, key, prior_cov)
        return self

    def update(self, t: float, z: Any, R: Any, key: Hashable | None, H_b: BiasProjection,
               prior_cov: Any = None) -> "CoupledTrackFilter":
        self.state = update(self.state, t, z, R, key, H_b, prior_cov)
        return self

    def full_state(self) -> tuple[np.ndarray, np.ndarray, tuple[Hashable, ...]]:
        return full_state(self.state)


# ----------------------------------------------------------------------------------------------
# Whole-track input container
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TrackMeasurements:
    """All measurements of one track, in processing order, with their constant-velocity segmentation.

    Fields (n measurements, S segments, ``m_max`` the largest bias size, at least 1):

    ``t`` (n,) float: measurement times (s); non-decreasing within each segment.
    ``z`` (n, 2) float: horizontal stereographic positions (m).
    ``R`` (n, 2, 2) float: their covariances, symmetric positive definite.
    ``key`` (n,) object: sensor key of each measurement (hashable), ``None`` for a measurement without
    bias terms (sensor already corrected).
    ``H_b`` (n, 2, m_max) float: ``H_b[k, :, :sizes[k]]`` is the bias projection matrix of measurement ``k``;
    columns from ``sizes[k]`` on are padding and never read.
    ``sizes`` (n,) int: bias size ``m`` of each measurement, 0 exactly where ``key`` is None; equal for all
    measurements of one sensor.
    ``segment`` (n,) int: segment index of each measurement, non-decreasing, within ``[0, S)``; a new value
    starts a new segment (indices without measurements are allowed and skipped).
    ``segment_velocity`` (S, 2) float: rough velocity (m/s) used to initialise each segment (eq. 5).
    ``H_b_fn``: optional callable ``H_b_fn(k, estimate0 (4,)) -> (2, sizes[k])``; when given it supplies
    ``H_b`` of every measurement with bias terms, evaluated at the filter's predicted ``estimate[0]``,
    and the ``H_b`` array is not read.  The batch solution needs fixed arrays and rejects it.

    Inputs are copied into read-only arrays and validated; errors name the field and the row.
    Build from per-measurement records with :meth:`from_records`.
    """

    t: np.ndarray
    z: np.ndarray
    R: np.ndarray
    key: np.ndarray
    H_b: np.ndarray
    sizes: np.ndarray
    segment: np.ndarray
    segment_velocity: np.ndarray
    H_b_fn: Callable[[int, np.ndarray], np.ndarray] | None = None

    def __post_init__(self) -> None:
        t = np.array(self.t, dtype=np.float64)
        if t.ndim != 1 or t.shape[0] == 0:
            raise ValueError(f"TrackMeasurements.t must be a non-empty 1-D array, got shape {t.shape}")
        n = t.shape[0]

        def arr(name: str, value: Any, shape: tuple[int, ...], dtype=np.float64) -> np.ndarray:
            a = np.array(value, dtype=dtype)
            if a.shape != shape:
                raise ValueError(f"TrackMeasurements.{name} must have shape {shape}, got {a.shape}")
            return a

        z = arr("z", self.z, (n, 2))
        R = arr("R", self.R, (n, 2, 2))
        sizes_raw = np.asarray(self.sizes)
        if sizes_raw.shape != (n,) or not np.issubdtype(sizes_raw.dtype, np.number):
            raise ValueError(f"TrackMeasurements.sizes must be ({n},) integers, got {sizes_raw.shape} "
                             f"{sizes_raw.dtype}")
        sizes = sizes_raw.astype(np.int64)
        if not np.array_equal(sizes, sizes_raw):
            raise ValueError("TrackMeasurements.sizes must hold integers")
        H_b_raw = np.array(self.H_b, dtype=np.float64)
        if H_b_raw.ndim != 3 or H_b_raw.shape[:2] != (n, 2):
            raise ValueError(f"TrackMeasurements.H_b must have shape ({n}, 2, m_max), got {H_b_raw.shape}")
        segment_raw = np.asarray(self.segment)
        if segment_raw.shape != (n,):
            raise ValueError(f"TrackMeasurements.segment must have shape ({n},), got {segment_raw.shape}")
        segment = segment_raw.astype(np.int64)
        if not np.array_equal(segment, segment_raw):
            raise ValueError("TrackMeasurements.segment must hold integers")
        velocity = np.array(self.segment_velocity, dtype=np.float64)
        if velocity.ndim != 2 or velocity.shape[1] != 2:
            raise ValueError(f"TrackMeasurements.segment_velocity must have shape (S, 2), got {velocity.shape}")
        if self.H_b_fn is not None and not callable(self.H_b_fn):
            raise ValueError("TrackMeasurements.H_b_fn must be callable or None")
        keys_in = list(self.key)
        if len(keys_in) != n:
            raise ValueError(f"TrackMeasurements.key must have {n} entries, got {len(keys_in)}")
        key = np.empty(n, dtype=object)
        for k, v in enumerate(keys_in):
            key[k] = v

        for name, a in (("t", t), ("z", z), ("R", R), ("segment_velocity", velocity)):
            bad = np.flatnonzero(~np.all(np.isfinite(a.reshape(a.shape[0], -1)), axis=1))
            if bad.size:
                raise ValueError(f"TrackMeasurements.{name} row {int(bad[0])} is not finite: {a[bad[0]].tolist()}")
        asym = np.max(np.abs(R - np.swapaxes(R, 1, 2)), axis=(1, 2)) > 1e-9 * np.max(np.abs(R), axis=(1, 2))
        det = R[:, 0, 0] * R[:, 1, 1] - R[:, 0, 1] * R[:, 1, 0]
        bad = np.flatnonzero(asym | ~(R[:, 0, 0] > 0) | ~(det > 0))
        if bad.size:
            raise ValueError(f"TrackMeasurements.R row {int(bad[0])} is not symmetric positive definite: "
                             f"{R[bad[0]].tolist()}")
        S = velocity.shape[0]
        bad = np.flatnonzero((segment < 0) | (segment >= S))
        if bad.size:
            raise ValueError(f"TrackMeasurements.segment row {int(bad[0])} = {int(segment[bad[0]])} is outside "
                             f"[0, {S})")
        bad = np.flatnonzero(np.diff(segment) < 0)
        if bad.size:
            raise ValueError(f"TrackMeasurements.segment row {int(bad[0]) + 1} decreases "
                             f"({int(segment[bad[0]])} -> {int(segment[bad[0] + 1])})")
        bad = np.flatnonzero((np.diff(t) < 0) & (np.diff(segment) == 0))
        if bad.size:
            raise ValueError(f"TrackMeasurements.t row {int(bad[0]) + 1} = {t[bad[0] + 1]} is before row "
                             f"{int(bad[0])} = {t[bad[0]]} of the same segment")
        m_max = H_b_raw.shape[2]
        size_of: dict[Hashable, int] = {}
        for k in range(n):
            kk, m = key[k], int(sizes[k])
            if kk is None:
                if m != 0:
                    raise ValueError(f"TrackMeasurements row {k}: key None (no bias terms) needs sizes 0, got {m}")
                continue
            try:
                hash(kk)
            except TypeError as exc:
                raise ValueError(f"TrackMeasurements.key row {k}: {kk!r} is not hashable") from exc
            if m == 0:
                raise ValueError(f"TrackMeasurements row {k}: sensor {kk!r} has no bias terms (sizes 0); use key "
                                 "None for a measurement without bias terms")
            if not 1 <= m <= m_max:
                raise ValueError(f"TrackMeasurements.sizes row {k} = {m} must be within 1..{m_max} (H_b width) "
                                 f"for sensor {kk!r}")
            if size_of.setdefault(kk, m) != m:
                raise ValueError(f"TrackMeasurements.sizes row {k} = {m} differs from the earlier size "
                                 f"{size_of[kk]} of sensor {kk!r}")
            if self.H_b_fn is None and not np.all(np.isfinite(H_b_raw[k, :, :m])):
                raise ValueError(f"TrackMeasurements.H_b row {k} is not finite: {H_b_raw[k, :, :m].tolist()}")

        for name, a in (("t", t), ("z", z), ("R", R), ("key", key), ("H_b", H_b_raw), ("sizes", sizes),
                        ("segment", segment), ("segment_velocity", velocity)):
            object.__setattr__(self, name, _readonly(a))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def from_records(cls, records: Sequence[tuple], segment: Any, segment_velocity: Any,
                     bias_sizes: Mapping[Hashable, int] | None = None) -> "TrackMeasurements":
        """Build from records ``(t, z (2,), R (2, 2), key, H_b)`` with ``H_b`` a (2, m) array, a callable
        ``H_b(estimate0) -> (2, m)`` or None (then ``key`` None); ``segment`` (n,), ``segment_velocity`` (S, 2).

        The size of a record with a callable ``H_b`` is ``bias_sizes[key]``.
        """
        records = list(records)
        n = len(records)
        if n == 0:
            raise ValueError("no measurement records")
        t = np.empty(n)
        z = np.empty((n, 2))
        R = np.empty((n, 2, 2))
        key = np.empty(n, dtype=object)
        sizes = np.zeros(n, dtype=np.int64)
        fixed: list[np.ndarray | None] = [None] * n
        fns: dict[int, Callable[[np.ndarray], np.ndarray]] = {}
        for k, rec in enumerate(records):
            if len(rec) != 5:
                raise ValueError(f"record {k} must be (t, z, R, key, H_b), got {len(rec)} items")
            tk, zk, Rk, kk, Hk = rec
            t[k] = _finite_scalar(f"record {k} t", tk)
            z[k] = _array(f"record {k} z", zk, (2,))
            R[k] = _array(f"record {k} R", Rk, (2, 2))
            key[k] = kk
            if Hk is None:
                continue
            if callable(Hk):
                if bias_sizes is None or kk not in bias_sizes:
                    raise ValueError(f"record {k}: a callable H_b of sensor {kk!r} needs bias_sizes[{kk!r}]")
                sizes[k] = int(bias_sizes[kk])
                fns[k] = Hk
            else:
                Ha = np.array(Hk, dtype=np.float64)
                if Ha.ndim != 2 or Ha.shape[0] != 2 or Ha.shape[1] == 0:
                    raise ValueError(f"record {k}: H_b must have shape (2, m), got {Ha.shape}")
                if not np.all(np.isfinite(Ha)):
                    raise ValueError(f"record {k}: H_b is not finite: {Ha.tolist()}")
                sizes[k] = Ha.shape[1]
                fixed[k] = Ha
        m_max = max(1, int(sizes.max()))
        H_b = np.zeros((n, 2, m_max))
        for k, Ha in enumerate(fixed):
            if Ha is not None:
                H_b[k, :, :Ha.shape[1]] = Ha
        H_b_fn = None
        if fns:
            H_fixed = H_b.copy()

            def H_b_fn(k: int, estimate0: np.ndarray) -> np.ndarray:
                fn = fns.get(k)
                return fn(estimate0) if fn is not None else H_fixed[k, :, :sizes[k]]

        return cls(t=t, z=z, R=R, key=key, H_b=H_b, sizes=sizes, segment=segment,
                   segment_velocity=segment_velocity, H_b_fn=H_b_fn)

    def bias_projection(self, k: int) -> BiasProjection:
        """``H_b`` of measurement ``k`` as :func:`update` takes it: (2, m) array, callable of estimate0, or None."""
        m = int(self.sizes[k])
        if m == 0:
            return None
        if self.H_b_fn is not None:
            fn = self.H_b_fn
            return lambda estimate0: fn(k, estimate0)
        return self.H_b[k, :, :m]

    def segment_starts(self) -> np.ndarray:
        """Indices of the first measurement of each segment present, shape (number of segments present,)."""
        return np.flatnonzero(np.concatenate([[True], np.diff(self.segment) != 0]))


def sensor_order(measurements: TrackMeasurements) -> tuple[Hashable, ...]:
    """Sensor keys in order of first appearance: the block order of all three implementations."""
    seen: dict[Hashable, None] = {}
    for kk in measurements.key:
        if kk is not None and kk not in seen:
            seen[kk] = None
    return tuple(seen)


def _prepare(measurements: TrackMeasurements | Sequence[tuple], segments: Any, sigma_pos: float, sigma_vel: float,
             priors: Mapping[Hashable, Any]) -> tuple[TrackMeasurements, dict[Hashable, np.ndarray]]:
    """Validate the whole-track inputs shared by the three ``run``/``batch`` functions."""
    _positive_scalar("sigma_pos", sigma_pos)
    _positive_scalar("sigma_vel", sigma_vel)
    if not isinstance(priors, Mapping):
        raise ValueError(f"priors must be a mapping sensor key -> (m, m) covariance, got {type(priors).__name__}")
    if isinstance(measurements, TrackMeasurements):
        if segments is not None:
            raise ValueError("segments must be None when measurements is a TrackMeasurements (it carries "
                             "segment and segment_velocity)")
        tm = measurements
    else:
        if segments is None or len(segments) != 2:
            raise ValueError("with a sequence of records, segments must be (segment (n,), segment_velocity (S, 2))")
        bias_sizes = {k: int(np.shape(v)[0]) for k, v in priors.items() if np.ndim(v) == 2}
        tm = TrackMeasurements.from_records(measurements, segments[0], segments[1], bias_sizes)
    checked: dict[Hashable, np.ndarray] = {}
    for k in range(len(tm)):
        kk = tm.key[k]
        if kk is None or kk in checked:
            continue
        if kk not in priors:
            raise ValueError(f"measurement {k}: no prior covariance for sensor {kk!r}")
        checked[kk] = _symmetric_positive_definite(f"prior covariance of sensor {kk!r}", priors[kk],
                                                   int(tm.sizes[k]))
    return tm, checked


def run_coupled_filter(measurements: TrackMeasurements | Sequence[tuple], segments: Any, sigma_pos: float,
                       sigma_vel: float, priors: Mapping[Hashable, Any]) -> CoupledState:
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
                state = start_segment(state, tm.t[k], tm.z[k], tm.segment_velocity[tm.segment[k]], sigma_pos,
                                      sigma_vel)
            kk = tm.key[k]
            state = update(state, tm.t[k], tm.z[k], tm.R[k], kk, tm.bias_projection(k),
                           priors[kk] if kk is not None else None)
        except ValueError as exc:
            raise ValueError(f"measurement {k}: {exc}") from exc
    return state


# ----------------------------------------------------------------------------------------------
# Reference 1: dense stacked Kalman filter
# ----------------------------------------------------------------------------------------------


class DenseStackedFilter:
    """Textbook Kalman filter on the dense stacked state ``[x, y, vx, vy, b_1, b_2, ...]`` (independent reference).

    ``x`` (D,), ``P`` (D, D), ``keys`` (sensor order), ``t`` (time of ``x``).  Prediction
    ``x = Φ x``, ``P = Φ P Φ^T`` with ``Φ = blockdiag(F(T), I)``; update with the dense
    ``H = [H_pos | 0 ... H_b ... 0]`` (2, D): ``S = H P H^T + R``, ``K = P H^T S^{-1}``,
    ``x += K (z - H x)``, ``P = (I - K H) P``.  A new sensor augments ``x`` by zeros and ``P`` by
    ``blockdiag(P, C_sensor)``; a new segment resets ``x[:4]``, ``P[:4, :4] = C_00`` and zeroes the
    cross covariances ``P[:4, 4:]``, ``P[4:, :4]`` (the paper's prescription: the old segment's kinematics
    are marginalised out and the new ones enter with an independent prior).
    """

    def __init__(self) -> None:
        self.x = np.zeros(4)
        self.P = np.zeros((4, 4))
        self.keys: list[Hashable] = []
        self._slices: dict[Hashable, slice] = {}
        self.t = math.nan
        self._started = False

    def start_segment(self, t0: float, z0: Any, velocity: Any, sigma_pos: float, sigma_vel: float) -> None:
        t0 = _finite_scalar("t0", t0)
        z0 = _array("z0", z0, (2,))
        velocity = _array("velocity", velocity, (2,))
        sp = _positive_scalar("sigma_pos", sigma_pos)
        sv = _positive_scalar("sigma_vel", sigma_vel)
        self.x[:2] = z0
        self.x[2:4] = velocity
        self.P[:4, :] = 0.0
        self.P[:, :4] = 0.0
        self.P[:4, :4] = np.diag([sp ** 2, sp ** 2, sv ** 2, sv ** 2])
        self.t = t0
        self._started = True

    def add_sensor(self, key: Hashable, prior_cov: Any) -> None:
        key = _check_key(key)
        if key in self._slices:
            raise ValueError(f"sensor {key!r} is already in the state")
        c = _symmetric_positive_definite(f"prior covariance of sensor {key!r}", prior_cov)
        D, m = self.x.shape[0], c.shape[0]
        self.x = np.concatenate([self.x, np.zeros(m)])
        P = np.zeros((D + m, D + m))
        P[:D, :D] = self.P
        P[D:, D:] = c
        self.P = P
        self.keys.append(key)
        self._slices[key] = slice(D, D + m)

    def predict(self, t: float) -> None:
        t = _finite_scalar("t", t)
        if not self._started:
            raise ValueError("no segment started: call start_segment before filtering measurements")
        T = t - self.t
        if T < 0.0:
            raise ValueError(f"time {t} is before the filter time {self.t}")
        Phi = np.eye(self.x.shape[0])
        Phi[0, 2] = Phi[1, 3] = T
        self.x = Phi @ self.x
        self.P = Phi @ self.P @ Phi.T
        self.t = t

    def update(self, t: float, z: Any, R: Any, key: Hashable | None, H_b: BiasProjection,
               prior_cov: Any = None) -> None:
        z = _array("z", z, (2,))
        R = _symmetric_positive_definite("R", R, 2)
        if (key is None) != (H_b is None):
            raise ValueError("key and H_b must be both None (no bias terms) or both given")
        if key is not None and key not in self._slices and prior_cov is None:
            raise ValueError(f"sensor {key!r} is new and no prior covariance was given")
        self.predict(t)
        if key is not None and key not in self._slices:
            self.add_sensor(key, prior_cov)
        D = self.x.shape[0]
        H = np.zeros((2, D))
        H[0, 0] = H[1, 1] = 1.0
        if key is not None:
            sl = self._slices[key]
            m = sl.stop - sl.start
            Hb = H_b(self.x[:4].copy()) if callable(H_b) else H_b
            H[:, sl] = _array(f"H_b of sensor {key!r}", Hb, (2, m))
        S = H @ self.P @ H.T + R
        K = np.linalg.solve(S.T, (self.P @ H.T).T).T
        self.x = self.x + K @ (z - H @ self.x)
        self.P = (np.eye(D) - K @ H) @ self.P


def run_dense_filter(measurements: TrackMeasurements | Sequence[tuple], segments: Any, sigma_pos: float,
                     sigma_vel: float, priors: Mapping[Hashable, Any]
                     ) -> tuple[np.ndarray, np.ndarray, tuple[Hashable, ...]]:
    """Run :class:`DenseStackedFilter` over a whole track (same inputs as :func:`run_coupled_filter`).

    Returns ``x`` (D,), ``P`` (D, D), ``keys`` in the layout of :func:`full_state`.
    """
    tm, priors = _prepare(measurements, segments, sigma_pos, sigma_vel, priors)
    f = DenseStackedFilter()
    starts = set(tm.segment_starts().tolist())
    for k in range(len(tm)):
        try:
            if k in starts:
                f.start_segment(tm.t[k], tm.z[k], tm.segment_velocity[tm.segment[k]], sigma_pos, sigma_vel)
            kk = tm.key[k]
            f.update(tm.t[k], tm.z[k], tm.R[k], kk, tm.bias_projection(k), priors[kk] if kk is not None else None)
        except ValueError as exc:
            raise ValueError(f"measurement {k}: {exc}") from exc
    return f.x.copy(), f.P.copy(), tuple(f.keys)


# ----------------------------------------------------------------------------------------------
# Reference 2: batch weighted least squares, information form
# ----------------------------------------------------------------------------------------------


def batch_information_solution(measurements: TrackMeasurements | Sequence[tuple], segments: Any,
                               sigma_pos: float, sigma_vel: float, priors: Mapping[Hashable, Any]
                               ) -> tuple[np.ndarray, np.ndarray]:
    """Joint weighted least squares of all segments and biases (estimation note 1), fixed ``H_b`` only.

    Unknowns ``θ = [s_1, ..., s_G, b_1, ..., b_M]``: ``s_g`` (4,) the kinematics of segment ``g`` at the time
    ``t_g`` of its first measurement, ``b_n`` (m_n,) the sensor biases in order of first appearance.
    Measurement ``k`` of segment ``g``, sensor ``n``: ``z_k = H_pos F(t_k - t_g) s_g + H_b,k b_n + e_k``,
    ``e_k ~ N(0, R_k)`` (the ``b`` term absent without bias terms).  Priors (the filters' ones):
    ``s_g ~ N((z_{first of g}, segment_velocity[g]), C_00)`` (eq. 5), ``b_n ~ N(0, C_sensor,n)``.
    Information form ``Λ = Σ_priors C^{-1} + Σ_k J_k^T R_k^{-1} J_k``,
    ``η = Σ_priors C^{-1} μ + Σ_k J_k^T R_k^{-1} z_k``, ``θ̂ = Λ^{-1} η``, ``cov θ̂ = Λ^{-1}``
    (Cholesky).  For linear ``H`` this is the Kalman filters' result.

    Returns ``x`` (4 + Σ m_n,) = [last segment's kinematics propagated to the last measurement time,
    biases], and ``P`` its covariance, in the layout of :func:`full_state`.
    """
    tm, priors = _prepare(measurements, segments, sigma_pos, sigma_vel, priors)
    if tm.H_b_fn is not None:
        raise ValueError("batch_information_solution needs fixed H_b arrays (TrackMeasurements.H_b_fn must be None)")
    n = len(tm)
    starts = tm.segment_starts()
    G = starts.shape[0]
    run_of = np.cumsum(np.isin(np.arange(n), starts)) - 1  # (n,) index of each measurement's segment run
    keys = sensor_order(tm)
    offset = {}
    pos = 4 * G
    for kk in keys:
        offset[kk] = pos
        pos += priors[kk].shape[0]
    D = pos
    Lam = np.zeros((D, D))
    eta = np.zeros(D)

    c00_inv = np.linalg.inv(initial_covariance(sigma_pos, sigma_vel))
    for g, k0 in enumerate(starts):
        mu = np.concatenate([tm.z[k0], tm.segment_velocity[tm.segment[k0]]])
        Lam[4 * g:4 * g + 4, 4 * g:4 * g + 4] += c00_inv
        eta[4 * g:4 * g + 4] += c00_inv @ mu
    for kk in keys:  # zero prior mean: no eta term
        o, m = offset[kk], priors[kk].shape[0]
        Lam[o:o + m, o:o + m] += scipy.linalg.cho_solve(scipy.linalg.cho_factor(priors[kk]), np.eye(m))

    for k in range(n):
        g = run_of[k]
        T = tm.t[k] - tm.t[starts[g]]
        J_kin = np.array([[1.0, 0.0, T, 0.0], [0.0, 1.0, 0.0, T]])
        W = np.linalg.inv(tm.R[k])
        idx = np.arange(4 * g, 4 * g + 4)
        J = J_kin
        kk = tm.key[k]
        if kk is not None:
            m = int(tm.sizes[k])
            idx = np.concatenate([idx, np.arange(offset[kk], offset[kk] + m)])
            J = np.hstack([J_kin, tm.H_b[k, :, :m]])
        Lam[np.ix_(idx, idx)] += J.T @ W @ J
        eta[idx] += J.T @ W @ tm.z[k]

    Lam = 0.5 * (Lam + Lam.T)
    cho = scipy.linalg.cho_factor(Lam)
    theta = scipy.linalg.cho_solve(cho, eta)
    cov = scipy.linalg.cho_solve(cho, np.eye(D))
    cov = 0.5 * (cov + cov.T)

    # Map to [last kinematics at the last time, biases].
    T_last = tm.t[n - 1] - tm.t[starts[G - 1]]
    A = np.zeros((D - 4 * (G - 1), D))
    A[:4, 4 * (G - 1):4 * G] = [[1.0, 0.0, T_last, 0.0], [0.0, 1.0, 0.0, T_last], [0, 0, 1, 0], [0, 0, 0, 1]]
    A[4:, 4 * G:] = np.eye(D - 4 * G)
    return A @ theta, A @ cov @ A.T

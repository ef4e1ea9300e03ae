"""Textbook Kalman filter on the dense stacked state [x, y, vx, vy, biases of every sensor] (reference)."""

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
    _array,
    _check_key,
    _finite_scalar,
    _positive_scalar,
    _symmetric_positive_definite,
)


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
        self.P[:4, :4] = np.diag([sp**2, sp**2, sv**2, sv**2])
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

    def update(
        self, t: float, z: Any, R: Any, key: Hashable | None, H_b: BiasProjection, prior_cov: Any = None
    ) -> None:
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


def run_dense_filter(
    measurements: TrackMeasurements | Sequence[tuple],
    segments: Any,
    sigma_pos: float,
    sigma_vel: float,
    priors: Mapping[Hashable, Any],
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

"""Shared pieces of the three track-filter implementations: the position projection H_pos (eq. 10), the
segment initialisation C_00 (eq. 5), the CV transition F (eq. 6) and input validation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg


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

"""Whole-track measurement input of the three implementations (:class:`TrackMeasurements`) and its
validation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from estimator.filters.models import (
    BiasProjection,
    _array,
    _finite_scalar,
    _positive_scalar,
    _readonly,
    _symmetric_positive_definite,
)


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
            raise ValueError(
                f"TrackMeasurements.sizes must be ({n},) integers, got {sizes_raw.shape} {sizes_raw.dtype}"
            )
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
            raise ValueError(
                f"TrackMeasurements.R row {int(bad[0])} is not symmetric positive definite: {R[bad[0]].tolist()}"
            )
        S = velocity.shape[0]
        bad = np.flatnonzero((segment < 0) | (segment >= S))
        if bad.size:
            raise ValueError(
                f"TrackMeasurements.segment row {int(bad[0])} = {int(segment[bad[0]])} is outside [0, {S})"
            )
        bad = np.flatnonzero(np.diff(segment) < 0)
        if bad.size:
            raise ValueError(
                f"TrackMeasurements.segment row {int(bad[0]) + 1} decreases "
                f"({int(segment[bad[0]])} -> {int(segment[bad[0] + 1])})"
            )
        bad = np.flatnonzero((np.diff(t) < 0) & (np.diff(segment) == 0))
        if bad.size:
            raise ValueError(
                f"TrackMeasurements.t row {int(bad[0]) + 1} = {t[bad[0] + 1]} is before row "
                f"{int(bad[0])} = {t[bad[0]]} of the same segment"
            )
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
                raise ValueError(
                    f"TrackMeasurements row {k}: sensor {kk!r} has no bias terms (sizes 0); use key "
                    "None for a measurement without bias terms"
                )
            if not 1 <= m <= m_max:
                raise ValueError(
                    f"TrackMeasurements.sizes row {k} = {m} must be within 1..{m_max} (H_b width) for sensor {kk!r}"
                )
            if size_of.setdefault(kk, m) != m:
                raise ValueError(
                    f"TrackMeasurements.sizes row {k} = {m} differs from the earlier size "
                    f"{size_of[kk]} of sensor {kk!r}"
                )
            if self.H_b_fn is None and not np.all(np.isfinite(H_b_raw[k, :, :m])):
                raise ValueError(f"TrackMeasurements.H_b row {k} is not finite: {H_b_raw[k, :, :m].tolist()}")

        for name, a in (
            ("t", t),
            ("z", z),
            ("R", R),
            ("key", key),
            ("H_b", H_b_raw),
            ("sizes", sizes),
            ("segment", segment),
            ("segment_velocity", velocity),
        ):
            object.__setattr__(self, name, _readonly(a))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def from_records(
        cls,
        records: Sequence[tuple],
        segment: Any,
        segment_velocity: Any,
        bias_sizes: Mapping[Hashable, int] | None = None,
    ) -> "TrackMeasurements":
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
                H_b[k, :, : Ha.shape[1]] = Ha
        H_b_fn = None
        if fns:
            H_fixed = H_b.copy()

            def H_b_fn(k: int, estimate0: np.ndarray) -> np.ndarray:
                fn = fns.get(k)
                return fn(estimate0) if fn is not None else H_fixed[k, :, : sizes[k]]

        return cls(
            t=t,
            z=z,
            R=R,
            key=key,
            H_b=H_b,
            sizes=sizes,
            segment=segment,
            segment_velocity=segment_velocity,
            H_b_fn=H_b_fn,
        )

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


def _prepare(
    measurements: TrackMeasurements | Sequence[tuple],
    segments: Any,
    sigma_pos: float,
    sigma_vel: float,
    priors: Mapping[Hashable, Any],
) -> tuple[TrackMeasurements, dict[Hashable, np.ndarray]]:
    """Validate the whole-track inputs shared by the three ``run``/``batch`` functions."""
    _positive_scalar("sigma_pos", sigma_pos)
    _positive_scalar("sigma_vel", sigma_vel)
    if not isinstance(priors, Mapping):
        raise ValueError(f"priors must be a mapping sensor key -> (m, m) covariance, got {type(priors).__name__}")
    if isinstance(measurements, TrackMeasurements):
        if segments is not None:
            raise ValueError(
                "segments must be None when measurements is a TrackMeasurements (it carries "
                "segment and segment_velocity)"
            )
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
        checked[kk] = _symmetric_positive_definite(f"prior covariance of sensor {kk!r}", priors[kk], int(tm.sizes[k]))
    return tm, checked

"""The kinematic model of a constant-velocity segment on the real Earth (paper 3.1, estimation note 11).

An aircraft on a straight leg flies a WGS-84 geodesic at constant ground speed. On the conformal system
plane that path is not a line: a geodesic at distance r from the tangent point bends with curvature
≈ r/(2R²) (a 200 km leg 150 km out bows ≈ 9 m), and the plane's scale factor varies along it, so equal
ground distances are not equal plane distances. The track stage keeps the paper's linear state
s = (x, y, vx, vy) at the segment's reference time and the CV prediction of eq. (6), and models each
measurement as::

    z_k = x + vx·τ_k + δ_x(f_k),   y + vy·τ_k + δ_y(f_k),        τ_k = t_k − t_ref,  (+ H_b b + noise)

where the *geodesic offset* δ(f) is the plane position of the geodesic point at fraction f of the ground
distance between the segment's ends, less the point at the same fraction of the plane chord between them:

    A = p(t₀), B = p(t₁)            (ends of the current CV estimate, t₀/t₁ first/last radar stamp)
    g(f) = plane(Geod.fwd(A, az_AB, f·|AB|_geodesic)),   δ(f) = g(f) − (A + f (B − A)),   f = (t − t₀)/(t₁ − t₀)

With constant ground speed, f is linear in time, so ``A + f (B − A)`` is exactly the CV line of the
plane through the ends and ``line + δ`` is exactly the geodesic flown at constant ground speed. δ depends
on the segment only through its ends, and only weakly (moving the ends by 100 m changes a 9 m bow by
millimetres), so it is evaluated at the current estimate and refreshed at every Gauss–Newton pass (the
linearisation point moves with the estimate, as the re-projection of the plots does). Since δ(0) = δ(1) = 0
and δ is smooth, it is interpolated exactly enough by the degree-4 polynomial through
:data:`OFFSET_NODES` (interpolation error below a millimetre for legs of a few hundred kilometres), so the
per-plot cost is a few multiplications and the per-segment cost five geodesic evaluations.

``kinematics="plane"`` (an option, for regression tests) sets δ ≡ 0: the model of a line of the plane.

Where the model is used
-----------------------
- Track stage, ADS-B/WAM stages, re-projection, correction and CRLB: through
  :mod:`estimator.measurement_models` (the offsets of every segment at the current estimate).
- Segmentation keeps the plane lines of its tests (S2)–(S4), measured harmless: each channel's line absorbs
  the linear part of the bow, and segmenting again on the plots less their first-pass segment's offsets
  (a tried variant) left the paper scenario's segments unchanged at its noise (seeds 0–2) and changed
  452 → 449 at 1/20 of it (seeds 0–1), for 1–5 % more time on the ``full`` scenario.
- Association does not fit lines: its trajectories are Kalman smoothers with white-acceleration process
  noise (:mod:`estimator.association.kalman`). A geodesic's plane image turns with curvature
  κ ≈ r/(2R²) ≈ 2·10⁻⁹ /m at r = 150 km, an apparent lateral acceleration v²κ ≈ 10⁻⁴ m/s² at 250 m/s,
  which moves a 30 s extrapolation by 5 cm.
"""

from __future__ import annotations

import numpy as np
import pyproj

from estimator.geodesy import StereographicPlane

OFFSET_NODES = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
"""Fractions of a segment's ground distance where the geodesic offset is evaluated exactly."""

_GEOD = pyproj.Geod(ellps="WGS84")


def _lagrange_basis(f: np.ndarray) -> np.ndarray:
    """(n, K) Lagrange basis polynomials of :data:`OFFSET_NODES` at fractions ``f`` (n,)."""
    nodes = OFFSET_NODES
    out = np.ones((f.shape[0], nodes.size))
    for k in range(nodes.size):
        for m in range(nodes.size):
            if m != k:
                out[:, k] *= (f - nodes[m]) / (nodes[k] - nodes[m])
    return out


def segment_ends(
    position: np.ndarray, velocity: np.ndarray, t_ref: np.ndarray, t_start: np.ndarray, t_end: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Plane positions (S,2) of the CV estimate at each segment's first and last stamp: p + v (t − t_ref)."""
    a = position + velocity * (t_start - t_ref)[:, None]
    b = position + velocity * (t_end - t_ref)[:, None]
    return a, b


def geodesic_offset_nodes(plane: StereographicPlane, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """(S, K, 2) geodesic offsets δ(f_k) at :data:`OFFSET_NODES` of segments from plane ``start`` to ``end``
    (each (S,2)): the WGS-84 geodesic's plane image less the plane chord at equal fractions of distance."""
    S = start.shape[0]
    if S == 0:
        return np.zeros((0, OFFSET_NODES.size, 2))
    lat_a, lon_a = plane.to_geodetic(start)
    lat_b, lon_b = plane.to_geodetic(end)
    az, _, dist = _GEOD.inv(lon_a, lat_a, lon_b, lat_b)
    az, dist = np.asarray(az, dtype=np.float64), np.asarray(dist, dtype=np.float64)
    inner = OFFSET_NODES[1:-1]
    lon_k, lat_k, _ = _GEOD.fwd(
        np.repeat(lon_a, inner.size),
        np.repeat(lat_a, inner.size),
        np.repeat(az, inner.size),
        (dist[:, None] * inner[None, :]).ravel(),
    )
    g = plane.to_plane(np.asarray(lat_k), np.asarray(lon_k)).reshape(S, inner.size, 2)
    chord = start[:, None, :] + inner[None, :, None] * (end - start)[:, None, :]
    out = np.zeros((S, OFFSET_NODES.size, 2))
    out[:, 1:-1] = g - chord
    return out


def offsets_at(
    nodes: np.ndarray, segment: np.ndarray, time: np.ndarray, t_start: np.ndarray, t_end: np.ndarray
) -> np.ndarray:
    """(n,2) geodesic offsets of rows at ``time`` (n,) in segments ``segment`` (n,), from the node values
    ``nodes`` (S,K,2) of :func:`geodesic_offset_nodes` (degree-4 interpolation in f; rows slightly outside
    the segment's span extrapolate smoothly)."""
    span = np.maximum(t_end - t_start, 1e-9)
    f = (time - t_start[segment]) / span[segment]
    basis = _lagrange_basis(f)
    return np.einsum("nk,nkd->nd", basis, nodes[segment])


def geodesic_offsets(
    plane: StereographicPlane,
    position: np.ndarray,
    velocity: np.ndarray,
    t_ref: np.ndarray,
    t_start: np.ndarray,
    t_end: np.ndarray,
    segment: np.ndarray,
    time: np.ndarray,
) -> np.ndarray:
    """(n,2) geodesic offset δ of every row (``segment``, ``time`` (n,)) for segments whose CV estimate is
    ``position``/``velocity`` (S,2) at ``t_ref`` (S,), spanning [``t_start``, ``t_end``] (S,)."""
    a, b = segment_ends(position, velocity, t_ref, t_start, t_end)
    return offsets_at(geodesic_offset_nodes(plane, a, b), segment, time, t_start, t_end)

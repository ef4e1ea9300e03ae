"""Trajectory evaluation and bias tolerances: the two terms of every association gate.

Every gate of the association compares a position ``z`` with a strand's trajectory and tests
``d^T S^-1 d <= g``, ``d = z - x(t)``, with ``S`` the sum of the row's noise, the trajectory's
covariance ``P(t)`` and the bias tolerances ``B`` of both sensors (plus a time-bias term along the
velocity). This module gives ``x(t)``, ``P(t)`` and ``B``.

Trajectory of a smoothed strand at ``tq`` (:func:`eval_trajectory`), from the smoothed states
``(p_k, v_k, P_k, P_vk)`` at its rows' times ``t_k``:

* between two states ``j0, j1`` no further apart than ``2 max_extrapolation_s`` (``D = t_j1 - t_j0``,
  ``u = (tq - t_j0) / D``): cubic Hermite on positions and velocities,
  ``x = h00 p_j0 + h10 D v_j0 + h01 p_j1 + h11 D v_j1`` with ``h00 = 2u^3 - 3u^2 + 1``,
  ``h10 = u^3 - 2u^2 + u``, ``h01 = -2u^3 + 3u^2``, ``h11 = u^3 - u^2``; velocity and covariance linear in
  ``u``, plus ``q_i tau^3 / 3 I`` (``tau`` = time to the nearer state, ``q_i`` =
  ``interpolation_process_noise``);
* beyond an end (at most ``max_extrapolation_s``) or next to a longer gap: constant velocity from the
  nearer state, ``x = p + v dt``, ``P = P_k + dt^2 P_vk + (q_i |dt|^3 / 3 + (a_max dt^2 / 4)^2) I``.

The height is that of the nearest rows with Mode C (interpolated between the two states).

Bias tolerance of a sensor at a plane position (:func:`bias_tolerance`), covariance ``[xx, xy, yy]``:
radar ``sig_r^2 e e^T + (g sig_a)^2 c c^T`` (``e`` radial unit vector from the site, ``c`` its normal,
``g`` ground distance); WAM ``sig_p^2 I``; ADS-B 0.

The constants of the trajectories and gates travel together as one :class:`GateModel`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from estimator.association.options import AssociationOptions
from estimator.association.rows import KIND_MODES, KIND_WAM

__all__ = [
    "GateModel",
    "gate_model",
    "search_sorted",
    "height_near",
    "eval_trajectory",
    "trajectory_at",
    "eval_trajectories",
    "bias_tolerance",
    "bias_tolerance_np",
]


class GateModel(NamedTuple):
    """Constants of the trajectories and gates: ``ext`` = ``max_extrapolation_s``, ``qi`` =
    ``interpolation_process_noise`` (m^2/s^3), ``amax`` = ``max_acceleration_mps2``, ``g2`` = the
    plot/link gate ``chi2_2(1 - gate_probability)``, ``hgate`` = ``height_gate_m``."""

    ext: float
    qi: float
    amax: float
    g2: float
    hgate: float


def gate_model(options: AssociationOptions) -> GateModel:
    """:class:`GateModel` of ``options``."""
    return GateModel(
        ext=float(options.max_extrapolation_s),
        qi=float(options.interpolation_process_noise),
        amax=float(options.max_acceleration_mps2),
        g2=float(options.gate),
        hgate=float(options.height_gate_m),
    )


@njit(cache=True)
def search_sorted(a, v, lo, hi):
    """First index ``i`` in ``[lo, hi)`` with ``a[i] >= v`` (``hi`` if none); ``a`` sorted there."""
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def height_near(j, lo, hi, sh):
    """Height of row ``j`` of ``sh`` or, if nan, of the nearest of the 7 rows on each side within ``[lo, hi)``
    that has one (the earlier first at equal distance); nan if none."""
    if not np.isnan(sh[j]):
        return sh[j]
    for k in range(1, 8):
        if j - k >= lo and not np.isnan(sh[j - k]):
            return sh[j - k]
        if j + k < hi and not np.isnan(sh[j + k]):
            return sh[j + k]
    return np.nan


@njit(cache=True)
def eval_trajectory(s, tq, st, gm, res):
    """Trajectory of strand ``s`` of ``st`` (:class:`~estimator.association.tracks.Strands`) at time ``tq``
    into ``res`` (8,) = [x, y, vx, vy, Pxx, Pxy, Pyy, h] (module docstring); ``gm``: :class:`GateModel`
    (``ext``, ``qi``, ``amax``). Returns False where the strand does not cover ``tq``.

    The kernels' inner loops call :func:`trajectory_at` with the arrays directly: numba pays for every
    field of a named tuple handed to a callee, per call.
    """
    return trajectory_at(
        s, tq, st.sptr, st.t, st.ox, st.oy, st.ovx, st.ovy, st.op, st.ov, st.h, gm.ext, gm.qi, gm.amax, res
    )


@njit(cache=True)
def trajectory_at(s, tq, sptr, t, ox, oy, ovx, ovy, op, ov, sh, ext, qi, amax, res):
    """:func:`eval_trajectory` on the strand arrays (``Strands`` fields ``sptr, t, ox, oy, ovx, ovy, op, ov,
    h``) and the constants ``ext``, ``qi``, ``amax``.

    Between two smoothed states (gap <= 2 ext): cubic Hermite on positions and velocities, linear
    covariance plus ``qi tau^3 / 3`` (``tau`` = time to the nearer state); beyond the ends (<= ext) or
    next to a long gap: constant-velocity extrapolation ``x + v dt``, ``P + dt^2 P_v + qi |dt|^3 / 3``
    plus the manoeuvre term ``(amax dt^2 / 4)^2 I``. (The order of the arguments matters to numba's
    reference-count pruning: with ``sh`` before ``ox`` every call costs four times the reference counting.)
    """
    lo = sptr[s]
    hi = sptr[s + 1]
    if hi <= lo:
        return False
    if tq < t[lo] - ext or tq > t[hi - 1] + ext:
        return False
    k = search_sorted(t, tq, lo, hi)
    j = -1
    if k == lo:
        j = lo
    elif k == hi:
        j = hi - 1
    else:
        j0 = k - 1
        j1 = k
        dd = t[j1] - t[j0]
        if dd > 2.0 * ext:
            j = j0 if tq - t[j0] <= t[j1] - tq else j1
            if abs(tq - t[j]) > ext:
                return False
        elif dd <= 0.0:
            j = j1
        else:
            u = (tq - t[j0]) / dd
            u2 = u * u
            u3 = u2 * u
            h00 = 2.0 * u3 - 3.0 * u2 + 1.0
            h10 = u3 - 2.0 * u2 + u
            h01 = -2.0 * u3 + 3.0 * u2
            h11 = u3 - u2
            res[0] = h00 * ox[j0] + h10 * dd * ovx[j0] + h01 * ox[j1] + h11 * dd * ovx[j1]
            res[1] = h00 * oy[j0] + h10 * dd * ovy[j0] + h01 * oy[j1] + h11 * dd * ovy[j1]
            res[2] = (1.0 - u) * ovx[j0] + u * ovx[j1]
            res[3] = (1.0 - u) * ovy[j0] + u * ovy[j1]
            tau = min(u, 1.0 - u) * dd
            e = qi * tau * tau * tau / 3.0
            res[4] = (1.0 - u) * op[j0, 0] + u * op[j1, 0] + e
            res[5] = (1.0 - u) * op[j0, 1] + u * op[j1, 1]
            res[6] = (1.0 - u) * op[j0, 2] + u * op[j1, 2] + e
            h0 = height_near(j0, lo, hi, sh)
            h1 = height_near(j1, lo, hi, sh)
            if np.isnan(h0):
                res[7] = h1
            elif np.isnan(h1):
                res[7] = h0
            else:
                res[7] = (1.0 - u) * h0 + u * h1
            return True
    dt = tq - t[j]
    res[0] = ox[j] + ovx[j] * dt
    res[1] = oy[j] + ovy[j] * dt
    res[2] = ovx[j]
    res[3] = ovy[j]
    man = 0.25 * amax * dt * dt
    e = qi * abs(dt) ** 3 / 3.0 + man * man
    res[4] = op[j, 0] + dt * dt * ov[j, 0] + e
    res[5] = op[j, 1] + dt * dt * ov[j, 1]
    res[6] = op[j, 2] + dt * dt * ov[j, 2] + e
    res[7] = height_near(j, lo, hi, sh)
    return True


@njit(cache=True)
def bias_tolerance(kind, sx, sy, sig_r, sig_a, sig_p, px, py, out):
    """Plane covariance ``[xx, xy, yy]`` of a sensor's position-bias tolerance at ``(px, py)``.

    Radar: ``sig_r^2 e e^T + (g sig_a)^2 c c^T`` (``e`` radial unit vector from the site, ``c`` its normal,
    ``g`` ground distance); WAM: ``sig_p^2 I``; ADS-B: 0.
    """
    if kind <= 2:
        dx = px - sx
        dy = py - sy
        g = math.sqrt(dx * dx + dy * dy)
        if g < 1.0:
            g = 1.0
        ex = dx / g
        ey = dy / g
        sr2 = sig_r * sig_r
        sc2 = (g * sig_a) * (g * sig_a)
        out[0] = sr2 * ex * ex + sc2 * ey * ey
        out[1] = (sr2 - sc2) * ex * ey
        out[2] = sr2 * ey * ey + sc2 * ex * ex
    elif kind == 4:
        out[0] = sig_p * sig_p
        out[1] = 0.0
        out[2] = sig_p * sig_p
    else:
        out[0] = 0.0
        out[1] = 0.0
        out[2] = 0.0


@njit(cache=True)
def eval_trajectories(strands, times, st, gm):
    """:func:`eval_trajectory` of strands ``strands`` (n,) at ``times`` (n,): returns ``(ok (n,), res (n, 8))``."""
    sptr, t, ox, oy, ovx, ovy, op, ov, sh = st.sptr, st.t, st.ox, st.oy, st.ovx, st.ovy, st.op, st.ov, st.h
    n = strands.shape[0]
    ok = np.zeros(n, dtype=np.bool_)
    res = np.full((n, 8), np.nan)
    buf = np.zeros(8)
    for i in range(n):
        if trajectory_at(strands[i], times[i], sptr, t, ox, oy, ovx, ovy, op, ov, sh, gm.ext, gm.qi, gm.amax, buf):
            ok[i] = True
            res[i] = buf
    return ok, res


def bias_tolerance_np(kind, sx, sy, sr, sa, sp, px, py):
    """Vectorised :func:`bias_tolerance`: ``(xx, xy, yy)`` arrays."""
    dx, dy = px - sx, py - sy
    g = np.maximum(np.hypot(dx, dy), 1.0)
    ex, ey = dx / g, dy / g
    sr2, sc2 = sr * sr, (g * sa) ** 2
    radar = kind <= KIND_MODES
    wam = kind == KIND_WAM
    xx = np.where(radar, sr2 * ex * ex + sc2 * ey * ey, np.where(wam, sp * sp, 0.0))
    xy = np.where(radar, (sr2 - sc2) * ex * ey, 0.0)
    yy = np.where(radar, sr2 * ey * ey + sc2 * ex * ex, np.where(wam, sp * sp, 0.0))
    return xx, xy, yy

"""The day's atmosphere from the radar geometry, jointly with the biases (``atmosphere="radar"``).

Why the radar data see the day. A plot's slant range ρ and the aircraft's height h give its ground
position; a height error Δh moves the projected plot along the radar's line of sight by ≈ −Δh · h / ρ_g
(ρ_g the ground range). The height error of a wrong day is Δh(H_p) ≈ ∂h/∂ΔT · δT + ∂h/∂Q · δQ, both
affine in the pressure altitude H_p below the tropopause (:mod:`estimator.heights`), so the displacement
varies as H_p / ρ_g and H_p² / ρ_g: unlike a range bias (constant), a range gain (∝ ρ) or a transponder
delay (constant per aircraft), and different for each radar seeing the same aircraft. The data thus
determine δθ = (δT, δQ) together with the biases, without any GNSS height.

Estimate. Joint Gauss–Newton on (β, θ) by profiling: for a trial day θ the radar stages' track and
fusion passes (the one composition of :mod:`estimator.pipeline`) give β̂(θ) and the fit's
χ²(θ) = Σ rᵀ W r at β̂(θ) (plots and, in joint mode, ADS-B/WAM reports; plus the parameters' prior
terms), i.e. the profile Φ(θ) = min_β χ²(β, θ). Around the current day θ₀, Φ is quadratic to first order
in the height changes::

    Φ(θ₀ + S u) ≈ Φ₀ + gᵀ u + ½ uᵀ A u,        u in steps S = diag(:data:`STEPS`)

with g and A from six evaluations (0, ±e₁, ±e₂, e₁ + e₂: central differences, exact for a quadratic).
Adding the prior (θ − θ_ref)ᵀ Λ_p (θ − θ_ref) (:data:`estimator.atmosphere.PRIOR_SIGMA` about the
reference day: ISA or sensors.json), the step is δθ = −(A_θ + 2Λ_p)⁻¹ (g_θ + 2Λ_p (θ₀ − θ_ref)) and the
covariance, the inverse Fisher information of the profile (χ² = −2 log L), is Σθ = (A_θ / 2 + Λ_p)⁻¹.
The biases move with the day: β̂ = β̂(θ₀) + B δθ, B = ∂β̂/∂θ by central differences of the same
evaluations, and Cov(β) = Cov(β | θ) + B Σθ Bᵀ (the marginal of the joint Gaussian: exact for the linear
problem, the Schur complement written the other way round). Every radar pass takes one such step, so
the day converges with the biases; the cost is eleven extra track passes per radar pass.

The geoid undulation N is not estimated: below the tropopause a constant N is a combination of the two
directions (:mod:`estimator.atmosphere`), so with N unknown (0 taken) the reported (ΔT, Q) are the day
*equivalent* to the true one with N folded in — the same heights, which is what the biases need. Give
``geoid_undulation_m`` in sensors.json to read QNH as QNH.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from estimator.atmosphere import OBSERVABLE_VARIANCE_RATIO, PARAMETERS, PRIOR_SIGMA, AtmosphereSolution
from estimator.heights import ellipsoidal_height_and_gradient, physical_model
from estimator.problem import Problem

ESTIMATED = ("temperature_deviation_k", "qnh_hpa")
"""Slots of θ estimated from the radar geometry, in order."""
STEPS = np.array([2.0, 3.0])
"""Finite-difference steps of (ΔT [K], Q [hPa]): a few metres of plot displacement at 100 km, far above
the numerical noise of χ² and well inside the range where Φ is quadratic."""
POINTS = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (1, 1))
"""Evaluation points of the profile, in steps."""


def estimates_from_radar(problem: Problem) -> bool:
    """Whether the day is estimated from the radar geometry (``used == "radar"``)."""
    sol = problem.atmosphere
    return sol is not None and sol.used == "radar" and problem.n_plots > 0


def reference_day(sol: AtmosphereSolution) -> np.ndarray:
    """(2,) (ΔT, Q) of the prior's reference (ISA or sensors.json): the values at the start."""
    return np.array([sol.prior[p] for p in ESTIMATED])


def heights_of_day(problem: Problem, day: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heights (n,) of the problem's plots on the day (ΔT, Q) = ``day`` (2,), and ∂h/∂(ΔT, Q) (n,2)."""
    sol = problem.atmosphere
    assert sol is not None
    return ellipsoidal_height_and_gradient(
        problem.pressure_altitude_m, float(day[1]), float(day[0]), sol.model.geoid_undulation_m
    )


def solution_of_day(sol: AtmosphereSolution, day: np.ndarray, covariance: np.ndarray) -> AtmosphereSolution:
    """The atmosphere solution at the estimated ``day`` (2,) with its ``covariance`` (2,2)."""
    values = sol.values.copy()
    values[[PARAMETERS.index(p) for p in ESTIMATED]] = day
    prior = PRIOR_SIGMA[[PARAMETERS.index(p) for p in ESTIMATED]]
    model = physical_model((day[0], day[1], sol.model.geoid_undulation_m), "radar")
    observable = np.diag(covariance) < OBSERVABLE_VARIANCE_RATIO * prior**2
    return replace(sol, model=model, values=values, covariance=covariance, observable=observable)


def problem_at(problem: Problem, day: np.ndarray | None, covariance: np.ndarray | None) -> Problem:
    """``problem`` with its plots' heights and atmosphere solution on ``day`` (None: unchanged)."""
    if day is None or not estimates_from_radar(problem):
        return problem
    sol = problem.atmosphere
    assert sol is not None and covariance is not None
    h, _ = heights_of_day(problem, day)
    return replace(problem, height_m=h, atmosphere=solution_of_day(sol, day, covariance))


@dataclass(frozen=True)
class DayStep:
    """One joint Gauss–Newton step of the day: ``delta`` (2,) δθ from the current day, ``covariance`` (2,2)
    Σθ, ``sensitivity`` (P,2) B = ∂β̂/∂θ, ``profile`` the six Φ values at :data:`POINTS`."""

    delta: np.ndarray
    covariance: np.ndarray
    sensitivity: np.ndarray
    profile: np.ndarray


ProfileFn = Callable[[Problem], tuple[float, np.ndarray]]
"""Φ and β̂ (P,) of a problem whose heights are those of a trial day (the pipeline's passes)."""


def day_step(problem: Problem, day: np.ndarray, profile: ProfileFn) -> DayStep:
    """The joint step of the day from ``day`` (2,) (module docstring); ``profile`` evaluates Φ, β̂."""
    sol = problem.atmosphere
    assert sol is not None
    h0, grad = heights_of_day(problem, day)
    values, betas = [], []
    for point in POINTS:
        moved = replace(problem, height_m=h0 + grad @ (np.asarray(point, dtype=np.float64) * STEPS))
        phi, beta = profile(moved)
        values.append(phi)
        betas.append(beta)
    f = np.asarray(values)
    g = np.array([(f[1] - f[2]) / 2.0, (f[3] - f[4]) / 2.0]) / STEPS
    a12 = f[5] - f[1] - f[3] + f[0]
    A = np.array([[f[1] + f[2] - 2 * f[0], a12], [a12, f[3] + f[4] - 2 * f[0]]]) / np.outer(STEPS, STEPS)
    prior = PRIOR_SIGMA[[PARAMETERS.index(p) for p in ESTIMATED]]
    lam_p = np.diag(prior**-2.0)
    offset = day - reference_day(sol)
    info = 0.5 * (A + A.T) / 2.0 + lam_p
    info = _positive_definite(info, lam_p)
    covariance = np.linalg.inv(info)
    delta = -covariance @ (g / 2.0 + lam_p @ offset)
    B = np.column_stack([(betas[1] - betas[2]) / (2 * STEPS[0]), (betas[3] - betas[4]) / (2 * STEPS[1])])
    return DayStep(delta=delta, covariance=0.5 * (covariance + covariance.T), sensitivity=B, profile=f)


def _positive_definite(info: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """``info`` with eigenvalues below the prior's smallest raised to it (a profile that is flat or, by
    numerical noise, slightly concave in some direction carries no information there)."""
    w, V = np.linalg.eigh(info)
    w = np.maximum(w, float(np.min(np.diag(floor))))
    return (V * w) @ V.T


__all__ = [
    "ESTIMATED",
    "STEPS",
    "DayStep",
    "day_step",
    "estimates_from_radar",
    "heights_of_day",
    "problem_at",
    "reference_day",
    "solution_of_day",
]

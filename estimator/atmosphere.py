"""The day's atmosphere of a recording: which height model the estimator uses, and its estimate.

The ``atmosphere`` option (:class:`estimator.options.EstimationOptions`) chooses the height model
(:class:`estimator.heights.HeightModel`) that turns every flight level into height above the ellipsoid:

- ``ignore``: the convention h = H_p = FL · 30.48 m (ISA, geoid 0) — the estimator's historical model;
- ``fixed``: the atmosphere and geoid undulation of ``sensors.json`` through the physical chain of
  :mod:`estimator.heights`; the convention when ``sensors.json`` gives neither (ISA, geoid 0);
- ``estimate``: θ = (ΔT, Q[, N]) estimated from the ADS-B and WAM reports that carry both a barometric
  flight level and ``geometric_height_m`` (below); N only when ``sensors.json`` gives no geoid undulation;
  without such reports, from the radar geometry (``radar``);
- ``radar``: (ΔT, Q) estimated from the radar geometry itself, jointly with the biases
  (:mod:`estimator.day_from_radar`), about the day of ``sensors.json`` (or ISA) as prior;
- ``auto``: ``estimate`` when at least :data:`MIN_REPORTS` such reports of :data:`MIN_AIRCRAFT` aircraft
  exist below the ISA tropopause and ``sensors.json`` gives no atmosphere, otherwise ``fixed``.

Estimation. Each report i with pressure altitude H_p,i and GNSS height g_i gives the residual::

    r_i(θ) = g_i − h(H_p,i; ΔT, Q) − N          (h of :func:`estimator.heights.ellipsoidal_height_and_gradient`)

Gauss–Newton on rᵀ W r + Σ_k θ_k² / σ_k,prior² (priors about ISA, N about 0) with the analytic Jacobian
J_i = −(∂h/∂ΔT, ∂h/∂Q, 1). The noise model is estimated from the residuals, never assumed: per kind
(ADS-B, WAM) a white sigma s_k (1.4826 · MAD about the aircraft's median residual) and a per-aircraft offset
sigma τ_k (the spread of the aircraft medians beyond what s_k explains) — GNSS height errors are correlated
along a flight, so a constant offset per aircraft is a random effect, not independent noise. Hence W is
block-diagonal per aircraft, W_a = (D_a⁻¹ + τ² 11ᵀ)⁻¹ (Sherman–Morrison), D_a = diag(ψ(u)/u / s_k²) with
Huber's ψ (c = :data:`HUBER_C`) of the residual about the aircraft's median (robust to outliers).
Covariance: (JᵀWJ + Λ_prior)⁻¹ · max(1, rᵀWr / dof). The random effect matters: the direction that only
the few aircraft above the tropopause inform (below) is worth a handful of offsets, not thousands of reports.

Observability. In the troposphere ∂h/∂ΔT and ∂h/∂Q are both affine in H_p, so a constant N is exactly a
combination of them (:mod:`estimator.heights`): reports below the tropopause determine the heights, ΔT
and the combination Q·(8.4 m/hPa) + N, never Q and N apart. Only the kink of the model's tropopause would
separate them, and that kink is the least trustworthy part of a uniform-ΔT atmosphere (the real tropopause
lies anywhere between 8 and 17 km): reports above the day's tropopause less :data:`TROPOPAUSE_MARGIN_M` are
left out of the fit, so N comes from its prior (or sensors.json) and Q's sigma carries that (≈ σ_N / 8.4
hPa), while heights and ΔT stay determined. The heights of the levels above the tropopause follow the model
with the propagated uncertainty of θ. A parameter is reported observable when the data cut its prior
variance at least 1/:data:`OBSERVABLE_VARIANCE_RATIO`-fold.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimator.heights import (
    CONVENTION,
    G0,
    H11_M,
    LAPSE_K_PER_M,
    N_EXP,
    P11_HPA,
    R_AIR,
    T0_K,
    T11_K,
    METRES_PER_FL,
    P0_HPA,
    HeightModel,
    ellipsoidal_height_and_gradient,
    physical_model,
)
from estimator.types import ISA, Recording

ATMOSPHERE_MODES = ("auto", "estimate", "radar", "fixed", "ignore")
PARAMETERS = ("temperature_deviation_k", "qnh_hpa", "geoid_undulation_m")
"""Slots of θ, in order."""
PRIOR_SIGMA = np.array([15.0, 25.0, 40.0])
"""Prior 1-sigma of (ΔT [K], Q [hPa], N [m]) about ISA and N = 0 (wide: the data decide)."""
MIN_REPORTS = 200
"""Fewest ADS-B/WAM reports with both heights for ``auto`` to estimate the atmosphere."""
MIN_AIRCRAFT = 5
"""Fewest aircraft among them (and the fewest for the cluster-robust covariance)."""
HUBER_C = 2.5
"""Huber threshold in units of the robust residual scale."""
ITERATIONS = 12
OBSERVABLE_VARIANCE_RATIO = 0.01
OFFSET_SIGMA_M = 5.0
"""Typical per-flight offset of GNSS (or WAM) heights (m): the prior value of the per-aircraft offset sigma."""
OFFSET_PSEUDO_AIRCRAFT = 5.0
"""Weight of :data:`OFFSET_SIGMA_M` in the per-aircraft offset sigma, in aircraft."""
MIN_SCALE_M = 1.0
"""Floor of the robust residual scale (quantised heights of a noiseless simulation)."""


@dataclass(frozen=True)
class HeightSamples:
    """Reports with both heights. Shapes (m,): pressure altitude H_p (m), GNSS height g (m), kind 0 ADS-B /
    1 WAM, aircraft cluster index."""

    pressure_altitude_m: np.ndarray
    geometric_height_m: np.ndarray
    kind: np.ndarray
    aircraft: np.ndarray

    @property
    def n(self) -> int:
        return int(self.kind.shape[0])

    @property
    def n_aircraft(self) -> int:
        return int(np.unique(self.aircraft).size)


@dataclass(frozen=True)
class AtmosphereSolution:
    """What is known of the day after :func:`height_model`.

    ``mode``: the option as requested; ``used``: ``estimate`` | ``radar`` | ``fixed`` | ``ignore`` (what ``auto``
    or ``estimate`` became); ``model``: the height model every flight level goes through; ``estimated``: names of the
    estimated parameters (slots of ``covariance``); ``values`` (3,) (ΔT, Q, N) of the model; ``covariance``
    (k,k) of the estimated ones; ``observable`` (k,); ``reports``/``aircraft``: samples used;
    ``scale_m`` robust white residual scale per kind (ADS-B, WAM; nan where none), ``aircraft_sigma_m`` the
    per-aircraft offset sigma per kind; ``source`` per parameter (``adsb_wam``, ``radar``, ``sensors.json``,
    ``isa``, ``ignored``); ``prior`` the prior means of a radar-geometry estimate (empty otherwise).
    """

    mode: str
    used: str
    model: HeightModel
    values: np.ndarray
    estimated: tuple[str, ...] = ()
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    observable: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    reports: int = 0
    aircraft: int = 0
    scale_m: tuple[float, float] = (float("nan"), float("nan"))
    aircraft_sigma_m: tuple[float, float] = (0.0, 0.0)
    outliers: int = 0
    source: dict[str, str] = field(default_factory=dict)
    prior: dict[str, float] = field(default_factory=dict)

    def sigma(self, name: str) -> float | None:
        if name not in self.estimated:
            return None
        k = self.estimated.index(name)
        return float(np.sqrt(max(self.covariance[k, k], 0.0)))

    def gradient(self, pressure_altitude_m: np.ndarray) -> np.ndarray:
        """(n, k) ∂h/∂θ of the estimated parameters at pressure altitudes (n,) (zero columns none)."""
        hp = np.atleast_1d(np.asarray(pressure_altitude_m, dtype=np.float64))
        if not self.estimated:
            return np.zeros((hp.shape[0], 0))
        _, g = ellipsoidal_height_and_gradient(hp, self.model.qnh_hpa, self.model.temperature_deviation_k, 0.0)
        full = np.column_stack([g[:, 0], g[:, 1], np.ones(hp.shape[0])])
        return full[:, [PARAMETERS.index(p) for p in self.estimated]]


def setup_gives_atmosphere(recording: Recording) -> bool:
    """sensors.json carries a non-standard ``atmosphere`` (an ISA one is not written, so cannot be told)."""
    return recording.setup.atmosphere != ISA


def setup_gives_geoid(recording: Recording) -> bool:
    return recording.setup.geoid_undulation_m != 0.0


def height_samples(recording: Recording) -> HeightSamples:
    """ADS-B and WAM rows with finite flight level and ``geometric_height_m``; aircraft by (kind, address),
    else the ``track`` label, else the row itself."""
    hp, g, kind, keys = [], [], [], []
    for k, tbl in enumerate((recording.adsb, recording.wam)):
        if tbl is None or len(tbl) == 0:
            continue
        ok = np.isfinite(tbl.flight_level) & np.isfinite(tbl.geometric_height_m)
        if not ok.any():
            continue
        rows = np.flatnonzero(ok)
        hp.append(tbl.flight_level[rows] * METRES_PER_FL)
        g.append(tbl.geometric_height_m[rows])
        kind.append(np.full(rows.size, k))
        addr = tbl.address[rows].astype(str)
        lab = tbl.track[rows].astype(str)
        own = np.char.add("row", rows.astype(str))
        keys.append(np.char.add(f"{k}:", np.where(addr != "", np.char.add("a", addr), np.where(lab != "", lab, own))))
    if not hp:
        z = np.zeros(0)
        return HeightSamples(z, z, np.zeros(0, np.int64), np.zeros(0, np.int64))
    _, aircraft = np.unique(np.concatenate(keys), return_inverse=True)
    return HeightSamples(
        np.concatenate(hp), np.concatenate(g), np.concatenate(kind).astype(np.int64), aircraft.reshape(-1)
    )


def _residuals(s: HeightSamples, theta: np.ndarray, names: tuple[str, ...], n_fixed: float):
    """r (m,) and J (m,k) = ∂r/∂θ of the estimated slots ``names``; θ (3,) = (ΔT, Q, N)."""
    h, g = ellipsoidal_height_and_gradient(s.pressure_altitude_m, theta[1], theta[0], 0.0)
    n_val = theta[2] if "geoid_undulation_m" in names else n_fixed
    r = s.geometric_height_m - h - n_val
    full = -np.column_stack([g[:, 0], g[:, 1], np.ones(s.n)])
    return r, full[:, [PARAMETERS.index(p) for p in names]]


def _below(samples: HeightSamples, cut_m: float) -> HeightSamples:
    """The samples with pressure altitude below ``cut_m``, aircraft renumbered compactly."""
    keep = samples.pressure_altitude_m < cut_m
    _, aircraft = np.unique(samples.aircraft[keep], return_inverse=True)
    return HeightSamples(
        samples.pressure_altitude_m[keep],
        samples.geometric_height_m[keep],
        samples.kind[keep],
        aircraft.reshape(-1),
    )


def _noise_scales(r: np.ndarray, samples: HeightSamples) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robust noise model of the residuals r (m,): per kind k, white sigma s_k = 1.4826 · MAD of the residual
    about its aircraft's median, and the per-aircraft offset sigma τ_k² = max(0, (1.4826 · MAD of the
    aircraft medians)² − median of s_k² / n_a), shrunk towards :data:`OFFSET_SIGMA_M` as if that value had
    been seen on :data:`OFFSET_PSEUDO_AIRCRAFT` aircraft (a few aircraft cannot tell it). Returns (s (2,), τ (2,), aircraft median (G,))."""
    G = int(samples.aircraft.max()) + 1 if samples.n else 0
    med = np.zeros(G)
    order = np.argsort(samples.aircraft, kind="stable")
    bounds = np.searchsorted(samples.aircraft[order], np.arange(G + 1))
    for a in range(G):
        med[a] = np.median(r[order[bounds[a] : bounds[a + 1]]])
    counts = np.diff(bounds)
    s, tau = np.full(2, np.nan), np.zeros(2)
    for k in (0, 1):
        m = samples.kind == k
        if not m.any():
            continue
        within = r[m] - med[samples.aircraft[m]]
        s[k] = max(1.4826 * np.median(np.abs(within)), MIN_SCALE_M)
        ak = np.unique(samples.aircraft[m])
        t2 = 0.0
        if ak.size >= 3:
            spread = 1.4826 * np.median(np.abs(med[ak] - np.median(med[ak])))
            t2 = max(spread**2 - np.median(s[k] ** 2 / counts[ak]), 0.0)
        g = ak.size if ak.size >= 3 else 0
        tau[k] = np.sqrt((g * t2 + OFFSET_PSEUDO_AIRCRAFT * OFFSET_SIGMA_M**2) / (g + OFFSET_PSEUDO_AIRCRAFT))
    return s, tau, med


def _normal_equations(samples: HeightSamples, J: np.ndarray, r: np.ndarray, d: np.ndarray, tau_i: np.ndarray):
    """JᵀWJ (k,k), JᵀWr (k,), rᵀWr with W block-diagonal per aircraft: W_a = (D_a⁻¹ + τ_a² 11ᵀ)⁻¹ =
    D_a − c_a (D_a 1)(D_a 1)ᵀ, c_a = τ_a² / (1 + τ_a² Σ_i d_i) (Sherman–Morrison), D = diag(d)."""
    G = int(samples.aircraft.max()) + 1
    a = samples.aircraft
    sd = np.bincount(a, weights=d, minlength=G)
    tau2 = np.zeros(G)
    np.maximum.at(tau2, a, tau_i**2)
    c = tau2 / (1.0 + tau2 * sd)
    dJ = np.zeros((G, J.shape[1]))
    np.add.at(dJ, a, d[:, None] * J)
    dr = np.bincount(a, weights=d * r, minlength=G)
    JWJ = J.T @ (d[:, None] * J) - (dJ * c[:, None]).T @ dJ
    JWr = J.T @ (d * r) - (dJ * c[:, None]).T @ dr
    rWr = float(np.sum(d * r * r) - np.sum(c * dr * dr))
    return JWJ, JWr, rWr


TROPOPAUSE_MARGIN_M = 300.0
"""Reports within this much pressure altitude below the day's tropopause (and all above it) are left out."""


def tropopause_pressure_altitude_m(qnh_hpa: float, temperature_deviation_k: float) -> float:
    """Pressure altitude (m) of the day's tropopause: the ISA pressure altitude of
    p_day(H₁₁) = Q ((T₁₁ + ΔT) / (T₀ + ΔT))ⁿ (:mod:`estimator.heights`)."""
    p = qnh_hpa * ((T11_K + temperature_deviation_k) / (T0_K + temperature_deviation_k)) ** N_EXP
    if p >= P11_HPA:
        return float(T0_K / LAPSE_K_PER_M * (1.0 - (p / P0_HPA) ** (1.0 / N_EXP)))
    return float(H11_M + R_AIR * T11_K / G0 * np.log(P11_HPA / p))


def estimate_atmosphere(samples: HeightSamples, geoid_undulation_m: float | None = None):
    """Robust Gauss–Newton estimate of (ΔT, Q[, N]) (module docstring).

    ``geoid_undulation_m``: N known (then not estimated) or None. Returns (θ (3,), names, covariance (k,k),
    observable (k,), white noise scale per kind (2,), outliers)."""
    names = ("temperature_deviation_k", "qnh_hpa") + (() if geoid_undulation_m is not None else ("geoid_undulation_m",))
    slots = [PARAMETERS.index(p) for p in names]
    theta = np.array([0.0, P0_HPA, 0.0 if geoid_undulation_m is None else float(geoid_undulation_m)])
    prior_mean = theta.copy()
    lam_p = np.diag(PRIOR_SIGMA[slots] ** -2.0)
    n_fixed = 0.0 if geoid_undulation_m is None else float(geoid_undulation_m)
    everything = samples
    for _ in range(ITERATIONS):
        cut = tropopause_pressure_altitude_m(theta[1], theta[0]) - TROPOPAUSE_MARGIN_M
        samples = _below(everything, cut)
        r, J = _residuals(samples, theta, names, n_fixed)
        scale, tau, med = _noise_scales(r, samples)
        s = scale[samples.kind]
        u = np.abs(r - med[samples.aircraft]) / s
        d = np.where(u <= HUBER_C, 1.0, HUBER_C / np.maximum(u, 1e-12)) / s**2
        JWJ, JWr, _ = _normal_equations(samples, J, r, d, tau[samples.kind])
        A = JWJ + lam_p
        b = -JWr - lam_p @ (theta[slots] - prior_mean[slots])
        step = np.linalg.solve(A, b)
        theta[slots] += step
        if np.all(np.abs(step) < 1e-6 * PRIOR_SIGMA[slots]):
            break
    r, J = _residuals(samples, theta, names, n_fixed)
    JWJ, _, rWr = _normal_equations(samples, J, r, d, tau[samples.kind])
    cov = np.linalg.inv(JWJ + lam_p)
    dof = max(samples.n - len(names), 1)
    cov = 0.5 * (cov + cov.T) * max(1.0, rWr / dof)
    observable = np.diag(cov) < OBSERVABLE_VARIANCE_RATIO * PRIOR_SIGMA[slots] ** 2
    outliers = int(np.sum(np.abs(r - med[samples.aircraft]) > HUBER_C * scale[samples.kind]))
    return theta, names, cov, observable, scale, outliers, tau, samples


def height_model(recording: Recording, mode: str = "auto") -> AtmosphereSolution:
    """The height model of ``recording`` under the ``atmosphere`` option ``mode`` (module docstring)."""
    if mode not in ATMOSPHERE_MODES:
        raise ValueError(f"atmosphere must be one of {', '.join(ATMOSPHERE_MODES)}, not {mode!r}")
    setup = recording.setup
    given_atm, given_geoid = setup_gives_atmosphere(recording), setup_gives_geoid(recording)
    values = np.array([setup.atmosphere.temperature_deviation_k, setup.atmosphere.qnh_hpa, setup.geoid_undulation_m])
    if mode == "ignore":
        return AtmosphereSolution(
            mode=mode,
            used="ignore",
            model=HeightModel(source="ignored"),
            values=np.array([0.0, P0_HPA, 0.0]),
            source={p: "ignored" for p in PARAMETERS},
        )
    samples = height_samples(recording) if mode in ("auto", "estimate") else None
    if samples is not None:
        samples_isa = _below(samples, tropopause_pressure_altitude_m(P0_HPA, 0.0) - TROPOPAUSE_MARGIN_M)
    enough = samples is not None and samples_isa.n >= MIN_REPORTS and samples_isa.n_aircraft >= MIN_AIRCRAFT
    if mode == "radar" or (mode == "estimate" and (samples is None or samples_isa.n < 3)):
        return radar_reference(mode, values, given_geoid)
    if mode == "estimate" or (mode == "auto" and enough and not given_atm):
        assert samples is not None
        theta, names, cov, observable, scale, outliers, tau, used = estimate_atmosphere(
            samples, setup.geoid_undulation_m if given_geoid else None
        )
        model = physical_model(theta, "adsb_wam")
        source = {p: ("adsb_wam" if p in names else "sensors.json") for p in PARAMETERS}
        return AtmosphereSolution(
            mode=mode,
            used="estimate",
            model=model,
            values=theta,
            estimated=names,
            covariance=cov,
            observable=observable,
            reports=used.n,
            aircraft=used.n_aircraft,
            scale_m=(float(scale[0]), float(scale[1])),
            outliers=outliers,
            aircraft_sigma_m=(float(tau[0]), float(tau[1])),
            source=source,
        )
    if not (given_atm or given_geoid):
        return AtmosphereSolution(
            mode=mode, used="fixed", model=CONVENTION, values=values, source={p: "isa" for p in PARAMETERS}
        )
    model = physical_model(values, "sensors.json")
    source = {
        "temperature_deviation_k": "sensors.json" if given_atm else "isa",
        "qnh_hpa": "sensors.json" if given_atm else "isa",
        "geoid_undulation_m": "sensors.json" if given_geoid else "isa",
    }
    return AtmosphereSolution(mode=mode, used="fixed", model=model, values=values, source=source)


def radar_reference(mode: str, values: np.ndarray, given_geoid: bool) -> AtmosphereSolution:
    """The solution a radar-geometry estimate starts from (:mod:`estimator.day_from_radar`): the physical
    model at the day of sensors.json (ISA where none), (ΔT, Q) estimated with the prior sigmas of
    :data:`PRIOR_SIGMA` until the radar passes update them; N as given (0 otherwise)."""
    model = physical_model(values, "radar")
    names = ("temperature_deviation_k", "qnh_hpa")
    return AtmosphereSolution(
        mode=mode,
        used="radar",
        model=model,
        values=values.copy(),
        estimated=names,
        covariance=np.diag(PRIOR_SIGMA[:2] ** 2),
        observable=np.zeros(2, dtype=bool),
        source={
            "temperature_deviation_k": "radar",
            "qnh_hpa": "radar",
            "geoid_undulation_m": "sensors.json" if given_geoid else "isa",
        },
        prior={"temperature_deviation_k": float(values[0]), "qnh_hpa": float(values[1])},
    )


def pressure_altitude_heights(model: HeightModel, pressure_altitude_m) -> np.ndarray:
    """Height above the ellipsoid (m) of pressure altitudes (any shape, nan stays nan) through ``model``:
    the one conversion every part of the estimator uses (the convention returns H_p itself)."""
    hp = np.asarray(pressure_altitude_m, dtype=np.float64)
    if not model.physical:
        return hp
    out = np.full(hp.shape, np.nan)
    ok = np.isfinite(hp)
    if ok.any():
        out[ok] = model.heights(hp[ok])[0]
    return out


def flight_level_heights(model: HeightModel, flight_level) -> np.ndarray:
    """:func:`pressure_altitude_heights` of flight levels (FL · 30.48 m)."""
    return pressure_altitude_heights(model, np.asarray(flight_level, dtype=np.float64) * METRES_PER_FL)

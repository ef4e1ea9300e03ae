"""``simulate``: scenario + seed → Recording (radar plots) + Truth + per-plot ideal values.

Random streams (``numpy.random.SeedSequence(seed)``, spawned in a fixed order): trajectories,
identities (Mode S share, addresses, Mode 3/A codes), transponder delays, then per radar channel one
stream for detections and one for noise. Detections do not depend on ``noise``, so a noise-free run
has exactly the plots of the noisy run with the same seed, without the noise.

Conventions applied here (``shared/contract/recording.md``):

- transponder delays: δ_j ~ N(0, σ_tr²) per reply mode, then ``δ_j ← δ_j − mean(δ)`` over the aircraft
  that have that reply mode (all aircraft for ``ssr``, Mode S aircraft for ``modes``): zero fleet mean;
- channel time biases: ``b_c ← b_c − mean_c(b_c)`` over all radar channels: zero mean (no ADS-B);
- Mode S aircraft are seen by ``modes`` channels, and by ``ssr`` only on radars without ``modes``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator.types import ChannelNoise, RadarPlots, RadarSite, Recording, SensorSetup
from simulator import radar as rad
from simulator.presets import preset
from simulator.scenario import Scenario
from simulator.trajectories import Fleet, generate_legs
from simulator.truth import ChannelTruth, PlotIdeal, TargetTruth, Truth

FEET_PER_FL = 100.0
METRES_PER_FL = 30.48

RESERVED_MODE3A = frozenset({0o0000, 0o1200, 0o2000, 0o7000, 0o7500, 0o7600, 0o7700})
"""Mode 3/A codes not given to simulated aircraft (conspicuity, emergency)."""


@dataclass(frozen=True)
class SimulationResult:
    """``recording``: the simulated data (radar table sorted by time, track labels set);
    ``truth``: the true parameters; ``ideal``: error-free values of each radar row (same order);
    ``scenario``: the configuration used."""

    recording: Recording
    truth: Truth
    ideal: PlotIdeal
    scenario: Scenario

    def plot_counts(self) -> dict[tuple[str, str], int]:
        """Number of plots per (sensor, channel), in the scenario's channel order."""
        radar = self.recording.radar
        return {(s, c): int(np.count_nonzero((radar.sensor == s) & (radar.channel == c)))
                for s, c in self.scenario.channels}

    def summary(self) -> str:
        n_modes = sum(t.transponder == "modes" for t in self.truth.targets)
        n = len(self.truth.targets)
        per = ", ".join(f"{s}/{c} {k}" for (s, c), k in self.plot_counts().items())
        return (f"{self.scenario.name} seed={self.truth.seed}{'' if self.truth.noise else ' noise-free'}: "
                f"{len(self.recording.radar)} plots ({per}); {n} aircraft ({n_modes} Mode S, {n - n_modes} Mode A/C)")


def simulate(preset_or_scenario: str | Scenario, seed: int, noise: bool = True) -> SimulationResult:
    """Simulate a scenario (or a preset by name, see :mod:`simulator.presets`).

    Returns a :class:`SimulationResult`. Plot errors follow :func:`simulator.radar.measure` exactly; with
    ``noise=False`` the noise terms are zero (biases, delays and quantised flight levels remain).
    """
    sc = preset(preset_or_scenario) if isinstance(preset_or_scenario, str) else preset_or_scenario
    seed = int(seed)
    n_channels = len(sc.channels)
    ss = np.random.SeedSequence(seed)
    s_traj, s_ident, s_delay, s_plots = ss.spawn(4)
    channel_seeds = s_plots.spawn(2 * n_channels)

    # ---------------------------------------------------------------- fleet
    fc = sc.fleet
    legs, fls = generate_legs(fc, sc.duration_s, np.random.default_rng(s_traj))
    height = fls * METRES_PER_FL
    fleet = Fleet.from_legs(legs, height)
    n = fc.n_aircraft

    r_ident = np.random.default_rng(s_ident)
    is_modes = np.zeros(n, dtype=bool)
    is_modes[r_ident.permutation(n)[: int(round(fc.modes_fraction * n))]] = True
    addresses = 0x300000 + r_ident.choice(0x200000, size=n, replace=False)
    codes_ok = np.array([c for c in range(0o10000) if c not in RESERVED_MODE3A])
    if n > codes_ok.size:
        raise ValueError(f"at most {codes_ok.size} aircraft (unique Mode 3/A codes)")
    codes = r_ident.choice(codes_ok, size=n, replace=False)
    labels = [f"T{j:03d}" for j in range(n)]
    address_str = np.array([f"{a:06X}" if m else "" for a, m in zip(addresses, is_modes)], dtype="<U6")
    mode3a_str = np.array([f"{c:04o}" for c in codes], dtype="<U4")
    label_arr = np.array(labels)

    r_delay = np.random.default_rng(s_delay)
    ssr_delay = r_delay.normal(0.0, fc.transponder_sigma_m, size=n)
    modes_delay = r_delay.normal(0.0, fc.transponder_sigma_m, size=n)
    ssr_delay -= ssr_delay.mean()
    if is_modes.any():
        modes_delay[is_modes] -= modes_delay[is_modes].mean()
    modes_delay[~is_modes] = np.nan

    # ---------------------------------------------------------------- channel truths
    tb = np.array([r.channel(c).time_bias_s for r in sc.radars for c in r.channel_names], dtype=np.float64)
    tb = tb - tb.mean()
    channel_truths = []
    k = 0
    for r in sc.radars:
        for ch in r.channels:
            channel_truths.append(ChannelTruth(
                sensor=r.id, channel=ch.channel, range_bias_m=ch.range_bias_m, range_gain=ch.range_gain,
                azimuth_bias_deg=ch.azimuth_bias_deg, eccentricity_sin_deg=ch.eccentricity_sin_deg,
                eccentricity_cos_deg=ch.eccentricity_cos_deg, time_bias_s=float(tb[k]),
                noise=ChannelNoise(ch.range_noise_m, ch.azimuth_noise_deg), max_range_m=ch.max_range_m,
                detection_probability=ch.detection_probability))
            k += 1

    # ---------------------------------------------------------------- plots
    tables: list[RadarPlots] = []
    ideals: list[PlotIdeal] = []
    k = 0
    for r in sc.radars:
        site = rad.SiteFrame.of(r)
        cross = rad.beam_crossings(r, site, fleet, sc.projection_center)
        cov = rad.in_coverage(r, site, cross)
        m_cross = cross.aircraft.size
        for ch in r.channels:
            det_rng = np.random.default_rng(channel_seeds[2 * k])
            noise_rng = np.random.default_rng(channel_seeds[2 * k + 1])
            detected = det_rng.random(m_cross) < ch.detection_probability
            eps = noise_rng.standard_normal((2, m_cross))
            sees = rad.channel_sees(r, ch.channel, is_modes)[cross.aircraft]
            keep = np.flatnonzero(cov & sees & (cross.range_m <= ch.max_range_m) & detected)
            c = cross.take(keep)
            ac = c.aircraft
            if ch.channel == "psr":
                delay = np.zeros(keep.size)
            else:
                delay = (ssr_delay if ch.channel == "ssr" else modes_delay)[ac]
            rng_m, az = rad.measure(ch, c.range_m, c.azimuth_deg, delay, eps[0, keep], eps[1, keep], noise)
            m = keep.size
            secondary = ch.channel != "psr"
            tables.append(RadarPlots(
                time=sc.start_time_s + (c.t + tb[k]),
                sensor=np.full(m, r.id),
                channel=np.full(m, ch.channel),
                range_m=rng_m,
                azimuth_deg=az,
                flight_level=rad.quantise_flight_level(fls[ac], ch.channel),
                mode3a=mode3a_str[ac] if secondary else np.full(m, "", dtype="<U4"),
                address=address_str[ac] if ch.channel == "modes" else np.full(m, "", dtype="<U6"),
                track=label_arr[ac],
            ))
            ideals.append(PlotIdeal(target=ac, t_rel=c.t, time=sc.start_time_s + c.t, range_m=c.range_m,
                                    azimuth_deg=c.azimuth_deg, elevation_deg=c.elevation_deg, x_m=c.x_m, y_m=c.y_m,
                                    vx_mps=c.vx_mps, vy_mps=c.vy_mps, height_m=c.height_m, lat_deg=c.lat_deg,
                                    lon_deg=c.lon_deg, transponder_delay_m=delay))
            k += 1

    plots = RadarPlots.concat(tables)
    ideal = PlotIdeal(**{f: np.concatenate([getattr(p, f) for p in ideals]) for f in PlotIdeal.__dataclass_fields__})
    order = np.argsort(plots.time, kind="stable")
    plots = plots.take(order)
    ideal = ideal.take(order)

    setup = SensorSetup(
        projection_center=(float(sc.projection_center[0]), float(sc.projection_center[1])),
        radars=tuple(RadarSite(id=r.id, lat_deg=r.lat_deg, lon_deg=r.lon_deg, alt_m=r.alt_m,
                               rotation_period_s=r.rotation_period_s, channels=r.channel_names,
                               noise={c.channel: c.declared_noise for c in r.channels}, sac=r.sac, sic=r.sic)
                     for r in sc.radars),
        date=sc.date,
    )
    targets = tuple(
        TargetTruth(target=labels[j], address=str(address_str[j]), mode3a=str(mode3a_str[j]),
                    transponder="modes" if is_modes[j] else "ssr",
                    ssr_transponder_delay_m=float(ssr_delay[j]),
                    modes_transponder_delay_m=float(modes_delay[j]) if is_modes[j] else None,
                    height_m=float(height[j]), flight_level=float(fls[j]),
                    speed_mps=float(np.hypot(legs[j][0].vx_mps, legs[j][0].vy_mps)),
                    t_start=float(fleet.t_start[j]), t_end=float(fleet.t_end[j]), legs=legs[j])
        for j in range(n))
    truth = Truth(scenario=sc.name, seed=seed, noise=bool(noise), epoch_s=float(sc.start_time_s),
                  projection_center=setup.projection_center, sensors=tuple(channel_truths), targets=targets)
    return SimulationResult(recording=Recording(setup=setup, radar=plots), truth=truth, ideal=ideal, scenario=sc)

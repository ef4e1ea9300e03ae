"""``simulate``: scenario + seed → Recording (radar, ADS-B, WAM tables) + Truth + per-row ideal values.

Random streams (``numpy.random.SeedSequence(seed)``, spawned in a fixed order): trajectories,
identities (Mode S share, addresses, Mode 3/A codes), transponder delays, then per radar channel one
stream for detections and one for noise; then (a second spawn, so that the radar-only output of a
scenario does not depend on the sections below) scripted aircraft identities, association cases,
ADS-B, WAM and clutter; then (a third spawn, so that the flight plans stay those of the plane model)
vertical profiles, speed changes and the random day. Detections do not depend on ``noise``, so a
noise-free run has exactly the rows of the noisy run with the same seed, without the noise.

Conventions applied here (``shared/contract/recording.md``):

- transponder delays: δ_j ~ N(0, σ_tr²) per reply mode, then ``δ_j ← δ_j − mean(δ)`` over the aircraft
  that have that reply mode (all aircraft for ``ssr``, Mode S aircraft for ``modes``): zero fleet mean;
- time biases: every configured time bias (radar channels, ADS-B latencies, WAM) minus one shift s, the
  mean ADS-B latency over the equipped aircraft when the scenario has ADS-B, else the mean radar channel
  time bias; the stamps are made with the shifted values, so the truth meets the convention exactly;
- Mode S aircraft are seen by ``modes`` channels, and by ``ssr`` only on radars without ``modes``;
- clutter (false PSR plots, :func:`simulator.radar.clutter`) carries no codes and no track label;
- heights: Mode C (``ssr`` 1 FL, ``modes`` 0.25 FL steps), ADS-B (0.25 FL) and WAM report the quantised
  true pressure flight level at the instant; every sensor's geometry uses the true height above the
  ellipsoid (:mod:`simulator.atmosphere`; equal to FL · 30.48 m on the default standard day).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimator.types import (
    AdsbReports,
    AdsbSensor,
    ChannelNoise,
    RadarPlots,
    RadarSite,
    Recording,
    SensorSetup,
    WamReports,
    WamSensor,
)
from simulator import geodesic_legs, plane_legs
from simulator import geometry as geo
from simulator import radar as rad
from simulator.adsb import ReportIdeal, simulate_adsb
from simulator.atmosphere import random_day
from simulator.presets import preset
from simulator.scenario import AssociationConfig, FleetConfig, Scenario
from simulator.trajectories import Fleet
from simulator.vertical import draw_profile, level_profile
from simulator.truth import AdsbTruth, ChannelTruth, PlotIdeal, TargetTruth, Truth, WamTruth
from simulator.wam import cell_truths, simulate_wam

RESERVED_MODE3A = frozenset({0o0000, 0o1200, 0o2000, 0o7000, 0o7500, 0o7600, 0o7700})
"""Mode 3/A codes not given to simulated aircraft as unique codes (conspicuity, emergency); 7000 and 2000
are squawked by several aircraft at once only through :class:`~simulator.scenario.AssociationConfig`."""


@dataclass(frozen=True)
class SimulationResult:
    """``recording``: the simulated data (tables sorted by time; track labels set unless ``labels=False``);
    ``truth``: the true parameters; ``ideal``: error-free values of each radar row (same order; clutter rows
    have ``target`` −1); ``adsb_ideal``/``wam_ideal``: the same for the ADS-B/WAM rows (``None`` without that
    sensor); ``truth_labels``: the true aircraft label of every row of each table (``""`` for clutter),
    whether or not the recording carries labels; ``scenario``: the configuration used."""

    recording: Recording
    truth: Truth
    ideal: PlotIdeal
    scenario: Scenario
    adsb_ideal: ReportIdeal | None = None
    wam_ideal: ReportIdeal | None = None
    truth_labels: dict[str, np.ndarray] = field(default_factory=dict)
    labelled: bool = True

    def plot_counts(self) -> dict[tuple[str, str], int]:
        """Number of plots per (sensor, channel), in the scenario's channel order."""
        radar = self.recording.radar
        return {
            (s, c): int(np.count_nonzero((radar.sensor == s) & (radar.channel == c))) for s, c in self.scenario.channels
        }

    def summary(self) -> str:
        n_modes = sum(t.transponder == "modes" for t in self.truth.targets)
        n = len(self.truth.targets)
        per = ", ".join(f"{s}/{c} {k}" for (s, c), k in self.plot_counts().items())
        extra = ""
        if self.recording.adsb is not None:
            extra += f"; ADS-B {len(self.recording.adsb)} reports"
        if self.recording.wam is not None:
            extra += f"; WAM {len(self.recording.wam)} reports in {len(self.truth.cells)} cells"
        clutter = int(np.count_nonzero(self.truth_labels.get("radar", np.zeros(0, "<U1")) == ""))
        if clutter:
            extra += f"; {clutter} clutter plots"
        return (
            f"{self.scenario.name} seed={self.truth.seed}{'' if self.truth.noise else ' noise-free'}"
            f"{'' if self.labelled else ' unlabelled'}: "
            f"{len(self.recording.radar)} plots ({per}){extra}; "
            f"{n} aircraft ({n_modes} Mode S, {n - n_modes} Mode A/C)"
        )


def simulate(
    preset_or_scenario: str | Scenario, seed: int, noise: bool = True, labels: bool = True, clutter: float | None = None
) -> SimulationResult:
    """Simulate a scenario (or a preset by name, see :mod:`simulator.presets`).

    Returns a :class:`SimulationResult`. Plot errors follow :func:`simulator.radar.measure`,
    :mod:`simulator.adsb` and :mod:`simulator.wam` exactly; with ``noise=False`` the noise terms are zero
    (biases, delays, latencies and quantised flight levels remain). ``labels=False`` leaves every ``track``
    column empty (the true labels stay in ``truth_labels``); ``clutter`` overrides the scenario's
    ``clutter_per_scan`` (mean false plots per scan of each PSR channel).
    """
    sc = preset(preset_or_scenario) if isinstance(preset_or_scenario, str) else preset_or_scenario
    seed = int(seed)
    clutter_rate = float(sc.clutter_per_scan if clutter is None else clutter)
    if not clutter_rate >= 0.0:
        raise ValueError(f"clutter must be >= 0 false plots per scan, got {clutter}")
    n_channels = len(sc.channels)
    ss = np.random.SeedSequence(seed)
    s_traj, s_ident, s_delay, s_plots = ss.spawn(4)
    channel_seeds = s_plots.spawn(2 * n_channels)
    s_script, s_assoc, s_adsb, s_wam, s_clutter = ss.spawn(5)
    s_vertical, s_speed, s_day = ss.spawn(3)
    (s_heights,) = ss.spawn(1)

    # ---------------------------------------------------------------- fleet: random, then scripted
    fc = sc.fleet
    center = sc.projection_center
    n_random = fc.n_aircraft
    legs, fls, vertical = _flights(
        sc, np.random.default_rng(s_traj), np.random.default_rng(s_speed), np.random.default_rng(s_vertical)
    )
    atmosphere = random_day(np.random.default_rng(s_day)) if sc.random_day else sc.atmosphere
    fleet = Fleet.build(center, legs, vertical, atmosphere)
    n = len(legs)

    r_ident = np.random.default_rng(s_ident)
    is_modes = np.zeros(n, dtype=bool)
    is_modes[r_ident.permutation(n_random)[: int(round(fc.modes_fraction * n_random))]] = True
    is_modes[n_random:] = [a.transponder == "modes" for a in sc.scripted]
    addresses = np.zeros(n, dtype=np.int64)
    addresses[:n_random] = 0x300000 + r_ident.choice(0x200000, size=n_random, replace=False)
    codes_ok = np.array([c for c in range(0o10000) if c not in RESERVED_MODE3A])
    if n > codes_ok.size:
        raise ValueError(f"at most {codes_ok.size} aircraft (unique Mode 3/A codes)")
    codes = np.zeros(n, dtype=np.int64)
    codes[:n_random] = r_ident.choice(codes_ok, size=n_random, replace=False)
    r_script = np.random.default_rng(s_script)
    if sc.scripted:
        used = set(int(a) for a in addresses[:n_random])
        for k in range(len(sc.scripted)):
            a = 0x300000 + int(r_script.integers(0x200000))
            while a in used:
                a = 0x300000 + int(r_script.integers(0x200000))
            addresses[n_random + k] = a
            used.add(a)
        free_codes = r_script.permutation(np.setdiff1d(codes_ok, codes[:n_random]))
        for k, a in enumerate(sc.scripted):
            codes[n_random + k] = int(a.mode3a, 8) if a.mode3a is not None else free_codes[k]
    tags: list[list[str]] = [[] for _ in range(n)]
    for k, a in enumerate(sc.scripted):
        if a.tag:
            tags[n_random + k].append(a.tag)

    changes: list[list[tuple[float, int]]] = [[] for _ in range(n)]
    if sc.association is not None:
        _association_cases(
            sc.association, fleet, n_random, is_modes, codes, codes_ok, changes, tags, np.random.default_rng(s_assoc)
        )

    label_list = [f"T{j:03d}" for j in range(n)]
    address_str = np.array([f"{a:06X}" if m else "" for a, m in zip(addresses, is_modes)], dtype="<U6")
    label_arr = np.array(label_list)

    r_delay = np.random.default_rng(s_delay)
    ssr_delay = np.concatenate([r_delay.normal(0.0, fc.transponder_sigma_m, size=n_random), np.zeros(n - n_random)])
    modes_delay = np.concatenate([r_delay.normal(0.0, fc.transponder_sigma_m, size=n_random), np.zeros(n - n_random)])
    if n > n_random:
        ssr_delay[n_random:] = r_script.normal(0.0, fc.transponder_sigma_m, size=n - n_random)
        modes_delay[n_random:] = r_script.normal(0.0, fc.transponder_sigma_m, size=n - n_random)
    ssr_delay -= ssr_delay.mean()
    if is_modes.any():
        modes_delay[is_modes] -= modes_delay[is_modes].mean()
    modes_delay[~is_modes] = np.nan

    # ---------------------------------------------------------------- ADS-B equipage and latencies
    adsb_cfg, wam_cfg = sc.adsb, sc.wam
    if adsb_cfg is not None:
        r_adsb_cfg, r_adsb_det, r_adsb_noise = (np.random.default_rng(x) for x in s_adsb.spawn(3))
        modes_idx = np.flatnonzero(is_modes)
        n_eq = int(round(adsb_cfg.equipped_fraction * modes_idx.size))
        if n_eq == 0:
            raise ValueError("adsb: no equipped aircraft (no Mode S aircraft, or equipped_fraction too small)")
        equipped = np.sort(r_adsb_cfg.permutation(modes_idx)[:n_eq])
        nacp = r_adsb_cfg.choice(np.array(adsb_cfg.nacp_values), size=n_eq, p=np.array(adsb_cfg.nacp_probabilities))
        latency = r_adsb_cfg.normal(adsb_cfg.time_bias_mean_s, adsb_cfg.time_bias_sigma_s, size=n_eq)
        n_out = int(np.ceil(adsb_cfg.outlier_fraction * n_eq)) if adsb_cfg.outlier_fraction > 0 else 0
        out_idx = r_adsb_cfg.permutation(n_eq)[:n_out]
        latency[out_idx] = r_adsb_cfg.uniform(*adsb_cfg.outlier_time_bias_s, size=n_out)
        adsb_phase = r_adsb_cfg.uniform(0.0, adsb_cfg.period_s, size=n_eq)

    # ---------------------------------------------------------------- time reference and channel truths
    tb_given = np.array([r.channel(c).time_bias_s for r in sc.radars for c in r.channel_names], dtype=np.float64)
    if adsb_cfg is not None:
        time_reference, shift = "adsb", float(latency.mean())
        latency = latency - shift
    else:
        time_reference, shift = "radar", float(tb_given.mean())
    tb = tb_given - shift
    channel_truths = []
    k = 0
    for r in sc.radars:
        for ch in r.channels:
            channel_truths.append(
                ChannelTruth(
                    sensor=r.id,
                    channel=ch.channel,
                    range_bias_m=ch.range_bias_m,
                    range_gain=ch.range_gain,
                    azimuth_bias_deg=ch.azimuth_bias_deg,
                    eccentricity_sin_deg=ch.eccentricity_sin_deg,
                    eccentricity_cos_deg=ch.eccentricity_cos_deg,
                    time_bias_s=float(tb[k]),
                    noise=ChannelNoise(ch.range_noise_m, ch.azimuth_noise_deg),
                    max_range_m=ch.max_range_m,
                    detection_probability=ch.detection_probability,
                )
            )
            k += 1

    # ---------------------------------------------------------------- radar plots
    tables: list[RadarPlots] = []
    ideals: list[PlotIdeal] = []
    truth_radar: list[np.ndarray] = []
    clutter_seeds = s_clutter.spawn(n_channels)
    k = 0
    for r in sc.radars:
        site = rad.SiteFrame.of(r)
        cross = rad.beam_crossings(r, site, fleet)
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
            tables.append(
                RadarPlots(
                    time=sc.start_time_s + (c.t + tb[k]),
                    sensor=np.full(m, r.id),
                    channel=np.full(m, ch.channel),
                    range_m=rng_m,
                    azimuth_deg=az,
                    flight_level=rad.quantise_flight_level(c.flight_level, ch.channel),
                    mode3a=_mode3a_at(codes, changes, ac, c.t) if secondary else np.full(m, "", dtype="<U4"),
                    address=address_str[ac] if ch.channel == "modes" else np.full(m, "", dtype="<U6"),
                    track=label_arr[ac],
                )
            )
            truth_radar.append(label_arr[ac])
            ideals.append(
                PlotIdeal(
                    target=ac,
                    t_rel=c.t,
                    time=sc.start_time_s + c.t,
                    range_m=c.range_m,
                    azimuth_deg=c.azimuth_deg,
                    elevation_deg=c.elevation_deg,
                    x_m=c.x_m,
                    y_m=c.y_m,
                    vx_mps=c.vx_mps,
                    vy_mps=c.vy_mps,
                    height_m=c.height_m,
                    lat_deg=c.lat_deg,
                    lon_deg=c.lon_deg,
                    flight_level=c.flight_level,
                    transponder_delay_m=delay,
                )
            )
            if ch.channel == "psr" and clutter_rate > 0.0:
                t_c, r_c, a_c = rad.clutter(
                    r, ch.max_range_m, sc.duration_s, clutter_rate, np.random.default_rng(clutter_seeds[k])
                )
                mc = t_c.size
                nan = np.full(mc, np.nan)
                tables.append(
                    RadarPlots(
                        time=sc.start_time_s + (t_c + tb[k]),
                        sensor=np.full(mc, r.id),
                        channel=np.full(mc, "psr"),
                        range_m=r_c,
                        azimuth_deg=a_c,
                        flight_level=nan.copy(),
                        mode3a=np.full(mc, "", dtype="<U4"),
                        address=np.full(mc, "", dtype="<U6"),
                        track=np.full(mc, "", dtype=label_arr.dtype),
                    )
                )
                truth_radar.append(np.full(mc, "", dtype=label_arr.dtype))
                ideals.append(
                    PlotIdeal(
                        target=np.full(mc, -1, dtype=np.int64),
                        t_rel=t_c,
                        time=sc.start_time_s + t_c,
                        range_m=r_c,
                        azimuth_deg=a_c,
                        elevation_deg=nan.copy(),
                        x_m=nan.copy(),
                        y_m=nan.copy(),
                        vx_mps=nan.copy(),
                        vy_mps=nan.copy(),
                        height_m=nan.copy(),
                        lat_deg=nan.copy(),
                        lon_deg=nan.copy(),
                        flight_level=nan.copy(),
                        transponder_delay_m=np.zeros(mc),
                    )
                )
            k += 1

    plots = RadarPlots.concat(tables)
    ideal = PlotIdeal(**{f: np.concatenate([getattr(p, f) for p in ideals]) for f in PlotIdeal.__dataclass_fields__})
    radar_labels = np.concatenate(truth_radar)
    order = np.argsort(plots.time, kind="stable")
    plots = plots.take(order)
    ideal = ideal.take(order)
    radar_labels = radar_labels[order]
    truth_labels = {"radar": radar_labels}

    # ---------------------------------------------------------------- ADS-B reports
    r_heights = s_heights.spawn(2)
    adsb_table = adsb_ideal = adsb_truth = None
    adsb_bias = np.full(n, np.nan)
    adsb_nacp = np.zeros(n, dtype=np.int64)
    if adsb_cfg is not None:
        adsb_bias[equipped] = latency
        adsb_nacp[equipped] = nacp
        adsb_ideal, xr, yr = simulate_adsb(
            adsb_cfg, fleet, equipped, latency, nacp, adsb_phase, r_adsb_det, r_adsb_noise, noise
        )
        order = np.argsort(adsb_ideal.stamp_rel, kind="stable")
        adsb_ideal, xr, yr = adsb_ideal.take(order), xr[order], yr[order]
        lat, lon = geo.plane_to_geodetic(sc.projection_center, xr, yr)
        ac = adsb_ideal.target
        m = ac.size
        adsb_heights = None
        if sc.geometric_heights:
            adsb_heights = _adsb_geometric_heights(
                sc.geometric_height, equipped, ac, adsb_ideal.height_m, np.random.default_rng(r_heights[0]), noise
            )
        adsb_table = AdsbReports(
            time=sc.start_time_s + adsb_ideal.stamp_rel,
            sensor=np.full(m, adsb_cfg.id),
            address=address_str[ac],
            lat_deg=lat,
            lon_deg=lon,
            flight_level=rad.quantise_flight_level(adsb_ideal.flight_level, "modes"),
            nacp=adsb_nacp[ac].astype(np.float64),
            track=label_arr[ac],
            geometric_height_m=adsb_heights,
        )
        truth_labels["adsb"] = label_arr[ac]
        adsb_truth = AdsbTruth(
            sensor=adsb_cfg.id,
            time_bias_s=0.0,
            detection_probability=adsb_cfg.detection_probability,
            period_s=adsb_cfg.period_s,
            coverage_radius_m=adsb_cfg.coverage_radius_m,
            coverage_center_m=tuple(float(v) for v in adsb_cfg.coverage_center_m),
        )

    # ---------------------------------------------------------------- WAM reports
    wam_table = wam_ideal = wam_truth = None
    cells = ()
    if wam_cfg is not None:
        r_wam_cfg, r_wam_det, r_wam_noise = (np.random.default_rng(x) for x in s_wam.spawn(3))
        wam_tb = float(wam_cfg.time_bias_s - shift)
        phase = r_wam_cfg.uniform(0.0, wam_cfg.period_s, size=n)
        wam_ideal, xr, yr = simulate_wam(wam_cfg, fleet, wam_tb, phase, r_wam_det, r_wam_noise, noise)
        order = np.argsort(wam_ideal.stamp_rel, kind="stable")
        wam_ideal, xr, yr = wam_ideal.take(order), xr[order], yr[order]
        lat, lon = geo.plane_to_geodetic(sc.projection_center, xr, yr)
        ac = wam_ideal.target
        m = ac.size
        fl_w = np.where(
            is_modes[ac],
            rad.quantise_flight_level(wam_ideal.flight_level, "modes"),
            rad.quantise_flight_level(wam_ideal.flight_level, "ssr"),
        )
        wam_table = WamReports(
            time=sc.start_time_s + wam_ideal.stamp_rel,
            sensor=np.full(m, wam_cfg.id),
            address=address_str[ac],
            mode3a=_mode3a_at(codes, changes, ac, wam_ideal.t_rel),
            lat_deg=lat,
            lon_deg=lon,
            flight_level=fl_w,
            track=label_arr[ac],
            geometric_height_m=(
                _wam_geometric_heights(
                    sc.geometric_height, wam_ideal.height_m, np.random.default_rng(r_heights[1]), noise
                )
                if sc.geometric_heights
                else None
            ),
        )
        truth_labels["wam"] = label_arr[ac]
        cells = cell_truths(wam_cfg, sc.projection_center, wam_ideal)
        wam_truth = WamTruth(
            sensor=wam_cfg.id,
            time_bias_s=wam_tb,
            detection_probability=wam_cfg.detection_probability,
            period_s=wam_cfg.period_s,
            cell_size_m=float(wam_cfg.cell_size_m),
            center_m=tuple(float(v) for v in wam_cfg.center_m),
            radius_m=float(wam_cfg.radius_m),
            noise_centre_m=float(wam_cfg.noise_centre_m),
            noise_edge_m=float(wam_cfg.noise_edge_m),
            x_poly=tuple(float(v) for v in wam_cfg.x_poly),
            y_poly=tuple(float(v) for v in wam_cfg.y_poly),
            bumps=tuple(wam_cfg.bumps),
        )

    if not labels:
        plots = plots.replace(track=np.full(len(plots), "", dtype="<U1"))
        if adsb_table is not None:
            adsb_table = adsb_table.replace(track=np.full(len(adsb_table), "", dtype="<U1"))
        if wam_table is not None:
            wam_table = wam_table.replace(track=np.full(len(wam_table), "", dtype="<U1"))

    setup = SensorSetup(
        projection_center=(float(sc.projection_center[0]), float(sc.projection_center[1])),
        radars=tuple(
            RadarSite(
                id=r.id,
                lat_deg=r.lat_deg,
                lon_deg=r.lon_deg,
                alt_m=r.alt_m,
                rotation_period_s=r.rotation_period_s,
                channels=r.channel_names,
                noise={c.channel: c.declared_noise for c in r.channels},
                sac=r.sac,
                sic=r.sic,
            )
            for r in sc.radars
        ),
        adsb=() if adsb_cfg is None else (AdsbSensor(id=adsb_cfg.id, sac=adsb_cfg.sac, sic=adsb_cfg.sic),),
        wam=()
        if wam_cfg is None
        else (WamSensor(id=wam_cfg.id, sac=wam_cfg.sac, sic=wam_cfg.sic, cell_size_m=float(wam_cfg.cell_size_m)),),
        date=sc.date,
    )
    targets = tuple(
        TargetTruth(
            target=label_list[j],
            address=str(address_str[j]),
            mode3a=f"{codes[j]:04o}",
            transponder="modes" if is_modes[j] else "ssr",
            ssr_transponder_delay_m=float(ssr_delay[j]),
            modes_transponder_delay_m=float(modes_delay[j]) if is_modes[j] else None,
            height_m=float(atmosphere.height_of_flight_level(fls[j])),
            flight_level=float(fls[j]),
            speed_mps=_initial_speed(legs[j][0]),
            t_start=float(fleet.t_start[j]),
            t_end=float(fleet.t_end[j]),
            legs=legs[j],
            vertical=tuple(vertical[j]),
            adsb_time_bias_s=None if np.isnan(adsb_bias[j]) else float(adsb_bias[j]),
            nacp=int(adsb_nacp[j]) if not np.isnan(adsb_bias[j]) else None,
            mode3a_changes=tuple((float(tc), f"{c:04o}") for tc, c in changes[j]),
            tags=tuple(tags[j]),
        )
        for j in range(n)
    )
    truth = Truth(
        scenario=sc.name,
        seed=seed,
        noise=bool(noise),
        epoch_s=float(sc.start_time_s),
        projection_center=setup.projection_center,
        sensors=tuple(channel_truths),
        targets=targets,
        adsb=adsb_truth,
        wam=wam_truth,
        cells=cells,
        time_reference=time_reference,
        time_shift_s=shift,
        trajectories=sc.legs,
        atmosphere=atmosphere,
    )
    return SimulationResult(
        recording=Recording(setup=setup, radar=plots, adsb=adsb_table, wam=wam_table),
        truth=truth,
        ideal=ideal,
        scenario=sc,
        adsb_ideal=adsb_ideal,
        wam_ideal=wam_ideal,
        truth_labels=truth_labels,
        labelled=bool(labels),
    )


def _adsb_geometric_heights(cfg, equipped: np.ndarray, target: np.ndarray, height_m: np.ndarray, rng, noise: bool):
    """GNSS heights (m above the ellipsoid) of ADS-B reports of aircraft ``target`` (m,) at true heights (m,):
    a share ``cfg.adsb_fraction`` of the ``equipped`` aircraft report one (per-aircraft offset + white noise,
    :class:`simulator.scenario.GeometricHeightConfig`), the others nan."""
    n_with = int(round(cfg.adsb_fraction * equipped.size))
    reporting = rng.permutation(equipped)[:n_with]
    offset = {int(j): float(v) for j, v in zip(reporting, rng.normal(0.0, cfg.adsb_aircraft_sigma_m, n_with))}
    white = rng.standard_normal(target.size)
    has = np.isin(target, reporting)
    off = np.array([offset.get(int(j), 0.0) for j in target])
    h = height_m + ((off + cfg.adsb_sigma_m * white) if noise else 0.0)
    return np.where(has, h, np.nan)


def _wam_geometric_heights(cfg, height_m: np.ndarray, rng, noise: bool):
    """WAM geometric heights: true height plus white noise ``cfg.wam_sigma_m`` (m,)."""
    white = rng.standard_normal(height_m.size)
    return height_m + (cfg.wam_sigma_m * white if noise else 0.0)


def _flights(
    sc: Scenario, rng_traj: np.random.Generator, rng_speed: np.random.Generator, rng_vertical: np.random.Generator
) -> tuple[list[tuple], np.ndarray, list[tuple]]:
    """Legs, initial flight levels (n,) and vertical profiles of the random fleet then the scripted aircraft.

    Plane legs: the former generator, level flight. Geodesic legs: the same flight plans flown on the
    ellipsoid with speed changes (``rng_speed``), and an exact share ``climb_fraction`` (rounded) of the random
    fleet, drawn from ``rng_vertical``, with a climbing or descending profile (:func:`simulator.vertical.draw_profile`).
    """
    fc: FleetConfig = sc.fleet
    if sc.legs == "plane":
        legs, fls = plane_legs.generate_legs(fc, sc.duration_s, rng_traj)
        legs = list(legs) + [plane_legs.scripted_legs(a) for a in sc.scripted]
    else:
        legs, fls = geodesic_legs.generate_legs(fc, sc.duration_s, sc.projection_center, rng_traj, rng_speed)
        legs = list(legs) + [geodesic_legs.scripted_legs(a, sc.projection_center) for a in sc.scripted]
    fls = np.concatenate([fls, np.array([a.flight_level for a in sc.scripted], dtype=np.float64)])
    vertical = [level_profile(lg[0].t_start, lg[-1].t_end, fl) for lg, fl in zip(legs, fls)]
    if sc.legs == "geodesic" and fc.climb_fraction > 0.0:
        fl_lo, fl_hi = fc.flight_level
        levels = np.arange(np.ceil(fl_lo / 10.0) * 10.0, fl_hi + 1e-9, 10.0)
        n_random = fc.n_aircraft
        chosen = np.sort(rng_vertical.permutation(n_random)[: int(round(fc.climb_fraction * n_random))])
        for j in chosen:
            vertical[j] = draw_profile(
                legs[j][0].t_start, legs[j][-1].t_end, float(fls[j]), levels, fc.vertical_rate_fpm, rng_vertical
            )
    return legs, fls, vertical


def _initial_speed(leg) -> float:
    if isinstance(leg, plane_legs.Leg):
        return float(np.hypot(leg.vx_mps, leg.vy_mps))
    return float(leg.speed_mps)


def _mode3a_at(
    codes: np.ndarray, changes: list[list[tuple[float, int]]], aircraft: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Mode 3/A strings ("%04o") squawked by ``aircraft[i]`` at true time ``t[i]``; shapes (m,)."""
    code = codes[aircraft].copy()
    for j, ch in enumerate(changes):
        for tc, c in ch:
            code[(aircraft == j) & (t >= tc)] = c
    return np.array([f"{c:04o}" for c in code], dtype="<U4")


def _association_cases(
    cfg: AssociationConfig,
    fleet: Fleet,
    n_random: int,
    is_modes: np.ndarray,
    codes: np.ndarray,
    codes_ok: np.ndarray,
    changes: list,
    tags: list,
    rng: np.random.Generator,
) -> None:
    """Reused codes and squawk changes on the random fleet (in place; :class:`AssociationConfig`).

    Reused codes go to Mode A/C aircraft airborne at t* — the start time of a Mode A/C aircraft at which
    most Mode A/C aircraft are airborne — drawn at random among them (then among the other Mode A/C aircraft
    if too few). Squawk changes go to further aircraft, Mode A/C first, at t = t_start + U(0.2, 0.8)(t_end −
    t_start), to a new code unused by any aircraft.
    """
    ac_idx = np.flatnonzero(~is_modes[:n_random])
    need = sum(count for _, count in cfg.reused_codes)
    if need > ac_idx.size:
        raise ValueError(
            f"association: {need} reused codes need as many Mode A/C aircraft, the fleet has {ac_idx.size}"
        )
    t0, t1 = fleet.t_start[ac_idx], fleet.t_end[ac_idx]
    alive = (t0[None, :] <= t0[:, None]) & (t1[None, :] >= t0[:, None])  # [instant, aircraft]
    star = int(np.argmax(alive.sum(axis=1)))
    at_once = rng.permutation(ac_idx[alive[star]])
    others = rng.permutation(ac_idx[~alive[star]])
    pool = list(np.concatenate([at_once, others]).astype(np.int64))
    for code, count in cfg.reused_codes:
        for _ in range(count):
            j = pool.pop(0)
            codes[j] = int(code, 8)
            tags[j].append("reused_code")
    rest_modes = list(rng.permutation(np.flatnonzero(is_modes[:n_random])))
    candidates = pool + rest_modes
    if cfg.squawk_changes > len(candidates):
        raise ValueError(f"association: {cfg.squawk_changes} squawk changes, only {len(candidates)} aircraft left")
    used = set(int(c) for c in codes)
    spare = [int(c) for c in rng.permutation(codes_ok) if int(c) not in used]
    for k in range(cfg.squawk_changes):
        j = int(candidates[k])
        tc = float(fleet.t_start[j] + rng.uniform(0.2, 0.8) * (fleet.t_end[j] - fleet.t_start[j]))
        changes[j].append((tc, spare[k]))
        tags[j].append("squawk_change")

"""Ready-made scenarios.

``paper``: the scenario of the paper's section 4 / Table 1 — 61 aircraft (31 Mode S, 30 Mode A/C),
five radars around Madrid (projection centre 40.4 N, 3.7 W), 90 minutes from 2026-12-04T08:00:00Z.
Range noise and range bias per channel are Table 1's (R1 PSR 110 m / 50 m; R2 Mode S and SSR
74 m / 0 m; R3, R4 SSR 74 m / 25 m; R5 Mode S and SSR 74 m / 150 m); the other true terms are chosen
here (non-zero, realistic). Time biases are given before the simulator's zero-mean shift. The
``sensors.json`` noise priors are the nominal contract defaults, deliberately not the true values.

Sites (pairwise 110–250 km apart, near real radar locations):
R1 Paracuellos (PSR, terminal), R2 north (Somosierra/Valdespina side), R3 east (Cuenca),
R4 south (Montes de Toledo / Ciudad Real), R5 west (Sierra de Gredos / Ávila).

``small``: two radars (RA psr+ssr, RB ssr+modes), 8 aircraft, 15 minutes — for fast tests.

``full`` and ``small_full``: ``paper`` and ``small`` (same radars, same random fleet draw) plus ADS-B
(sensor ``ADSB``: 90% of the Mode S fleet, 1 s, Pd 0.95, 350 km coverage, latencies N(0.2 s, 0.1 s²) with
5% outliers at 0.8–1.3 s), WAM (sensor ``WAM``: 1 s, Pd 0.9, 20 km cells, a quadratic field plus three
Gaussian bumps of 10–40 m, noise 15 m at the centre growing to 40 m at the edge, time bias 0.15 s before
the shift), and the hard association cases: 5 false plots per PSR scan, reused Mode 3/A codes (7000 and
2000 on several Mode A/C aircraft at once, and a scripted pair squawking 7000 side by side 2.5 km apart,
1000 ft apart in height), squawk changes, and a scripted pair crossing at the same flight level (one Mode S,
one Mode A/C) whose positions pass the crossing point :data:`CROSSING_DT_S` apart.

Every preset flies geodesic legs with climbs, descents and speed changes (:class:`FleetConfig` defaults) on the
standard day. ``paper_day`` and ``full_day``: ``paper`` and ``full`` on a random day drawn from the seed
(``Scenario.random_day``: QNH 985–1040 hPa, ΔT −15…+20 K, geoid undulation 20–55 m,
:func:`simulator.atmosphere.random_day`), their ADS-B and WAM reports carrying ``geometric_height_m``
(``Scenario.geometric_heights``, :class:`simulator.scenario.GeometricHeightConfig`); the same traffic and
sensors as their base presets with the same seed.
For another fixed day: ``dataclasses.replace(preset("paper"), atmosphere=Atmosphere(...))``; for the former
plane trajectories: ``dataclasses.replace(preset(name), legs="plane")``.
"""

from __future__ import annotations

import dataclasses
from datetime import datetime, timezone

import numpy as np

from simulator.scenario import (
    AdsbConfig,
    AssociationConfig,
    ChannelConfig,
    FleetConfig,
    RadarConfig,
    Scenario,
    ScriptedAircraft,
    WamBump,
    WamConfig,
)

PAPER_START = datetime(2026, 12, 4, 8, 0, 0, tzinfo=timezone.utc)

PSR_RANGE_M = 260_000.0
SSR_RANGE_M = 370_000.0  # 200 NM
MODES_RANGE_M = 460_000.0  # 250 NM


def _psr(**kw) -> ChannelConfig:
    return ChannelConfig("psr", azimuth_noise_deg=0.1, max_range_m=PSR_RANGE_M, detection_probability=0.9, **kw)


def _ssr(**kw) -> ChannelConfig:
    return ChannelConfig("ssr", azimuth_noise_deg=0.08, max_range_m=SSR_RANGE_M, detection_probability=0.97, **kw)


def _modes(**kw) -> ChannelConfig:
    return ChannelConfig("modes", azimuth_noise_deg=0.06, max_range_m=MODES_RANGE_M, detection_probability=0.99, **kw)


def paper() -> Scenario:
    radars = (
        RadarConfig(
            "R1",
            40.5050,
            -3.4810,
            700.0,
            rotation_period_s=4.0,
            phase_deg=17.0,
            sac=20,
            sic=1,
            channels=(
                _psr(
                    range_noise_m=110.0,
                    range_bias_m=50.0,
                    range_gain=3.0e-5,
                    azimuth_bias_deg=0.10,
                    eccentricity_sin_deg=0.020,
                    eccentricity_cos_deg=-0.015,
                    time_bias_s=0.30,
                ),
            ),
        ),
        RadarConfig(
            "R2",
            41.5500,
            -3.7500,
            1450.0,
            rotation_period_s=8.0,
            phase_deg=143.0,
            sac=20,
            sic=2,
            channels=(
                _modes(
                    range_noise_m=74.0,
                    range_bias_m=0.0,
                    range_gain=-2.0e-5,
                    azimuth_bias_deg=-0.08,
                    eccentricity_sin_deg=0.030,
                    eccentricity_cos_deg=0.012,
                    time_bias_s=-0.20,
                ),
                _ssr(
                    range_noise_m=74.0,
                    range_bias_m=0.0,
                    range_gain=-2.5e-5,
                    azimuth_bias_deg=-0.12,
                    eccentricity_sin_deg=0.025,
                    eccentricity_cos_deg=0.015,
                    time_bias_s=-0.15,
                ),
            ),
        ),
        RadarConfig(
            "R3",
            40.2500,
            -2.2000,
            1150.0,
            rotation_period_s=10.0,
            phase_deg=251.0,
            sac=20,
            sic=3,
            channels=(
                _ssr(
                    range_noise_m=74.0,
                    range_bias_m=25.0,
                    range_gain=4.0e-5,
                    azimuth_bias_deg=0.15,
                    eccentricity_sin_deg=-0.020,
                    eccentricity_cos_deg=0.040,
                    time_bias_s=0.10,
                ),
            ),
        ),
        RadarConfig(
            "R4",
            39.3000,
            -3.9000,
            950.0,
            rotation_period_s=12.0,
            phase_deg=64.0,
            sac=20,
            sic=4,
            channels=(
                _ssr(
                    range_noise_m=74.0,
                    range_bias_m=25.0,
                    range_gain=-1.5e-5,
                    azimuth_bias_deg=-0.06,
                    eccentricity_sin_deg=0.045,
                    eccentricity_cos_deg=-0.030,
                    time_bias_s=0.45,
                ),
            ),
        ),
        RadarConfig(
            "R5",
            40.5500,
            -5.1500,
            1600.0,
            rotation_period_s=6.0,
            phase_deg=322.0,
            sac=20,
            sic=5,
            channels=(
                _modes(
                    range_noise_m=74.0,
                    range_bias_m=150.0,
                    range_gain=1.0e-5,
                    azimuth_bias_deg=0.18,
                    eccentricity_sin_deg=-0.035,
                    eccentricity_cos_deg=-0.025,
                    time_bias_s=-0.40,
                ),
                _ssr(
                    range_noise_m=74.0,
                    range_bias_m=150.0,
                    range_gain=1.2e-5,
                    azimuth_bias_deg=0.20,
                    eccentricity_sin_deg=-0.030,
                    eccentricity_cos_deg=-0.020,
                    time_bias_s=-0.35,
                ),
            ),
        ),
    )
    fleet = FleetConfig(n_aircraft=61, modes_fraction=0.5, area_radius_m=230_000.0)
    return Scenario(
        name="paper",
        projection_center=(40.4, -3.7),
        start_time_s=PAPER_START.timestamp(),
        duration_s=5400.0,
        radars=radars,
        fleet=fleet,
        date="2026-12-04",
    )


def small() -> Scenario:
    radars = (
        RadarConfig(
            "RA",
            40.5050,
            -3.4810,
            700.0,
            rotation_period_s=4.0,
            phase_deg=30.0,
            sac=20,
            sic=11,
            channels=(
                _psr(
                    range_noise_m=90.0,
                    range_bias_m=40.0,
                    range_gain=2.0e-5,
                    azimuth_bias_deg=0.08,
                    eccentricity_sin_deg=0.02,
                    eccentricity_cos_deg=-0.01,
                    time_bias_s=0.2,
                ),
                _ssr(
                    range_noise_m=60.0,
                    range_bias_m=-30.0,
                    range_gain=-3.0e-5,
                    azimuth_bias_deg=-0.1,
                    eccentricity_sin_deg=0.03,
                    eccentricity_cos_deg=0.02,
                    time_bias_s=-0.1,
                ),
            ),
        ),
        RadarConfig(
            "RB",
            41.1000,
            -4.6000,
            1200.0,
            rotation_period_s=6.0,
            phase_deg=200.0,
            sac=20,
            sic=12,
            channels=(
                _ssr(
                    range_noise_m=70.0,
                    range_bias_m=60.0,
                    range_gain=4.0e-5,
                    azimuth_bias_deg=0.12,
                    eccentricity_sin_deg=-0.025,
                    eccentricity_cos_deg=0.03,
                    time_bias_s=0.3,
                ),
                _modes(
                    range_noise_m=50.0,
                    range_bias_m=80.0,
                    range_gain=1.5e-5,
                    azimuth_bias_deg=0.15,
                    eccentricity_sin_deg=-0.02,
                    eccentricity_cos_deg=0.025,
                    time_bias_s=0.25,
                ),
            ),
        ),
    )
    fleet = FleetConfig(
        n_aircraft=8,
        modes_fraction=0.5,
        leg_duration_s=(120.0, 300.0),
        flight_duration_s=(480.0, 900.0),
        turn_rate_deg_s=(2.0, 3.0),
        area_radius_m=70_000.0,
    )
    return Scenario(
        name="small",
        projection_center=(40.8, -4.0),
        start_time_s=PAPER_START.timestamp(),
        duration_s=900.0,
        radars=radars,
        fleet=fleet,
        date="2026-12-04",
    )


CROSSING_DT_S = 3.0
"""In the ``full`` presets the second aircraft of the crossing pair passes the crossing point this long
after the first."""


def crossing_pair(
    point_m: tuple[float, float],
    t_cross_s: float,
    flight_level: float,
    courses_deg: tuple[float, float],
    speeds_mps: tuple[float, float],
    half_duration_s: float,
    dt_s: float = CROSSING_DT_S,
    transponders: tuple[str, str] = ("modes", "ssr"),
    tag: str = "crossing",
) -> tuple[ScriptedAircraft, ScriptedAircraft]:
    """Two straight flights at the same flight level through ``point_m``: the first at ``t_cross_s``, the
    second at ``t_cross_s + dt_s``; each flies ``half_duration_s`` before and after its passage (anchored at
    the crossing point, ``ScriptedAircraft.anchor_s``, so that the passage is exact on any trajectory model)."""
    out = []
    for k, (course, speed) in enumerate(zip(courses_deg, speeds_mps)):
        tc = t_cross_s + k * dt_s
        out.append(
            ScriptedAircraft(
                t_start_s=tc - half_duration_s,
                x_m=float(point_m[0]),
                y_m=float(point_m[1]),
                speed_mps=speed,
                course_deg=course,
                flight_level=flight_level,
                segments=((2.0 * half_duration_s, 0.0),),
                transponder=transponders[k],
                tag=tag,
                anchor_s=float(tc),
            )
        )
    return out[0], out[1]


def close_pair(
    start_m: tuple[float, float],
    t_start_s: float,
    course_deg: float,
    speed_mps: float,
    separation_m: float,
    flight_levels: tuple[float, float],
    duration_s: float,
    mode3a: str = "7000",
) -> tuple[ScriptedAircraft, ScriptedAircraft]:
    """Two Mode A/C aircraft squawking the same code side by side: parallel straight tracks
    ``separation_m`` apart (the second to the right of the first), same speed and time."""
    c = np.radians(course_deg)
    right = (np.cos(c), -np.sin(c))  # unit vector to the right of the course
    return tuple(
        ScriptedAircraft(
            t_start_s=t_start_s,
            x_m=float(start_m[0] + k * separation_m * right[0]),
            y_m=float(start_m[1] + k * separation_m * right[1]),
            speed_mps=speed_mps,
            course_deg=course_deg,
            flight_level=fl,
            segments=((duration_s, 0.0),),
            transponder="ssr",
            mode3a=mode3a,
            tag="close_pair",
        )
        for k, fl in enumerate(flight_levels)
    )


def full() -> Scenario:
    base = paper()
    adsb = AdsbConfig(id="ADSB", sac=20, sic=200, coverage_center_m=(0.0, 0.0), coverage_radius_m=350_000.0)
    wam = WamConfig(
        id="WAM",
        sac=20,
        sic=100,
        cell_size_m=20_000.0,
        center_m=(0.0, 0.0),
        radius_m=100_000.0,
        time_bias_s=0.15,
        noise_centre_m=15.0,
        noise_edge_m=40.0,
        x_poly=(8.0, 6.0, -4.0, 3.0, -2.0, 1.5),
        y_poly=(-5.0, 3.0, 7.0, -2.0, 2.5, -3.0),
        bumps=(
            WamBump(40_000.0, 30_000.0, 25_000.0, 18.0, -10.0),
            WamBump(-50_000.0, -20_000.0, 30_000.0, -12.0, 20.0),
            WamBump(10_000.0, -60_000.0, 20_000.0, 10.0, 12.0),
        ),
    )
    scripted = (
        *crossing_pair((25_000.0, -15_000.0), 2700.0, 250.0, (45.0, 145.0), (200.0, 180.0), 600.0),
        *close_pair((60_000.0, 10_000.0), 2400.0, 270.0, 140.0, 2500.0, (65.0, 75.0), 900.0),
    )
    return dataclasses.replace(
        base,
        name="full",
        adsb=adsb,
        wam=wam,
        scripted=scripted,
        association=AssociationConfig(reused_codes=(("7000", 4), ("2000", 3)), squawk_changes=3),
        clutter_per_scan=5.0,
    )


def small_full() -> Scenario:
    base = small()
    adsb = AdsbConfig(id="ADSB", sac=20, sic=210, coverage_center_m=(0.0, 0.0), coverage_radius_m=350_000.0)
    wam = WamConfig(
        id="WAM",
        sac=20,
        sic=110,
        cell_size_m=20_000.0,
        center_m=(0.0, 0.0),
        radius_m=80_000.0,
        time_bias_s=0.15,
        noise_centre_m=15.0,
        noise_edge_m=40.0,
        x_poly=(8.0, 6.0, -4.0, 3.0, -2.0, 1.5),
        y_poly=(-5.0, 3.0, 7.0, -2.0, 2.5, -3.0),
        bumps=(
            WamBump(30_000.0, 20_000.0, 20_000.0, 18.0, -10.0),
            WamBump(-35_000.0, -15_000.0, 25_000.0, -12.0, 20.0),
            WamBump(5_000.0, -45_000.0, 15_000.0, 10.0, 12.0),
        ),
    )
    scripted = (
        *crossing_pair((0.0, 0.0), 450.0, 200.0, (60.0, 160.0), (180.0, 200.0), 300.0),
        *close_pair((30_000.0, -20_000.0), 200.0, 300.0, 130.0, 2500.0, (65.0, 75.0), 600.0),
    )
    return dataclasses.replace(
        base,
        name="small_full",
        adsb=adsb,
        wam=wam,
        scripted=scripted,
        association=AssociationConfig(reused_codes=(("7000", 2), ("2000", 1)), squawk_changes=1),
        clutter_per_scan=5.0,
    )


def paper_day() -> Scenario:
    return dataclasses.replace(paper(), name="paper_day", random_day=True, geometric_heights=True)


def full_day() -> Scenario:
    return dataclasses.replace(full(), name="full_day", random_day=True, geometric_heights=True)


PRESETS = {
    "paper": paper,
    "small": small,
    "full": full,
    "small_full": small_full,
    "paper_day": paper_day,
    "full_day": full_day,
}


def preset(name: str) -> Scenario:
    try:
        return PRESETS[name]()
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}") from None

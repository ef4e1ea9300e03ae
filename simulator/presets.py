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
"""

from __future__ import annotations

from datetime import datetime, timezone

from simulator.scenario import ChannelConfig, FleetConfig, RadarConfig, Scenario

PAPER_START = datetime(2026, 12, 4, 8, 0, 0, tzinfo=timezone.utc)

PSR_RANGE_M = 260_000.0
SSR_RANGE_M = 370_000.0  # 200 NM
MODES_RANGE_M = 460_000.0  # 250 NM


def _psr(**kw) -> ChannelConfig:
    return ChannelConfig("psr", azimuth_noise_deg=0.1, max_range_m=PSR_RANGE_M, detection_probability=0.9, **kw)


def _ssr(**kw) -> ChannelConfig:
    return ChannelConfig("ssr", azimuth_noise_deg=0.08, max_range_m=SSR_RANGE_M, detection_probability=0.97, **kw)


def _modes(**kw) -> ChannelConfig:
    return ChannelConfig("modes", azimuth_noise_deg=0.06, max_range_m=MODES_RANGE_M, detection_probability=0.99,
                         **kw)


def paper() -> Scenario:
    radars = (
        RadarConfig("R1", 40.5050, -3.4810, 700.0, rotation_period_s=4.0, phase_deg=17.0, sac=20, sic=1,
                    channels=(_psr(range_noise_m=110.0, range_bias_m=50.0, range_gain=3.0e-5,
                                   azimuth_bias_deg=0.10, eccentricity_sin_deg=0.020, eccentricity_cos_deg=-0.015,
                                   time_bias_s=0.30),)),
        RadarConfig("R2", 41.5500, -3.7500, 1450.0, rotation_period_s=8.0, phase_deg=143.0, sac=20, sic=2,
                    channels=(_modes(range_noise_m=74.0, range_bias_m=0.0, range_gain=-2.0e-5,
                                     azimuth_bias_deg=-0.08, eccentricity_sin_deg=0.030,
                                     eccentricity_cos_deg=0.012, time_bias_s=-0.20),
                              _ssr(range_noise_m=74.0, range_bias_m=0.0, range_gain=-2.5e-5,
                                   azimuth_bias_deg=-0.12, eccentricity_sin_deg=0.025,
                                   eccentricity_cos_deg=0.015, time_bias_s=-0.15))),
        RadarConfig("R3", 40.2500, -2.2000, 1150.0, rotation_period_s=10.0, phase_deg=251.0, sac=20, sic=3,
                    channels=(_ssr(range_noise_m=74.0, range_bias_m=25.0, range_gain=4.0e-5,
                                   azimuth_bias_deg=0.15, eccentricity_sin_deg=-0.020,
                                   eccentricity_cos_deg=0.040, time_bias_s=0.10),)),
        RadarConfig("R4", 39.3000, -3.9000, 950.0, rotation_period_s=12.0, phase_deg=64.0, sac=20, sic=4,
                    channels=(_ssr(range_noise_m=74.0, range_bias_m=25.0, range_gain=-1.5e-5,
                                   azimuth_bias_deg=-0.06, eccentricity_sin_deg=0.045,
                                   eccentricity_cos_deg=-0.030, time_bias_s=0.45),)),
        RadarConfig("R5", 40.5500, -5.1500, 1600.0, rotation_period_s=6.0, phase_deg=322.0, sac=20, sic=5,
                    channels=(_modes(range_noise_m=74.0, range_bias_m=150.0, range_gain=1.0e-5,
                                     azimuth_bias_deg=0.18, eccentricity_sin_deg=-0.035,
                                     eccentricity_cos_deg=-0.025, time_bias_s=-0.40),
                              _ssr(range_noise_m=74.0, range_bias_m=150.0, range_gain=1.2e-5,
                                   azimuth_bias_deg=0.20, eccentricity_sin_deg=-0.030,
                                   eccentricity_cos_deg=-0.020, time_bias_s=-0.35))),
    )
    fleet = FleetConfig(n_aircraft=61, modes_fraction=0.5, area_radius_m=230_000.0)
    return Scenario(name="paper", projection_center=(40.4, -3.7), start_time_s=PAPER_START.timestamp(),
                    duration_s=5400.0, radars=radars, fleet=fleet, date="2026-12-04")


def small() -> Scenario:
    radars = (
        RadarConfig("RA", 40.5050, -3.4810, 700.0, rotation_period_s=4.0, phase_deg=30.0, sac=20, sic=11,
                    channels=(_psr(range_noise_m=90.0, range_bias_m=40.0, range_gain=2.0e-5,
                                   azimuth_bias_deg=0.08, eccentricity_sin_deg=0.02, eccentricity_cos_deg=-0.01,
                                   time_bias_s=0.2),
                              _ssr(range_noise_m=60.0, range_bias_m=-30.0, range_gain=-3.0e-5,
                                   azimuth_bias_deg=-0.1, eccentricity_sin_deg=0.03, eccentricity_cos_deg=0.02,
                                   time_bias_s=-0.1))),
        RadarConfig("RB", 41.1000, -4.6000, 1200.0, rotation_period_s=6.0, phase_deg=200.0, sac=20, sic=12,
                    channels=(_ssr(range_noise_m=70.0, range_bias_m=60.0, range_gain=4.0e-5,
                                   azimuth_bias_deg=0.12, eccentricity_sin_deg=-0.025, eccentricity_cos_deg=0.03,
                                   time_bias_s=0.3),
                              _modes(range_noise_m=50.0, range_bias_m=80.0, range_gain=1.5e-5,
                                     azimuth_bias_deg=0.15, eccentricity_sin_deg=-0.02,
                                     eccentricity_cos_deg=0.025, time_bias_s=0.25))),
    )
    fleet = FleetConfig(n_aircraft=8, modes_fraction=0.5, leg_duration_s=(120.0, 300.0),
                        flight_duration_s=(480.0, 900.0), turn_rate_deg_s=(2.0, 3.0), area_radius_m=70_000.0)
    return Scenario(name="small", projection_center=(40.8, -4.0), start_time_s=PAPER_START.timestamp(),
                    duration_s=900.0, radars=radars, fleet=fleet, date="2026-12-04")


PRESETS = {"paper": paper, "small": small}


def preset(name: str) -> Scenario:
    try:
        return PRESETS[name]()
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}") from None

"""What the simulator knows and the estimator must find: true bias terms, transponder delays, trajectories.

Truth JSON (``truth.json``, written by ``atcbias simulate``)::

    {
      "format": "atcbias-truth/2",
      "scenario": "full", "seed": 1, "noise": true,
      "epoch_s": 1796371200.0,                # scenario start, UTC seconds since the UNIX epoch
      "projection_center": {"lat_deg": 40.4, "lon_deg": -3.7},
      "trajectories": "geodesic",             # or "plane"
      "atmosphere": {"qnh_hpa": 1013.25, "temperature_deviation_k": 0.0, "geoid_undulation_m": 0.0},
      "time_reference": {"convention": "adsb", "shift_s": 0.21},
      "sensors": [
        {"sensor": "R1", "channel": "psr",
         "range_bias_m": 50.0, "range_gain": 3e-05, "azimuth_bias_deg": 0.1,
         "eccentricity_sin_deg": 0.02, "eccentricity_cos_deg": -0.015, "time_bias_s": 0.09,
         "noise": {"range_m": 110.0, "azimuth_deg": 0.1},
         "max_range_m": 260000.0, "detection_probability": 0.9},
        {"sensor": "ADSB", "channel": "adsb", "time_bias_s": 0.0, "detection_probability": 0.95,
         "period_s": 1.0, "coverage_radius_m": 350000.0, "coverage_center_m": [0.0, 0.0]},
        {"sensor": "WAM", "channel": "wam", "time_bias_s": -0.06, "detection_probability": 0.9,
         "period_s": 1.0, "cell_size_m": 20000.0, "center_m": [0.0, 0.0], "radius_m": 100000.0,
         "noise_centre_m": 15.0, "noise_edge_m": 40.0,
         "field": {"x_poly": [6 numbers], "y_poly": [6 numbers],
                   "bumps": [{"x_m": .., "y_m": .., "sigma_m": .., "x_amp_m": .., "y_amp_m": ..}]}}
      ],
      "targets": [
        {"target": "T000", "address": "4B1A2F", "mode3a": "2341", "transponder": "modes",
         "ssr_transponder_delay_m": 12.3, "modes_transponder_delay_m": -4.5,
         "adsb_time_bias_s": 0.03, "nacp": 9, "mode3a_changes": [{"t": 1500.0, "mode3a": "4621"}],
         "tags": ["squawk_change"],
         "height_m": 10363.2, "flight_level": 340.0, "speed_mps": 210.0,
         "t_start": 120.0, "t_end": 2400.0,
         "legs": [{"t_start": 120.0, "t_end": 700.0, "kind": "straight", "lat_deg": 40.1, "lon_deg": -3.2,
                   "course_deg": 45.7, "speed_mps": 210.0, "acceleration_mps2": 0.0, "turn_rate_deg_s": 0.0}],
         "vertical": [{"t_start": 120.0, "t_end": 900.0, "flight_level": 340.0, "rate_fpm": 0.0},
                      {"t_start": 900.0, "t_end": 1500.0, "flight_level": 340.0, "rate_fpm": -1500.0}, ...]}
      ],
      "cells": [
        {"sensor": "WAM", "cell": [1, -2], "x_bias_m": 12.1, "y_bias_m": -8.0, "x_bias_centre_m": 12.3,
         "y_bias_centre_m": -7.9, "plots": 812, "center_lat_deg": 40.3, "center_lon_deg": -3.5}
      ]
    }

- The six bias terms per channel are the contract's (``estimator.types.RADAR_TERMS``; error model in
  ``shared/contract/recording.md``); ``noise`` holds the true 1-sigma noise (not the nominal priors of
  ``sensors.json``).
- Time reference (contract): every time bias (radar channels, ADS-B per aircraft, WAM) is the configured
  value minus ``time_reference.shift_s``: the mean ADS-B latency over the equipped aircraft where ADS-B is
  present (``"adsb"``: the targets' ``adsb_time_bias_s`` then average to 0 and the ADS-B sensor entry holds
  that mean, 0.0), otherwise the mean over the radar channels (``"radar"``: those average to 0).
- ``transponder`` is ``"modes"`` (Mode S: replies to Mode S and to Mode A/C interrogations, both delays
  present) or ``"ssr"`` (Mode A/C only: ``address`` is ``""`` and ``modes_transponder_delay_m`` is
  ``null``). Each delay has zero mean over the aircraft that have it. ``adsb_time_bias_s`` and ``nacp`` are
  ``null`` for aircraft without ADS-B. ``mode3a`` is the code at ``t_start``; ``mode3a_changes`` the later
  squawk changes (a plot whose true time is ≥ ``t`` carries the new code).
- ``cells``: WAM cells holding reports (:mod:`simulator.wam`): ``x_bias_m``/``y_bias_m`` are the mean of
  the bias field over the cell's reports, ``*_centre_m`` the field at the cell centre, ``plots`` the count.
- Times in ``t_start``/``t_end``, ``mode3a_changes``, the legs and the vertical segments are seconds since
  ``epoch_s`` (UTC stamp = epoch_s + t; kept relative so that trajectories evaluate to full float64 precision).
  ``trajectories`` names the leg model (:mod:`simulator.trajectories`): ``"geodesic"`` legs
  (:mod:`simulator.geodesic_legs`: start point, geographic course and ground speed at ``t_start``,
  along-track acceleration of ``speed_change`` legs, ``turn_rate_deg_s`` > 0 turns left) or ``"plane"`` legs
  (:mod:`simulator.plane_legs`: ``x_m, y_m, vx_mps, vy_mps`` on the system plane). ``vertical`` is the
  pressure flight-level profile (:mod:`simulator.vertical`); the true height above WGS-84 is
  ``atmosphere`` applied to it (:mod:`simulator.atmosphere`). ``flight_level``, ``height_m`` and
  ``speed_mps`` are the values at ``t_start``.
- Format ``atcbias-truth/1`` (plane legs, level flight at ``flight_level``, standard atmosphere) still reads.
- The true aircraft of every table row (``""`` for clutter) is ``SimulationResult.truth_labels``; written
  as ``truth/truth_labels.csv`` (columns ``table,row,target``, row = 0-based row of that table) for
  recordings without track labels.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from estimator.types import RADAR_TERMS, ChannelNoise, SensorSetup
from simulator.atmosphere import Atmosphere
from simulator.radar import SiteFrame, target_polar
from simulator.scenario import WamBump
from simulator.trajectories import Fleet, GeodesicLeg, Leg
from simulator.vertical import VerticalSegment, level_profile
from simulator.wam import CellTruth, bias_field

TRUTH_FORMAT = "atcbias-truth/2"
READABLE_FORMATS = ("atcbias-truth/1", TRUTH_FORMAT)

_PLANE_LEG_FIELDS = ("t_start", "t_end", "kind", "x_m", "y_m", "vx_mps", "vy_mps", "turn_rate_deg_s")
_GEODESIC_LEG_FIELDS = (
    "t_start",
    "t_end",
    "kind",
    "lat_deg",
    "lon_deg",
    "course_deg",
    "speed_mps",
    "acceleration_mps2",
    "turn_rate_deg_s",
)


def _pair(v) -> tuple[float, float]:
    if len(v) != 2:
        raise ValueError(f"expected two numbers, got {v!r}")
    return (float(v[0]), float(v[1]))


@dataclass(frozen=True)
class ChannelTruth:
    """True error terms of one radar channel (virtual sensor)."""

    sensor: str
    channel: str
    range_bias_m: float
    range_gain: float
    azimuth_bias_deg: float
    eccentricity_sin_deg: float
    eccentricity_cos_deg: float
    time_bias_s: float
    noise: ChannelNoise
    max_range_m: float
    detection_probability: float

    @property
    def terms(self) -> dict[str, float]:
        """The six terms keyed like :data:`estimator.types.RADAR_TERMS`."""
        return {k: float(getattr(self, k)) for k in RADAR_TERMS}


@dataclass(frozen=True)
class AdsbTruth:
    """The ADS-B sensor: ``time_bias_s`` is the fleet mean latency, 0.0 by the contract's convention (the
    per-aircraft latencies are ``TargetTruth.adsb_time_bias_s``)."""

    sensor: str
    time_bias_s: float
    detection_probability: float
    period_s: float
    coverage_radius_m: float
    coverage_center_m: tuple[float, float]


@dataclass(frozen=True)
class WamTruth:
    """The WAM sensor: shifted time bias, coverage, noise law and the bias field (:mod:`simulator.wam`)."""

    sensor: str
    time_bias_s: float
    detection_probability: float
    period_s: float
    cell_size_m: float
    center_m: tuple[float, float]
    radius_m: float
    noise_centre_m: float
    noise_edge_m: float
    x_poly: tuple[float, ...]
    y_poly: tuple[float, ...]
    bumps: tuple[WamBump, ...]

    def field(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True bias field (bx, by) at plane points, shapes (n,) (:func:`simulator.wam.bias_field`)."""
        return bias_field(x_m, y_m, self.center_m, self.radius_m, self.x_poly, self.y_poly, self.bumps)


@dataclass(frozen=True)
class TargetTruth:
    """One aircraft. ``legs``: its horizontal trajectory, each leg with ``t_start``, ``t_end``, ``kind``
    (:class:`~simulator.plane_legs.Leg` or :class:`~simulator.geodesic_legs.GeodesicLeg`); ``vertical``: its
    flight-level profile (empty = level at ``flight_level``). ``flight_level``/``height_m``/``speed_mps``:
    values at ``t_start`` (pressure FL, true height above the ellipsoid, ground speed).

    ``mode3a`` is the code at ``t_start``; ``mode3a_changes`` lists later ``(t, code)`` squawk changes (plots
    whose true time is ≥ t carry the new code). ``adsb_time_bias_s``/``nacp``: ADS-B latency (shifted to the
    contract's zero fleet mean) and NACp, ``None`` where not equipped. ``tags``: hard association cases the
    aircraft takes part in (``"crossing"``, ``"close_pair"``, ``"reused_code"``, ``"squawk_change"``).
    """

    target: str  # track label "T000", ...
    address: str  # 6 upper-case hex digits, "" for Mode A/C-only aircraft
    mode3a: str  # 4 octal digits
    transponder: str  # "modes" | "ssr"
    ssr_transponder_delay_m: float | None
    modes_transponder_delay_m: float | None
    height_m: float
    flight_level: float
    speed_mps: float
    t_start: float
    t_end: float
    legs: tuple[Leg, ...] | tuple[GeodesicLeg, ...]
    adsb_time_bias_s: float | None = None
    nacp: int | None = None
    mode3a_changes: tuple[tuple[float, str], ...] = ()
    tags: tuple[str, ...] = ()
    vertical: tuple[VerticalSegment, ...] = ()

    @property
    def profile(self) -> tuple[VerticalSegment, ...]:
        """The vertical profile (level at ``flight_level`` when none is stored)."""
        return self.vertical or level_profile(self.t_start, self.t_end, self.flight_level)

    def mode3a_at(self, t: float) -> str:
        """The Mode 3/A code squawked at time ``t`` (seconds since the epoch of the truth)."""
        code = self.mode3a
        for tc, c in self.mode3a_changes:
            if t >= tc:
                code = c
        return code

    def delay_m(self, reply_mode: str) -> float | None:
        if reply_mode == "ssr":
            return self.ssr_transponder_delay_m
        if reply_mode == "modes":
            return self.modes_transponder_delay_m
        raise ValueError(f"reply mode must be 'ssr' or 'modes', got {reply_mode!r}")

    @property
    def leg_intervals(self) -> list[tuple[float, float, str]]:
        return [(leg.t_start, leg.t_end, leg.kind) for leg in self.legs]


@dataclass(frozen=True)
class Truth:
    scenario: str
    seed: int
    noise: bool
    epoch_s: float
    projection_center: tuple[float, float]
    sensors: tuple[ChannelTruth, ...]
    targets: tuple[TargetTruth, ...]
    adsb: AdsbTruth | None = None
    wam: WamTruth | None = None
    cells: tuple[CellTruth, ...] = ()
    time_reference: str = "radar"  # "adsb": mean ADS-B latency = 0; "radar": mean radar channel time bias = 0
    time_shift_s: float = 0.0  # subtracted from every configured time bias to meet the convention
    trajectories: str = "geodesic"  # leg model: "geodesic" | "plane"
    atmosphere: Atmosphere = Atmosphere()

    def channel(self, sensor: str, channel: str) -> ChannelTruth:
        for c in self.sensors:
            if c.sensor == sensor and c.channel == channel:
                return c
        raise KeyError((sensor, channel))

    def terms(self) -> dict[tuple[str, str], dict[str, float]]:
        """{(sensor, channel): {term: value}} with the terms of :data:`estimator.types.RADAR_TERMS`."""
        return {(c.sensor, c.channel): c.terms for c in self.sensors}

    def target(self, label: str) -> TargetTruth:
        for t in self.targets:
            if t.target == label:
                return t
        raise KeyError(label)

    def target_index(self) -> dict[str, int]:
        return {t.target: i for i, t in enumerate(self.targets)}

    def fleet(self) -> Fleet:
        """The trajectories as a vectorised :class:`~simulator.trajectories.Fleet` (targets' order)."""
        return Fleet.build(
            self.projection_center, [t.legs for t in self.targets], [t.profile for t in self.targets], self.atmosphere
        )

    # ---------------------------------------------------------------------------------------- JSON
    def to_dict(self) -> dict:
        sensors: list[dict] = [
            {
                "sensor": c.sensor,
                "channel": c.channel,
                **c.terms,
                "noise": {"range_m": c.noise.range_m, "azimuth_deg": c.noise.azimuth_deg},
                "max_range_m": c.max_range_m,
                "detection_probability": c.detection_probability,
            }
            for c in self.sensors
        ]
        if self.adsb is not None:
            a = self.adsb
            sensors.append(
                {
                    "sensor": a.sensor,
                    "channel": "adsb",
                    "time_bias_s": a.time_bias_s,
                    "detection_probability": a.detection_probability,
                    "period_s": a.period_s,
                    "coverage_radius_m": a.coverage_radius_m,
                    "coverage_center_m": list(a.coverage_center_m),
                }
            )
        if self.wam is not None:
            w = self.wam
            sensors.append(
                {
                    "sensor": w.sensor,
                    "channel": "wam",
                    "time_bias_s": w.time_bias_s,
                    "detection_probability": w.detection_probability,
                    "period_s": w.period_s,
                    "cell_size_m": w.cell_size_m,
                    "center_m": list(w.center_m),
                    "radius_m": w.radius_m,
                    "noise_centre_m": w.noise_centre_m,
                    "noise_edge_m": w.noise_edge_m,
                    "field": {
                        "x_poly": list(w.x_poly),
                        "y_poly": list(w.y_poly),
                        "bumps": [
                            {
                                "x_m": b.x_m,
                                "y_m": b.y_m,
                                "sigma_m": b.sigma_m,
                                "x_amp_m": b.x_amp_m,
                                "y_amp_m": b.y_amp_m,
                            }
                            for b in w.bumps
                        ],
                    },
                }
            )
        return {
            "format": TRUTH_FORMAT,
            "scenario": self.scenario,
            "seed": self.seed,
            "noise": self.noise,
            "epoch_s": self.epoch_s,
            "projection_center": {"lat_deg": self.projection_center[0], "lon_deg": self.projection_center[1]},
            "trajectories": self.trajectories,
            "atmosphere": self.atmosphere.to_dict(),
            "time_reference": {"convention": self.time_reference, "shift_s": self.time_shift_s},
            "sensors": sensors,
            "targets": [
                {
                    "target": t.target,
                    "address": t.address,
                    "mode3a": t.mode3a,
                    "transponder": t.transponder,
                    "ssr_transponder_delay_m": t.ssr_transponder_delay_m,
                    "modes_transponder_delay_m": t.modes_transponder_delay_m,
                    "adsb_time_bias_s": t.adsb_time_bias_s,
                    "nacp": t.nacp,
                    "mode3a_changes": [{"t": tc, "mode3a": c} for tc, c in t.mode3a_changes],
                    "tags": list(t.tags),
                    "height_m": t.height_m,
                    "flight_level": t.flight_level,
                    "speed_mps": t.speed_mps,
                    "t_start": t.t_start,
                    "t_end": t.t_end,
                    "legs": [
                        {k: getattr(g, k) for k in (_PLANE_LEG_FIELDS if isinstance(g, Leg) else _GEODESIC_LEG_FIELDS)}
                        for g in t.legs
                    ],
                    "vertical": [
                        {"t_start": v.t_start, "t_end": v.t_end, "flight_level": v.flight_level, "rate_fpm": v.rate_fpm}
                        for v in t.vertical
                    ],
                }
                for t in self.targets
            ],
            "cells": [
                {
                    "sensor": c.sensor,
                    "cell": list(c.cell),
                    "x_bias_m": c.x_bias_m,
                    "y_bias_m": c.y_bias_m,
                    "x_bias_centre_m": c.x_bias_centre_m,
                    "y_bias_centre_m": c.y_bias_centre_m,
                    "plots": c.plots,
                    "center_lat_deg": c.center_lat_deg,
                    "center_lon_deg": c.center_lon_deg,
                }
                for c in self.cells
            ],
        }

    def to_json(self, indent: int | None = 1) -> str:
        """JSON text (module docstring); floats keep full precision (``repr`` round trip)."""
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, d: dict) -> "Truth":
        if d.get("format") not in READABLE_FORMATS:
            raise ValueError(f"truth: expected format {TRUTH_FORMAT!r}, got {d.get('format')!r}")
        model = str(d.get("trajectories", "plane" if d["format"] == READABLE_FORMATS[0] else None))
        if model not in ("geodesic", "plane"):
            raise ValueError(f"truth: trajectories must be 'geodesic' or 'plane', got {model!r}")
        try:
            atmosphere = Atmosphere.from_dict(d["atmosphere"]) if "atmosphere" in d else Atmosphere()
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"truth: atmosphere: bad or missing field: {exc}") from exc
        sensors = []
        adsb = wam = None
        for i, s in enumerate(d["sensors"]):
            try:
                if s.get("channel") == "adsb":
                    adsb = AdsbTruth(
                        sensor=str(s["sensor"]),
                        time_bias_s=float(s["time_bias_s"]),
                        detection_probability=float(s["detection_probability"]),
                        period_s=float(s["period_s"]),
                        coverage_radius_m=float(s["coverage_radius_m"]),
                        coverage_center_m=_pair(s["coverage_center_m"]),
                    )
                    continue
                if s.get("channel") == "wam":
                    f = s["field"]
                    wam = WamTruth(
                        sensor=str(s["sensor"]),
                        time_bias_s=float(s["time_bias_s"]),
                        detection_probability=float(s["detection_probability"]),
                        period_s=float(s["period_s"]),
                        cell_size_m=float(s["cell_size_m"]),
                        center_m=_pair(s["center_m"]),
                        radius_m=float(s["radius_m"]),
                        noise_centre_m=float(s["noise_centre_m"]),
                        noise_edge_m=float(s["noise_edge_m"]),
                        x_poly=tuple(float(v) for v in f["x_poly"]),
                        y_poly=tuple(float(v) for v in f["y_poly"]),
                        bumps=tuple(
                            WamBump(
                                float(b["x_m"]),
                                float(b["y_m"]),
                                float(b["sigma_m"]),
                                float(b["x_amp_m"]),
                                float(b["y_amp_m"]),
                            )
                            for b in f["bumps"]
                        ),
                    )
                    continue
                sensors.append(
                    ChannelTruth(
                        sensor=str(s["sensor"]),
                        channel=str(s["channel"]),
                        **{k: float(s[k]) for k in RADAR_TERMS},
                        noise=ChannelNoise(float(s["noise"]["range_m"]), float(s["noise"]["azimuth_deg"])),
                        max_range_m=float(s["max_range_m"]),
                        detection_probability=float(s["detection_probability"]),
                    )
                )
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"truth: sensors[{i}]: bad or missing field: {exc}") from exc
        targets = []
        for i, t in enumerate(d["targets"]):
            try:
                if model == "plane":
                    legs = tuple(
                        Leg(
                            float(g["t_start"]),
                            float(g["t_end"]),
                            str(g["kind"]),
                            float(g["x_m"]),
                            float(g["y_m"]),
                            float(g["vx_mps"]),
                            float(g["vy_mps"]),
                            float(g["turn_rate_deg_s"]),
                        )
                        for g in t["legs"]
                    )
                else:
                    legs = tuple(
                        GeodesicLeg(*(str(g[k]) if k == "kind" else float(g[k]) for k in _GEODESIC_LEG_FIELDS))
                        for g in t["legs"]
                    )
                vertical = tuple(
                    VerticalSegment(
                        float(v["t_start"]), float(v["t_end"]), float(v["flight_level"]), float(v["rate_fpm"])
                    )
                    for v in t.get("vertical", ())
                )
                opt = lambda v: None if v is None else float(v)  # noqa: E731
                targets.append(
                    TargetTruth(
                        target=str(t["target"]),
                        address=str(t["address"]),
                        mode3a=str(t["mode3a"]),
                        transponder=str(t["transponder"]),
                        ssr_transponder_delay_m=opt(t["ssr_transponder_delay_m"]),
                        modes_transponder_delay_m=opt(t["modes_transponder_delay_m"]),
                        height_m=float(t["height_m"]),
                        flight_level=float(t["flight_level"]),
                        speed_mps=float(t["speed_mps"]),
                        t_start=float(t["t_start"]),
                        t_end=float(t["t_end"]),
                        legs=legs,
                        adsb_time_bias_s=opt(t.get("adsb_time_bias_s")),
                        nacp=None if t.get("nacp") is None else int(t["nacp"]),
                        mode3a_changes=tuple((float(c["t"]), str(c["mode3a"])) for c in t.get("mode3a_changes", ())),
                        tags=tuple(str(g) for g in t.get("tags", ())),
                        vertical=vertical,
                    )
                )
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"truth: targets[{i}]: bad or missing field: {exc}") from exc
        cells = []
        for i, c in enumerate(d.get("cells", ())):
            try:
                cells.append(
                    CellTruth(
                        sensor=str(c["sensor"]),
                        cell=(int(c["cell"][0]), int(c["cell"][1])),
                        x_bias_m=float(c["x_bias_m"]),
                        y_bias_m=float(c["y_bias_m"]),
                        x_bias_centre_m=float(c["x_bias_centre_m"]),
                        y_bias_centre_m=float(c["y_bias_centre_m"]),
                        plots=int(c["plots"]),
                        center_lat_deg=float(c["center_lat_deg"]),
                        center_lon_deg=float(c["center_lon_deg"]),
                    )
                )
            except (KeyError, TypeError, ValueError, IndexError) as exc:
                raise ValueError(f"truth: cells[{i}]: bad or missing field: {exc}") from exc
        pc = d["projection_center"]
        tref = d.get("time_reference", {"convention": "radar", "shift_s": 0.0})
        return cls(
            scenario=str(d["scenario"]),
            seed=int(d["seed"]),
            noise=bool(d["noise"]),
            epoch_s=float(d["epoch_s"]),
            projection_center=(float(pc["lat_deg"]), float(pc["lon_deg"])),
            sensors=tuple(sensors),
            targets=tuple(targets),
            adsb=adsb,
            wam=wam,
            cells=tuple(cells),
            time_reference=str(tref["convention"]),
            time_shift_s=float(tref["shift_s"]),
            trajectories=model,
            atmosphere=atmosphere,
        )

    @classmethod
    def from_json(cls, text: str) -> "Truth":
        return cls.from_dict(json.loads(text))


@dataclass(frozen=True)
class PlotIdeal:
    """Ideal (error-free) values of each plot, row-aligned with ``Recording.radar``. Shapes (n,).

    ``t_rel``: true detection time in seconds since ``Truth.epoch_s`` (full precision; ``time`` is the
    same as UTC epoch seconds). (x_m, y_m, vx_mps, vy_mps): system-plane state; ``height_m``: true height above
    the ellipsoid; ``flight_level``: true (unquantised) pressure flight level. ``transponder_delay_m``: the
    delay added to that plot (0 for PSR).
    """

    target: np.ndarray  # int, index into Truth.targets
    t_rel: np.ndarray
    time: np.ndarray
    range_m: np.ndarray
    azimuth_deg: np.ndarray
    elevation_deg: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    height_m: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    flight_level: np.ndarray
    transponder_delay_m: np.ndarray

    def __len__(self) -> int:
        return int(self.t_rel.shape[0])

    def take(self, index: np.ndarray) -> "PlotIdeal":
        return PlotIdeal(**{k: v[index] for k, v in self.__dict__.items()})


def ideal_plots(
    truth: Truth, setup: SensorSetup, sensor: np.ndarray, track: np.ndarray, t_rel: np.ndarray
) -> PlotIdeal:
    """Recompute ideal plot values from the truth trajectories for given (sensor, track, t_rel) rows.

    Same chain as the simulation (:mod:`simulator.geometry`); ``transponder_delay_m`` is left nan here
    (it depends on the channel). Rows with an empty track (clutter) get ``target`` −1 and nan values.
    Shapes (n,).
    """
    fleet = truth.fleet()
    index = truth.target_index()
    aircraft = np.array([index[str(t)] if str(t) else -1 for t in track], dtype=np.int64)
    t_rel = np.asarray(t_rel, dtype=np.float64)
    n = t_rel.shape[0]
    names = (
        "range_m",
        "azimuth_deg",
        "elevation_deg",
        "x_m",
        "y_m",
        "vx_mps",
        "vy_mps",
        "height_m",
        "lat_deg",
        "lon_deg",
        "flight_level",
    )
    out = {k: np.full(n, np.nan) for k in names}
    for radar in setup.radars:
        m = (np.asarray(sensor) == radar.id) & (aircraft >= 0)
        if not m.any():
            continue
        r, az, el, smp = target_polar(fleet, SiteFrame.of(radar), aircraft[m], t_rel[m])
        for k, v in zip(names, (r, az, el, smp.x, smp.y, smp.vx, smp.vy, smp.h, smp.lat, smp.lon, smp.fl)):
            out[k][m] = v
    return PlotIdeal(
        target=aircraft, t_rel=t_rel, time=truth.epoch_s + t_rel, transponder_delay_m=np.full(n, np.nan), **out
    )

"""What the simulator knows and the estimator must find: true bias terms, transponder delays, trajectories.

Truth JSON (``truth.json``, written by ``atcbias simulate``)::

    {
      "format": "atcbias-truth/1",
      "scenario": "paper", "seed": 1, "noise": true,
      "epoch_s": 1796371200.0,                # scenario start, UTC seconds since the UNIX epoch
      "projection_center": {"lat_deg": 40.4, "lon_deg": -3.7},
      "sensors": [
        {"sensor": "R1", "channel": "psr",
         "range_bias_m": 50.0, "range_gain": 3e-05, "azimuth_bias_deg": 0.1,
         "eccentricity_sin_deg": 0.02, "eccentricity_cos_deg": -0.015, "time_bias_s": 0.33,
         "noise": {"range_m": 110.0, "azimuth_deg": 0.1},
         "max_range_m": 260000.0, "detection_probability": 0.9}
      ],
      "targets": [
        {"target": "T000", "address": "4B1A2F", "mode3a": "2341", "transponder": "modes",
         "ssr_transponder_delay_m": 12.3, "modes_transponder_delay_m": -4.5,
         "height_m": 10363.2, "flight_level": 340.0, "speed_mps": 210.0,
         "t_start": 120.0, "t_end": 2400.0,
         "legs": [{"t_start": 120.0, "t_end": 700.0, "kind": "straight", "x_m": 1.0, "y_m": 2.0,
                   "vx_mps": 150.0, "vy_mps": 146.0, "turn_rate_deg_s": 0.0}]}
      ]
    }

- The six bias terms per channel are the contract's (``estimator.types.RADAR_TERMS``; error model in
  ``shared/contract/recording.md``), time biases after the zero-mean shift over all radar channels;
  ``noise`` holds the true 1-sigma noise (not the nominal priors of ``sensors.json``).
- ``transponder`` is ``"modes"`` (Mode S: replies to Mode S and to Mode A/C interrogations, both delays
  present) or ``"ssr"`` (Mode A/C only: ``address`` is ``""`` and ``modes_transponder_delay_m`` is
  ``null``). Each delay has zero mean over the aircraft that have it.
- Times in ``t_start``/``t_end`` and the legs are seconds since ``epoch_s`` (UTC stamp = epoch_s + t;
  kept relative so that trajectories evaluate to full float64 precision). Legs follow the closed form of
  :mod:`simulator.trajectories` (``turn_rate_deg_s`` > 0 turns left, counter-clockwise, 0 = straight),
  in the system stereographic plane at constant ``height_m`` = ``flight_level`` · 30.48 m above WGS-84.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from estimator.types import RADAR_TERMS, ChannelNoise, SensorSetup
from simulator.geometry import plane_to_geodetic
from simulator.radar import SiteFrame, target_polar
from simulator.trajectories import Fleet, Leg

TRUTH_FORMAT = "atcbias-truth/1"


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
class TargetTruth:
    """One aircraft. ``legs``: its trajectory, each leg with ``t_start``, ``t_end``, ``kind``."""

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
    legs: tuple[Leg, ...]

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
        return Fleet.from_legs([t.legs for t in self.targets], np.array([t.height_m for t in self.targets]))

    # ---------------------------------------------------------------------------------------- JSON
    def to_dict(self) -> dict:
        return {
            "format": TRUTH_FORMAT,
            "scenario": self.scenario,
            "seed": self.seed,
            "noise": self.noise,
            "epoch_s": self.epoch_s,
            "projection_center": {"lat_deg": self.projection_center[0], "lon_deg": self.projection_center[1]},
            "sensors": [
                {"sensor": c.sensor, "channel": c.channel, **c.terms,
                 "noise": {"range_m": c.noise.range_m, "azimuth_deg": c.noise.azimuth_deg},
                 "max_range_m": c.max_range_m, "detection_probability": c.detection_probability}
                for c in self.sensors
            ],
            "targets": [
                {"target": t.target, "address": t.address, "mode3a": t.mode3a, "transponder": t.transponder,
                 "ssr_transponder_delay_m": t.ssr_transponder_delay_m,
                 "modes_transponder_delay_m": t.modes_transponder_delay_m,
                 "height_m": t.height_m, "flight_level": t.flight_level, "speed_mps": t.speed_mps,
                 "t_start": t.t_start, "t_end": t.t_end,
                 "legs": [{"t_start": g.t_start, "t_end": g.t_end, "kind": g.kind, "x_m": g.x_m, "y_m": g.y_m,
                           "vx_mps": g.vx_mps, "vy_mps": g.vy_mps, "turn_rate_deg_s": g.turn_rate_deg_s}
                          for g in t.legs]}
                for t in self.targets
            ],
        }

    def to_json(self, indent: int | None = 1) -> str:
        """JSON text (module docstring); floats keep full precision (``repr`` round trip)."""
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, d: dict) -> "Truth":
        if d.get("format") != TRUTH_FORMAT:
            raise ValueError(f"truth: expected format {TRUTH_FORMAT!r}, got {d.get('format')!r}")
        sensors = []
        for i, s in enumerate(d["sensors"]):
            try:
                sensors.append(ChannelTruth(
                    sensor=str(s["sensor"]), channel=str(s["channel"]),
                    **{k: float(s[k]) for k in RADAR_TERMS},
                    noise=ChannelNoise(float(s["noise"]["range_m"]), float(s["noise"]["azimuth_deg"])),
                    max_range_m=float(s["max_range_m"]), detection_probability=float(s["detection_probability"])))
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"truth: sensors[{i}]: bad or missing field: {exc}") from exc
        targets = []
        for i, t in enumerate(d["targets"]):
            try:
                legs = tuple(Leg(float(g["t_start"]), float(g["t_end"]), str(g["kind"]), float(g["x_m"]),
                                 float(g["y_m"]), float(g["vx_mps"]), float(g["vy_mps"]),
                                 float(g["turn_rate_deg_s"])) for g in t["legs"])
                opt = lambda v: None if v is None else float(v)  # noqa: E731
                targets.append(TargetTruth(
                    target=str(t["target"]), address=str(t["address"]), mode3a=str(t["mode3a"]),
                    transponder=str(t["transponder"]), ssr_transponder_delay_m=opt(t["ssr_transponder_delay_m"]),
                    modes_transponder_delay_m=opt(t["modes_transponder_delay_m"]), height_m=float(t["height_m"]),
                    flight_level=float(t["flight_level"]), speed_mps=float(t["speed_mps"]),
                    t_start=float(t["t_start"]), t_end=float(t["t_end"]), legs=legs))
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"truth: targets[{i}]: bad or missing field: {exc}") from exc
        pc = d["projection_center"]
        return cls(scenario=str(d["scenario"]), seed=int(d["seed"]), noise=bool(d["noise"]),
                   epoch_s=float(d["epoch_s"]), projection_center=(float(pc["lat_deg"]), float(pc["lon_deg"])),
                   sensors=tuple(sensors), targets=tuple(targets))

    @classmethod
    def from_json(cls, text: str) -> "Truth":
        return cls.from_dict(json.loads(text))


@dataclass(frozen=True)
class PlotIdeal:
    """Ideal (error-free) values of each plot, row-aligned with ``Recording.radar``. Shapes (n,).

    ``t_rel``: true detection time in seconds since ``Truth.epoch_s`` (full precision; ``time`` is the
    same as UTC epoch seconds). ``transponder_delay_m``: the delay added to that plot (0 for PSR).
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
    transponder_delay_m: np.ndarray

    def __len__(self) -> int:
        return int(self.t_rel.shape[0])

    def take(self, index: np.ndarray) -> "PlotIdeal":
        return PlotIdeal(**{k: v[index] for k, v in self.__dict__.items()})


def ideal_plots(truth: Truth, setup: SensorSetup, sensor: np.ndarray, track: np.ndarray,
                t_rel: np.ndarray) -> PlotIdeal:
    """Recompute ideal plot values from the truth trajectories for given (sensor, track, t_rel) rows.

    Same chain as the simulation (:mod:`simulator.geometry`); ``transponder_delay_m`` is left nan here
    (it depends on the channel). Shapes (n,).
    """
    fleet = truth.fleet()
    index = truth.target_index()
    aircraft = np.array([index[str(t)] for t in track], dtype=np.int64)
    t_rel = np.asarray(t_rel, dtype=np.float64)
    n = t_rel.shape[0]
    out = {k: np.full(n, np.nan) for k in ("range_m", "azimuth_deg", "elevation_deg", "x_m", "y_m", "vx_mps",
                                          "vy_mps", "height_m")}
    for radar in setup.radars:
        m = np.asarray(sensor) == radar.id
        if not m.any():
            continue
        site = SiteFrame.of(radar)
        vals = target_polar(fleet, truth.projection_center, site, aircraft[m], t_rel[m])
        for k, v in zip(("range_m", "azimuth_deg", "elevation_deg", "x_m", "y_m", "vx_mps", "vy_mps", "height_m"),
                        vals):
            out[k][m] = v
    lat, lon = plane_to_geodetic(truth.projection_center, out["x_m"], out["y_m"])
    return PlotIdeal(target=aircraft, t_rel=t_rel, time=truth.epoch_s + t_rel, lat_deg=lat, lon_deg=lon,
                     transponder_delay_m=np.full(n, np.nan), **out)


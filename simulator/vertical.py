"""Vertical profiles: flight level against time, level segments joined by constant-rate climbs and descents.

A profile is a chain of segments; segment i holds from ``t_start`` to ``t_end`` (seconds since the scenario
start) with the pressure flight level ``FL(t) = flight_level + rate_fpm / 6000 · (t − t_start)`` (FL is in
units of 100 ft, the rate in ft/min; ``rate_fpm = 0`` on a level segment). Consecutive segments join
continuously; the first and the last are level. The vertical speed is flown in pressure altitude (what the
autopilot holds); the true height follows through :class:`simulator.atmosphere.Atmosphere`. The change of
vertical rate at a level-off is instantaneous (real aircraft round it over ~10 s; the kink is what a
segmentation must find).

Random profiles (:func:`draw_profile`, ``FleetConfig.climb_fraction`` of the random fleet): the flight is
split into k ∈ {1, 2} equal slots; in each slot one climb or descent at ``rate ~ U(vertical_rate_fpm)`` to a
cruising level (multiple of 10 within ``flight_level``) at least ``MIN_LEVEL_CHANGE_FL`` from the current one
and reachable within the slot less ``MIN_LEVEL_S`` of level flight at either end, starting at a uniform time
that fits. The height-keeping offset of the aircraft (``FL − 10 round(FL / 10)``) is kept on every level.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simulator.segments import segment_index

FPM_PER_FL_PER_S = 6000.0
"""1 FL/s = 6000 ft/min."""
MIN_LEVEL_S = 60.0
"""Least time in level flight before and after each climb or descent of a random profile."""
MIN_LEVEL_CHANGE_FL = 20.0
"""Least level change of a random climb or descent (2000 ft)."""


@dataclass(frozen=True)
class VerticalSegment:
    """One piece of a vertical profile (module docstring); ``rate_fpm`` > 0 climbs."""

    t_start: float
    t_end: float
    flight_level: float
    rate_fpm: float = 0.0

    @property
    def flight_level_end(self) -> float:
        return self.flight_level + self.rate_fpm / FPM_PER_FL_PER_S * (self.t_end - self.t_start)


def level_profile(t_start: float, t_end: float, flight_level: float) -> tuple[VerticalSegment, ...]:
    return (VerticalSegment(float(t_start), float(t_end), float(flight_level), 0.0),)


def draw_profile(
    t_start: float,
    t_end: float,
    flight_level: float,
    levels: np.ndarray,
    rate_fpm: tuple[float, float],
    rng: np.random.Generator,
) -> tuple[VerticalSegment, ...]:
    """A random profile over [t_start, t_end] starting at ``flight_level`` (module docstring); ``levels``: the
    allowed cruising levels (multiples of 10)."""
    base = 10.0 * np.round(flight_level / 10.0)
    offset = float(flight_level - base)
    k = int(rng.integers(1, 3))
    edges = np.linspace(t_start, t_end, k + 1)
    segs: list[VerticalSegment] = []
    t, cur = float(t_start), float(base)
    for i in range(k):
        a, b = float(edges[i]), float(edges[i + 1])
        rate = float(rng.uniform(*rate_fpm))
        u_level, u_start = rng.uniform(size=2)
        room = (b - a) - 2.0 * MIN_LEVEL_S
        reach = rate * room / FPM_PER_FL_PER_S
        d = np.abs(levels - cur)
        ok = levels[(d >= MIN_LEVEL_CHANGE_FL) & (d <= reach)]
        if room <= 0.0 or ok.size == 0:
            continue
        target = float(ok[min(int(u_level * ok.size), ok.size - 1)])
        dur = abs(target - cur) * FPM_PER_FL_PER_S / rate
        start = a + MIN_LEVEL_S + float(u_start) * (room - dur)
        segs.append(VerticalSegment(t, start, cur + offset, 0.0))
        segs.append(VerticalSegment(start, start + dur, cur + offset, rate if target > cur else -rate))
        t, cur = start + dur, target
    segs.append(VerticalSegment(t, float(t_end), cur + offset, 0.0))
    return tuple(segs)


@dataclass(frozen=True)
class VerticalProfiles:
    """All profiles as flat arrays (segments of aircraft j: rows ``offset[j] : offset[j + 1]``)."""

    offset: np.ndarray  # (n_aircraft + 1,) int
    t0: np.ndarray  # (n_segments,)
    t1: np.ndarray
    fl0: np.ndarray
    rate_fl_s: np.ndarray  # FL per second

    @classmethod
    def from_segments(cls, per_aircraft: list[tuple[VerticalSegment, ...]]) -> "VerticalProfiles":
        counts = np.array([len(p) for p in per_aircraft], dtype=np.int64)
        if np.any(counts == 0):
            raise ValueError("every aircraft needs a vertical profile")
        flat = [s for p in per_aircraft for s in p]
        return cls(
            offset=np.concatenate([[0], np.cumsum(counts)]),
            t0=np.array([s.t_start for s in flat], dtype=np.float64),
            t1=np.array([s.t_end for s in flat], dtype=np.float64),
            fl0=np.array([s.flight_level for s in flat], dtype=np.float64),
            rate_fl_s=np.array([s.rate_fpm for s in flat], dtype=np.float64) / FPM_PER_FL_PER_S,
        )

    def flight_level(self, aircraft: np.ndarray, t: np.ndarray) -> np.ndarray:
        """True pressure flight level of ``aircraft[i]`` at ``t[i]``; shapes (n,)."""
        k = segment_index(self.offset, self.t0, self.t1, aircraft, t)
        return self.fl0[k] + self.rate_fl_s[k] * (np.asarray(t, dtype=np.float64) - self.t0[k])

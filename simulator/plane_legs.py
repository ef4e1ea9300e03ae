"""Plane legs (``Scenario.legs = "plane"``): lines and circles of the system stereographic plane.

The former trajectory model, kept for regression tests: a chain of legs at constant speed (and, in the
simulator, constant flight level). Leg i starts at time ``t0`` (seconds since the scenario start) at
position ``p0 = (x0, y0)`` with velocity ``v0 = (vx0, vy0)`` and turns at the constant rate ``ω`` (rad/s,
positive = counter-clockwise = left turn; ``ω = 0`` is a straight leg). With ``τ = t − t0`` and ``φ = ωτ``::

    v(t) = R(φ) v0,                    R(φ) = [[cos φ, −sin φ], [sin φ, cos φ]]
    p(t) = p0 + ∫₀^τ R(ωs) v0 ds = p0 + (1/ω) [[sin φ, −(1 − cos φ)], [1 − cos φ, sin φ]] v0

(``p0 + v0 τ`` for ``ω = 0``; ``1 − cos φ`` is evaluated as ``2 sin²(φ/2)``). Each leg starts where the
previous one ends, with the same velocity, so position and velocity are continuous; nothing is
integrated numerically. A coordinated turn at rate ω keeps the speed ``|v0|``. These are exactly the
motions the estimator's plane model fits; on the earth a plane line is not a geodesic (see
:mod:`simulator.trajectories`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simulator.scenario import FleetConfig, ScriptedAircraft
from simulator.segments import segment_index


@dataclass(frozen=True)
class Leg:
    """One leg: ``kind`` is ``"straight"`` or ``"turn"``; times in seconds since the scenario start."""

    t_start: float
    t_end: float
    kind: str
    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float
    turn_rate_deg_s: float  # 0 for straight legs; > 0 left (counter-clockwise), < 0 right

    def state(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, vx, vy) of this leg's motion law at times ``t`` (shape (n,)), also outside the leg."""
        t = np.asarray(t, dtype=np.float64)
        n = t.shape
        return _leg_state(
            t - self.t_start,
            np.full(n, self.x_m),
            np.full(n, self.y_m),
            np.full(n, self.vx_mps),
            np.full(n, self.vy_mps),
            np.full(n, np.radians(self.turn_rate_deg_s)),
        )


def _leg_state(tau, x0, y0, vx0, vy0, omega):
    """Closed-form motion (module docstring); all arguments broadcast to the same shape."""
    turning = omega != 0.0
    w = np.where(turning, omega, 1.0)
    phi = omega * tau
    c, s = np.cos(phi), np.sin(phi)
    one_minus_c = 2.0 * np.sin(0.5 * phi) ** 2
    a = np.where(turning, s / w, tau)  # ∫ cos
    b = np.where(turning, one_minus_c / w, 0.0)  # ∫ sin
    x = x0 + a * vx0 - b * vy0
    y = y0 + b * vx0 + a * vy0
    vx = c * vx0 - s * vy0
    vy = s * vx0 + c * vy0
    return x, y, vx, vy


@dataclass(frozen=True)
class PlaneLegs:
    """All plane trajectories as flat leg arrays, for vectorised evaluation.

    Legs of aircraft j are rows ``leg_offset[j] : leg_offset[j + 1]``, sorted by time.
    Shapes: per-aircraft arrays (n_aircraft,), per-leg arrays (n_legs,).
    """

    t_start: np.ndarray  # (n_aircraft,) first leg start
    t_end: np.ndarray  # (n_aircraft,) last leg end
    leg_offset: np.ndarray  # (n_aircraft + 1,) int
    leg_t0: np.ndarray
    leg_t1: np.ndarray
    leg_x0: np.ndarray
    leg_y0: np.ndarray
    leg_vx0: np.ndarray
    leg_vy0: np.ndarray
    leg_omega: np.ndarray  # rad/s

    model = "plane"

    @property
    def n_aircraft(self) -> int:
        return int(self.t_start.shape[0])

    def legs(self, j: int) -> tuple[Leg, ...]:
        out = []
        for k in range(int(self.leg_offset[j]), int(self.leg_offset[j + 1])):
            w = float(self.leg_omega[k])
            out.append(
                Leg(
                    float(self.leg_t0[k]),
                    float(self.leg_t1[k]),
                    "turn" if w != 0.0 else "straight",
                    float(self.leg_x0[k]),
                    float(self.leg_y0[k]),
                    float(self.leg_vx0[k]),
                    float(self.leg_vy0[k]),
                    float(np.degrees(w)),
                )
            )
        return tuple(out)

    @classmethod
    def from_legs(cls, legs_per_aircraft: list[tuple[Leg, ...]]) -> "PlaneLegs":
        counts = np.array([len(legs) for legs in legs_per_aircraft], dtype=np.int64)
        if np.any(counts == 0):
            raise ValueError("every aircraft needs at least one leg")
        flat = [leg for legs in legs_per_aircraft for leg in legs]
        col = lambda name: np.array([getattr(leg, name) for leg in flat], dtype=np.float64)  # noqa: E731
        return cls(
            t_start=np.array([legs[0].t_start for legs in legs_per_aircraft], dtype=np.float64),
            t_end=np.array([legs[-1].t_end for legs in legs_per_aircraft], dtype=np.float64),
            leg_offset=np.concatenate([[0], np.cumsum(counts)]),
            leg_t0=col("t_start"),
            leg_t1=col("t_end"),
            leg_x0=col("x_m"),
            leg_y0=col("y_m"),
            leg_vx0=col("vx_mps"),
            leg_vy0=col("vy_mps"),
            leg_omega=np.radians(col("turn_rate_deg_s")),
        )

    def leg_index(self, aircraft: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Index of the leg of ``aircraft[i]`` in force at ``t[i]`` (clamped to its first/last leg)."""
        return segment_index(self.leg_offset, self.leg_t0, self.leg_t1, aircraft, t)

    def state(self, aircraft: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, vx, vy) of ``aircraft[i]`` at ``t[i]``; shapes (n,)."""
        k = self.leg_index(aircraft, t)
        return _leg_state(
            np.asarray(t, dtype=np.float64) - self.leg_t0[k],
            self.leg_x0[k],
            self.leg_y0[k],
            self.leg_vx0[k],
            self.leg_vy0[k],
            self.leg_omega[k],
        )


def _straight_length(remaining: float, u: float, lmin: float, lmax: float, max_turn_s: float) -> float:
    """Length of the next straight leg: the rest of the flight if it fits in one leg, else
    ``lmin + u (min(lmax, remaining) − lmin)``, shortened so that one more turn and a leg of at least
    ``lmin`` still fit."""
    if remaining <= lmax:
        return remaining
    length = lmin + u * (min(lmax, remaining) - lmin)
    if remaining - length < lmin + max_turn_s:
        length = remaining - lmin - max_turn_s
    return length if length >= lmin else remaining


def _wrap_pi(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def draw_flight(fleet: FleetConfig, duration_s: float, rng: np.random.Generator):
    """One aircraft's flight plan draws, in the order both leg models use (so they fly the same traffic):
    ``(t_start, t_end, speed_mps, flight_level, start point (x, y) on the plane)``; the flight level is a
    cruising level (a multiple of 10) plus a U(−0.5, 0.5) FL height-keeping offset."""
    dur = min(rng.uniform(*fleet.flight_duration_s), duration_s)
    t = rng.uniform(0.0, duration_s - dur)
    speed = rng.uniform(*fleet.speed_mps)
    fl_lo, fl_hi = fleet.flight_level
    levels = np.arange(np.ceil(fl_lo / 10.0) * 10.0, fl_hi + 1e-9, 10.0)
    fl = (rng.choice(levels) if levels.size else 0.5 * (fl_lo + fl_hi)) + rng.uniform(-0.5, 0.5)
    r = fleet.area_radius_m * np.sqrt(rng.uniform())
    a = rng.uniform(0.0, 2.0 * np.pi)
    cx, cy = fleet.area_center_m
    return t, t + dur, speed, fl, (cx + r * np.cos(a), cy + r * np.sin(a))


def generate_legs(
    fleet: FleetConfig, duration_s: float, rng: np.random.Generator
) -> tuple[list[tuple[Leg, ...]], np.ndarray]:
    """Draw every aircraft's legs and its flight level.

    Per aircraft: flight time D ~ U(flight_duration_s) (capped at the window), start ~ U(0, window − D),
    speed ~ U(speed_mps), start point uniform in the area disc. Then alternately a straight leg of
    L ~ U(leg_duration_s) — aimed at the candidate waypoint whose distance is closest to ``speed · L`` —
    and a coordinated turn of rate ~ U(turn_rate_deg_s) onto the bearing of the next waypoint (at least
    ``min_turn_deg``), until D is used. Leg lengths are adjusted so that every straight leg, including
    the last, lies within ``leg_duration_s`` where the flight time allows; the flight ends on a straight leg.

    Returns (legs per aircraft, flight levels (n_aircraft,)); true flight levels are cruising levels
    (multiples of 10) plus a U(−0.5, 0.5) FL height-keeping offset.
    """
    lmin, lmax = fleet.leg_duration_s
    rmin, rmax = np.radians(fleet.turn_rate_deg_s[0]), np.radians(fleet.turn_rate_deg_s[1])
    max_turn_s = np.pi / rmin
    cx, cy = fleet.area_center_m
    rad = fleet.area_radius_m
    out: list[tuple[Leg, ...]] = []
    fls = np.empty(fleet.n_aircraft)
    for j in range(fleet.n_aircraft):
        t, t_end, speed, fls[j], (x, y) = draw_flight(fleet, duration_s, rng)
        heading = 0.0  # math angle of velocity (counter-clockwise from east)
        legs: list[Leg] = []
        first = True
        while True:
            u = rng.uniform()
            length = _straight_length(t_end - t, u, lmin, lmax, max_turn_s)
            # waypoint: among candidates, the one at distance closest to speed * length
            cand_r = rad * np.sqrt(rng.uniform(size=16))
            cand_a = rng.uniform(0.0, 2.0 * np.pi, size=16)
            wx, wy = cx + cand_r * np.cos(cand_a), cy + cand_r * np.sin(cand_a)
            dist = np.hypot(wx - x, wy - y)
            best = int(np.argmin(np.abs(dist - speed * length)))
            bearing = float(np.arctan2(wy[best] - y, wx[best] - x))
            if first:
                heading = bearing
                vx, vy = speed * np.cos(heading), speed * np.sin(heading)
                first = False
            else:
                delta = float(_wrap_pi(bearing - heading))
                min_turn = np.radians(fleet.min_turn_deg)
                if abs(delta) < min_turn:
                    delta = min_turn if delta >= 0 else -min_turn
                rate = rng.uniform(rmin, rmax) * (1.0 if delta > 0 else -1.0)
                turn_s = min(delta / rate, t_end - t)
                leg = Leg(t, t + turn_s, "turn", x, y, vx, vy, float(np.degrees(rate)))
                legs.append(leg)
                x, y, vx, vy = (float(v[0]) for v in leg.state(np.array([t + turn_s])))
                t = t + turn_s
                heading = float(np.arctan2(vy, vx))
                length = _straight_length(t_end - t, u, lmin, lmax, max_turn_s)
            leg = Leg(t, t + length, "straight", x, y, vx, vy, 0.0)
            legs.append(leg)
            x, y = x + leg.vx_mps * length, y + leg.vy_mps * length
            t = t + length
            if t >= t_end - 1e-9:
                break
        out.append(tuple(legs))
    return out, fls


def scripted_legs(a: ScriptedAircraft) -> tuple[Leg, ...]:
    """Legs of a scripted aircraft: start state ``v0 = speed (sin c, cos c)`` (course c clockwise from grid
    north), then each ``(duration_s, turn_rate_deg_s)`` segment from the end state of the previous one.
    With ``anchor_s`` set, (x_m, y_m) is the position at ``anchor_s`` on the first (straight) segment and the
    start point is ``(x_m, y_m) − v0 (anchor_s − t_start_s)``."""
    c = np.radians(a.course_deg)
    x, y = float(a.x_m), float(a.y_m)
    vx, vy = a.speed_mps * float(np.sin(c)), a.speed_mps * float(np.cos(c))
    if a.anchor_s is not None:
        back = float(a.anchor_s) - float(a.t_start_s)
        x, y = float(a.x_m - vx * back), float(a.y_m - vy * back)
    t = float(a.t_start_s)
    legs = []
    for duration, rate in a.segments:
        leg = Leg(t, t + float(duration), "turn" if rate != 0.0 else "straight", x, y, vx, vy, float(rate))
        legs.append(leg)
        t = t + float(duration)
        x, y, vx, vy = (float(v[0]) for v in leg.state(np.array([t])))
    return tuple(legs)

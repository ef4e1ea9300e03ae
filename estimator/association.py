"""Association of unlabelled rows into aircraft: the ``track`` column of a recording.

The bias estimator needs to know which rows belong to one aircraft (paper, introduction: opportunity
trajectory reconstruction "requires accurate measurement-to-reconstructed trajectory association").
Real recordings carry no ``track`` label; :func:`associate` groups every row with an empty ``track``
into aircraft and returns new tables with the label filled where it could be decided, together with an
account, per table and per channel, of what was associated and what was left out and why.

Method
------
All positions are worked on the system stereographic plane (:class:`estimator.geodesy.StereographicPlane`):
radar plots through :meth:`estimator.geodesy.RadarGeometry.to_plane` with their Mode C height
(``FL * 30.48``), ADS-B and WAM reports through :meth:`~estimator.geodesy.StereographicPlane.to_plane`.
Stamps are corrected first, ``time - time_offsets[(sensor, channel)]`` (and range/azimuth by
``position_offsets``), so that a second run on estimated biases works on aligned data.

1. **Local tracks ("strands").** Within one virtual sensor (radar channel, ADS-B or WAM sensor), rows are
   grouped by identity — the ICAO address when present, else the Mode 3/A code, else nothing — and each
   group is tracked by a nearest-neighbour constant-velocity Kalman tracker (:func:`_track_groups`).
   Inside one sensor every bias is common, so the gate is on noise only: innovation
   ``nu = z - H x_pred`` with ``S = H P_pred H^T + R + sigma_man^2 I`` (``sigma_man = a_max dt^2 / 4``
   covers a manoeuvre of acceleration ``a_max`` at 2 sigma), accepted when ``nu^T S^-1 nu <= chi2_2(1 -
   p_track)``, Mode C within ``height_gate_m + vertical_rate_mps * dt`` of the track's extrapolated height,
   and at most one row per antenna scan (``dt >= rotation_period / 2``). Competing tracks are ranked by
   ``nu^T S^-1 nu + ln det S`` (twice the negative log-likelihood, up to a constant). An address seen
   in two places at once thus gives two strands (one per place), never one. A row that fits two
   confirmed same-identity tracks with costs closer than ``track_ambiguity_margin`` is an *encounter*
   (two same-code aircraft too close to tell apart, e.g. crossing at one height): both tracks end
   there, and in every sensor the same-code strands passing within 3 km of it lose their rows within
   one scan of it (reported ``ambiguous``) and are cut there (:func:`_cut_at_encounters`), so that no
   strand carries, or bridges, two aircraft. A swap that no tracker noticed is cut afterwards from the
   other sensors' evidence (:func:`_split_swaps`). Each strand is then smoothed by a Rauch-Tung-Striebel
   smoother on a nearly-constant-acceleration model (:func:`_smooth_strands`), which gives the
   trajectory ``x(t)`` and its covariance ``P(t)`` used by every later gate (cubic Hermite interpolation
   between smoothed states, constant-velocity extrapolation up to ``max_extrapolation_s``).

2. **Linking strands across sensors** (:func:`_pair_tests`). For two strands that overlap in time, the rows
   ``z_k`` of the sparser one are compared with the other's trajectory: ``d_k = z_k - x(t_k)``,
   ``S_k = R_k + P(t_k) + B_1 + B_2 + (s_t1^2 + s_t2^2) v v^T``, where ``R_k`` is the row's noise (the
   ``sensors.json`` prior times ``noise_scale``), ``B`` the bias tolerance of each sensor at that position
   (radar: range bias and azimuth bias along the radial and cross-radial directions; WAM: ``wam_bias_m``;
   ADS-B: none) and ``s_t`` the time-bias tolerance (radar time bias, ADS-B latency, WAM time bias)
   acting along the velocity ``v``. Each tolerance is a zero-mean Gaussian whose ``bias_bound_sigmas``
   sigma (2 by default) is the declared bound: biases up to ~200 m, 0.2 deg and 1 s pass. A row is inside
   the gate when ``d_k^T S_k^-1 d_k <= g = chi2_2(1 - p_gate)`` (and both Mode C heights, if present,
   agree to ``height_gate_m``); a pair *passes* when at least ``link_min_points`` rows were compared
   and a fraction ``>= link_min_fraction`` of them lies inside the gate (a correct pair fails a row with
   probability ``p_gate`` plus manoeuvre outliers); it *conflicts* (cannot be one aircraft) when at least
   three rows were compared and fewer than ``cannot_link_fraction`` lie inside. The pair's score is the
   mean of ``min(d_k^2, g)``.

   Then, in order of trust:

   a. rows with an ICAO address (Mode S radar, ADS-B, WAM): strands of one address are joined when they
      pass, or, not overlapping, when the gap can be flown at ``max_speed_mps``; never across a conflict,
      never two strands of one sensor that overlap in time (one aircraft gives one row per scan). An address
      in two places at once therefore becomes two aircraft.
   b. Mode 3/A strands (SSR, WAM without address) join the aircraft built in (a) (and the aircraft of rows
      labelled in the input) when their code is that aircraft's code at that time (from its Mode S/WAM
      replies; an aircraft without code information accepts any code) and the aggregated test over the
      aircraft's strands passes. Several passing aircraft: the best is taken only if its summed
      ``d^2`` is lower by ``ambiguity_margin`` (a log-likelihood ratio of ``margin/2``), else the strand
      is left out as ``ambiguous``.
   c. remaining Mode 3/A strands (Mode A/C-only aircraft) are joined among themselves by passing pairs of
      equal code (strands without code by kinematics alone), best score first, with the same constraints.
      Codes shared by many aircraft (7000, 2000, reuse) are separated by position, velocity and Mode C.
   d. continuity: an aircraft that ends and one that starts within ``continuity_gap_s`` (a squawk change,
      a coverage gap) are joined when each one's end/start state, extrapolated to the other, is inside a
      ``chi2_2`` gate with the bias tolerances and a manoeuvre term, the cubic path joining them needs a
      plausible acceleration, heights agree, and the pairing is mutual and unique; two aircraft that met
      at an encounter are re-paired only when one pairing is clearly more likely (:func:`_continuity`).

   Aircraft with fewer than ``min_aircraft_rows`` rows or shorter than ``min_aircraft_duration_s`` are
   dissolved (``too_short``).

3. **Plot-level gating** (:func:`_gate_rows`): primary (PSR) plots, secondary plots without Mode C and rows
   left over from (1)-(2) are compared one by one with every aircraft's trajectory nearby (found by a
   time/space grid). A PSR plot has no height: it is projected with the candidate aircraft's height (the
   ground-range change of a height change is computed on the sphere of the site's mean radius of
   curvature, with the height's uncertainty added along the radial direction). The gate is the same
   ``d^T S^-1 d <= g`` with the plot's noise, the trajectory covariance and the bias tolerances. A row
   inside no gate is left out (``clutter_or_primary_only`` for PSR, ``no_gate`` otherwise); inside two or
   more gates without a winner by ``plot_ambiguity_margin`` it is ``ambiguous``; two plots of one sensor
   joining one aircraft in the same scan keep the better one only if it wins by that margin.

Scale: every step is sort-based or a numba loop (``cache=True``) over sorted rows: projection, tracking
and smoothing are O(n) with a small number of live tracks per identity group, candidate pairs come from
one sort-merge join on (time bucket, grid cell) keys.
"""

from __future__ import annotations

import math
import time as _time
from collections import defaultdict
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
from numba import njit
from scipy.stats import chi2

from estimator import geodesy
from estimator.types import Recording

__all__ = ["AssociationOptions", "AssociationResult", "AssociationReport", "ChannelAssociation", "REASONS",
           "associate"]

REASONS: tuple[str, ...] = ("associated", "labelled", "no_gate", "ambiguous", "clutter_or_primary_only",
                            "too_short", "no_position")
"""Status of a row after :func:`associate` (``AssociationResult.status`` holds indices into this tuple).

``associated``: given a label here; ``labelled``: labelled in the input (kept); the others are left out:
``no_gate`` (in no aircraft's gate), ``ambiguous`` (in several without a clear winner, conflicting
with another row of the same sensor and scan, or inside an encounter of two same-code aircraft),
``clutter_or_primary_only`` (a primary plot near no
secondary-built trajectory), ``too_short`` (a local track too short to form an aircraft and in no gate),
``no_position`` (missing or impossible range/azimuth/position)."""

R_ASSOCIATED, R_LABELLED, R_NO_GATE, R_AMBIGUOUS, R_CLUTTER, R_TOO_SHORT, R_NO_POSITION = range(7)

KIND_PSR, KIND_SSR, KIND_MODES, KIND_ADSB, KIND_WAM = range(5)
_RADAR_KIND = {"psr": KIND_PSR, "ssr": KIND_SSR, "modes": KIND_MODES}
_PRIORITY = {KIND_ADSB: 0, KIND_WAM: 1, KIND_MODES: 2, KIND_SSR: 3, KIND_PSR: 4}
"""Preferred trajectory source when several strands of one aircraft cover a time (densest/most precise first)."""

TABLES: tuple[str, ...] = ("radar", "adsb", "wam")

_NACP_EPU_M = np.array([18520.0, 18520.0, 7408.0, 3704.0, 1852.0, 926.0, 555.6, 185.2, 92.6, 30.0, 10.0, 3.0])
"""ADS-B NACp 0..11 -> estimated position uncertainty (95% horizontal radius, metres; DO-260B)."""
_EPU_TO_SIGMA = 1.0 / 2.4477
"""95% radius of a circular 2-D Gaussian is 2.4477 sigma."""


# --------------------------------------------------------------------------------------------
# options and results
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AssociationOptions:
    """Gates and tolerances of :func:`associate` (module docstring for where each one enters)."""

    max_speed_mps: float = 400.0
    """Fastest ground speed considered (track initiation, joining strands across a gap)."""
    noise_scale: float = 1.5
    """Multiplier of the prior measurement sigmas in every gate (the real noise is not known yet)."""
    range_bias_m: float = 200.0
    """Bound of a radar channel's range bias (plus range gain times range) tolerated by the gates."""
    azimuth_bias_deg: float = 0.2
    """Bound of a radar channel's azimuth bias (plus eccentricity)."""
    time_bias_s: float = 1.0
    """Bound of a radar channel's time bias."""
    adsb_time_bias_s: float = 1.5
    """Bound of an aircraft's ADS-B latency."""
    wam_time_bias_s: float = 0.5
    """Bound of a WAM sensor's time bias."""
    wam_bias_m: float = 100.0
    """Bound of a WAM cell's position bias (per axis)."""
    bias_bound_sigmas: float = 2.0
    """The bounds above are taken as this many sigma of a zero-mean Gaussian tolerance."""
    adsb_sigma_m: float = 30.0
    """ADS-B position sigma when a report has no NACp."""
    wam_sigma_m: float = 50.0
    """WAM position sigma (per axis)."""
    height_gate_m: float = 120.0
    """Largest difference between two Mode C / barometric heights of one aircraft at one time."""
    vertical_rate_mps: float = 8.0
    """Vertical-rate allowance added to the height gate per second of extrapolation (local tracks)."""
    max_acceleration_mps2: float = 15.0
    """Manoeuvre acceleration covered at 2 sigma by the extrapolation gates."""
    typical_acceleration_mps2: float = 2.0
    """Acceleration sigma used to choose between the two pairings of two same-code aircraft that met."""
    track_ambiguity_margin: float = 4.0
    """Cost (-2 log-likelihood) by which a row's best local track must beat a second confirmed one; closer
    is an ambiguous encounter of two same-code aircraft and both tracks end (no track carries two)."""
    gate_probability: float = 1e-3
    """Probability that a correct row falls outside the plot/link gate (chi-square, 2 dof)."""
    track_gate_probability: float = 1e-4
    """The same for the local tracker's gate."""
    link_min_fraction: float = 0.8
    """Fraction of compared rows inside the gate for two strands to pass as one aircraft."""
    cannot_link_fraction: float = 0.5
    """Below this fraction (at least 3 rows compared) two strands cannot be one aircraft."""
    link_min_points: int = 2
    """Fewest compared rows for two strands to pass."""
    max_link_points: int = 40
    """Most rows compared per strand pair (evenly spread over the overlap)."""
    ambiguity_margin: float = 16.0
    """Summed d^2 by which the best aircraft must beat the second for a strand to join it."""
    plot_ambiguity_margin: float = 6.0
    """d^2 by which the best aircraft must beat the second for a single row to join it."""
    min_aircraft_rows: int = 6
    """Fewest secondary rows of an aircraft made here."""
    min_aircraft_duration_s: float = 30.0
    """Shortest aircraft made here."""
    continuity_gap_s: float = 60.0
    """Longest gap joined by the continuity test (squawk change, coverage gap)."""
    max_extrapolation_s: float = 20.0
    """Furthest a trajectory is extrapolated beyond its first/last row for a gate."""
    nominal_height_m: float = 6000.0
    """Height used to place a primary plot on the plane before its aircraft is known (search only)."""
    max_height_m: float = 15000.0
    """Highest aircraft considered when searching candidates for a primary plot."""
    track_process_noise: float = 200.0
    """Acceleration spectral density (m^2/s^3) of the local tracker's constant-velocity model."""
    smoother_process_noise: float = 1.0
    """Jerk spectral density (m^2/s^5) of the smoother's constant-acceleration model."""
    interpolation_process_noise: float = 10.0
    """Acceleration spectral density (m^2/s^3) added to a trajectory's covariance between smoothed states."""
    grid_cell_m: float = 10000.0
    """Cell size of the candidate search grid."""
    grid_bucket_s: float = 60.0
    """Time bucket of the candidate search grid."""

    def __post_init__(self) -> None:
        positive = ("max_speed_mps", "noise_scale", "range_bias_m", "azimuth_bias_deg", "time_bias_s",
                    "adsb_time_bias_s", "wam_time_bias_s", "wam_bias_m", "bias_bound_sigmas", "adsb_sigma_m",
                    "wam_sigma_m", "height_gate_m", "max_acceleration_mps2", "typical_acceleration_mps2",
                    "continuity_gap_s", "max_extrapolation_s", "nominal_height_m", "max_height_m",
                    "track_process_noise", "smoother_process_noise", "interpolation_process_noise", "grid_cell_m",
                    "grid_bucket_s", "min_aircraft_duration_s")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"association option {name} must be a finite number > 0, got {v!r}")
        if self.vertical_rate_mps < 0:
            raise ValueError("association option vertical_rate_mps must be >= 0")
        for name in ("gate_probability", "track_gate_probability"):
            v = getattr(self, name)
            if not 0.0 < v < 0.5:
                raise ValueError(f"association option {name} must be within (0, 0.5), got {v!r}")
        if not 0.0 < self.cannot_link_fraction < self.link_min_fraction <= 1.0:
            raise ValueError("association options need 0 < cannot_link_fraction < link_min_fraction <= 1")
        if self.link_min_points < 1 or self.max_link_points < max(3, self.link_min_points):
            raise ValueError("association options need link_min_points >= 1 and max_link_points >= "
                             "max(3, link_min_points)")
        if self.min_aircraft_rows < 2:
            raise ValueError("association option min_aircraft_rows must be >= 2")
        if self.ambiguity_margin < 0 or self.plot_ambiguity_margin < 0 or self.track_ambiguity_margin < 0:
            raise ValueError("association ambiguity margins must be >= 0")
        if self.max_height_m <= self.nominal_height_m:
            raise ValueError("association option max_height_m must exceed nominal_height_m")

    @property
    def gate(self) -> float:
        """Plot/link gate ``g = chi2_2(1 - gate_probability)`` on ``d^T S^-1 d``."""
        return float(chi2.ppf(1.0 - self.gate_probability, 2))

    @property
    def track_gate(self) -> float:
        """Local tracker gate ``chi2_2(1 - track_gate_probability)``."""
        return float(chi2.ppf(1.0 - self.track_gate_probability, 2))

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> "AssociationOptions":
        values = dict(values or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown association option(s): {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class ChannelAssociation:
    """Row account of one virtual sensor: ``left_out`` maps a reason of :data:`REASONS` to a row count."""

    table: str
    sensor: str
    channel: str
    rows: int
    labelled: int
    associated: int
    left_out: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"table": self.table, "sensor": self.sensor, "channel": self.channel, "rows": self.rows,
                "labelled": self.labelled, "associated": self.associated, "left_out": dict(self.left_out)}


@dataclass
class AssociationReport:
    """What the association did: per table and channel, rows associated and left out (with reasons)."""

    channels: list[ChannelAssociation] = field(default_factory=list)
    aircraft: int = 0
    """Aircraft (labels) in the output tables."""
    new_aircraft: int = 0
    """Of those, aircraft with a label made here."""
    gates: dict[str, float] = field(default_factory=dict)
    """Gate thresholds used (chi-square values, tolerances)."""
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds per step."""

    def table(self, name: str) -> dict[str, Any]:
        """Totals of one table: ``rows``, ``labelled``, ``associated`` and ``left_out`` by reason."""
        rows = [c for c in self.channels if c.table == name]
        out: dict[str, Any] = {"rows": sum(c.rows for c in rows), "labelled": sum(c.labelled for c in rows),
                               "associated": sum(c.associated for c in rows), "left_out": {}}
        for c in rows:
            for k, v in c.left_out.items():
                out["left_out"][k] = out["left_out"].get(k, 0) + v
        return out

    def channel(self, table: str, sensor: str, channel: str) -> ChannelAssociation:
        for c in self.channels:
            if (c.table, c.sensor, c.channel) == (table, sensor, channel):
                return c
        raise KeyError((table, sensor, channel))

    def to_json(self) -> dict[str, Any]:
        return {"channels": [c.to_json() for c in self.channels],
                "tables": {t: self.table(t) for t in TABLES if any(c.table == t for c in self.channels)},
                "aircraft": self.aircraft, "new_aircraft": self.new_aircraft, "gates": dict(self.gates),
                "timings": dict(self.timings)}

    def summary(self) -> str:
        """A plain-text table of the account."""
        reasons = [r for r in REASONS[2:]]
        head = f"{'table':6} {'sensor':8} {'channel':7} {'rows':>9} {'labelled':>9} {'assoc.':>9} " + \
            " ".join(f"{r:>12}" for r in reasons)
        lines = [head]
        for c in self.channels:
            lines.append(f"{c.table:6} {c.sensor:8} {c.channel:7} {c.rows:9d} {c.labelled:9d} {c.associated:9d} "
                         + " ".join(f"{c.left_out.get(r, 0):12d}" for r in reasons))
        lines.append(f"aircraft: {self.aircraft} ({self.new_aircraft} new)")
        return "\n".join(lines)


@dataclass
class AssociationResult:
    """``recording``: the input with the ``track`` columns filled; ``report``: the account;
    ``status``: per table, the :data:`REASONS` index of every row (int8, shape (n,))."""

    recording: Recording
    report: AssociationReport
    status: dict[str, np.ndarray] = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# string columns -> integers (vectorised; errors name table, row and column)
# --------------------------------------------------------------------------------------------


def _codepoints(arr: np.ndarray) -> np.ndarray:
    """``<Uk`` array (n,) -> uint32 code points (n, k) (zero padded)."""
    a = np.ascontiguousarray(np.asarray(arr, dtype=np.str_))
    k = max(a.dtype.itemsize // 4, 1)
    if a.dtype.itemsize == 0:
        return np.zeros((a.shape[0], 1), dtype=np.uint32)
    return a.view(np.uint32).reshape(a.shape[0], k)


def _parse_digits(arr: np.ndarray, base: int, width: int, table: str, column: str) -> np.ndarray:
    """Fixed-width hex/octal strings (n,) -> int64 (n,), ``-1`` for ``""``.

    Raises :class:`ValueError` naming the table, the first bad row and the column.
    """
    n = len(arr)
    out = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return out
    cp = _codepoints(arr).astype(np.int64)
    length = np.count_nonzero(cp, axis=1)
    present = length > 0
    if not present.any():
        return out
    cp = cp[:, :width] if cp.shape[1] >= width else np.pad(cp, ((0, 0), (0, width - cp.shape[1])))
    val = np.full(cp.shape, -1, dtype=np.int64)
    d = (cp >= 48) & (cp <= 57)
    val[d] = cp[d] - 48
    if base == 16:
        up = (cp >= 65) & (cp <= 70)
        lo = (cp >= 97) & (cp <= 102)
        val[up] = cp[up] - 55
        val[lo] = cp[lo] - 87
    bad = present & ((length != width) | (val < 0).any(axis=1) | (val >= base).any(axis=1))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        kind = "hex" if base == 16 else "octal"
        raise ValueError(f"{table} table, row {i}, column {column}: {str(arr[i])!r} is not {width} {kind} digits")
    acc = np.zeros(n, dtype=np.int64)
    for k in range(width):
        acc = acc * base + np.where(present, val[:, k], 0)
    out[present] = acc[present]
    return out


def _factorize(arr: np.ndarray) -> tuple[list[str], np.ndarray]:
    """Distinct strings of ``arr`` (n,) and the index of each row's string, without sorting strings.

    Rows are hashed from their code points (vectorised); each hash group is checked against its first
    member, so a hash collision cannot merge two different strings.
    """
    n = len(arr)
    if n == 0:
        return [], np.zeros(0, dtype=np.int64)
    cp = _codepoints(arr).astype(np.uint64)
    h = np.zeros(n, dtype=np.uint64)
    with np.errstate(over="ignore"):
        for k in range(cp.shape[1]):
            h = h * np.uint64(1_000_003) + cp[:, k] + np.uint64(1)
    _, first, inv = np.unique(h, return_index=True, return_inverse=True)
    reps = np.asarray(arr)[first]
    if not np.all(np.asarray(arr) == reps[inv]):
        # practically impossible; fall back to an exact string factorisation
        u, inv = np.unique(np.asarray(arr, dtype=np.str_), return_inverse=True)
        return [str(s) for s in u], inv.astype(np.int64)
    return [str(s) for s in reps], inv.astype(np.int64)


# --------------------------------------------------------------------------------------------
# rows of all tables on the plane
# --------------------------------------------------------------------------------------------


@dataclass
class _Channel:
    """One virtual sensor. Bias tolerances are sigmas (bound / bias_bound_sigmas); angles in radians."""

    table: str
    sensor: str
    channel: str
    kind: int
    site_x: float = math.nan
    site_y: float = math.nan
    site_alt: float = math.nan
    rho: float = math.nan          # mean radius of curvature at the site (sphere of the height shift)
    revisit: float = 0.0           # shortest interval between two rows of one aircraft
    period: float = 1.0            # nominal update interval
    sig_t: float = 0.0
    sig_r: float = 0.0
    sig_a: float = 0.0
    sig_p: float = 0.0


@dataclass
class _Rows:
    """All rows of all tables, flat, shape (n,) each; ``cov`` is the plane noise ``[xx, xy, yy]`` (n, 3)."""

    channels: list[_Channel]
    table_offset: dict[str, int]
    ch: np.ndarray
    kind: np.ndarray
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    h: np.ndarray
    cov: np.ndarray
    ux: np.ndarray                 # radial unit vector from the radar site on the plane (0 for ADS-B/WAM)
    uy: np.ndarray
    rng: np.ndarray                # slant range (radar), nan otherwise
    hnom: np.ndarray               # height used to place a row without height, nan otherwise
    addr: np.ndarray               # int64, -1 missing
    code: np.ndarray               # int64, -1 missing
    lab: np.ndarray                # int64 index into labels, -1 unlabelled
    labels: list[str]
    ok: np.ndarray                 # position usable
    needs_h: np.ndarray            # radar row placed with a nominal height (PSR, no Mode C)

    @property
    def n(self) -> int:
        return int(self.t.shape[0])


def _mean_radius(lat_deg: float) -> float:
    s = math.sin(math.radians(lat_deg))
    w2 = 1.0 - geodesy.WGS84_E2 * s * s
    n = geodesy.WGS84_A / math.sqrt(w2)
    m = n * (1.0 - geodesy.WGS84_E2) / w2
    return math.sqrt(m * n)


def _check_offsets(name: str, offsets: dict | None, known: set[tuple[str, str]]) -> dict:
    offsets = dict(offsets or {})
    bad = sorted(k for k in offsets if tuple(k) not in known)
    if bad:
        raise ValueError(f"{name} names unknown (sensor, channel) keys {bad}; known: {sorted(known)}")
    return {tuple(k): v for k, v in offsets.items()}


def _collect(recording: Recording, options: AssociationOptions, time_offsets: dict | None,
             position_offsets: dict | None) -> _Rows:
    setup = recording.setup
    plane = geodesy.StereographicPlane(*setup.projection_center)
    k_sig = 1.0 / options.bias_bound_sigmas
    channels: list[_Channel] = []
    ch_index: dict[tuple[str, str, str], int] = {}
    for r in setup.radars:
        sxy = plane.to_plane(r.lat_deg, r.lon_deg)[0]
        for c in r.channels:
            ch_index[("radar", r.id, c)] = len(channels)
            channels.append(_Channel("radar", r.id, c, _RADAR_KIND[c], site_x=float(sxy[0]), site_y=float(sxy[1]),
                                     site_alt=float(r.alt_m), rho=_mean_radius(r.lat_deg),
                                     revisit=0.5 * r.rotation_period_s, period=float(r.rotation_period_s),
                                     sig_t=options.time_bias_s * k_sig, sig_r=options.range_bias_m * k_sig,
                                     sig_a=math.radians(options.azimuth_bias_deg) * k_sig))
    for a in setup.adsb:
        ch_index[("adsb", a.id, "adsb")] = len(channels)
        channels.append(_Channel("adsb", a.id, "adsb", KIND_ADSB, sig_t=options.adsb_time_bias_s * k_sig))
    for w in setup.wam:
        ch_index[("wam", w.id, "wam")] = len(channels)
        channels.append(_Channel("wam", w.id, "wam", KIND_WAM, sig_t=options.wam_time_bias_s * k_sig,
                                 sig_p=options.wam_bias_m * k_sig))
    known = {(s, c) for _, s, c in ch_index}
    t_off = _check_offsets("time_offsets", time_offsets, known)
    p_off = _check_offsets("position_offsets", position_offsets,
                           {(s, c) for tb, s, c in ch_index if tb == "radar"})

    parts: dict[str, dict[str, np.ndarray]] = {}
    label_parts = []
    table_offset = {}
    offset = 0
    for tname in TABLES:
        tbl = getattr(recording, tname)
        if tbl is None or len(tbl) == 0:
            continue
        table_offset[tname] = offset
        n = len(tbl)
        offset += n
        sensors, s_inv = _factorize(tbl.sensor)
        if tname == "radar":
            chans, c_inv = _factorize(tbl.channel)
            pair_key = s_inv * max(len(chans), 1) + c_inv
            chan = np.empty(n, dtype=np.int64)
            for pk in np.unique(pair_key):
                s, c = sensors[pk // max(len(chans), 1)], chans[pk % max(len(chans), 1)]
                key = ("radar", s, c)
                if key not in ch_index:
                    i = int(np.flatnonzero(pair_key == pk)[0])
                    raise ValueError(f"radar table, row {i}, columns sensor/channel: {s!r}/{c!r} is not a channel "
                                     "declared in sensors.json")
                chan[pair_key == pk] = ch_index[key]
        else:
            chan = np.empty(n, dtype=np.int64)
            for si, s in enumerate(sensors):
                key = (tname, s, tname)
                if key not in ch_index:
                    i = int(np.flatnonzero(s_inv == si)[0])
                    raise ValueError(f"{tname} table, row {i}, column sensor: {s!r} is not a {tname} sensor declared "
                                     "in sensors.json")
                chan[s_inv == si] = ch_index[key]
        kind = np.array([c.kind for c in channels], dtype=np.int64)[chan]
        t = np.asarray(tbl.time, dtype=np.float64).copy()
        for ci in np.unique(chan):
            c = channels[ci]
            off = t_off.get((c.sensor, c.channel))
            if off is not None:
                t[chan == ci] -= float(off)
        addr = _parse_digits(tbl.address, 16, 6, tname, "address")
        code = _parse_digits(tbl.mode3a, 8, 4, tname, "mode3a") if tname != "adsb" else np.full(n, -1, np.int64)
        x = np.full(n, np.nan)
        y = np.full(n, np.nan)
        h = geodesy.flight_level_to_height_m(tbl.flight_level)
        cov = np.zeros((n, 3))
        ux = np.zeros(n)
        uy = np.zeros(n)
        rng = np.full(n, np.nan)
        hnom = np.full(n, np.nan)
        needs_h = np.zeros(n, dtype=bool)
        if tname == "radar":
            ok = np.isfinite(tbl.range_m) & np.isfinite(tbl.azimuth_deg) & (tbl.range_m > 0) & np.isfinite(t)
            h = np.where(kind == KIND_PSR, np.nan, h)
            for ci in np.unique(chan):
                c = channels[ci]
                sel = np.flatnonzero((chan == ci) & ok)
                if sel.size == 0:
                    continue
                site = setup.radar(c.sensor)
                geom = geodesy.RadarGeometry(site.lat_deg, site.lon_deg, site.alt_m, plane)
                roff, aoff = p_off.get((c.sensor, c.channel), (0.0, 0.0))
                r_m = tbl.range_m[sel] - float(roff)
                az = np.mod(tbl.azimuth_deg[sel] - float(aoff), 360.0)
                good = r_m > 1.0
                ok[sel[~good]] = False
                sel, r_m, az = sel[good], r_m[good], az[good]
                hs = site.alt_m
                hh = h[sel]
                no_h = ~np.isfinite(hh) | (r_m <= np.abs(hh - hs) * 1.0001)
                hn = hs + np.clip(options.nominal_height_m - hs, -0.6 * r_m, 0.6 * r_m)
                hh = np.where(no_h, hn, hh)
                h[sel] = np.where(no_h, np.nan, hh)
                hnom[sel] = np.where(no_h, hn, np.nan)
                needs_h[sel] = no_h
                xy = geom.to_plane(r_m, az, hh)
                x[sel], y[sel] = xy[:, 0], xy[:, 1]
                dx, dy = xy[:, 0] - c.site_x, xy[:, 1] - c.site_y
                g = np.maximum(np.hypot(dx, dy), 1.0)
                ux[sel], uy[sel] = dx / g, dy / g
                rng[sel] = r_m
                noise = site.channel_noise(c.channel)
                s_r = options.noise_scale * noise.range_m * np.minimum(r_m / g, 5.0)
                s_c = options.noise_scale * np.radians(noise.azimuth_deg) * g
                ex, ey = dx / g, dy / g
                cov[sel, 0] = s_r ** 2 * ex * ex + s_c ** 2 * ey * ey
                cov[sel, 1] = (s_r ** 2 - s_c ** 2) * ex * ey
                cov[sel, 2] = s_r ** 2 * ey * ey + s_c ** 2 * ex * ex
        else:
            ok = np.isfinite(tbl.lat_deg) & np.isfinite(tbl.lon_deg) & np.isfinite(t) & (np.abs(tbl.lat_deg) < 90)
            if ok.any():
                xy = plane.to_plane(tbl.lat_deg[ok], tbl.lon_deg[ok])
                x[ok], y[ok] = xy[:, 0], xy[:, 1]
            if tname == "adsb":
                nacp = np.asarray(tbl.nacp, dtype=np.float64)
                have = np.isfinite(nacp)
                idx = np.clip(np.where(have, nacp, 0), 0, 11).astype(np.int64)
                sig = np.where(have, np.maximum(_NACP_EPU_M[idx] * _EPU_TO_SIGMA, 3.0), options.adsb_sigma_m)
            else:
                sig = np.full(n, options.wam_sigma_m)
            sig = sig * options.noise_scale
            cov[:, 0] = sig ** 2
            cov[:, 2] = sig ** 2
        track = np.asarray(tbl.track)
        labelled = track != ""
        label_parts.append(track[labelled])
        parts[tname] = dict(ch=chan, kind=kind, t=t, x=x, y=y, h=h, cov=cov, ux=ux, uy=uy, rng=rng,
                            hnom=hnom, addr=addr, code=code, ok=ok, needs_h=needs_h, labelled=labelled)

    if label_parts:
        all_labels = np.concatenate(label_parts) if len(label_parts) > 1 else label_parts[0]
    else:
        all_labels = np.zeros(0, dtype="<U1")
    labels, lab_inv = _factorize(all_labels) if all_labels.size else ([], np.zeros(0, dtype=np.int64))
    pos = 0
    for tname, p in parts.items():
        lab = np.full(p["t"].shape[0], -1, dtype=np.int64)
        m = int(p["labelled"].sum())
        lab[p["labelled"]] = lab_inv[pos:pos + m]
        pos += m
        p["lab"] = lab
        del p["labelled"]
    names = ["ch", "kind", "t", "x", "y", "h", "cov", "ux", "uy", "rng", "hnom", "addr", "code", "lab", "ok",
             "needs_h"]
    if parts:
        cat = {k: np.concatenate([p[k] for p in parts.values()]) for k in names}
    else:
        cat = {k: np.zeros((0, 3) if k == "cov" else 0) for k in names}
    return _Rows(channels=channels, table_offset=table_offset, labels=labels, **cat)


# --------------------------------------------------------------------------------------------
# numba kernels: Kalman filtering on the plane
# --------------------------------------------------------------------------------------------
#
# State per axis of order m (m = 2: position, velocity; m = 3: plus acceleration), stacked
# [x-axis block, y-axis block], dimension d = 2 m; positions at indices 0 and m.


@njit(cache=True)
def _fq(dt, m, q, F, Q):
    """Transition ``F`` and process noise ``Q`` of the white-noise model of order ``m`` over ``dt >= 0``.

    m = 2 (white acceleration, density q): ``F = [[1, dt], [0, 1]]``, ``Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]``;
    m = 3 (white jerk): ``F = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]``,
    ``Q = q [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]]`` (per axis).
    """
    d = 2 * m
    for i in range(d):
        for j in range(d):
            F[i, j] = 0.0
            Q[i, j] = 0.0
    dt2 = dt * dt
    dt3 = dt2 * dt
    for ax in range(2):
        o = ax * m
        if m == 2:
            F[o, o] = 1.0
            F[o, o + 1] = dt
            F[o + 1, o + 1] = 1.0
            Q[o, o] = q * dt3 / 3.0
            Q[o, o + 1] = q * dt2 / 2.0
            Q[o + 1, o] = q * dt2 / 2.0
            Q[o + 1, o + 1] = q * dt
        else:
            F[o, o] = 1.0
            F[o, o + 1] = dt
            F[o, o + 2] = 0.5 * dt2
            F[o + 1, o + 1] = 1.0
            F[o + 1, o + 2] = dt
            F[o + 2, o + 2] = 1.0
            Q[o, o] = q * dt3 * dt2 / 20.0
            Q[o, o + 1] = q * dt2 * dt2 / 8.0
            Q[o, o + 2] = q * dt3 / 6.0
            Q[o + 1, o + 1] = q * dt3 / 3.0
            Q[o + 1, o + 2] = q * dt2 / 2.0
            Q[o + 2, o + 2] = q * dt
            Q[o + 1, o] = Q[o, o + 1]
            Q[o + 2, o] = Q[o, o + 2]
            Q[o + 2, o + 1] = Q[o + 1, o + 2]


@njit(cache=True)
def _predict(X, P, F, Q, d, Xp, Pp, T):
    """``Xp = F X``, ``Pp = F P F^T + Q`` (``T`` scratch d x d)."""
    for i in range(d):
        s = 0.0
        for k in range(d):
            s += F[i, k] * X[k]
        Xp[i] = s
    for i in range(d):
        for j in range(d):
            s = 0.0
            for k in range(d):
                s += F[i, k] * P[k, j]
            T[i, j] = s
    for i in range(d):
        for j in range(d):
            s = Q[i, j]
            for k in range(d):
                s += T[i, k] * F[j, k]
            Pp[i, j] = s


@njit(cache=True)
def _update(Xp, Pp, zx, zy, r00, r01, r11, m, d, X, P, K0, K1):
    """Kalman update with a plane position ``z`` of covariance ``R``; returns ``nu^T S^-1 nu``."""
    a = Pp[0, 0] + r00
    b = Pp[0, m] + r01
    c = Pp[m, m] + r11
    det = a * c - b * b
    i00 = c / det
    i01 = -b / det
    i11 = a / det
    nx = zx - Xp[0]
    ny = zy - Xp[m]
    d2 = nx * (i00 * nx + i01 * ny) + ny * (i01 * nx + i11 * ny)
    for i in range(d):
        p0 = Pp[i, 0]
        p1 = Pp[i, m]
        K0[i] = p0 * i00 + p1 * i01
        K1[i] = p0 * i01 + p1 * i11
        X[i] = Xp[i] + K0[i] * nx + K1[i] * ny
    for i in range(d):
        for j in range(d):
            P[i, j] = Pp[i, j] - K0[i] * Pp[0, j] - K1[i] * Pp[m, j]
    for i in range(d):
        for j in range(i + 1, d):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v
    return d2


@njit(cache=True)
def _inv_spd(A, d, out, L, M):
    """Inverse of a symmetric positive definite d x d matrix by Cholesky (``L``, ``M`` scratch)."""
    for j in range(d):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if s <= 1e-300:
            s = 1e-12 * abs(A[j, j]) + 1e-300
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, d):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
        for i in range(j):
            L[i, j] = 0.0
    for i in range(d):  # M = L^-1 (lower)
        for j in range(d):
            M[i, j] = 0.0
        M[i, i] = 1.0 / L[i, i]
        for j in range(i):
            s = 0.0
            for k in range(j, i):
                s -= L[i, k] * M[k, j]
            M[i, j] = s / L[i, i]
    for i in range(d):  # A^-1 = M^T M
        for j in range(i, d):
            s = 0.0
            for k in range(j, d):
                s += M[k, i] * M[k, j]
            out[i, j] = s
            out[j, i] = s


@njit(cache=True)
def _track_groups(order, gstart, t, x, y, h, cov, revisit, max_gap, recent, gate, q, sv0, amax, hgate, vrate, amb,
                  out):
    """Nearest-neighbour constant-velocity tracking of each identity group (module docstring, step 1).

    ``order``: row indices sorted by (group, time); group g is ``order[gstart[g]:gstart[g+1]]``.
    Per row: ``revisit`` (shortest interval of two rows of one track), ``max_gap`` (a track silent longer
    ends). A row that fits two confirmed tracks (two rows or more, both updated within ``recent``) whose
    costs differ by less than ``amb`` is an ambiguous encounter of two same-identity aircraft: both tracks
    end there and the row starts a new one, so that no track carries two aircraft (a stale track next to
    a fresh one is a lost track of the same aircraft, not an encounter). Writes the local track id of every
    row to ``out``; returns the number of ids and the rows at which ambiguous encounters were found.
    """
    cap = 16
    X = np.zeros((cap, 4))
    P = np.zeros((cap, 4, 4))
    tl = np.zeros(cap)
    hl = np.zeros(cap)
    ht = np.zeros(cap)
    hd = np.zeros(cap)
    nu = np.zeros(cap, dtype=np.int64)
    sid = np.zeros(cap, dtype=np.int64)
    F = np.zeros((4, 4))
    Q = np.zeros((4, 4))
    T = np.zeros((4, 4))
    Xp = np.zeros(4)
    Pp = np.zeros((4, 4))
    K0 = np.zeros(4)
    K1 = np.zeros(4)
    enc = np.empty(16, dtype=np.int64)
    ne = 0
    nxt = 0
    for g in range(gstart.shape[0] - 1):
        na = 0
        for ii in range(gstart[g], gstart[g + 1]):
            i = order[ii]
            ti = t[i]
            r00 = cov[i, 0]
            r01 = cov[i, 1]
            r11 = cov[i, 2]
            best = -1
            bcost = np.inf
            second = -1
            scost = np.inf
            k = 0
            while k < na:
                dt = ti - tl[k]
                if dt > max_gap[i]:
                    na -= 1
                    if k != na:
                        X[k] = X[na]
                        P[k] = P[na]
                        tl[k] = tl[na]
                        hl[k] = hl[na]
                        ht[k] = ht[na]
                        hd[k] = hd[na]
                        nu[k] = nu[na]
                        sid[k] = sid[na]
                    continue
                if dt < revisit[i]:
                    k += 1
                    continue
                if not np.isnan(h[i]) and not np.isnan(hl[k]):
                    dth = ti - ht[k]
                    if abs(h[i] - (hl[k] + hd[k] * dth)) > hgate + vrate * dth:
                        k += 1
                        continue
                _fq(dt, 2, q, F, Q)
                _predict(X[k], P[k], F, Q, 4, Xp, Pp, T)
                man = 0.25 * amax * dt * dt
                man2 = man * man
                a = Pp[0, 0] + r00 + man2
                b = Pp[0, 2] + r01
                c = Pp[2, 2] + r11 + man2
                det = a * c - b * b
                if det > 0.0:
                    nx = x[i] - Xp[0]
                    ny = y[i] - Xp[2]
                    d2 = (c * nx * nx - 2.0 * b * nx * ny + a * ny * ny) / det
                    if d2 <= gate:
                        cost = d2 + math.log(det)
                        if cost < bcost:
                            if best >= 0 and nu[best] >= 2 and ti - tl[best] <= recent[i]:
                                second = best
                                scost = bcost
                            bcost = cost
                            best = k
                        elif nu[k] >= 2 and dt <= recent[i] and cost < scost:
                            second = k
                            scost = cost
                k += 1
            if best >= 0 and second >= 0 and nu[best] >= 2 and ti - tl[best] <= recent[i] and scost - bcost < amb:
                # ambiguous encounter: end both tracks (the higher index first), start afresh
                if ne == enc.shape[0]:
                    enc = np.concatenate((enc, np.empty(ne, dtype=np.int64)))
                enc[ne] = i
                ne += 1
                for kk in (max(best, second), min(best, second)):
                    na -= 1
                    if kk != na:
                        X[kk] = X[na]
                        P[kk] = P[na]
                        tl[kk] = tl[na]
                        hl[kk] = hl[na]
                        ht[kk] = ht[na]
                        hd[kk] = hd[na]
                        nu[kk] = nu[na]
                        sid[kk] = sid[na]
                best = -1
            if best >= 0:
                k = best
                dt = ti - tl[k]
                _fq(dt, 2, q, F, Q)
                _predict(X[k], P[k], F, Q, 4, Xp, Pp, T)
                _update(Xp, Pp, x[i], y[i], r00, r01, r11, 2, 4, X[k], P[k], K0, K1)
                if not np.isnan(h[i]):
                    if not np.isnan(hl[k]) and ti - ht[k] > 0.5:
                        rate = (h[i] - hl[k]) / (ti - ht[k])
                        hd[k] = 0.5 * hd[k] + 0.5 * rate
                    hl[k] = h[i]
                    ht[k] = ti
                tl[k] = ti
                nu[k] += 1
                out[i] = sid[k]
            else:
                if na == cap:
                    cap2 = 2 * cap
                    X2 = np.zeros((cap2, 4))
                    P2 = np.zeros((cap2, 4, 4))
                    X2[:cap] = X
                    P2[:cap] = P
                    X, P = X2, P2
                    tl = np.concatenate((tl, np.zeros(cap)))
                    hl = np.concatenate((hl, np.zeros(cap)))
                    ht = np.concatenate((ht, np.zeros(cap)))
                    hd = np.concatenate((hd, np.zeros(cap)))
                    nu = np.concatenate((nu, np.zeros(cap, dtype=np.int64)))
                    sid = np.concatenate((sid, np.zeros(cap, dtype=np.int64)))
                    cap = cap2
                k = na
                X[k, 0] = x[i]
                X[k, 1] = 0.0
                X[k, 2] = y[i]
                X[k, 3] = 0.0
                for a_ in range(4):
                    for b_ in range(4):
                        P[k, a_, b_] = 0.0
                P[k, 0, 0] = r00
                P[k, 0, 2] = r01
                P[k, 2, 0] = r01
                P[k, 2, 2] = r11
                P[k, 1, 1] = sv0 * sv0
                P[k, 3, 3] = sv0 * sv0
                tl[k] = ti
                hl[k] = h[i]
                ht[k] = ti
                hd[k] = 0.0
                nu[k] = 1
                sid[k] = nxt
                out[i] = nxt
                nxt += 1
                na += 1
    return nxt, enc[:ne]


@njit(cache=True)
def _smooth_strands(sptr, t, x, y, cov, m, q, sv0, sa0, ox, oy, ovx, ovy, op, ov):
    """Rauch-Tung-Striebel smoothing of every strand (rows ``sptr[s]:sptr[s+1]``, sorted by time).

    Forward Kalman filter on the white-noise model of order ``m`` (:func:`_fq`) from a diffuse start
    (position sigma 1e5 m, velocity ``sv0``, acceleration ``sa0``), then
    ``C_k = P_k|k F^T P_k+1|k^-1``, ``x_k|n = x_k|k + C_k (x_k+1|n - x_k+1|k)``,
    ``P_k|n = P_k|k + C_k (P_k+1|n - P_k+1|k) C_k^T``. Writes smoothed position, velocity and their
    covariances ``[xx, xy, yy]`` per row.
    """
    d = 2 * m
    S = sptr.shape[0] - 1
    maxn = 1
    for s in range(S):
        if sptr[s + 1] - sptr[s] > maxn:
            maxn = sptr[s + 1] - sptr[s]
    Xf = np.zeros((maxn, d))
    Pf = np.zeros((maxn, d, d))
    Xr = np.zeros((maxn, d))
    Pr = np.zeros((maxn, d, d))
    F = np.zeros((d, d))
    Q = np.zeros((d, d))
    T = np.zeros((d, d))
    Pinv = np.zeros((d, d))
    L = np.zeros((d, d))
    M = np.zeros((d, d))
    C = np.zeros((d, d))
    D = np.zeros((d, d))
    Xs = np.zeros(d)
    Ps = np.zeros((d, d))
    Xn = np.zeros(d)
    Pn = np.zeros((d, d))
    K0 = np.zeros(d)
    K1 = np.zeros(d)
    dx = np.zeros(d)
    for s in range(S):
        lo = sptr[s]
        n = sptr[s + 1] - lo
        if n <= 0:
            continue
        for i in range(d):
            Xr[0, i] = 0.0
            for j in range(d):
                Pr[0, i, j] = 0.0
        Xr[0, 0] = x[lo]
        Xr[0, m] = y[lo]
        Pr[0, 0, 0] = 1e10
        Pr[0, m, m] = 1e10
        Pr[0, 1, 1] = sv0 * sv0
        Pr[0, m + 1, m + 1] = sv0 * sv0
        if m == 3:
            Pr[0, 2, 2] = sa0 * sa0
            Pr[0, 5, 5] = sa0 * sa0
        for k in range(n):
            j = lo + k
            if k > 0:
                _fq(t[j] - t[j - 1], m, q, F, Q)
                _predict(Xf[k - 1], Pf[k - 1], F, Q, d, Xr[k], Pr[k], T)
            _update(Xr[k], Pr[k], x[j], y[j], cov[j, 0], cov[j, 1], cov[j, 2], m, d, Xf[k], Pf[k], K0, K1)
        for i in range(d):
            Xs[i] = Xf[n - 1, i]
            for jj in range(d):
                Ps[i, jj] = Pf[n - 1, i, jj]
        for k in range(n - 1, -1, -1):
            if k < n - 1:
                _fq(t[lo + k + 1] - t[lo + k], m, q, F, Q)
                _inv_spd(Pr[k + 1], d, Pinv, L, M)
                for i in range(d):  # T = Pf_k F^T
                    for jj in range(d):
                        acc = 0.0
                        for kk in range(d):
                            acc += Pf[k, i, kk] * F[jj, kk]
                        T[i, jj] = acc
                for i in range(d):  # C = T Pinv
                    for jj in range(d):
                        acc = 0.0
                        for kk in range(d):
                            acc += T[i, kk] * Pinv[kk, jj]
                        C[i, jj] = acc
                for i in range(d):
                    dx[i] = Xs[i] - Xr[k + 1, i]
                for i in range(d):
                    acc = Xf[k, i]
                    for kk in range(d):
                        acc += C[i, kk] * dx[kk]
                    Xn[i] = acc
                for i in range(d):  # D = C (Ps - Pr)
                    for jj in range(d):
                        acc = 0.0
                        for kk in range(d):
                            acc += C[i, kk] * (Ps[kk, jj] - Pr[k + 1, kk, jj])
                        D[i, jj] = acc
                for i in range(d):
                    for jj in range(d):
                        acc = Pf[k, i, jj]
                        for kk in range(d):
                            acc += D[i, kk] * C[jj, kk]
                        Pn[i, jj] = acc
                for i in range(d):
                    Xs[i] = Xn[i]
                    for jj in range(d):
                        Ps[i, jj] = 0.5 * (Pn[i, jj] + Pn[jj, i])
            j = lo + k
            ox[j] = Xs[0]
            oy[j] = Xs[m]
            ovx[j] = Xs[1]
            ovy[j] = Xs[m + 1]
            op[j, 0] = Ps[0, 0]
            op[j, 1] = Ps[0, m]
            op[j, 2] = Ps[m, m]
            ov[j, 0] = Ps[1, 1]
            ov[j, 1] = Ps[1, m + 1]
            ov[j, 2] = Ps[m + 1, m + 1]


# --------------------------------------------------------------------------------------------
# numba kernels: trajectories, gates
# --------------------------------------------------------------------------------------------


@njit(cache=True)
def _search(a, v, lo, hi):
    """First index ``i`` in ``[lo, hi)`` with ``a[i] >= v`` (``hi`` if none); ``a`` sorted there."""
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def _height_near(j, lo, hi, sh):
    if not np.isnan(sh[j]):
        return sh[j]
    for k in range(1, 8):
        if j - k >= lo and not np.isnan(sh[j - k]):
            return sh[j - k]
        if j + k < hi and not np.isnan(sh[j + k]):
            return sh[j + k]
    return np.nan


@njit(cache=True)
def _eval_traj(s, tq, sptr, st, ox, oy, ovx, ovy, op, ov, sh, ext, qi, amax, res):
    """Trajectory of strand ``s`` at time ``tq`` into ``res`` = [x, y, vx, vy, Pxx, Pxy, Pyy, h].

    Between two smoothed states (gap <= 2 ext): cubic Hermite on positions and velocities, linear
    covariance plus ``qi tau^3 / 3`` (``tau`` = time to the nearer state); beyond the ends (<= ext) or
    next to a long gap: constant-velocity extrapolation ``x + v dt``, ``P + dt^2 P_v + qi |dt|^3 / 3``
    plus the manoeuvre term ``(amax dt^2 / 4)^2 I``.
    Returns False where the strand does not cover ``tq``.
    """
    lo = sptr[s]
    hi = sptr[s + 1]
    if hi <= lo:
        return False
    if tq < st[lo] - ext or tq > st[hi - 1] + ext:
        return False
    k = _search(st, tq, lo, hi)
    j = -1
    if k == lo:
        j = lo
    elif k == hi:
        j = hi - 1
    else:
        j0 = k - 1
        j1 = k
        dd = st[j1] - st[j0]
        if dd > 2.0 * ext:
            j = j0 if tq - st[j0] <= st[j1] - tq else j1
            if abs(tq - st[j]) > ext:
                return False
        elif dd <= 0.0:
            j = j1
        else:
            u = (tq - st[j0]) / dd
            u2 = u * u
            u3 = u2 * u
            h00 = 2.0 * u3 - 3.0 * u2 + 1.0
            h10 = u3 - 2.0 * u2 + u
            h01 = -2.0 * u3 + 3.0 * u2
            h11 = u3 - u2
            res[0] = h00 * ox[j0] + h10 * dd * ovx[j0] + h01 * ox[j1] + h11 * dd * ovx[j1]
            res[1] = h00 * oy[j0] + h10 * dd * ovy[j0] + h01 * oy[j1] + h11 * dd * ovy[j1]
            res[2] = (1.0 - u) * ovx[j0] + u * ovx[j1]
            res[3] = (1.0 - u) * ovy[j0] + u * ovy[j1]
            tau = min(u, 1.0 - u) * dd
            e = qi * tau * tau * tau / 3.0
            res[4] = (1.0 - u) * op[j0, 0] + u * op[j1, 0] + e
            res[5] = (1.0 - u) * op[j0, 1] + u * op[j1, 1]
            res[6] = (1.0 - u) * op[j0, 2] + u * op[j1, 2] + e
            h0 = _height_near(j0, lo, hi, sh)
            h1 = _height_near(j1, lo, hi, sh)
            if np.isnan(h0):
                res[7] = h1
            elif np.isnan(h1):
                res[7] = h0
            else:
                res[7] = (1.0 - u) * h0 + u * h1
            return True
    dt = tq - st[j]
    res[0] = ox[j] + ovx[j] * dt
    res[1] = oy[j] + ovy[j] * dt
    res[2] = ovx[j]
    res[3] = ovy[j]
    man = 0.25 * amax * dt * dt
    e = qi * abs(dt) ** 3 / 3.0 + man * man
    res[4] = op[j, 0] + dt * dt * ov[j, 0] + e
    res[5] = op[j, 1] + dt * dt * ov[j, 1]
    res[6] = op[j, 2] + dt * dt * ov[j, 2] + e
    res[7] = _height_near(j, lo, hi, sh)
    return True


@njit(cache=True)
def _bias_at(kind, sx, sy, sig_r, sig_a, sig_p, px, py, out):
    """Plane covariance ``[xx, xy, yy]`` of a sensor's position-bias tolerance at ``(px, py)``.

    Radar: ``sig_r^2 e e^T + (g sig_a)^2 c c^T`` (``e`` radial unit vector from the site, ``c`` its normal,
    ``g`` ground distance); WAM: ``sig_p^2 I``; ADS-B: 0.
    """
    if kind <= 2:
        dx = px - sx
        dy = py - sy
        g = math.sqrt(dx * dx + dy * dy)
        if g < 1.0:
            g = 1.0
        ex = dx / g
        ey = dy / g
        sr2 = sig_r * sig_r
        sc2 = (g * sig_a) * (g * sig_a)
        out[0] = sr2 * ex * ex + sc2 * ey * ey
        out[1] = (sr2 - sc2) * ex * ey
        out[2] = sr2 * ey * ey + sc2 * ex * ex
    elif kind == 4:
        out[0] = sig_p * sig_p
        out[1] = 0.0
        out[2] = sig_p * sig_p
    else:
        out[0] = 0.0
        out[1] = 0.0
        out[2] = 0.0


@njit(cache=True)
def _row_test(j, a, b, sptr, st, rx, ry, rcov, rh, s_ch, ch_kind, ch_sx, ch_sy, ch_sr, ch_sa, ch_sp, ch_st,
              ox, oy, ovx, ovy, op, ov, ext, qi, amax, g2, hgate, res, ba, bb):
    """Row ``j`` of strand ``a`` against the trajectory of strand ``b``: -1 not covered, else
    ``d^2 = d^T S^-1 d`` with ``S = R_j + P_b(t_j) + B_a + B_b + (s_ta^2 + s_tb^2) v v^T``, or ``+inf`` when
    both heights are known and differ by more than ``hgate``."""
    if not _eval_traj(b, st[j], sptr, st, ox, oy, ovx, ovy, op, ov, rh, ext, qi, amax, res):
        return -1.0
    ca = s_ch[a]
    cb = s_ch[b]
    st2 = ch_st[ca] * ch_st[ca] + ch_st[cb] * ch_st[cb]
    _bias_at(ch_kind[ca], ch_sx[ca], ch_sy[ca], ch_sr[ca], ch_sa[ca], ch_sp[ca], rx[j], ry[j], ba)
    _bias_at(ch_kind[cb], ch_sx[cb], ch_sy[cb], ch_sr[cb], ch_sa[cb], ch_sp[cb], res[0], res[1], bb)
    vx = res[2]
    vy = res[3]
    s00 = rcov[j, 0] + res[4] + ba[0] + bb[0] + st2 * vx * vx
    s01 = rcov[j, 1] + res[5] + ba[1] + bb[1] + st2 * vx * vy
    s11 = rcov[j, 2] + res[6] + ba[2] + bb[2] + st2 * vy * vy
    det = s00 * s11 - s01 * s01
    if det <= 0.0:
        return -1.0
    if not np.isnan(rh[j]) and not np.isnan(res[7]) and abs(rh[j] - res[7]) > hgate:
        return np.inf
    dx = rx[j] - res[0]
    dy = ry[j] - res[1]
    return (s11 * dx * dx - 2.0 * s01 * dx * dy + s00 * dy * dy) / det


@njit(cache=True)
def _overlap_rows(a, b, sptr, st, ext):
    """Rows ``[i0, i1)`` of strand ``a`` within the span of strand ``b`` widened by ``ext``."""
    lo = sptr[a]
    hi = sptr[a + 1]
    i0 = _search(st, st[sptr[b]] - ext, lo, hi)
    i1 = _search(st, st[sptr[b + 1] - 1] + ext + 1e-9, lo, hi)
    return i0, i1


@njit(cache=True)
def _pair_tests(pa, pb, sptr, st, rx, ry, rcov, rh, s_ch, ch_kind, ch_sx, ch_sy, ch_sr, ch_sa, ch_sp, ch_st,
                ox, oy, ovx, ovy, op, ov, ext, qi, amax, g2, hgate, max_points, out_n, out_in, out_score):
    """Rows of strand ``pa[p]`` against the trajectory of strand ``pb[p]`` (module docstring, step 2).

    For each pair: ``out_n`` rows compared (at most ``max_points``, evenly spread over the overlap),
    ``out_in`` inside the gate (:func:`_row_test` ``<= g2``), ``out_score`` = sum of ``min(d^2, g2)``
    (``g2`` for a row outside).
    """
    res = np.zeros(8)
    ba = np.zeros(3)
    bb = np.zeros(3)
    for p in range(pa.shape[0]):
        a = pa[p]
        b = pb[p]
        out_n[p] = 0
        out_in[p] = 0
        out_score[p] = 0.0
        i0, i1 = _overlap_rows(a, b, sptr, st, ext)
        m = i1 - i0
        if m <= 0:
            continue
        stride = (m + max_points - 1) // max_points
        n = 0
        nin = 0
        sc = 0.0
        for j in range(i0, i1, stride):
            d2 = _row_test(j, a, b, sptr, st, rx, ry, rcov, rh, s_ch, ch_kind, ch_sx, ch_sy, ch_sr, ch_sa, ch_sp,
                           ch_st, ox, oy, ovx, ovy, op, ov, ext, qi, amax, g2, hgate, res, ba, bb)
            if d2 < 0.0:
                continue
            n += 1
            if d2 <= g2:
                nin += 1
                sc += d2
            else:
                sc += g2
        out_n[p] = n
        out_in[p] = nin
        out_score[p] = sc


@njit(cache=True)
def _pair_profiles(pa, pb, sptr, st, rx, ry, rcov, rh, s_ch, ch_kind, ch_sx, ch_sy, ch_sr, ch_sa, ch_sp, ch_st,
                   ox, oy, ovx, ovy, op, ov, ext, qi, amax, g2, hgate):
    """Every overlapping row of strand ``pa[p]`` against strand ``pb[p]``: ``(ptr (P+1,), row (N,), flag (N,))``
    with flag 1 inside the gate, 0 outside, -1 not covered; pair p's rows are ``ptr[p]:ptr[p+1]``."""
    P = pa.shape[0]
    ptr = np.zeros(P + 1, dtype=np.int64)
    for p in range(P):
        i0, i1 = _overlap_rows(pa[p], pb[p], sptr, st, ext)
        ptr[p + 1] = ptr[p] + max(i1 - i0, 0)
    row = np.empty(ptr[P], dtype=np.int64)
    flag = np.empty(ptr[P], dtype=np.int8)
    res = np.zeros(8)
    ba = np.zeros(3)
    bb = np.zeros(3)
    for p in range(P):
        i0, i1 = _overlap_rows(pa[p], pb[p], sptr, st, ext)
        k = ptr[p]
        for j in range(i0, i1):
            d2 = _row_test(j, pa[p], pb[p], sptr, st, rx, ry, rcov, rh, s_ch, ch_kind, ch_sx, ch_sy, ch_sr, ch_sa,
                           ch_sp, ch_st, ox, oy, ovx, ovy, op, ov, ext, qi, amax, g2, hgate, res, ba, bb)
            row[k] = j
            flag[k] = -1 if d2 < 0.0 else (1 if d2 <= g2 else 0)
            k += 1
    return ptr, row, flag


@njit(cache=True)
def _grid_join(okey, ostr, ekey, estr):
    """Sort-merge join of two (key, strand) lists sorted by key: all ``(a, b)``, ``a < b``, sharing a key."""
    cap = max(16, 2 * okey.shape[0])
    oa = np.empty(cap, dtype=np.int64)
    ob = np.empty(cap, dtype=np.int64)
    n = 0
    i = 0
    j = 0
    no = okey.shape[0]
    ne = ekey.shape[0]
    while i < no and j < ne:
        if okey[i] < ekey[j]:
            i += 1
        elif okey[i] > ekey[j]:
            j += 1
        else:
            k = okey[i]
            i2 = i
            while i2 < no and okey[i2] == k:
                i2 += 1
            j2 = j
            while j2 < ne and ekey[j2] == k:
                j2 += 1
            for u in range(i, i2):
                for v in range(j, j2):
                    sa = ostr[u]
                    sb = estr[v]
                    if sa < sb:
                        if n == cap:
                            cap *= 2
                            oa2 = np.empty(cap, dtype=np.int64)
                            ob2 = np.empty(cap, dtype=np.int64)
                            oa2[:n] = oa[:n]
                            ob2[:n] = ob[:n]
                            oa, ob = oa2, ob2
                        oa[n] = sa
                        ob[n] = sb
                        n += 1
            i = i2
            j = j2
    return oa[:n], ob[:n]


@njit(cache=True)
def _ground_arc(r, hs, rho, h):
    """Ground arc from a site at height ``hs`` to a target at slant range ``r`` and height ``h`` on a sphere
    of radius ``rho``: ``rho * 2 asin(sqrt((r^2 - (h - hs)^2) / (4 (rho + hs)(rho + h))))``; nan if impossible."""
    num = r * r - (h - hs) * (h - hs)
    if num < 0.0:
        return np.nan
    v = num / (4.0 * (rho + hs) * (rho + h))
    if v > 1.0:
        return np.nan
    return rho * 2.0 * math.asin(math.sqrt(v))


@njit(cache=True)
def _strand_code_at(s, tq, sptr, st, s_code, scode, window):
    """Mode 3/A code of strand ``s`` near ``tq``: -1 unknown; the strand's code or its nearest coded row."""
    lo = sptr[s]
    hi = sptr[s + 1]
    if st[lo] - window > tq or st[hi - 1] + window < tq:
        return -1
    if s_code[s] >= 0:
        return s_code[s]
    if s_code[s] == -1:
        return -1
    k = _search(st, tq, lo, hi)
    for off in range(0, 64):
        for j in (k - 1 - off, k + off):
            if lo <= j < hi and scode[j] >= 0 and abs(st[j] - tq) <= window:
                return scode[j]
    return -1


@njit(cache=True)
def _cluster_code_ok(c, tq, code, cptr, cstr, sptr, st, s_code, scode, window):
    """True when some strand of cluster ``c`` squawks ``code`` near ``tq``, or none has a code there."""
    seen = False
    for kk in range(cptr[c], cptr[c + 1]):
        v = _strand_code_at(cstr[kk], tq, sptr, st, s_code, scode, window)
        if v >= 0:
            seen = True
            if v == code:
                return True
    return not seen


@njit(cache=True)
def _gate_rows(q_t, q_x, q_y, q_h, q_cov, q_ux, q_uy, q_rng, q_hnom, q_ch, q_addr, q_code, q_needs, q_slo, q_shi,
               ckey, ccl, cptr, cstr, c_addr, sptr, st, s_code, scode, sh, s_ch, ch_kind, ch_sx, ch_sy, ch_alt,
               ch_rho, ch_sr, ch_sa, ch_sp, ch_st, ox, oy, ovx, ovy, op, ov, t_origin, bucket, gx0, gy0, cell, nx,
               ny, nb, ext, qi, amax, g2, hgate, margin, code_window, out_n, out_best, out_d1, out_d2):
    """Plot-level gate of single rows against the aircraft nearby (module docstring, step 3).

    Candidates: clusters sharing a (time bucket, grid cell) key with the row's search box (the radial
    segment of heights ``[0, max_height]`` for a row without height, widened by ``margin``). The
    trajectory is the cluster's first strand (by source priority) covering the row's time. A row
    without height is moved along its radial direction by the ground-arc change to the candidate's
    height, with the height's uncertainty (``hgate / 2``) added radially. Outputs per row: gates
    passed, best cluster, best and second-best ``d^2``. A row with an ICAO address is only compared
    with aircraft of that address.
    """
    res = np.zeros(8)
    ba = np.zeros(3)
    bb = np.zeros(3)
    cand = np.empty(512, dtype=np.int64)
    nq = q_t.shape[0]
    for i in range(nq):
        out_n[i] = 0
        out_best[i] = -1
        out_d1[i] = np.inf
        out_d2[i] = np.inf
        tb = (q_t[i] - t_origin) / bucket
        b0 = int(math.floor(tb))
        b1 = b0 - 1 if tb - b0 < 0.5 else b0 + 1
        xa = q_x[i]
        ya = q_y[i]
        xb = xa
        yb = ya
        if q_needs[i]:
            xa = q_x[i] + q_ux[i] * q_slo[i]
            ya = q_y[i] + q_uy[i] * q_slo[i]
            xb = q_x[i] + q_ux[i] * q_shi[i]
            yb = q_y[i] + q_uy[i] * q_shi[i]
        ix0 = int(math.floor((min(xa, xb) - margin - gx0) / cell))
        ix1 = int(math.floor((max(xa, xb) + margin - gx0) / cell))
        iy0 = int(math.floor((min(ya, yb) - margin - gy0) / cell))
        iy1 = int(math.floor((max(ya, yb) + margin - gy0) / cell))
        ix0 = max(ix0, 0)
        iy0 = max(iy0, 0)
        ix1 = min(ix1, nx - 1)
        iy1 = min(iy1, ny - 1)
        nc = 0
        for bk in (b0, b1):
            if bk < 0 or bk >= nb:
                continue
            for ix in range(ix0, ix1 + 1):
                for iy in range(iy0, iy1 + 1):
                    key = (bk * nx + ix) * ny + iy
                    lo = _search(ckey, key, 0, ckey.shape[0])
                    while lo < ckey.shape[0] and ckey[lo] == key:
                        c = ccl[lo]
                        dup = False
                        for u in range(nc):
                            if cand[u] == c:
                                dup = True
                                break
                        if not dup and nc < cand.shape[0]:
                            cand[nc] = c
                            nc += 1
                        lo += 1
        chq = q_ch[i]
        kq = ch_kind[chq]
        for u in range(nc):
            c = cand[u]
            if q_addr[i] >= 0 and q_addr[i] != c_addr[c]:
                continue
            ref = -1
            for kk in range(cptr[c], cptr[c + 1]):
                s = cstr[kk]
                if st[sptr[s]] - ext <= q_t[i] <= st[sptr[s + 1] - 1] + ext:
                    ref = s
                    break
            if ref < 0:
                continue
            if q_code[i] >= 0 and not _cluster_code_ok(c, q_t[i], q_code[i], cptr, cstr, sptr, st, s_code, scode,
                                                       code_window):
                continue
            if not _eval_traj(ref, q_t[i], sptr, st, ox, oy, ovx, ovy, op, ov, sh, ext, qi, amax, res):
                continue
            zx = q_x[i]
            zy = q_y[i]
            er2 = 0.0
            if q_needs[i]:
                hc = res[7]
                if np.isnan(hc):
                    for kk in range(cptr[c], cptr[c + 1]):
                        s2 = cstr[kk]
                        lo2 = sptr[s2]
                        hi2 = sptr[s2 + 1]
                        if st[lo2] - ext <= q_t[i] <= st[hi2 - 1] + ext:
                            j2 = min(max(_search(st, q_t[i], lo2, hi2), lo2), hi2 - 1)
                            hc = _height_near(j2, lo2, hi2, sh)
                            if not np.isnan(hc):
                                break
                if np.isnan(hc):
                    continue
                hs = ch_alt[chq]
                rho = ch_rho[chq]
                a0 = _ground_arc(q_rng[i], hs, rho, q_hnom[i])
                a1 = _ground_arc(q_rng[i], hs, rho, hc)
                if np.isnan(a0) or np.isnan(a1):
                    continue
                zx += q_ux[i] * (a1 - a0)
                zy += q_uy[i] * (a1 - a0)
                ap = _ground_arc(q_rng[i], hs, rho, hc + 10.0)
                am = _ground_arc(q_rng[i], hs, rho, hc - 10.0)
                if not (np.isnan(ap) or np.isnan(am)):
                    dsdh = (ap - am) / 20.0
                    er2 = (dsdh * 0.5 * hgate) ** 2
                else:
                    er2 = (0.5 * hgate) ** 2
            elif not np.isnan(q_h[i]) and not np.isnan(res[7]) and abs(q_h[i] - res[7]) > hgate:
                continue
            cr = s_ch[ref]
            _bias_at(kq, ch_sx[chq], ch_sy[chq], ch_sr[chq], ch_sa[chq], ch_sp[chq], zx, zy, ba)
            _bias_at(ch_kind[cr], ch_sx[cr], ch_sy[cr], ch_sr[cr], ch_sa[cr], ch_sp[cr], res[0], res[1], bb)
            st2 = ch_st[chq] * ch_st[chq] + ch_st[cr] * ch_st[cr]
            vx = res[2]
            vy = res[3]
            ux = q_ux[i]
            uy = q_uy[i]
            s00 = q_cov[i, 0] + er2 * ux * ux + res[4] + ba[0] + bb[0] + st2 * vx * vx
            s01 = q_cov[i, 1] + er2 * ux * uy + res[5] + ba[1] + bb[1] + st2 * vx * vy
            s11 = q_cov[i, 2] + er2 * uy * uy + res[6] + ba[2] + bb[2] + st2 * vy * vy
            det = s00 * s11 - s01 * s01
            if det <= 0.0:
                continue
            dx = zx - res[0]
            dy = zy - res[1]
            d2 = (s11 * dx * dx - 2.0 * s01 * dx * dy + s00 * dy * dy) / det
            if d2 <= g2:
                out_n[i] += 1
                if d2 < out_d1[i]:
                    out_d2[i] = out_d1[i]
                    out_d1[i] = d2
                    out_best[i] = c
                elif d2 < out_d2[i]:
                    out_d2[i] = d2


@njit(cache=True)
def _eval_many(strands, times, sptr, st, ox, oy, ovx, ovy, op, ov, sh, ext, qi, amax):
    """:func:`_eval_traj` over arrays (n,): returns ``(ok (n,), res (n, 8))``."""
    n = strands.shape[0]
    ok = np.zeros(n, dtype=np.bool_)
    res = np.full((n, 8), np.nan)
    buf = np.zeros(8)
    for i in range(n):
        if _eval_traj(strands[i], times[i], sptr, st, ox, oy, ovx, ovy, op, ov, sh, ext, qi, amax, buf):
            ok[i] = True
            res[i] = buf
    return ok, res


@njit(cache=True)
def _strand_has_code(s, code, t0, t1, sptr, st, s_code, scode):
    """Whether strand ``s`` has no code information in ``[t0, t1]`` or squawks ``code`` there."""
    if s_code[s] >= 0:
        return s_code[s] == code
    if s_code[s] == -1:
        return True
    lo = sptr[s]
    hi = sptr[s + 1]
    i0 = _search(st, t0, lo, hi)
    seen = False
    for j in range(i0, hi):
        if st[j] > t1:
            break
        if scode[j] >= 0:
            seen = True
            if scode[j] == code:
                return True
    return not seen


@njit(cache=True)
def _pair_identity(pa, pb, s_addr, s_code, s_lab, s_t0, s_t1, sptr, st, scode, margin):
    """Identity class of each strand pair: -1 incompatible/skip, 0 same address, 1 address vs no address
    (code compatible), 2 equal codes, 3 kinematic only (a side without code)."""
    n = pa.shape[0]
    out = np.empty(n, dtype=np.int64)
    for p in range(n):
        a = pa[p]
        b = pb[p]
        if s_lab[a] >= 0 and s_lab[b] >= 0:
            out[p] = -1
            continue
        if s_addr[a] >= 0 and s_addr[b] >= 0:
            out[p] = 0 if s_addr[a] == s_addr[b] else -1
            continue
        t0 = max(s_t0[a], s_t0[b]) - margin
        t1 = min(s_t1[a], s_t1[b]) + margin
        if s_addr[a] >= 0 or s_addr[b] >= 0:
            w = a if s_addr[a] >= 0 else b
            o = b if w == a else a
            if s_code[o] >= 0 and not _strand_has_code(w, s_code[o], t0, t1, sptr, st, s_code, scode):
                out[p] = -1
            elif s_code[o] == -2:
                out[p] = -1 if s_lab[o] < 0 else 1
            else:
                out[p] = 1
            continue
        ca = s_code[a]
        cb = s_code[b]
        if ca >= 0 and cb >= 0:
            out[p] = 2 if ca == cb else -1
        elif ca == -1 or cb == -1:
            out[p] = 3
        else:
            # a labelled strand with several codes against a code strand
            w = a if ca == -2 else b
            o = b if w == a else a
            if s_code[o] >= 0 and not _strand_has_code(w, s_code[o], t0, t1, sptr, st, s_code, scode):
                out[p] = -1
            else:
                out[p] = 2
    return out


# --------------------------------------------------------------------------------------------
# strands (local tracks) and their trajectories
# --------------------------------------------------------------------------------------------


@dataclass
class _Strands:
    """Local tracks. Per strand (S,): channel, kind, first/last time, rows, address, code (>= 0 one code,
    -1 none, -2 several), input label. Rows in strand order (N,): global row, time, measured position,
    noise, height, code; smoothed position/velocity and their covariances."""

    srow: np.ndarray
    sptr: np.ndarray
    ch: np.ndarray
    kind: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    n: np.ndarray
    addr: np.ndarray
    code: np.ndarray
    lab: np.ndarray
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    cov: np.ndarray
    h: np.ndarray
    rcode: np.ndarray
    ox: np.ndarray
    oy: np.ndarray
    ovx: np.ndarray
    ovy: np.ndarray
    op: np.ndarray
    ov: np.ndarray

    @property
    def size(self) -> int:
        return int(self.ch.shape[0])


def _channel_arrays(rows: _Rows) -> dict[str, np.ndarray]:
    chs = rows.channels
    return {
        "kind": np.array([c.kind for c in chs], dtype=np.int64),
        "sx": np.array([c.site_x if c.kind <= KIND_MODES else 0.0 for c in chs]),
        "sy": np.array([c.site_y if c.kind <= KIND_MODES else 0.0 for c in chs]),
        "alt": np.array([c.site_alt if c.kind <= KIND_MODES else 0.0 for c in chs]),
        "rho": np.array([c.rho if c.kind <= KIND_MODES else geodesy.WGS84_A for c in chs]),
        "sr": np.array([c.sig_r for c in chs]),
        "sa": np.array([c.sig_a for c in chs]),
        "sp": np.array([c.sig_p for c in chs]),
        "st": np.array([c.sig_t for c in chs]),
        "rev": np.array([c.revisit for c in chs]),
        "period": np.array([c.period for c in chs]),
    }


def _track_ids(rows: _Rows, free: np.ndarray, options: AssociationOptions,
               cha: dict) -> tuple[np.ndarray, np.ndarray]:
    """Local track id of every row (-1: none): the tracker's ids for the unlabelled secondary rows
    (single-row tracks dropped, their rows are gated one by one later; encounters cut out,
    :func:`_cut_at_encounters`), then one id per (label, channel) for the labelled rows. Returns the ids
    and the mask of the encounter rows."""
    n = rows.n
    secondary = rows.ok & ~rows.needs_h & (rows.kind != KIND_PSR)
    idx = np.flatnonzero(free & secondary)
    ident = np.where(rows.addr >= 0, rows.addr,
                     np.where(rows.code >= 0, (1 << 24) + rows.code, (1 << 24) + 4096))
    gkey = rows.ch * (1 << 25) + ident
    order = idx[np.lexsort((rows.t[idx], gkey[idx]))]
    gs = gkey[order]
    gstart = np.flatnonzero(np.r_[True, gs[1:] != gs[:-1]]) if order.size else np.zeros(0, dtype=np.int64)
    gstart = np.r_[gstart, order.size].astype(np.int64)
    revisit = cha["rev"][rows.ch]
    max_gap = np.maximum(3.5 * cha["period"][rows.ch], options.max_extrapolation_s)
    recent = np.maximum(1.5 * cha["period"][rows.ch], 3.0)
    sid = np.full(n, -1, dtype=np.int64)
    n_local = 0
    enc = np.zeros(0, dtype=np.int64)
    if order.size:
        n_local, enc = _track_groups(order.astype(np.int64), gstart, rows.t, rows.x, rows.y, rows.h, rows.cov, revisit,
                                     max_gap, recent, options.track_gate, options.track_process_noise,
                                     options.max_speed_mps / 2.5, options.max_acceleration_mps2, options.height_gate_m,
                                     options.vertical_rate_mps, options.track_ambiguity_margin, sid)
    zone = np.zeros(n, dtype=bool)
    if enc.size:
        n_local, zone = _cut_at_encounters(rows, sid, enc, n_local, cha, options)
    counts = np.bincount(sid[sid >= 0], minlength=n_local)
    if counts.size:  # single-row local tracks carry no kinematics: released
        sid[(sid >= 0) & (counts[np.maximum(sid, 0)] == 1)] = -1
    lab_rows = np.flatnonzero((rows.lab >= 0) & secondary)
    if lab_rows.size:
        lk = rows.lab[lab_rows] * len(rows.channels) + rows.ch[lab_rows]
        _, linv = np.unique(lk, return_inverse=True)
        sid[lab_rows] = n_local + linv
    return sid, zone


ENCOUNTER_RADIUS_M = 3000.0
"""Distance from an ambiguous encounter within which every same-code local track is cut (:func:`_cut_at_encounters`)."""


def _cut_at_encounters(rows: _Rows, sid: np.ndarray, enc: np.ndarray, n_local: int, cha: dict,
                       options: AssociationOptions) -> tuple[int, np.ndarray]:
    """Take encounters out of every same-code local track (module docstring, step 1).

    An encounter found by one sensor's tracker at row ``e`` (two same-code aircraft too close to tell
    apart) marks the local tracks of that code, in every sensor, with a row within half a scan (at least
    3 s) of ``t_e``, within ``ENCOUNTER_RADIUS_M`` of its position and ``height_gate_m`` of its height.
    Their rows within the longest rotation period of any encounter time form the encounter zone: they
    leave the tracks (``sid = -1``) and are reported ``ambiguous``; the rows before and after each zone
    become separate tracks, so that nothing bridges two aircraft. Address groups are never cut (an
    address names one aircraft). In place on ``sid``; returns the new number of ids and the zone mask.
    """
    zone = np.zeros(rows.n, dtype=bool)
    code_rows = np.flatnonzero((sid >= 0) & (rows.addr < 0) & (rows.code >= 0))
    if code_rows.size == 0:
        return n_local, zone
    order = code_rows[np.lexsort((rows.t[code_rows], rows.code[code_rows]))]
    t_ref = float(rows.t[order].min())
    w = max(0.5 * float(cha["period"].max()), 3.0)
    span = float(rows.t[order].max()) - t_ref + 4.0 * w + 1.0
    keys = rows.code[order].astype(np.float64) * span + (rows.t[order] - t_ref)
    cut_times: dict[int, list[float]] = defaultdict(list)
    for i in enc.tolist():
        if rows.addr[i] >= 0 or rows.code[i] < 0:
            continue
        k0 = rows.code[i] * span + (rows.t[i] - t_ref)
        lo, hi = np.searchsorted(keys, k0 - w), np.searchsorted(keys, k0 + w)
        near = order[lo:hi]
        d = np.hypot(rows.x[near] - rows.x[i], rows.y[near] - rows.y[i])
        dh = np.abs(rows.h[near] - rows.h[i])
        near = near[(d <= ENCOUNTER_RADIUS_M) & ~(dh > options.height_gate_m)]
        for s in np.unique(sid[near]).tolist():
            cut_times[s].append(float(rows.t[i]))
    if not cut_times:
        return n_local, zone
    half = float(cha["period"].max())
    affected = np.flatnonzero(np.isin(sid, np.array(list(cut_times))))
    affected = affected[np.lexsort((rows.t[affected], sid[affected]))]
    bounds = np.flatnonzero(np.r_[True, sid[affected][1:] != sid[affected][:-1], True])
    for g0, g1 in zip(bounds[:-1], bounds[1:]):
        rr = affected[g0:g1]
        times = np.unique(cut_times[int(sid[rr[0]])])
        tt = rows.t[rr]
        j = np.clip(np.searchsorted(times, tt), 1, times.size) - 1
        near_t = np.minimum(np.abs(tt - times[j]), np.abs(tt - times[np.minimum(j + 1, times.size - 1)]))
        z = near_t <= half
        zone[rr[z]] = True
        sid[rr[z]] = -1
        piece = np.cumsum(np.r_[0, np.diff(z.astype(np.int64)) == -1])  # a new piece after each zone
        for k in range(1, int(piece.max()) + 1):
            sel = (piece == k) & ~z
            if sel.any():
                sid[rr[sel]] = n_local
                n_local += 1
    return n_local, zone


def _strands_from_ids(rows: _Rows, sid: np.ndarray, options: AssociationOptions) -> _Strands:
    """Strands of the rows with ``sid >= 0`` (ids compacted, rows sorted by time), smoothed."""
    have = np.flatnonzero(sid >= 0)
    _, compact = np.unique(sid[have], return_inverse=True)
    order = np.lexsort((rows.t[have], compact))
    srow = have[order]
    sc = compact[order]
    S = int(sc[-1]) + 1 if sc.size else 0
    sptr = np.r_[0, np.cumsum(np.bincount(sc, minlength=S))].astype(np.int64)
    first = sptr[:-1]
    last = sptr[1:] - 1
    t = rows.t[srow]
    code_r = rows.code[srow]
    if S:
        cmin = np.minimum.reduceat(np.where(code_r >= 0, code_r, 1 << 30), first)
        cmax = np.maximum.reduceat(code_r, first)
        s_code = np.where(cmax < 0, -1, np.where(cmin == cmax, cmin, -2)).astype(np.int64)
        s_addr = np.maximum.reduceat(rows.addr[srow], first).astype(np.int64)
        s_lab = np.maximum.reduceat(rows.lab[srow], first).astype(np.int64)
        s_ch, s_kind, t0, t1 = rows.ch[srow[first]], rows.kind[srow[first]], t[first], t[last]
    else:
        s_code = s_addr = s_lab = s_ch = s_kind = np.zeros(0, dtype=np.int64)
        t0 = t1 = np.zeros(0)
    st = _Strands(srow=srow, sptr=sptr, ch=s_ch, kind=s_kind, t0=t0, t1=t1, n=np.diff(sptr), addr=s_addr,
                  code=s_code, lab=s_lab, t=t, x=rows.x[srow], y=rows.y[srow],
                  cov=np.ascontiguousarray(rows.cov[srow]), h=rows.h[srow], rcode=code_r,
                  ox=np.empty(srow.size), oy=np.empty(srow.size), ovx=np.empty(srow.size), ovy=np.empty(srow.size),
                  op=np.empty((srow.size, 3)), ov=np.empty((srow.size, 3)))
    if S:
        _smooth_strands(sptr, st.t, st.x, st.y, st.cov, 3, options.smoother_process_noise, 300.0, 20.0,
                        st.ox, st.oy, st.ovx, st.ovy, st.op, st.ov)
    return st


def _kernel_args(st: _Strands, cha: dict, options: AssociationOptions) -> tuple:
    """Common arguments of :func:`_pair_tests` / :func:`_pair_profiles` after the pair arrays."""
    return (st.sptr, st.t, st.x, st.y, st.cov, st.h, st.ch, cha["kind"], cha["sx"], cha["sy"], cha["sr"], cha["sa"],
            cha["sp"], cha["st"], st.ox, st.oy, st.ovx, st.ovy, st.op, st.ov, options.max_extrapolation_s,
            options.interpolation_process_noise, options.max_acceleration_mps2, options.gate, options.height_gate_m)


@dataclass
class _Links:
    """Tested strand pairs (P,): strands ``a < b``, identity class, rows side, compared rows, rows inside,
    score; and the grid occupancy of the strands."""

    okey: np.ndarray
    ostr: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    cls: np.ndarray
    ra: np.ndarray
    rb: np.ndarray
    n: np.ndarray
    inside: np.ndarray
    score: np.ndarray


def _links(st: _Strands, cha: dict, grid: "_Grid", options: AssociationOptions) -> _Links:
    """Candidate pairs from the grid, their identity class, and the link test of each compatible pair."""
    S = st.size
    ext = options.max_extrapolation_s
    okey, ostr = _strand_occupancy(st, grid)
    pa, pb = _candidate_pairs(okey, ostr, grid, max(S, 1))
    keep = (st.ch[pa] != st.ch[pb]) & (np.minimum(st.t1[pa], st.t1[pb]) - np.maximum(st.t0[pa], st.t0[pb]) >= -ext)
    pa, pb = pa[keep], pb[keep]
    cls = _pair_identity(pa, pb, st.addr, st.code, st.lab, st.t0, st.t1, st.sptr, st.t, st.rcode, 60.0)
    keep = cls >= 0
    pa, pb, cls = pa[keep], pb[keep], cls[keep]
    rate = st.n / np.maximum(st.t1 - st.t0, 1.0)
    swap = rate[pb] < rate[pa]
    ra, rb = np.where(swap, pb, pa), np.where(swap, pa, pb)
    pn = np.zeros(pa.size, dtype=np.int64)
    pin = np.zeros(pa.size, dtype=np.int64)
    psc = np.zeros(pa.size)
    args = _kernel_args(st, cha, options)
    _pair_tests(ra, rb, *args, options.max_link_points, pn, pin, psc)
    return _Links(okey=okey, ostr=ostr, pa=pa, pb=pb, cls=cls, ra=ra, rb=rb, n=pn, inside=pin, score=psc)


SPLIT_MIN_ROWS = 4
"""Fewest rows on each side of a split of a local track (:func:`_split_swaps`)."""
SPLIT_AGREEMENT = 0.9
"""Fraction of a profile that a single in-gate/out-of-gate step must explain for a split."""


def _split_swaps(rows: _Rows, st: _Strands, lk: _Links, sid: np.ndarray, cha: dict,
                 options: AssociationOptions) -> np.ndarray | None:
    """Cut Mode 3/A local tracks where the tracker swapped two same-code aircraft (a crossing at one height).

    A swapped track agrees with another sensor's track of one aircraft up to the swap and not after (or
    the reverse). For every pair with a code-only strand that neither passes nor is cleanly rejected
    (``0.15 <= inside/compared < link_min_fraction``, at least ``2 SPLIT_MIN_ROWS`` rows compared), each
    side's rows are profiled against the other side's trajectory (:func:`_pair_profiles`); when one step
    ``1...1 0...0`` or ``0...0 1...1`` explains ``SPLIT_AGREEMENT`` of the profile with at least
    ``SPLIT_MIN_ROWS`` rows on each side, the code-only strand is cut between the two rows at the step —
    unless its rows agree with another strand on both sides of the step (at least ``SPLIT_MIN_ROWS`` rows
    and a fraction ``link_min_fraction`` inside on each side): then the partner is the swapped one, not
    this strand. Returns the new local track ids, or ``None`` if nothing is cut.
    """
    if lk.pa.size == 0:
        return None
    loose = (st.addr < 0) & (st.lab < 0)
    frac = lk.inside / np.maximum(lk.n, 1)
    part = (lk.n >= 2 * SPLIT_MIN_ROWS) & (frac >= 0.15) & (frac < options.link_min_fraction) \
        & (loose[lk.pa] | loose[lk.pb])
    if not part.any():
        return None
    a = np.r_[lk.pa[part], lk.pb[part]]
    b = np.r_[lk.pb[part], lk.pa[part]]
    keep = loose[a]
    a, b = a[keep], b[keep]
    ptr, prow, flag = _pair_profiles(a, b, *_kernel_args(st, cha, options))
    cuts: dict[int, list[float]] = defaultdict(list)
    for p in range(a.size):
        f = flag[ptr[p]:ptr[p + 1]]
        r = prow[ptr[p]:ptr[p + 1]]
        cov = f >= 0
        f, r = f[cov].astype(np.int64), r[cov]
        m = f.size
        if m < 2 * SPLIT_MIN_ROWS:
            continue
        c = np.r_[0, np.cumsum(f)]
        k = np.arange(SPLIT_MIN_ROWS, m - SPLIT_MIN_ROWS + 1)
        in_out = c[k] + (m - k) - (c[m] - c[k])
        out_in = (k - c[k]) + (c[m] - c[k])
        best = np.maximum(in_out, out_in)
        i = int(np.argmax(best))
        if best[i] >= SPLIT_AGREEMENT * m:
            kk = int(k[i])
            cuts[int(a[p])].append(0.5 * (st.t[r[kk - 1]] + st.t[r[kk]]))
    if not cuts:
        return None
    # a strand consistent with another one on both sides of the step is not the swapped one
    ok_pair = (lk.n >= options.link_min_points) & (lk.inside >= options.link_min_fraction * lk.n)
    o_lo = np.maximum(st.t0[lk.pa], st.t0[lk.pb])
    o_hi = np.minimum(st.t1[lk.pa], st.t1[lk.pb])
    ca, cb, ct = [], [], []
    for i in np.flatnonzero(ok_pair).tolist():
        for s_, o_ in ((int(lk.pa[i]), int(lk.pb[i])), (int(lk.pb[i]), int(lk.pa[i]))):
            for tc in cuts.get(s_, ()):
                if o_lo[i] < tc < o_hi[i]:
                    ca.append(s_)
                    cb.append(o_)
                    ct.append(tc)
    if ca:
        ptr2, prow2, flag2 = _pair_profiles(np.array(ca), np.array(cb), *_kernel_args(st, cha, options))
        protected = set()
        for p in range(len(ca)):
            f = flag2[ptr2[p]:ptr2[p + 1]]
            tt = st.t[prow2[ptr2[p]:ptr2[p + 1]]]
            cov_ = f >= 0
            before, after = f[cov_ & (tt < ct[p])], f[cov_ & (tt > ct[p])]
            if (before.size >= SPLIT_MIN_ROWS and after.size >= SPLIT_MIN_ROWS
                    and before.mean() >= options.link_min_fraction and after.mean() >= options.link_min_fraction):
                protected.add((ca[p], ct[p]))
        for s_ in list(cuts):
            kept = [tc for tc in cuts[s_] if (s_, tc) not in protected]
            if kept:
                cuts[s_] = kept
            else:
                del cuts[s_]
    if not cuts:
        return None
    new = sid.copy()
    nxt = int(sid.max()) + 1
    for s, times in cuts.items():
        times = np.sort(np.array(times))
        # one cut per cluster of nearby cut times (several partners see the same swap)
        groups = np.split(times, np.flatnonzero(np.diff(times) > 3.0 * cha["period"][st.ch[s]]) + 1)
        rr = st.srow[st.sptr[s]:st.sptr[s + 1]]
        tt = rows.t[rr]
        piece = np.searchsorted(np.array([float(np.median(g)) for g in groups]), tt)
        for k in range(1, piece.max() + 1 if piece.size else 1):
            sel = piece == k
            if sel.any():
                new[rr[sel]] = nxt
                nxt += 1
    return new


# --------------------------------------------------------------------------------------------
# candidate search grid
# --------------------------------------------------------------------------------------------


@dataclass
class _Grid:
    t_origin: float
    bucket: float
    x0: float
    y0: float
    cell: float
    nx: int
    ny: int
    nb: int

    def keys(self, t: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        b = np.clip(np.floor((t - self.t_origin) / self.bucket).astype(np.int64), 0, self.nb - 1)
        ix = np.clip(np.floor((x - self.x0) / self.cell).astype(np.int64), 0, self.nx - 1)
        iy = np.clip(np.floor((y - self.y0) / self.cell).astype(np.int64), 0, self.ny - 1)
        return (b * self.nx + ix) * self.ny + iy


def _make_grid(rows: _Rows, options: AssociationOptions) -> _Grid:
    ok = rows.ok
    if not ok.any():
        return _Grid(0.0, options.grid_bucket_s, 0.0, 0.0, options.grid_cell_m, 1, 1, 1)
    cell = options.grid_cell_m
    x0 = float(np.min(rows.x[ok])) - 3 * cell
    y0 = float(np.min(rows.y[ok])) - 3 * cell
    nx = int((float(np.max(rows.x[ok])) - x0) // cell) + 4
    ny = int((float(np.max(rows.y[ok])) - y0) // cell) + 4
    t0 = float(np.min(rows.t[ok])) - options.grid_bucket_s
    nb = int((float(np.max(rows.t[ok])) - t0) // options.grid_bucket_s) + 3
    return _Grid(t0, options.grid_bucket_s, x0, y0, cell, nx, ny, nb)


def _strand_occupancy(st: _Strands, grid: _Grid) -> tuple[np.ndarray, np.ndarray]:
    """Distinct (key, strand) entries of the strands' rows (measured positions), sorted by key."""
    if st.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    keys = grid.keys(st.t, st.x, st.y)
    strand = np.repeat(np.arange(st.size, dtype=np.int64), st.n)
    K = grid.nb * grid.nx * grid.ny
    u = np.unique(strand * K + keys)
    s, k = u // K, u % K
    o = np.argsort(k, kind="stable")
    return k[o], s[o]


def _candidate_pairs(okey: np.ndarray, ostr: np.ndarray, grid: _Grid, S: int) -> tuple[np.ndarray, np.ndarray]:
    """Strand pairs ``a < b`` with entries in the same or adjacent cells of one time bucket."""
    if okey.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    iy = okey % grid.ny
    ix = (okey // grid.ny) % grid.nx
    ek, es = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            sel = (ix + dx >= 0) & (ix + dx < grid.nx) & (iy + dy >= 0) & (iy + dy < grid.ny)
            ek.append(okey[sel] + dx * grid.ny + dy)
            es.append(ostr[sel])
    ek = np.concatenate(ek)
    es = np.concatenate(es)
    o = np.argsort(ek, kind="stable")
    pa, pb = _grid_join(okey, ostr, ek[o], es[o])
    if pa.size == 0:
        return pa, pb
    u = np.unique(pa * S + pb)
    return u // S, u % S


# --------------------------------------------------------------------------------------------
# clusters of strands (aircraft) under constraints
# --------------------------------------------------------------------------------------------


class _Clusters:
    """Union-find of strands; a merge is refused when the two clusters would hold two strands of one
    channel overlapping by more than half a scan (one aircraft gives one row per scan; an edge overlap
    of half a scan is left to a cut made one row off), two different input labels or addresses, or a
    pair that failed the link test."""

    def __init__(self, st: _Strands, rev: np.ndarray):
        self.parent = list(range(st.size))
        self.members: dict[int, list[int]] = {}
        self.cannot: dict[int, set[int]] = defaultdict(set)
        self.ch = st.ch.tolist()
        self.t0 = st.t0.tolist()
        self.t1 = st.t1.tolist()
        self.rev = rev.tolist()
        self.lab = {i: int(v) for i, v in enumerate(st.lab) if v >= 0}
        self.addr = {i: int(v) for i, v in enumerate(st.addr) if v >= 0}

    def find(self, i: int) -> int:
        p = self.parent
        r = i
        while p[r] != r:
            r = p[r]
        while p[i] != r:
            p[i], i = r, p[i]
        return r

    def group(self, r: int) -> list[int]:
        return self.members.get(r, [r])

    def conflict(self, ra: int, rb: int) -> bool:
        la, lb = self.lab.get(ra, -1), self.lab.get(rb, -1)
        if la >= 0 and lb >= 0 and la != lb:
            return True
        aa, ab = self.addr.get(ra, -1), self.addr.get(rb, -1)
        if aa >= 0 and ab >= 0 and aa != ab:
            return True
        A, B = self.group(ra), self.group(rb)
        if len(A) > len(B):
            A, B = B, A
        bset = set(B)
        for i in A:
            if self.cannot.get(i) and not self.cannot[i].isdisjoint(bset):
                return True
            ci = self.ch[i]
            for j in B:
                if self.ch[j] == ci and min(self.t1[i], self.t1[j]) - max(self.t0[i], self.t0[j]) > self.rev[ci]:
                    return True
        return False

    def union(self, a: int, b: int, force: bool = False) -> bool:
        ra, rb = self.find(a), self.find(b)
        if ra == rb:
            return True
        if not force and self.conflict(ra, rb):
            return False
        A, B = self.group(ra), self.group(rb)
        if len(A) < len(B):
            ra, rb, A, B = rb, ra, B, A
        self.parent[rb] = ra
        self.members[ra] = A + B
        self.members.pop(rb, None)
        if rb in self.lab and ra not in self.lab:
            self.lab[ra] = self.lab[rb]
        if rb in self.addr and ra not in self.addr:
            self.addr[ra] = self.addr[rb]
        return True

    def roots(self) -> np.ndarray:
        return np.array([self.find(i) for i in range(len(self.parent))], dtype=np.int64)


# --------------------------------------------------------------------------------------------
# the association
# --------------------------------------------------------------------------------------------


def _agg(keys: np.ndarray, *values: np.ndarray):
    """Group ``values`` by ``keys`` (n,): distinct keys and per-key sums."""
    u, inv = np.unique(keys, return_inverse=True)
    return (u, *[np.bincount(inv, weights=v.astype(np.float64), minlength=u.size) for v in values])


def _ground_arc_np(r, hs, rho, h):
    num = r * r - (h - hs) ** 2
    v = num / (4.0 * (rho + hs) * (rho + h))
    with np.errstate(invalid="ignore"):
        return np.where((num >= 0) & (v <= 1), rho * 2.0 * np.arcsin(np.sqrt(np.clip(v, 0, 1))), np.nan)


def associate(recording: Recording, options: AssociationOptions | None = None,
              time_offsets: dict[tuple[str, str], float] | None = None, *,
              position_offsets: dict[tuple[str, str], tuple[float, float]] | None = None) -> AssociationResult:
    """Group the unlabelled rows of ``recording`` into aircraft (module docstring for the method).

    ``time_offsets``: seconds subtracted from the stamps of a sensor, keyed ``(sensor, channel)`` with
    channel ``psr``/``ssr``/``modes`` for radars, ``adsb``/``wam`` for those sensors (e.g. the estimated
    radar time biases); ``position_offsets``: ``(range_bias_m, azimuth_bias_deg)`` subtracted from a radar
    channel's plots. Both only steer the association; the returned tables keep the input values.

    Returns an :class:`AssociationResult`: the tables with ``track`` filled for every associated row
    (rows labelled in the input keep their label; new aircraft get ``A0001``, ``A0002``, ... in order of
    first appearance, skipping labels already used), the per-row status and the report.
    """
    options = options or AssociationOptions()
    if not isinstance(options, AssociationOptions):
        raise TypeError("options must be an AssociationOptions")
    timings: dict[str, float] = {}
    clock = _time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = _time.perf_counter()
        timings[name] = round(now - clock, 4)
        clock = now

    rows = _collect(recording, options, time_offsets, position_offsets)
    cha = _channel_arrays(rows)
    lap("project")
    n = rows.n
    status = np.full(n, R_NO_GATE, dtype=np.int8)
    status[rows.lab >= 0] = R_LABELLED
    free = (rows.lab < 0) & rows.ok
    status[(rows.lab < 0) & ~rows.ok] = R_NO_POSITION
    fallback = np.full(n, R_NO_GATE, dtype=np.int8)  # reason if a row ends in no aircraft
    fallback[rows.kind == KIND_PSR] = R_CLUTTER

    sid, zone = _track_ids(rows, free, options, cha)
    status[zone] = R_AMBIGUOUS
    st = _strands_from_ids(rows, sid, options)
    S = st.size
    lap("local_tracks")

    # ---------------------------------------------------------------- candidate strand pairs and link tests
    grid = _make_grid(rows, options)
    lk = _links(st, cha, grid, options)
    new_sid = _split_swaps(rows, st, lk, sid, cha, options)
    if new_sid is not None:
        st = _strands_from_ids(rows, new_sid, options)
        S = st.size
        lk = _links(st, cha, grid, options)
    okey, ostr, pa, pb, cls = lk.okey, lk.ostr, lk.pa, lk.pb, lk.cls
    pn, pin, psc = lk.n, lk.inside, lk.score
    ppass = (pn >= options.link_min_points) & (pin >= options.link_min_fraction * pn)
    pcannot = (pn >= 3) & (pin < options.cannot_link_fraction * pn)
    pmean = psc / np.maximum(pn, 1)
    lap("link_tests")

    uf = _Clusters(st, cha["rev"])
    for a, b in zip(pa[pcannot].tolist(), pb[pcannot].tolist()):
        uf.cannot[a].add(b)
        uf.cannot[b].add(a)

    # ---------------------------------------------------------------- (a) labels and addresses
    if S:
        lab_idx = np.flatnonzero(st.lab >= 0)
        for lab in np.unique(st.lab[lab_idx]):
            mem = lab_idx[st.lab[lab_idx] == lab].tolist()
            for j in mem[1:]:
                uf.union(mem[0], j, force=True)
    sel = np.flatnonzero((cls == 0) & ppass)
    for p in sel[np.argsort(pmean[sel], kind="stable")].tolist():
        uf.union(int(pa[p]), int(pb[p]))
    # same address, not overlapping: joined when the gap can be flown
    addr_idx = np.flatnonzero(st.addr >= 0)
    weak = []
    if addr_idx.size:
        order = addr_idx[np.lexsort((st.t0[addr_idx], st.addr[addr_idx]))]
        bounds = np.flatnonzero(np.r_[True, st.addr[order][1:] != st.addr[order][:-1], True])
        end_x, end_y = st.ox[st.sptr[1:] - 1], st.oy[st.sptr[1:] - 1]
        beg_x, beg_y = st.ox[st.sptr[:-1]], st.oy[st.sptr[:-1]]
        for g0, g1 in zip(bounds[:-1], bounds[1:]):
            grp = order[g0:g1].tolist()
            if len(grp) < 2:
                continue
            for ii, i in enumerate(grp):
                for j in grp[ii + 1:]:
                    a, b = (i, j) if st.t1[i] <= st.t0[j] else ((j, i) if st.t1[j] <= st.t0[i] else (None, None))
                    if a is None:
                        continue
                    gap = st.t0[b] - st.t1[a]
                    dist = math.hypot(beg_x[b] - end_x[a], beg_y[b] - end_y[a])
                    if dist <= options.max_speed_mps * gap + 3000.0:
                        weak.append((gap, a, b))
    for _, a, b in sorted(weak):
        uf.union(a, b)
    lap("addresses")

    # ---------------------------------------------------------------- (b) Mode 3/A strands to those aircraft
    roots = uf.roots()
    anchored_root = np.zeros(S, dtype=bool)
    anchored_root[roots[(st.addr >= 0) | (st.lab >= 0)]] = True
    anchored = anchored_root[roots] if S else np.zeros(0, dtype=bool)
    loose = (st.addr < 0) & (st.lab < 0)
    ambiguous_strand = np.zeros(S, dtype=bool)
    a_is = loose[pa] & ~anchored[pa] & anchored[pb]
    b_is = loose[pb] & ~anchored[pb] & anchored[pa]
    selp = np.flatnonzero((a_is | b_is) & (pn > 0))
    if selp.size:
        s_side = np.where(a_is[selp], pa[selp], pb[selp])
        o_side = np.where(a_is[selp], pb[selp], pa[selp])
        key = s_side * S + roots[o_side]
        u, sn, sin_, ssc, scan = _agg(key, pn[selp], pin[selp], psc[selp], pcannot[selp])
        us, ur = u // S, u % S
        ok = (sn >= options.link_min_points) & (sin_ >= options.link_min_fraction * sn) & (scan == 0)
        mean = ssc / np.maximum(sn, 1)
        cand: dict[int, list[tuple[float, float, int]]] = defaultdict(list)
        for s, r, m_, n_ in zip(us[ok].tolist(), ur[ok].tolist(), mean[ok].tolist(), sn[ok].tolist()):
            cand[s].append((m_, n_, r))
        for s in sorted(cand, key=lambda s: -int(st.n[s])):
            c = sorted(cand[s])
            if len(c) >= 2 and (c[1][0] - c[0][0]) * min(c[0][1], c[1][1]) < options.ambiguity_margin:
                ambiguous_strand[s] = True
                continue
            if not uf.union(s, c[0][2]):
                ambiguous_strand[s] = True
    lap("codes_to_aircraft")

    # ---------------------------------------------------------------- (c) Mode A/C-only aircraft
    roots = uf.roots()
    joined = np.zeros(S, dtype=bool)
    if S:
        sizes = np.bincount(roots, minlength=S)
        joined = sizes[roots] > 1
    free_s = loose & ~joined & ~ambiguous_strand & ~anchored
    both = free_s[pa] & free_s[pb] & ppass & ((cls == 2) | (cls == 3))
    sel = np.flatnonzero(both)
    for p in sel[np.lexsort((pmean[sel], cls[sel]))].tolist():
        uf.union(int(pa[p]), int(pb[p]))
    lap("modeac_aircraft")

    # ---------------------------------------------------------------- (d) continuity across gaps
    _continuity(st, uf, rows, cha, options, ambiguous_strand)
    lap("continuity")

    # ---------------------------------------------------------------- aircraft: validity, indices
    roots = uf.roots() if S else np.zeros(0, dtype=np.int64)
    valid_strand = ~ambiguous_strand
    if S:
        rr = np.where(valid_strand, roots, S)
        c_rows = np.bincount(rr, weights=st.n, minlength=S + 1)[:S]
        c_t0 = np.full(S + 1, np.inf)
        c_t1 = np.full(S + 1, -np.inf)
        np.minimum.at(c_t0, rr, st.t0)
        np.maximum.at(c_t1, rr, st.t1)
        c_lab = np.full(S + 1, -1, dtype=np.int64)
        np.maximum.at(c_lab, rr, st.lab)
        good_root = (c_lab[:S] >= 0) | ((c_rows >= options.min_aircraft_rows)
                                        & (c_t1[:S] - c_t0[:S] >= options.min_aircraft_duration_s))
        strand_ok = valid_strand & good_root[roots]
        too_short_strand = valid_strand & ~good_root[roots]
    else:
        strand_ok = too_short_strand = np.zeros(0, dtype=bool)
    cl_roots, s_cl = np.unique(roots[strand_ok], return_inverse=True) if S else (np.zeros(0, np.int64), None)
    C = cl_roots.size
    strand_cluster = np.full(S, -1, dtype=np.int64)
    strand_cluster[strand_ok] = s_cl
    row_cluster = np.full(n, -1, dtype=np.int64)
    strand_of_row = np.repeat(np.arange(S, dtype=np.int64), st.n)
    row_cluster[st.srow] = strand_cluster[strand_of_row]
    amb_rows = st.srow[ambiguous_strand[strand_of_row]] if S else np.zeros(0, np.int64)
    short_rows = st.srow[too_short_strand[strand_of_row]] if S else np.zeros(0, np.int64)
    status[amb_rows[rows.lab[amb_rows] < 0]] = R_AMBIGUOUS
    fallback[short_rows] = R_TOO_SHORT

    # ---------------------------------------------------------------- (3) plot-level gates
    query = free & (row_cluster < 0) & ~zone
    query[amb_rows] = False
    qi_rows = np.flatnonzero(query)
    if C and qi_rows.size:
        _plot_level(rows, st, cha, grid, okey, ostr, strand_cluster, C, qi_rows, row_cluster, status, options)
    lap("plot_gates")

    # ---------------------------------------------------------------- labels, tables, report
    assigned = free & (row_cluster >= 0)
    status[assigned] = R_ASSOCIATED
    left = free & (row_cluster < 0) & (status == R_NO_GATE)
    status[left] = fallback[left]
    names = _cluster_names(rows, st, strand_cluster, row_cluster, C)
    out = {}
    status_by_table = {}
    for tname in TABLES:
        tbl = getattr(recording, tname)
        if tbl is None:
            continue
        if len(tbl) == 0:
            out[tname] = tbl
            status_by_table[tname] = np.zeros(0, dtype=np.int8)
            continue
        o = rows.table_offset[tname]
        m = len(tbl)
        rc = row_cluster[o:o + m]
        track = np.asarray(tbl.track)
        width = max(track.dtype.itemsize // 4, max((len(s) for s in names), default=1), 1)
        new = track.astype(f"<U{width}")
        sel = (rows.lab[o:o + m] < 0) & (rc >= 0)
        if sel.any():
            new[sel] = np.asarray(names, dtype=f"<U{width}")[rc[sel]]
        out[tname] = tbl.replace(track=new)
        status_by_table[tname] = status[o:o + m].copy()
    new_rec = Recording(setup=recording.setup, radar=out.get("radar", recording.radar),
                        adsb=out.get("adsb", recording.adsb), wam=out.get("wam", recording.wam))
    report = _report(rows, status, names, C, options)
    lap("output")
    report.timings = timings
    return AssociationResult(recording=new_rec, report=report, status=status_by_table)


def _bias_np(kind, sx, sy, sr, sa, sp, px, py):
    """Vectorised :func:`_bias_at`: ``(xx, xy, yy)`` arrays."""
    dx, dy = px - sx, py - sy
    g = np.maximum(np.hypot(dx, dy), 1.0)
    ex, ey = dx / g, dy / g
    sr2, sc2 = sr * sr, (g * sa) ** 2
    radar = kind <= KIND_MODES
    wam = kind == KIND_WAM
    xx = np.where(radar, sr2 * ex * ex + sc2 * ey * ey, np.where(wam, sp * sp, 0.0))
    xy = np.where(radar, (sr2 - sc2) * ex * ey, 0.0)
    yy = np.where(radar, sr2 * ey * ey + sc2 * ex * ex, np.where(wam, sp * sp, 0.0))
    return xx, xy, yy


def _d2(dx, dy, sxx, sxy, syy):
    det = sxx * syy - sxy * sxy
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(det > 0, (syy * dx * dx - 2 * sxy * dx * dy + sxx * dy * dy) / det, np.inf)


def _continuity(st: _Strands, uf: _Clusters, rows: _Rows, cha: dict, options: AssociationOptions,
                ambiguous_strand: np.ndarray) -> None:
    """Join aircraft across a short gap (module docstring, step 2d), in place on ``uf``.

    For an aircraft A ending at ``t_A`` and B starting at ``t_B`` (``-overlap <= D = t_B - t_A <=
    continuity_gap_s``, overlap = longest rotation period + 2 s):

    * position: A's smoothed end state extrapolated by ``D`` (for ``D <= 0``: A's trajectory at ``t_B``)
      must match B's start state, ``d^2 = (p_B - p_A - v_A D)^T S^-1 (...) <= g`` with ``S = P_A + D^2 P_vA
      + (a_max D^2 / 4)^2 I + P_B`` plus both sensors' bias tolerances and time-bias terms;
    * velocity: ``(v_B - v_A)^T (P_vA + P_vB + ((a_max |D| / 2)^2 + 25) I)^-1 (...) <= g``;
    * for a gap (``D > 1 s``) the cubic path joining the two states must be flyable: its end
      accelerations ``a_0 = (6 dp - D (4 v_A + 2 v_B)) / D^2`` and ``a_1 = -(6 dp - D (2 v_A + 4 v_B)) /
      D^2`` (``dp = p_B - p_A``) each satisfy ``a^T (C_a + (a_max / bias_bound_sigmas)^2 I)^-1 a <= g``,
      ``C_a`` propagated from the states' covariances and the bias tolerances;
    * heights within ``height_gate_m + vertical_rate_mps |D|``.

    Mutual, unique matches are joined. Two aircraft that ended and two that began at an encounter, with
    all four joins passing, are joined by the pairing whose summed cost (position ``d^2`` plus the
    cubic's end accelerations under ``typical_acceleration_mps2``) is lower by ``ambiguity_margin``;
    otherwise they stay apart.
    """
    S = st.size
    if S < 2:
        return
    roots = uf.roots()
    valid = ~ambiguous_strand
    idx = np.flatnonzero(valid)
    if idx.size < 2:
        return
    o = idx[np.lexsort((st.t0[idx], roots[idx]))]
    rr = roots[o]
    starts = np.flatnonzero(np.r_[True, rr[1:] != rr[:-1]])
    R = rr[starts]
    first = o[starts]
    o2 = idx[np.lexsort((-st.t1[idx], roots[idx]))]
    rr2 = roots[o2]
    last = o2[np.flatnonzero(np.r_[True, rr2[1:] != rr2[:-1]])]
    t_beg = st.t0[first]
    t_end = st.t1[last]
    has_addr = np.array([uf.addr.get(int(r), -1) >= 0 for r in R], dtype=bool)
    has_lab = np.array([uf.lab.get(int(r), -1) >= 0 for r in R], dtype=bool)
    radar_periods = cha["period"][cha["kind"] <= KIND_MODES]
    overlap = (float(radar_periods.max()) if radar_periods.size else 1.0) + 2.0
    gap = options.continuity_gap_s
    ob = np.argsort(t_beg, kind="stable")
    lo = np.searchsorted(t_beg[ob], t_end - overlap, side="left")
    hi = np.searchsorted(t_beg[ob], t_end + gap, side="right")
    A_list, B_list = [], []
    for a in range(R.size):
        for kb in range(lo[a], hi[a]):
            b = ob[kb]
            if b == a or t_beg[b] <= t_beg[a] or t_end[b] <= t_end[a]:
                continue
            if (has_addr[a] and has_addr[b]) or (has_lab[a] and has_lab[b]):
                continue
            A_list.append(a)
            B_list.append(b)
    if not A_list:
        return
    A = np.array(A_list)
    B = np.array(B_list)
    ja = st.sptr[last[A] + 1] - 1
    jb = st.sptr[first[B]]
    D = st.t[jb] - st.t[ja]
    # A's state at its end, or (overlap, D <= 0) A's trajectory at B's start time
    pax, pay, vax, vay = st.ox[ja].copy(), st.oy[ja].copy(), st.ovx[ja].copy(), st.ovy[ja].copy()
    pxx, pxy, pyy = st.op[ja, 0].copy(), st.op[ja, 1].copy(), st.op[ja, 2].copy()
    ovl = D <= 0.0
    if ovl.any():
        ok_e, res = _eval_many(last[A][ovl], st.t[jb][ovl], st.sptr, st.t, st.ox, st.oy, st.ovx, st.ovy, st.op,
                               st.ov, st.h, options.max_extrapolation_s, options.interpolation_process_noise,
                               options.max_acceleration_mps2)
        ii = np.flatnonzero(ovl)[ok_e]
        pax[ii], pay[ii], vax[ii], vay[ii] = res[ok_e, 0], res[ok_e, 1], res[ok_e, 2], res[ok_e, 3]
        pxx[ii], pxy[ii], pyy[ii] = res[ok_e, 4], res[ok_e, 5], res[ok_e, 6]
        Dx = np.where(ovl, 0.0, D)
    else:
        Dx = D
    px = pax + vax * Dx
    py = pay + vay * Dx
    man2 = (0.25 * options.max_acceleration_mps2 * Dx * Dx) ** 2
    ca, cb = st.ch[last[A]], st.ch[first[B]]
    kind = cha["kind"]
    bax, bay, bayy = _bias_np(kind[ca], cha["sx"][ca], cha["sy"][ca], cha["sr"][ca], cha["sa"][ca], cha["sp"][ca],
                              st.ox[jb], st.oy[jb])
    bbx, bby, bbyy = _bias_np(kind[cb], cha["sx"][cb], cha["sy"][cb], cha["sr"][cb], cha["sa"][cb], cha["sp"][cb],
                              st.ox[jb], st.oy[jb])
    bxx, bxy, byy = bax + bbx, bay + bby, bayy + bbyy
    st2 = cha["st"][ca] ** 2 + cha["st"][cb] ** 2
    sxx = pxx + Dx * Dx * st.ov[ja, 0] + man2 + st.op[jb, 0] + bxx + st2 * vax * vax
    sxy = pxy + Dx * Dx * st.ov[ja, 1] + st.op[jb, 1] + bxy + st2 * vax * vay
    syy = pyy + Dx * Dx * st.ov[ja, 2] + man2 + st.op[jb, 2] + byy + st2 * vay * vay
    g2 = options.gate
    d2p = _d2(st.ox[jb] - px, st.oy[jb] - py, sxx, sxy, syy)
    vm = (0.5 * options.max_acceleration_mps2 * np.abs(Dx)) ** 2 + 25.0
    d2v = _d2(st.ovx[jb] - vax, st.ovy[jb] - vay, st.ov[ja, 0] + st.ov[jb, 0] + vm, st.ov[ja, 1] + st.ov[jb, 1],
              st.ov[ja, 2] + st.ov[jb, 2] + vm)
    # a gap: the cubic joining the two states needs end accelerations
    # a0 = (6 dp - 2 D (2 vA + vB)) / D^2, a1 = (-6 dp + 2 D (vA + 2 vB)) / D^2, within a_max (2 sigma)
    d2a = np.zeros(D.size)
    cost = np.zeros(D.size)  # -2 log-likelihood of the join under the typical acceleration (2x2 encounters)
    gapm = D > 1.0
    if gapm.any():
        Dg = D[gapm]
        dpx, dpy = (st.ox[jb] - pax)[gapm], (st.oy[jb] - pay)[gapm]
        vAx, vAy, vBx, vBy = vax[gapm], vay[gapm], st.ovx[jb][gapm], st.ovy[jb][gapm]
        sa2 = (options.max_acceleration_mps2 / options.bias_bound_sigmas) ** 2
        st2a = options.typical_acceleration_mps2 ** 2
        pcx = pxx[gapm] + st.op[jb, 0][gapm] + bxx[gapm]
        pcxy = pxy[gapm] + st.op[jb, 1][gapm] + bxy[gapm]
        pcy = pyy[gapm] + st.op[jb, 2][gapm] + byy[gapm]
        for wa, wb, sgn in ((4.0, 2.0, 1.0), (2.0, 4.0, -1.0)):
            ax = sgn * (6.0 * dpx - Dg * (wa * vAx + wb * vBx)) / Dg ** 2
            ay = sgn * (6.0 * dpy - Dg * (wa * vAy + wb * vBy)) / Dg ** 2
            k4, kv_a, kv_b = 36.0 / Dg ** 4, (wa / Dg) ** 2, (wb / Dg) ** 2
            cxx = k4 * pcx + kv_a * st.ov[ja, 0][gapm] + kv_b * st.ov[jb, 0][gapm] + sa2
            cxy = k4 * pcxy + kv_a * st.ov[ja, 1][gapm] + kv_b * st.ov[jb, 1][gapm]
            cyy = k4 * pcy + kv_a * st.ov[ja, 2][gapm] + kv_b * st.ov[jb, 2][gapm] + sa2
            d2a[gapm] = np.maximum(d2a[gapm], _d2(ax, ay, cxx, cxy, cyy))
            cost[gapm] += _d2(ax, ay, cxx - sa2 + st2a, cxy, cyy - sa2 + st2a)
    ha = np.array([_last_finite(st.h, st.sptr[s], st.sptr[s + 1], True) for s in last[A]])
    hb = np.array([_last_finite(st.h, st.sptr[s], st.sptr[s + 1], False) for s in first[B]])
    h_ok = ~(np.isfinite(ha) & np.isfinite(hb)) | (np.abs(ha - hb) <= options.height_gate_m
                                                   + options.vertical_rate_mps * np.abs(D))
    ok = (d2p <= g2) & (d2v <= g2) & (d2a <= g2) & h_ok
    A, B, cost = A[ok], B[ok], (cost + d2p)[ok]
    na = np.bincount(A, minlength=R.size)
    nb = np.bincount(B, minlength=R.size)
    for a, b in zip(A.tolist(), B.tolist()):
        if na[a] == 1 and nb[b] == 1:
            uf.union(int(first[a]), int(first[b]))
    # two aircraft that met (same code, same height): two endings, two beginnings, all four joins possible;
    # take the pairing that is more likely by ambiguity_margin, else leave them apart
    succ: dict[int, dict[int, float]] = defaultdict(dict)
    pred: dict[int, set[int]] = defaultdict(set)
    for a, b, c in zip(A.tolist(), B.tolist(), cost.tolist()):
        succ[a][b] = c
        pred[b].add(a)
    done = set()
    for a1, bs in succ.items():
        if len(bs) != 2 or a1 in done:
            continue
        b1, b2 = sorted(bs)
        if pred[b1] != pred[b2] or len(pred[b1]) != 2:
            continue
        a2 = next(iter(pred[b1] - {a1}))
        if set(succ[a2]) != {b1, b2}:
            continue
        straight = succ[a1][b1] + succ[a2][b2]
        crossed = succ[a1][b2] + succ[a2][b1]
        done.update((a1, a2))
        if abs(straight - crossed) < options.ambiguity_margin:
            continue
        pairs = ((a1, b1), (a2, b2)) if straight < crossed else ((a1, b2), (a2, b1))
        for a, b in pairs:
            uf.union(int(first[a]), int(first[b]))


def _last_finite(h: np.ndarray, lo: int, hi: int, from_end: bool) -> float:
    seg = h[lo:hi]
    f = np.flatnonzero(np.isfinite(seg))
    if f.size == 0:
        return math.nan
    return float(seg[f[-1]] if from_end else seg[f[0]])


def _plot_level(rows: _Rows, st: _Strands, cha: dict, grid: _Grid, okey: np.ndarray, ostr: np.ndarray,
                strand_cluster: np.ndarray, C: int, q: np.ndarray, row_cluster: np.ndarray, status: np.ndarray,
                options: AssociationOptions) -> None:
    """Step 3 of the module docstring: gate rows ``q`` one by one; writes ``row_cluster``/``status``."""
    K = grid.nb * grid.nx * grid.ny
    sel = strand_cluster[ostr] >= 0
    u = np.unique(strand_cluster[ostr[sel]] * K + okey[sel])
    ccl, ckey = u // K, u % K
    o = np.argsort(ckey, kind="stable")
    ccl, ckey = ccl[o], ckey[o]
    vs = np.flatnonzero(strand_cluster >= 0)
    prio = np.array([_PRIORITY[k] for k in range(5)], dtype=np.int64)[st.kind[vs]]
    cstr = vs[np.lexsort((-st.n[vs], prio, strand_cluster[vs]))]
    cptr = np.r_[0, np.cumsum(np.bincount(strand_cluster[cstr], minlength=C))].astype(np.int64)
    c_addr = np.full(C, -1, dtype=np.int64)
    np.maximum.at(c_addr, strand_cluster[vs], st.addr[vs])

    ch = rows.ch[q]
    needs = rows.needs_h[q]
    hs, rho = cha["alt"][ch], cha["rho"][ch]
    rng, hnom = rows.rng[q], rows.hnom[q]
    with np.errstate(invalid="ignore"):
        a_nom = _ground_arc_np(rng, hs, rho, hnom)
        a_lo = _ground_arc_np(rng, hs, rho, np.zeros_like(rng))
        h_hi = np.minimum(options.max_height_m, hs + 0.999 * rng)
        a_hi = _ground_arc_np(rng, hs, rho, h_hi)
    slo = np.where(needs & np.isfinite(a_lo - a_nom), a_lo - a_nom, 0.0)
    shi = np.where(needs & np.isfinite(a_hi - a_nom), a_hi - a_nom, 0.0)
    m = q.size
    out_n = np.zeros(m, dtype=np.int64)
    out_best = np.full(m, -1, dtype=np.int64)
    out_d1 = np.full(m, np.inf)
    out_d2 = np.full(m, np.inf)
    _gate_rows(rows.t[q], rows.x[q], rows.y[q], rows.h[q], np.ascontiguousarray(rows.cov[q]), rows.ux[q], rows.uy[q],
               rng, hnom, ch, rows.addr[q], rows.code[q], needs, slo, shi, ckey, ccl, cptr, cstr, c_addr, st.sptr, st.t,
               st.code, st.rcode, st.h, st.ch, cha["kind"], cha["sx"], cha["sy"], cha["alt"], cha["rho"], cha["sr"],
               cha["sa"], cha["sp"], cha["st"], st.ox, st.oy, st.ovx, st.ovy, st.op, st.ov, grid.t_origin,
               grid.bucket, grid.x0, grid.y0, grid.cell, grid.nx, grid.ny, grid.nb, options.max_extrapolation_s,
               options.interpolation_process_noise, options.max_acceleration_mps2, options.gate, options.height_gate_m,
               5000.0, 60.0,
               out_n, out_best, out_d1, out_d2)
    margin = options.plot_ambiguity_margin
    with np.errstate(invalid="ignore"):
        amb = (out_n >= 2) & (out_d2 - out_d1 < margin)
    take = (out_n >= 1) & ~amb
    status[q[amb]] = R_AMBIGUOUS
    cr, cc, cd = q[take], out_best[take], out_d1[take]
    if cr.size == 0:
        return
    # one row per aircraft, sensor and scan: against the aircraft's own strand rows of that sensor ...
    nch = len(rows.channels)
    rev = cha["rev"]
    t_min = float(rows.t[rows.ok].min())
    span = float(rows.t[rows.ok].max()) - t_min + 10.0 * float(rev.max()) + 10.0
    srows_ok = strand_cluster[np.repeat(np.arange(st.size), st.n)] >= 0
    sk = (strand_cluster[np.repeat(np.arange(st.size), st.n)][srows_ok] * nch + rows.ch[st.srow[srows_ok]]) * span \
        + (st.t[srows_ok] - t_min)
    sk = np.sort(sk)
    qk = (cc * nch + rows.ch[cr]) * span + (rows.t[cr] - t_min)
    pos = np.searchsorted(sk, qk)
    near = np.full(cr.size, np.inf)
    for off in (-1, 0):
        j = np.clip(pos + off, 0, max(sk.size - 1, 0))
        if sk.size:
            near = np.minimum(near, np.abs(sk[j] - qk))
    clash = near < rev[rows.ch[cr]]
    status[cr[clash]] = R_AMBIGUOUS
    cr, cc, cd, qk = cr[~clash], cc[~clash], cd[~clash], qk[~clash]
    # ... and against each other
    o = np.argsort(qk, kind="stable")
    cr, cc, cd, qk = cr[o], cc[o], cd[o], qk[o]
    grp_key = cc * nch + rows.ch[cr]
    new = np.r_[True, (grp_key[1:] != grp_key[:-1]) | (np.diff(qk) >= rev[rows.ch[cr]][1:])]
    gid = np.cumsum(new) - 1
    gsize = np.bincount(gid)
    keep = gsize[gid] == 1
    for g in np.flatnonzero(gsize > 1).tolist():
        s0 = int(np.searchsorted(gid, g))
        mem = np.arange(s0, s0 + int(gsize[g]))
        d = cd[mem]
        b = int(np.argmin(d))
        if np.all(np.delete(d, b) - d[b] >= margin):
            keep[mem[b]] = True
    status[cr[~keep]] = R_AMBIGUOUS
    row_cluster[cr[keep]] = cc[keep]


def _cluster_names(rows: _Rows, st: _Strands, strand_cluster: np.ndarray, row_cluster: np.ndarray,
                   C: int) -> list[str]:
    """Label of every aircraft: its input label, else ``A0001``, ... by first time (skipping used labels)."""
    c_lab = np.full(C, -1, dtype=np.int64)
    vs = np.flatnonzero(strand_cluster >= 0)
    np.maximum.at(c_lab, strand_cluster[vs], st.lab[vs])
    first = np.full(C, np.inf)
    sel = row_cluster >= 0
    np.minimum.at(first, row_cluster[sel], rows.t[sel])
    used = set(rows.labels)
    names = [""] * C
    k = 0
    for c in np.argsort(first, kind="stable").tolist():
        if c_lab[c] >= 0:
            names[c] = rows.labels[c_lab[c]]
            continue
        while True:
            k += 1
            name = f"A{k:04d}"
            if name not in used:
                break
        names[c] = name
    return names


def _report(rows: _Rows, status: np.ndarray, names: list[str], C: int,
            options: AssociationOptions) -> AssociationReport:
    nch = len(rows.channels)
    counts = np.bincount(rows.ch * len(REASONS) + status, minlength=nch * len(REASONS)).reshape(nch, len(REASONS))
    chans = []
    for ci, c in enumerate(rows.channels):
        row = counts[ci]
        total = int(row.sum())
        if total == 0:
            continue
        chans.append(ChannelAssociation(table=c.table, sensor=c.sensor, channel=c.channel, rows=total,
                                        labelled=int(row[R_LABELLED]), associated=int(row[R_ASSOCIATED]),
                                        left_out={REASONS[r]: int(row[r]) for r in range(2, len(REASONS)) if row[r]}))
    labels_out = set(rows.labels) | set(names)
    gates = {"plot_and_link_chi2": options.gate, "track_chi2": options.track_gate,
             "gate_probability": options.gate_probability, "noise_scale": options.noise_scale,
             "range_bias_bound_m": options.range_bias_m, "azimuth_bias_bound_deg": options.azimuth_bias_deg,
             "time_bias_bound_s": options.time_bias_s, "adsb_time_bias_bound_s": options.adsb_time_bias_s,
             "wam_bias_bound_m": options.wam_bias_m, "bias_bound_sigmas": options.bias_bound_sigmas,
             "height_gate_m": options.height_gate_m, "link_min_fraction": options.link_min_fraction}
    return AssociationReport(channels=chans, aircraft=len(labels_out),
                             new_aircraft=sum(1 for nm in names if nm not in set(rows.labels)), gates=gates)

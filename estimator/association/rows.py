"""Rows and channels: every row of every table on the system plane, as flat per-row arrays.

Virtual sensors (:class:`Channel`): one per radar channel (``psr``, ``ssr``, ``modes``), one per ADS-B and
per WAM sensor, each with its bias tolerances as sigmas ``bound / bias_bound_sigmas`` (range ``sig_r`` m,
azimuth ``sig_a`` rad, WAM position ``sig_p`` m per axis, time ``sig_t`` s).

Rows (:class:`Rows`, every array of shape (n,), n = rows of all tables, table after table in the order of
:data:`TABLES`; ``cov`` (n, 3)):

* stamps ``t = time - time_offsets[(sensor, channel)]``;
* radar: range and azimuth less ``position_offsets``, placed on the plane by
  :meth:`estimator.geodesy.RadarGeometry.to_plane` at the Mode C height ``h`` of the height model (``FL * 30.48`` by default). A plot
  without a usable height (PSR, no Mode C, or ``r <= |h - h_s|``) is placed at the nominal height
  ``hnom = h_s + clip(nominal_height_m - h_s, -0.6 r, 0.6 r)`` (``needs_h``; the plot gates move it to the
  candidate's height). Noise: with ``g`` the ground distance to the site, ``e`` the radial unit vector
  (``ux, uy``) and ``c`` its normal, ``s_r = k sigma_range min(r / g, 5)``, ``s_c = k sigma_az g`` and
  ``cov = s_r^2 e e^T + s_c^2 c c^T`` (``k = noise_scale``, sigmas from ``sensors.json``);
* ADS-B and WAM: latitude/longitude through :meth:`estimator.geodesy.StereographicPlane.to_plane`, noise
  ``k^2 sigma^2 I`` with ``sigma = max(EPU_95(NACp) / 2.4477, 3 m)`` (:func:`estimator.nacp.nacp_sigma_m`) or
  ``adsb_sigma_m`` without NACp, ``wam_sigma_m`` for WAM;
* identity: ICAO address (6 hex digits) and Mode 3/A code (4 octal digits) as integers, ``-1`` missing;
  input label as an index into ``Rows.labels``, ``-1`` unlabelled; ``ok`` false for rows without a
  usable position. Bad strings raise :class:`ValueError` naming table, row and column.

The channels reach the numba kernels as :class:`ChannelArrays` (one array (C,) per property).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from estimator import geodesy
from estimator.atmosphere import flight_level_heights
from estimator.heights import CONVENTION, HeightModel
from estimator.association.options import AssociationOptions
from estimator.nacp import nacp_sigma_m
from estimator.types import Recording

__all__ = [
    "KIND_PSR",
    "KIND_SSR",
    "KIND_MODES",
    "KIND_ADSB",
    "KIND_WAM",
    "SOURCE_PRIORITY",
    "TABLES",
    "MIN_ADSB_SIGMA_M",
    "Channel",
    "Rows",
    "collect_rows",
    "ChannelArrays",
    "channel_arrays",
]

KIND_PSR, KIND_SSR, KIND_MODES, KIND_ADSB, KIND_WAM = range(5)
"""Kind of a channel; the radar kinds are ``<= KIND_MODES``."""
_RADAR_KIND = {"psr": KIND_PSR, "ssr": KIND_SSR, "modes": KIND_MODES}
SOURCE_PRIORITY = {KIND_ADSB: 0, KIND_WAM: 1, KIND_MODES: 2, KIND_SSR: 3, KIND_PSR: 4}
"""Preferred trajectory source when several strands of one aircraft cover a time (densest/most precise first)."""

TABLES: tuple[str, ...] = ("radar", "adsb", "wam")

MIN_ADSB_SIGMA_M = 3.0
"""Floor of an ADS-B report's per-axis sigma in the association's gates."""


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


@dataclass(frozen=True)
class Channel:
    """One virtual sensor. Bias tolerances are sigmas (bound / bias_bound_sigmas); angles in radians."""

    table: str
    sensor: str
    channel: str
    kind: int
    site_x: float = math.nan
    site_y: float = math.nan
    site_alt: float = math.nan
    rho: float = math.nan  # mean radius of curvature at the site (sphere of the height shift)
    revisit: float = 0.0  # shortest interval between two rows of one aircraft
    period: float = 1.0  # nominal update interval
    sig_t: float = 0.0
    sig_r: float = 0.0
    sig_a: float = 0.0
    sig_p: float = 0.0


@dataclass(frozen=True)
class Rows:
    """All rows of all tables, flat, shape (n,) each; ``cov`` is the plane noise ``[xx, xy, yy]`` (n, 3)."""

    channels: list[Channel]
    table_offset: dict[str, int]
    ch: np.ndarray
    kind: np.ndarray
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    h: np.ndarray
    cov: np.ndarray
    ux: np.ndarray  # radial unit vector from the radar site on the plane (0 for ADS-B/WAM)
    uy: np.ndarray
    rng: np.ndarray  # slant range (radar), nan otherwise
    hnom: np.ndarray  # height used to place a row without height, nan otherwise
    addr: np.ndarray  # int64, -1 missing
    code: np.ndarray  # int64, -1 missing
    lab: np.ndarray  # int64 index into labels, -1 unlabelled
    labels: list[str]
    ok: np.ndarray  # position usable
    needs_h: np.ndarray  # radar row placed with a nominal height (PSR, no Mode C)

    @property
    def n(self) -> int:
        """Number of rows."""
        return int(self.t.shape[0])


def _mean_radius(lat_deg: float) -> float:
    """Gaussian mean radius of curvature ``sqrt(M N)`` of the WGS84 ellipsoid at latitude ``lat_deg``."""
    s = math.sin(math.radians(lat_deg))
    w2 = 1.0 - geodesy.WGS84_E2 * s * s
    n = geodesy.WGS84_A / math.sqrt(w2)
    m = n * (1.0 - geodesy.WGS84_E2) / w2
    return math.sqrt(m * n)


def _check_offsets(name: str, offsets: dict | None, known: set[tuple[str, str]]) -> dict:
    """``offsets`` keyed by ``(sensor, channel)`` tuples; a :class:`ValueError` names any unknown key."""
    offsets = dict(offsets or {})
    bad = sorted(k for k in offsets if tuple(k) not in known)
    if bad:
        raise ValueError(f"{name} names unknown (sensor, channel) keys {bad}; known: {sorted(known)}")
    return {tuple(k): v for k, v in offsets.items()}


def collect_rows(
    recording: Recording,
    options: AssociationOptions,
    time_offsets: dict | None,
    position_offsets: dict | None,
    height_model: HeightModel = CONVENTION,
) -> Rows:
    """Every row of ``recording`` on the plane (module docstring), stamps and radar plots corrected by the
    offsets (keyed ``(sensor, channel)``; :class:`ValueError` for unknown keys, sensors or bad strings).
    Mode C heights through ``height_model`` (:func:`estimator.atmosphere.flight_level_heights`)."""
    setup = recording.setup
    plane = geodesy.StereographicPlane(*setup.projection_center)
    k_sig = 1.0 / options.bias_bound_sigmas
    channels: list[Channel] = []
    ch_index: dict[tuple[str, str, str], int] = {}
    for r in setup.radars:
        sxy = plane.to_plane(r.lat_deg, r.lon_deg)[0]
        for c in r.channels:
            ch_index[("radar", r.id, c)] = len(channels)
            channels.append(
                Channel(
                    "radar",
                    r.id,
                    c,
                    _RADAR_KIND[c],
                    site_x=float(sxy[0]),
                    site_y=float(sxy[1]),
                    site_alt=float(r.alt_m),
                    rho=_mean_radius(r.lat_deg),
                    revisit=0.5 * r.rotation_period_s,
                    period=float(r.rotation_period_s),
                    sig_t=options.time_bias_s * k_sig,
                    sig_r=options.range_bias_m * k_sig,
                    sig_a=math.radians(options.azimuth_bias_deg) * k_sig,
                )
            )
    for a in setup.adsb:
        ch_index[("adsb", a.id, "adsb")] = len(channels)
        channels.append(Channel("adsb", a.id, "adsb", KIND_ADSB, sig_t=options.adsb_time_bias_s * k_sig))
    for w in setup.wam:
        ch_index[("wam", w.id, "wam")] = len(channels)
        channels.append(
            Channel(
                "wam", w.id, "wam", KIND_WAM, sig_t=options.wam_time_bias_s * k_sig, sig_p=options.wam_bias_m * k_sig
            )
        )
    known = {(s, c) for _, s, c in ch_index}
    t_off = _check_offsets("time_offsets", time_offsets, known)
    p_off = _check_offsets("position_offsets", position_offsets, {(s, c) for tb, s, c in ch_index if tb == "radar"})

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
                    raise ValueError(
                        f"radar table, row {i}, columns sensor/channel: {s!r}/{c!r} is not a channel "
                        "declared in sensors.json"
                    )
                chan[pair_key == pk] = ch_index[key]
        else:
            chan = np.empty(n, dtype=np.int64)
            for si, s in enumerate(sensors):
                key = (tname, s, tname)
                if key not in ch_index:
                    i = int(np.flatnonzero(s_inv == si)[0])
                    raise ValueError(
                        f"{tname} table, row {i}, column sensor: {s!r} is not a {tname} sensor declared in sensors.json"
                    )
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
        h = flight_level_heights(height_model, tbl.flight_level)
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
                cov[sel, 0] = s_r**2 * ex * ex + s_c**2 * ey * ey
                cov[sel, 1] = (s_r**2 - s_c**2) * ex * ey
                cov[sel, 2] = s_r**2 * ey * ey + s_c**2 * ex * ex
        else:
            ok = np.isfinite(tbl.lat_deg) & np.isfinite(tbl.lon_deg) & np.isfinite(t) & (np.abs(tbl.lat_deg) < 90)
            if ok.any():
                xy = plane.to_plane(tbl.lat_deg[ok], tbl.lon_deg[ok])
                x[ok], y[ok] = xy[:, 0], xy[:, 1]
            if tname == "adsb":
                sig = nacp_sigma_m(tbl.nacp)  # the estimator's one NACp table; nan for NACp 0 or missing
                sig = np.where(np.isfinite(sig), np.maximum(sig, MIN_ADSB_SIGMA_M), options.adsb_sigma_m)
            else:
                sig = np.full(n, options.wam_sigma_m)
            sig = sig * options.noise_scale
            cov[:, 0] = sig**2
            cov[:, 2] = sig**2
        track = np.asarray(tbl.track)
        labelled = track != ""
        label_parts.append(track[labelled])
        parts[tname] = dict(
            ch=chan,
            kind=kind,
            t=t,
            x=x,
            y=y,
            h=h,
            cov=cov,
            ux=ux,
            uy=uy,
            rng=rng,
            hnom=hnom,
            addr=addr,
            code=code,
            ok=ok,
            needs_h=needs_h,
            labelled=labelled,
        )

    if label_parts:
        all_labels = np.concatenate(label_parts) if len(label_parts) > 1 else label_parts[0]
    else:
        all_labels = np.zeros(0, dtype="<U1")
    labels, lab_inv = _factorize(all_labels) if all_labels.size else ([], np.zeros(0, dtype=np.int64))
    pos = 0
    for tname, p in parts.items():
        lab = np.full(p["t"].shape[0], -1, dtype=np.int64)
        m = int(p["labelled"].sum())
        lab[p["labelled"]] = lab_inv[pos : pos + m]
        pos += m
        p["lab"] = lab
        del p["labelled"]
    names = ["ch", "kind", "t", "x", "y", "h", "cov", "ux", "uy", "rng", "hnom", "addr", "code", "lab", "ok", "needs_h"]
    if parts:
        cat = {k: np.concatenate([p[k] for p in parts.values()]) for k in names}
    else:
        cat = {k: np.zeros((0, 3) if k == "cov" else 0) for k in names}
    return Rows(channels=channels, table_offset=table_offset, labels=labels, **cat)


class ChannelArrays(NamedTuple):
    """The channels as arrays (C,) for the numba kernels, indexed by a row's or strand's channel.

    ``kind`` (int64, ``KIND_*``); radar site ``sx, sy`` on the plane, height ``alt`` and mean radius of
    curvature ``rho`` (0, 0, 0 and the WGS84 semi-major axis for ADS-B/WAM); bias tolerance sigmas
    ``sr`` (range, m), ``sa`` (azimuth, rad), ``sp`` (WAM position, m), ``st`` (time, s); ``rev`` shortest
    interval between two rows of one aircraft, ``period`` nominal update interval (s).
    """

    kind: np.ndarray
    sx: np.ndarray
    sy: np.ndarray
    alt: np.ndarray
    rho: np.ndarray
    sr: np.ndarray
    sa: np.ndarray
    sp: np.ndarray
    st: np.ndarray
    rev: np.ndarray
    period: np.ndarray


def channel_arrays(rows: Rows) -> ChannelArrays:
    """:class:`ChannelArrays` of ``rows.channels``."""
    chs = rows.channels
    return ChannelArrays(
        kind=np.array([c.kind for c in chs], dtype=np.int64),
        sx=np.array([c.site_x if c.kind <= KIND_MODES else 0.0 for c in chs]),
        sy=np.array([c.site_y if c.kind <= KIND_MODES else 0.0 for c in chs]),
        alt=np.array([c.site_alt if c.kind <= KIND_MODES else 0.0 for c in chs]),
        rho=np.array([c.rho if c.kind <= KIND_MODES else geodesy.WGS84_A for c in chs]),
        sr=np.array([c.sig_r for c in chs]),
        sa=np.array([c.sig_a for c in chs]),
        sp=np.array([c.sig_p for c in chs]),
        st=np.array([c.sig_t for c in chs]),
        rev=np.array([c.revisit for c in chs]),
        period=np.array([c.period for c in chs]),
    )

"""Measurement tables -> ASTERIX files (CAT048 + CAT034 radar, CAT021 ADS-B, CAT020 WAM).

:func:`write_asterix` writes one raw file of concatenated data blocks per table kind, records sorted by
time, consecutive records of one sensor and category packed into a data block (at most
``records_per_block``). Values are quantised by rounding to the nearest LSB (half to even):

* time of day ``tod = t - midnight(setup.date)`` modulo 86,400 s, LSB 1/128 s (I048/140, I034/030,
  I021/071, I020/140); all times must lie at or after midnight of ``setup.date`` and consecutive times
  of one file less than 12 h apart, so that the reader's roll-over rule restores the day;
* I048/040 RHO 1/256 NM (range < 256 NM), THETA 360/2^16 deg; I048/090, I020/090 1/4 FL (14 bit
  signed), I021/145 1/4 FL (16 bit); I021/131 180/2^30 deg; I020/041 180/2^25 deg;
* I021/140 and I020/105 geometric height 6.25 ft (16 bit signed), written where ``geometric_height_m`` is
  known (|height| < 62,423 m);
* I048/020 TYP: psr -> 1 (single PSR), ssr -> 2 (single SSR), modes -> 5 (Mode S roll-call);
* I048/161, I021/161, I020/161: rows sharing a ``track`` label get the same track number (1..4095,
  in order of first appearance, cycling) — ASTERIX has no room for the label itself.

Per radar, CAT034 north markers (I034/000 = 1) are written every ``rotation_period_s``, phased so that
the antenna points north at the marker: the phase is the circular mean of ``t - azimuth / 360 * T`` over
the radar's plots. Each marker carries I034/041 (the rotation period), I034/050 (a subfield per configured
channel: PSR, SSR, MDS) and I034/120 (the radar position).

``engine="libasterix"`` (default) builds every record with libasterix's ``create`` (~5,000 records/s);
``engine="fast"`` packs the same octets directly (~100,000 records/s; tested byte-identical).

Memory: :class:`TableEncoder` (what :func:`write_asterix` runs per file) takes a table whole or in slices
(:meth:`TableEncoder.add`) and keeps only the records' quantised fields as small integer arrays (about 40
bytes a record, CAT048) and, for radar plots, each radar's north-marker phase sum; :meth:`TableEncoder.write`
sorts the records by time (about 50 bytes a record more while it sorts: measured ~90 bytes a record in all on
1.1 M plots) and writes the file ``chunk_records`` records at a time. Neither the file's octets nor a Python
object per record of the whole table are ever held.

Fixed fields written: I048/020 SIM/RDP/SPI/RAB 0 and no extension; I048/070 and I048/090 V = G = L = 0;
I021/040 ATP 0 (24-bit ICAO address), ARC 0 (25 ft), no extension; I021/090 NUCr/NACv 0, NUCp/NIC 0,
NIC-baro 0, SIL 0 (written only where ``nacp`` is known); I020/020 MS = 1 where an address is known, else
SSR = 1; I034/050 COM all 0, a PSR/SSR subfield with CHAB 1 (channel A) per configured channel, MDS likewise.
"""

from __future__ import annotations

import datetime as _dt
import re
from pathlib import Path
from typing import BinaryIO

import numpy as np

from estimator.types import AdsbReports, RadarPlots, Recording, SensorSetup, WamReports

CAT048_EDITION = "1.32"
CAT034_EDITION = "1.29"
CAT021_EDITION = "2.6"
CAT020_EDITION = "1.10"
TYP_OF_CHANNEL = {"psr": 1, "ssr": 2, "modes": 5}
MAX_GAP_S = 43200.0
FT_M = 0.3048
CHUNK_RECORDS = 8192
"""Records encoded per step of :meth:`TableEncoder.write` (bounds the Python objects alive at a time)."""


def _midnight(setup: SensorSetup) -> float:
    if setup.date is None:
        raise ValueError("write_asterix needs setup.date: ASTERIX carries only the time of day")
    return midnight_of(setup.date)


def midnight_of(date: str) -> float:
    """Epoch seconds of 00:00 UTC of ``date`` (``YYYY-MM-DD``), the origin of the written times of day."""
    d = _dt.date.fromisoformat(date)
    return float(_dt.datetime(d.year, d.month, d.day, tzinfo=_dt.timezone.utc).timestamp())


def _raw_tod(time: np.ndarray, midnight: float, what: str) -> np.ndarray:
    """Time-of-day raw values (1/128 s) of epoch times; validates the roll-over assumptions."""
    if np.any(~np.isfinite(time)):
        raise ValueError(f"{what}: time must be finite")
    tod = time - midnight
    if len(tod) and tod.min() < 0:
        i = int(np.argmin(tod))
        raise ValueError(f"{what} row {i}: time {time[i]} is before midnight of setup.date")
    raw = np.round(tod * 128.0).astype(np.int64) % (86400 * 128)
    return raw


def _check_range(values: np.ndarray, lo: float, hi: float, what: str, column: str) -> None:
    bad = np.flatnonzero(np.isfinite(values) & ((values < lo) | (values >= hi)))
    if len(bad):
        i = int(bad[0])
        raise ValueError(f"{what} row {i}, column {column}: {values[i]} outside the encodable range [{lo}, {hi})")


def _sac_sic(setup: SensorSetup, kind: str, ids: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    sensors = {"radar": setup.radars, "adsb": setup.adsb, "wam": setup.wam}[kind]
    codes = {s.id: (s.sac, s.sic) for s in sensors}
    sac = np.zeros(len(ids), np.int64)
    sic = np.zeros(len(ids), np.int64)
    for sid in np.unique(ids).tolist():
        if sid not in codes:
            raise ValueError(f"{what}: sensor {sid!r} is not a {kind} sensor of the setup")
        a, c = codes[sid]
        if a is None or c is None:
            raise ValueError(f"{what}: sensor {sid!r} has no sac/sic, which ASTERIX needs to name it")
        m = ids == sid
        sac[m], sic[m] = a, c
    return sac, sic


def _octal(codes: np.ndarray, what: str) -> np.ndarray:
    out = np.full(len(codes), -1, np.int64)
    for i, c in enumerate(codes.tolist()):
        if c:
            if len(c) != 4 or any(ch not in "01234567" for ch in c):
                raise ValueError(f"{what} row {i}, column mode3a: {c!r} is not 4 octal digits")
            out[i] = int(c, 8)
    return out


def _hex(addresses: np.ndarray, what: str) -> np.ndarray:
    out = np.full(len(addresses), -1, np.int64)
    uniq, inv = np.unique(addresses, return_inverse=True)
    vals = np.full(len(uniq), -1, np.int64)
    for k, a in enumerate(uniq.tolist()):
        if a:
            try:
                v = int(a, 16)
            except ValueError:
                v = -1
            if v < 0 or v >= 1 << 24 or len(a) > 6:
                i = int(np.flatnonzero(addresses == a)[0])
                raise ValueError(f"{what} row {i}, column address: {a!r} is not a 24-bit hex address")
            vals[k] = v
    out[:] = vals[inv]
    return out


def _track_numbers(track: np.ndarray, labels: dict[str, int] | None = None) -> np.ndarray:
    """Track numbers of the labels (-1 for none): 1..4095 in order of first appearance, cycling; ``labels``
    carries the numbering from one slice of a table to the next."""
    out = np.full(len(track), -1, np.int64)
    labels = {} if labels is None else labels
    for i, t in enumerate(track.tolist()):
        if t:
            out[i] = labels.setdefault(t, len(labels) % 4095 + 1)
    return out


def _fl_raw(fl: np.ndarray, bits: int, what: str, column: str = "flight_level") -> np.ndarray:
    """Two's complement raw flight levels (1/4 FL) of ``bits`` bits; -1 where ``fl`` is nan."""
    half = 2 ** (bits - 1)
    ok = np.isfinite(fl)
    raw = np.where(ok, np.round(np.where(ok, fl, 0.0) * 4.0), 0.0)
    _check_range(np.where(ok, raw, np.nan), -half, half, what, column + " (in 1/4 FL)")
    return np.where(ok, raw.astype(np.int64) & ((1 << bits) - 1), -1)


def _height_raw(h_m: np.ndarray, what: str) -> np.ndarray:
    """Two's complement raw geometric heights (6.25 ft, 16 bit); -1 where ``h_m`` is nan."""
    ok = np.isfinite(h_m)
    raw = np.where(ok, np.round(np.where(ok, h_m, 0.0) / (6.25 * FT_M)), 0.0)
    _check_range(np.where(ok, raw, np.nan), -32768, 32767, what, "geometric_height_m (in 6.25 ft)")
    return np.where(ok, raw.astype(np.int64) & 0xFFFF, -1)


def _latlon_raw(v: np.ndarray, lsb: float, bits: int, what: str, column: str) -> np.ndarray:
    _check_range(v, -180.0, 180.0, what, column)
    return (np.round(v / lsb).astype(np.int64)) & ((1 << bits) - 1)


# ---------------------------------------------------------------------------------------------
# record columns (raw values; -1 = item absent)
# ---------------------------------------------------------------------------------------------


def _cat048_rows(
    t: RadarPlots, setup: SensorSetup, midnight: float, labels: dict[str, int] | None = None
) -> dict[str, np.ndarray]:
    what = "radar table"
    sac, sic = _sac_sic(setup, "radar", t.sensor, what)
    bad = [c for c in np.unique(t.channel).tolist() if c not in TYP_OF_CHANNEL]
    if bad:
        raise ValueError(f"{what}: unknown channel {bad[0]!r}")
    typ = np.zeros(len(t), np.int64)
    for ch, v in TYP_OF_CHANNEL.items():
        typ[t.channel == ch] = v
    rng_nm = t.range_m / 1852.0
    _check_range(rng_nm, 0.0, 256.0, what, "range_m")
    if np.any(~np.isfinite(rng_nm)) or np.any(~np.isfinite(t.azimuth_deg)):
        raise ValueError(f"{what}: range_m and azimuth_deg must be finite")
    rho = np.round(rng_nm * 256.0).astype(np.int64)
    if np.any(rho > 0xFFFF):
        raise ValueError(f"{what}: range rounds beyond 256 NM")
    theta = np.round(np.mod(t.azimuth_deg, 360.0) / 360.0 * 65536.0).astype(np.int64) % 65536
    secondary = t.channel != "psr"
    return {
        "cat": np.full(len(t), 48),
        "sac": sac,
        "sic": sic,
        "time": t.time,
        "tod": _raw_tod(t.time, midnight, what),
        "typ": typ,
        "rho": rho,
        "theta": theta,
        "m3a": np.where(secondary, _octal(t.mode3a, what), -1),
        "fl": np.where(secondary, _fl_raw(t.flight_level, 14, what), -1),
        "address": np.where(secondary, _hex(t.address, what), -1),
        "track_number": _track_numbers(t.track, labels),
    }


PhaseSums = dict[str, tuple[complex, float, float]]
"""Per radar id: the sum of ``exp(2 pi i (t - azimuth / 360 * T) / T)`` over its plots, their first and last time."""


def _phase_sums(t: RadarPlots, setup: SensorSetup) -> PhaseSums:
    """The north-marker phase sums of the plots of ``t`` (one slice of a radar table)."""
    out: PhaseSums = {}
    for r in setup.radars:
        m = t.sensor == r.id
        if not m.any():
            continue
        T = float(r.rotation_period_s)
        if not (T > 0):
            raise ValueError(f"radar {r.id}: rotation_period_s must be positive to write north markers")
        z = np.sum(np.exp(2j * np.pi * (t.time[m] - t.azimuth_deg[m] / 360.0 * T) / T))
        out[r.id] = (complex(z), float(t.time[m].min()), float(t.time[m].max()))
    return out


def _add_phase_sums(total: PhaseSums, more: PhaseSums) -> None:
    for rid, (z, lo, hi) in more.items():
        if rid in total:
            z0, lo0, hi0 = total[rid]
            z, lo, hi = z0 + z, min(lo0, lo), max(hi0, hi)
        total[rid] = (z, lo, hi)


def _north_markers(sums: PhaseSums, setup: SensorSetup, midnight: float) -> dict[str, np.ndarray]:
    """CAT034 north markers of the radars with plots, phased on the circular mean of the plots' north
    crossings (the angle of their phase sum)."""
    times: list[np.ndarray] = []
    sensors: list[str] = []
    for r in setup.radars:
        if r.id not in sums:
            continue
        T = float(r.rotation_period_s)
        z, tmin, tmax = sums[r.id]
        t0 = np.angle(z) / (2 * np.pi) * T
        k0 = np.ceil((max(tmin - T, midnight) - t0) / T)
        k1 = np.floor((tmax - t0) / T)
        nm = t0 + T * np.arange(k0, k1 + 1)
        times.append(nm)
        sensors += [r.id] * len(nm)
    time = np.concatenate(times) if times else np.zeros(0)
    ids = np.array(sensors, dtype=str)
    sac, sic = _sac_sic(setup, "radar", ids, "radar table")
    per = {r.id: r for r in setup.radars}
    n = len(time)
    rot = np.array([int(round(per[s].rotation_period_s * 128.0)) for s in sensors], dtype=np.int64)
    if np.any(rot > 0xFFFF):
        raise ValueError("rotation_period_s beyond the 512 s that I034/041 can hold")
    cfg = np.array(
        [sum(1 << k for k, ch in ((2, "psr"), (1, "ssr"), (0, "modes")) if ch in per[s].channels) for s in sensors],
        dtype=np.int64,
    )
    lat = np.array([per[s].lat_deg for s in sensors], dtype=np.float64)
    lon = np.array([per[s].lon_deg for s in sensors], dtype=np.float64)
    hgt = np.array([round(per[s].alt_m) for s in sensors], dtype=np.int64)
    return {
        "cat": np.full(n, 34),
        "sac": sac,
        "sic": sic,
        "time": time,
        "tod": _raw_tod(time, midnight, "north markers"),
        "rotation": rot,
        "cfg": cfg,
        "hgt": hgt & 0xFFFF,
        "lat": _latlon_raw(lat, 180.0 / 2**23, 24, "radar site", "lat_deg"),
        "lon": _latlon_raw(lon, 180.0 / 2**23, 24, "radar site", "lon_deg"),
    }


def _cat021_rows(
    t: AdsbReports, setup: SensorSetup, midnight: float, labels: dict[str, int] | None = None
) -> dict[str, np.ndarray]:
    what = "adsb table"
    sac, sic = _sac_sic(setup, "adsb", t.sensor, what)
    nacp = np.where(np.isfinite(t.nacp), np.nan_to_num(t.nacp), -1).astype(np.int64)
    if np.any(nacp > 15):
        raise ValueError(f"{what}: nacp above 15")
    if np.any(~np.isfinite(t.lat_deg)) or np.any(~np.isfinite(t.lon_deg)):
        raise ValueError(f"{what}: lat_deg and lon_deg must be finite")
    return {
        "cat": np.full(len(t), 21),
        "sac": sac,
        "sic": sic,
        "time": t.time,
        "tod": _raw_tod(t.time, midnight, what),
        "lat": _latlon_raw(t.lat_deg, 180.0 / 2**30, 32, what, "lat_deg"),
        "lon": _latlon_raw(t.lon_deg, 180.0 / 2**30, 32, what, "lon_deg"),
        "address": _hex(t.address, what),
        "fl": _fl_raw(t.flight_level, 16, what),
        "nacp": nacp,
        "track_number": _track_numbers(t.track, labels),
        "gh": _height_raw(t.geometric_height_m, what),
    }


def _cat020_rows(
    t: WamReports, setup: SensorSetup, midnight: float, labels: dict[str, int] | None = None
) -> dict[str, np.ndarray]:
    what = "wam table"
    sac, sic = _sac_sic(setup, "wam", t.sensor, what)
    if np.any(~np.isfinite(t.lat_deg)) or np.any(~np.isfinite(t.lon_deg)):
        raise ValueError(f"{what}: lat_deg and lon_deg must be finite")
    address = _hex(t.address, what)
    return {
        "cat": np.full(len(t), 20),
        "sac": sac,
        "sic": sic,
        "time": t.time,
        "tod": _raw_tod(t.time, midnight, what),
        "lat": _latlon_raw(t.lat_deg, 180.0 / 2**25, 32, what, "lat_deg"),
        "lon": _latlon_raw(t.lon_deg, 180.0 / 2**25, 32, what, "lon_deg"),
        "address": address,
        "m3a": _octal(t.mode3a, what),
        "fl": _fl_raw(t.flight_level, 14, what),
        "ms": (address >= 0).astype(np.int64),
        "track_number": _track_numbers(t.track, labels),
        "gh": _height_raw(t.geometric_height_m, what),
    }


# ---------------------------------------------------------------------------------------------
# libasterix records
# ---------------------------------------------------------------------------------------------


def _items048(r: dict) -> dict:
    items = {
        "010": (("SAC", r["sac"]), ("SIC", r["sic"])),
        "140": r["tod"],
        "020": ((("TYP", r["typ"]), ("SIM", 0), ("RDP", 0), ("SPI", 0), ("RAB", 0), None),),
        "040": (("RHO", r["rho"]), ("THETA", r["theta"])),
    }
    if r["m3a"] >= 0:
        items["070"] = (("V", 0), ("G", 0), ("L", 0), 0, ("MODE3A", r["m3a"]))
    if r["fl"] >= 0:
        items["090"] = (("V", 0), ("G", 0), ("FL", r["fl"]))
    if r["address"] >= 0:
        items["220"] = r["address"]
    if r["track_number"] >= 0:
        items["161"] = (0, ("TRN", r["track_number"]))
    return items


def _items034(r: dict) -> dict:
    cfg = r["cfg"]
    com = {"COM": 0}
    if cfg & 4:
        com["PSR"] = (("ANT", 0), ("CHAB", 1), ("OVL", 0), ("MSC", 0), 0)
    if cfg & 2:
        com["SSR"] = (("ANT", 0), ("CHAB", 1), ("OVL", 0), ("MSC", 0), 0)
    if cfg & 1:
        com["MDS"] = (
            ("ANT", 0),
            ("CHAB", 1),
            ("OVLSUR", 0),
            ("MSC", 0),
            ("SCF", 0),
            ("DLF", 0),
            ("OVLSCF", 0),
            ("OVLDLF", 0),
            0,
        )
    return {
        "010": (("SAC", r["sac"]), ("SIC", r["sic"])),
        "000": 1,
        "030": r["tod"],
        "041": r["rotation"],
        "050": com,
        "120": (("HGT", r["hgt"]), ("LAT", r["lat"]), ("LON", r["lon"])),
    }


def _items021(r: dict) -> dict:
    items = {
        "010": (("SAC", r["sac"]), ("SIC", r["sic"])),
        "040": ((("ATP", 0), ("ARC", 0), ("RC", 0), ("RAB", 0), None),),
        "071": r["tod"],
        "131": (("LAT", r["lat"]), ("LON", r["lon"])),
    }
    if r["track_number"] >= 0:
        items["161"] = (0, ("TRNUM", r["track_number"]))
    if r["address"] >= 0:
        items["080"] = r["address"]
    if r["fl"] >= 0:
        items["145"] = r["fl"]
    if r["gh"] >= 0:
        items["140"] = r["gh"]
    if r["nacp"] >= 0:
        items["090"] = (
            (("NUCRNACV", 0), ("NUCPNIC", 0), None),
            (("NICBARO", 0), ("SIL", 0), ("NACP", r["nacp"]), None),
        )
    return items


def _items020(r: dict) -> dict:
    items = {
        "010": (("SAC", r["sac"]), ("SIC", r["sic"])),
        "020": (
            (("SSR", 1 - r["ms"]), ("MS", r["ms"]), ("HF", 0), ("VDL4", 0), ("UAT", 0), ("DME", 0), ("OT", 0), None),
        ),
        "140": r["tod"],
        "041": (("LAT", r["lat"]), ("LON", r["lon"])),
    }
    if r["track_number"] >= 0:
        items["161"] = (0, ("TRN", r["track_number"]))
    if r["m3a"] >= 0:
        items["070"] = (("V", 0), ("G", 0), ("L", 0), 0, ("MODE3A", r["m3a"]))
    if r["fl"] >= 0:
        items["090"] = (("V", 0), ("G", 0), ("FL", r["fl"]))
    if r["address"] >= 0:
        items["220"] = r["address"]
    if r["gh"] >= 0:
        items["105"] = r["gh"]
    return items


_ITEMS = {
    48: (_items048, CAT048_EDITION),
    34: (_items034, CAT034_EDITION),
    21: (_items021, CAT021_EDITION),
    20: (_items020, CAT020_EDITION),
}


Plan = tuple[np.ndarray, np.ndarray, np.ndarray]
"""``(order, cat, starts)`` of :func:`_block_plan`."""


def _block_plan(parts: list[dict[str, np.ndarray]], per_block: int) -> Plan:
    """Merge the record columns of several categories, sort by time and group into data blocks.

    Returns ``(order, cat, starts)``: the records in writing order (time, then part) as indices into the parts'
    records taken one part after the other, the positions in that order where data blocks start (each block
    holds consecutive records of one category and sensor, at most ``per_block`` of them) and each block's
    category. Memory: the order and keys (12 bytes a record) kept, the sorted times (16 more) while checking."""
    time = np.concatenate([p["time"] for p in parts])
    order = np.argsort(time, kind="stable")  # ties: part order, then row order
    if len(order) > 1 and np.max(np.diff(time[order])) >= MAX_GAP_S:
        raise ValueError("consecutive records more than 12 h apart: the time of day would be ambiguous")
    del time
    key = np.concatenate([_block_key(p) for p in parts])[order]
    starts = _block_starts(key, per_block)
    return order, (key[starts] >> 16).astype(np.int64), starts


def _block_key(part: dict[str, np.ndarray]) -> np.ndarray:
    """Category, SAC and SIC of each record as one int32 (records of one key may share a data block)."""
    return (part["cat"].astype(np.int32) << 16) | (part["sac"].astype(np.int32) << 8) | part["sic"].astype(np.int32)


def _block_starts(key: np.ndarray, per_block: int) -> np.ndarray:
    """Start positions of the data blocks: a new block where ``key`` changes and every ``per_block`` records
    within a run of one key."""
    n = len(key)
    if n == 0:
        return np.zeros(0, np.int64)
    run_start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    blocks_per_run = -(-np.diff(np.r_[run_start, n]) // per_block)
    first_block = np.cumsum(blocks_per_run) - blocks_per_run
    k = np.arange(int(blocks_per_run.sum())) - np.repeat(first_block, blocks_per_run)
    return np.repeat(run_start, blocks_per_run) + per_block * k


def _record_dicts(parts: list[dict[str, np.ndarray]], which: np.ndarray, local: np.ndarray) -> list[dict]:
    """The records ``(which[i], local[i])`` as dicts of Python ints (every column but ``time``), in that order."""
    out: list[dict] = [{}] * len(which)
    for k, p in enumerate(parts):
        pos = np.flatnonzero(which == k)
        if not len(pos):
            continue
        idx = local[pos]
        names = [name for name in p if name != "time"]
        values = zip(*(p[name][idx].tolist() for name in names))
        for i, row in zip(pos.tolist(), values):
            out[i] = dict(zip(names, row))
    return out


def _block_libasterix(cat: int, rows: list[dict]) -> bytes:
    from recording.asterix.specs import spec_class

    make, edition = _ITEMS[cat]
    spec = spec_class(cat, edition)
    return spec.create([spec.cv_record.create(make(r)) for r in rows]).unparse().to_bytes()


def _pack_record(cat: int, r: dict) -> bytes:
    """Octets of one record, packed directly (same layout as libasterix's ``create``)."""
    items: list[tuple[int, bytes]] = []

    def put(frn: int, value: int, nbytes: int) -> None:
        items.append((frn, int(value).to_bytes(nbytes, "big")))

    put(1, (r["sac"] << 8) | r["sic"], 2)
    if cat == 48:
        put(2, r["tod"], 3)
        put(3, r["typ"] << 5, 1)
        put(4, (r["rho"] << 16) | r["theta"], 4)
        if r["m3a"] >= 0:
            put(5, r["m3a"], 2)
        if r["fl"] >= 0:
            put(6, r["fl"], 2)
        if r["address"] >= 0:
            put(8, r["address"], 3)
        if r["track_number"] >= 0:
            put(11, r["track_number"], 2)
    elif cat == 34:
        put(2, 1, 1)
        put(3, r["tod"], 3)
        put(5, r["rotation"], 2)
        cfg = r["cfg"]
        prim = 0x80 | (0x10 if cfg & 4 else 0) | (0x08 if cfg & 2 else 0) | (0x04 if cfg & 1 else 0)
        body = (
            bytes([prim, 0])
            + (b"\x20" if cfg & 4 else b"")
            + (b"\x20" if cfg & 2 else b"")
            + (b"\x20\x00" if cfg & 1 else b"")
        )
        items.append((6, body))
        items.append(
            (11, int(r["hgt"]).to_bytes(2, "big") + int(r["lat"]).to_bytes(3, "big") + int(r["lon"]).to_bytes(3, "big"))
        )
    elif cat == 21:
        put(2, 0x00, 1)  # ATP 0 (24-bit ICAO address), ARC 0 (25 ft)
        if r["track_number"] >= 0:
            put(3, r["track_number"], 2)
        put(5, r["tod"], 3)
        put(7, (r["lat"] << 32) | r["lon"], 8)
        if r["address"] >= 0:
            put(11, r["address"], 3)
        if r["gh"] >= 0:
            put(16, r["gh"], 2)
        if r["nacp"] >= 0:
            items.append((17, bytes([0x01, r["nacp"] << 1])))
        if r["fl"] >= 0:
            put(21, r["fl"], 2)
    elif cat == 20:
        put(2, 0x40 if r["ms"] else 0x80, 1)
        put(3, r["tod"], 3)
        put(4, (r["lat"] << 32) | r["lon"], 8)
        if r["track_number"] >= 0:
            put(6, r["track_number"], 2)
        if r["m3a"] >= 0:
            put(8, r["m3a"], 2)
        if r["fl"] >= 0:
            put(10, r["fl"], 2)
        if r["address"] >= 0:
            put(12, r["address"], 3)
        if r["gh"] >= 0:
            put(15, r["gh"], 2)
    items.sort()
    nfspec = (items[-1][0] + 6) // 7
    fspec = bytearray(nfspec)
    for frn, _ in items:
        byte, bit = divmod(frn - 1, 7)
        fspec[byte] |= 0x80 >> bit
    for k in range(nfspec - 1):
        fspec[k] |= 1
    return bytes(fspec) + b"".join(b for _, b in items)


def _block_fast(cat: int, rows: list[dict]) -> bytes:
    body = b"".join(_pack_record(cat, r) for r in rows)
    return bytes([cat]) + (len(body) + 3).to_bytes(2, "big") + body


ENGINES = {"libasterix": _block_libasterix, "fast": _block_fast}
"""Data-block encoders: ``encode(category, records) -> octets`` (records as dicts of raw values)."""


def _write_blocks(fh: BinaryIO, parts: list[dict[str, np.ndarray]], plan: Plan, engine: str, chunk_records: int) -> int:
    """Write the records of ``parts`` as the data blocks of ``plan`` (:func:`_block_plan`), about
    ``chunk_records`` records at a time; returns the octets written."""
    order, cat, starts = plan
    ends = np.r_[starts[1:], len(order)].astype(np.int64)
    first_row = np.cumsum([0] + [len(p["time"]) for p in parts])
    encode = ENGINES[engine]
    group = starts // chunk_records
    firsts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]]) if len(starts) else np.zeros(0, np.int64)
    written = 0
    for g0, g1 in zip(firsts.tolist(), np.r_[firsts[1:], len(starts)].astype(np.int64).tolist()):
        lo, hi = int(starts[g0]), int(ends[g1 - 1])
        which = np.searchsorted(first_row[1:], order[lo:hi], side="right")
        records = _record_dicts(parts, which, order[lo:hi] - first_row[which])
        data = b"".join(
            encode(int(c), records[b0 - lo : b1 - lo])
            for c, b0, b1 in zip(cat[g0:g1].tolist(), starts[g0:g1].tolist(), ends[g0:g1].tolist())
        )
        fh.write(data)
        written += len(data)
    return written


_ROWS = {"radar": _cat048_rows, "adsb": _cat021_rows, "wam": _cat020_rows}
_COMPACT = {
    "cat": np.uint8,
    "sac": np.uint8,
    "sic": np.uint8,
    "typ": np.int8,
    "nacp": np.int8,
    "ms": np.int8,
    "m3a": np.int16,
    "track_number": np.int16,
    "tod": np.int32,
    "rho": np.int32,
    "theta": np.int32,
    "fl": np.int32,
    "address": np.int32,
    "gh": np.int32,
}
"""Storage type of each raw record column (every raw value fits; ``time`` stays float64, others int64)."""
_ROW = re.compile(r"\brow (\d+)")


def _compact(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {name: col.astype(_COMPACT.get(name, col.dtype), copy=False) for name, col in columns.items()}


class TableEncoder:
    """The records of one file: a radar table (CAT048 plots, CAT034 north markers), an ADS-B table (CAT021) or a
    WAM table (CAT020) of ``setup``'s sensors, times of day counted from ``midnight`` (epoch seconds).

    :meth:`add` takes the table whole or in consecutive slices and keeps their quantised record fields;
    :meth:`write` writes the file. A value ASTERIX cannot carry raises ``ValueError`` in :meth:`add` naming
    the row (counted over all slices) and column; the 12-hour rule on consecutive times is checked in
    :meth:`write` before anything is written.
    """

    def __init__(self, kind: str, setup: SensorSetup, midnight: float, *, north_markers: bool = True) -> None:
        if kind not in _ROWS:
            raise ValueError(f"kind must be one of {sorted(_ROWS)}, not {kind!r}")
        self.kind = kind
        self.setup = setup
        self.midnight = float(midnight)
        self.north_markers = north_markers and kind == "radar"
        self.rows = 0
        self._labels: dict[str, int] = {}
        self._slices: list[dict[str, np.ndarray]] = []
        self._sums: PhaseSums = {}

    def add(self, table: RadarPlots | AdsbReports | WamReports) -> None:
        """Quantise the rows of ``table`` (the next slice of the table) and keep them."""
        if not len(table):
            return
        try:
            columns = _ROWS[self.kind](table, self.setup, self.midnight, self._labels)
            if self.north_markers:
                _add_phase_sums(self._sums, _phase_sums(table, self.setup))
        except ValueError as exc:
            if not self.rows:
                raise
            offset = self.rows
            raise ValueError(_ROW.sub(lambda m: f"row {int(m.group(1)) + offset}", str(exc))) from exc
        self._slices.append(_compact(columns))
        self.rows += len(table)

    def parts(self) -> list[dict[str, np.ndarray]]:
        """The record columns: the table's records and, for a radar table, its north markers."""
        if not self._slices:
            return []
        if len(self._slices) > 1:  # one column at a time: only that column's slices are held twice
            names = list(self._slices[0])
            self._slices = [{name: np.concatenate([c.pop(name) for c in self._slices]) for name in names}]
        parts = [self._slices[0]]
        if self.north_markers:
            parts.append(_north_markers(self._sums, self.setup, self.midnight))
        return [p for p in parts if len(p["time"])]

    def write(
        self,
        fh: BinaryIO,
        *,
        engine: str = "libasterix",
        records_per_block: int = 64,
        chunk_records: int = CHUNK_RECORDS,
    ) -> int:
        """Write the data blocks (records sorted by time) to ``fh``; returns the octets written."""
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {sorted(ENGINES)}, not {engine!r}")
        if records_per_block < 1:
            raise ValueError("records_per_block must be at least 1")
        parts = self.parts()
        if not parts:
            return 0
        plan = _block_plan(parts, records_per_block)
        return _write_blocks(fh, parts, plan, engine, max(int(chunk_records), 1))


def write_asterix(
    recording: Recording,
    directory: str | Path,
    *,
    engine: str = "libasterix",
    records_per_block: int = 64,
    north_markers: bool = True,
) -> list[Path]:
    """Write the recording's tables as ASTERIX files in ``directory`` (created if needed).

    Files: ``radar.ast`` (CAT048 plots and, with ``north_markers``, CAT034 north markers per radar),
    ``adsb.ast`` (CAT021 2.6), ``wam.ast`` (CAT020 1.10); only for tables present and non-empty. The
    sensors need ``sac``/``sic`` and the setup a ``date`` (write the same ``sensors.json`` beside the
    files to read them back). Returns the written paths. Raises ``ValueError`` naming the table, row and
    column of a value that ASTERIX cannot carry (see the module docstring for ranges); then no file is
    written.
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {sorted(ENGINES)}, not {engine!r}")
    if records_per_block < 1:
        raise ValueError("records_per_block must be at least 1")
    setup = recording.setup
    midnight = _midnight(setup)
    out_dir = Path(directory)
    encoders: list[tuple[str, TableEncoder]] = []
    for kind in ("radar", "adsb", "wam"):
        table = getattr(recording, kind)
        if table is not None and len(table):
            enc = TableEncoder(kind, setup, midnight, north_markers=north_markers)
            enc.add(table)
            encoders.append((f"{kind}.ast", enc))
    # every file's plan (and so its 12-hour rule) before any file is written
    plans = []
    for name, enc in encoders:
        parts = enc.parts()
        plans.append((name, parts, _block_plan(parts, records_per_block)))
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, parts, plan in plans:
        path = out_dir / name
        with open(path, "wb") as fh:
            _write_blocks(fh, parts, plan, engine, CHUNK_RECORDS)
        written.append(path)
    return written

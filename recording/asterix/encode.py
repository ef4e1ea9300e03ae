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

Fixed fields written: I048/020 SIM/RDP/SPI/RAB 0 and no extension; I048/070 and I048/090 V = G = L = 0;
I021/040 ATP 0 (24-bit ICAO address), ARC 0 (25 ft), no extension; I021/090 NUCr/NACv 0, NUCp/NIC 0,
NIC-baro 0, SIL 0 (written only where ``nacp`` is known); I020/020 MS = 1 where an address is known, else
SSR = 1; I034/050 COM all 0, a PSR/SSR subfield with CHAB 1 (channel A) per configured channel, MDS likewise.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

import numpy as np

from estimator.types import AdsbReports, RadarPlots, Recording, SensorSetup, WamReports

CAT048_EDITION = "1.32"
CAT034_EDITION = "1.29"
CAT021_EDITION = "2.6"
CAT020_EDITION = "1.10"
TYP_OF_CHANNEL = {"psr": 1, "ssr": 2, "modes": 5}
MAX_GAP_S = 43200.0
FT_M = 0.3048


def _midnight(setup: SensorSetup) -> float:
    if setup.date is None:
        raise ValueError("write_asterix needs setup.date: ASTERIX carries only the time of day")
    d = _dt.date.fromisoformat(setup.date)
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


def _track_numbers(track: np.ndarray) -> np.ndarray:
    out = np.full(len(track), -1, np.int64)
    labels: dict[str, int] = {}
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


def _cat048_rows(t: RadarPlots, setup: SensorSetup, midnight: float) -> dict[str, np.ndarray]:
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
        "track_number": _track_numbers(t.track),
    }


def _north_markers(t: RadarPlots, setup: SensorSetup, midnight: float) -> dict[str, np.ndarray]:
    times: list[np.ndarray] = []
    sensors: list[str] = []
    for r in setup.radars:
        m = t.sensor == r.id
        if not m.any():
            continue
        T = float(r.rotation_period_s)
        if not (T > 0):
            raise ValueError(f"radar {r.id}: rotation_period_s must be positive to write north markers")
        phase = np.angle(np.mean(np.exp(2j * np.pi * (t.time[m] - t.azimuth_deg[m] / 360.0 * T) / T)))
        t0 = phase / (2 * np.pi) * T
        tmin, tmax = t.time[m].min(), t.time[m].max()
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


def _cat021_rows(t: AdsbReports, setup: SensorSetup, midnight: float) -> dict[str, np.ndarray]:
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
        "track_number": _track_numbers(t.track),
        "gh": _height_raw(t.geometric_height_m, what),
    }


def _cat020_rows(t: WamReports, setup: SensorSetup, midnight: float) -> dict[str, np.ndarray]:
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
        "track_number": _track_numbers(t.track),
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


def _blocks(parts: list[dict[str, np.ndarray]], per_block: int) -> list[tuple[int, list[tuple[int, int]]]]:
    """Merge the record columns of several categories, sort by time and group into data blocks.

    Returns ``(category, [(part, row), ...])`` per block: consecutive records of one category and sensor,
    at most ``per_block`` of them."""
    if not parts:
        return []
    cat = np.concatenate([p["cat"] for p in parts])
    time = np.concatenate([p["time"] for p in parts])
    sac = np.concatenate([p["sac"] for p in parts])
    sic = np.concatenate([p["sic"] for p in parts])
    which = np.concatenate([np.full(len(p["time"]), k) for k, p in enumerate(parts)])
    local = np.concatenate([np.arange(len(p["time"])) for p in parts])
    order = np.lexsort((which, time))
    t_sorted = time[order]
    if len(t_sorted) > 1 and np.max(np.diff(t_sorted)) >= MAX_GAP_S:
        raise ValueError("consecutive records more than 12 h apart: the time of day would be ambiguous")
    key = (cat * 65536 + sac * 256 + sic)[order]
    out: list[tuple[int, list[tuple[int, int]]]] = []
    start = 0
    n = len(order)
    while start < n:
        stop = start + 1
        while stop < n and stop - start < per_block and key[stop] == key[start]:
            stop += 1
        rows = [(int(which[order[i]]), int(local[order[i]])) for i in range(start, stop)]
        out.append((int(cat[order[start]]), rows))
        start = stop
    return out


def _encode_libasterix(blocks, parts) -> bytes:
    from recording.asterix.specs import spec_class

    chunks: list[bytes] = []
    for cat, rows in blocks:
        make, edition = _ITEMS[cat]
        spec = spec_class(cat, edition)
        recs = []
        for k, i in rows:
            r = {name: int(col[i]) for name, col in parts[k].items() if name != "time"}
            recs.append(spec.cv_record.create(make(r)))
        chunks.append(spec.create(recs).unparse().to_bytes())
    return b"".join(chunks)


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


def _encode_fast(blocks, parts) -> bytes:
    chunks: list[bytes] = []
    cols = [{name: col.tolist() for name, col in p.items() if name != "time"} for p in parts]
    for cat, rows in blocks:
        body = b"".join(_pack_record(cat, {n: v[i] for n, v in cols[k].items()}) for k, i in rows)
        chunks.append(bytes([cat]) + (len(body) + 3).to_bytes(2, "big") + body)
    return b"".join(chunks)


ENGINES = {"libasterix": _encode_libasterix, "fast": _encode_fast}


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
    column of a value that ASTERIX cannot carry (see the module docstring for ranges).
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {sorted(ENGINES)}, not {engine!r}")
    if records_per_block < 1:
        raise ValueError("records_per_block must be at least 1")
    setup = recording.setup
    midnight = _midnight(setup)
    out_dir = Path(directory)
    out_dir.mkdir(parents=True, exist_ok=True)
    files: list[tuple[str, list[dict[str, np.ndarray]]]] = []
    if recording.radar is not None and len(recording.radar):
        parts = [_cat048_rows(recording.radar, setup, midnight)]
        if north_markers:
            parts.append(_north_markers(recording.radar, setup, midnight))
        files.append(("radar.ast", parts))
    if recording.adsb is not None and len(recording.adsb):
        files.append(("adsb.ast", [_cat021_rows(recording.adsb, setup, midnight)]))
    if recording.wam is not None and len(recording.wam):
        files.append(("wam.ast", [_cat020_rows(recording.wam, setup, midnight)]))
    written = []
    for name, parts in files:
        parts = [p for p in parts if len(p["time"])]
        blocks = _blocks(parts, records_per_block)
        data = ENGINES[engine](blocks, parts)
        path = out_dir / name
        path.write_bytes(data)
        written.append(path)
    return written

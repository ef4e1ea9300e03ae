"""ASTERIX recordings -> measurement tables (``RadarPlots``, ``AdsbReports``, ``WamReports``).

Pipeline of :func:`decode_asterix`:

1. container (:mod:`.capture`): raw data blocks, or the UDP payloads of a pcap/pcapng capture with the
   duplicates of redundant LANs removed;
2. data blocks (:func:`.walker.split_blocks`): CAT/LEN framing, bad framing skipped (raw files resync on
   the next plausible block header);
3. records (:func:`.walker.walk_records` + :mod:`.extract`, or libasterix with ``engine="libasterix"``):
   a block that does not parse exactly is skipped whole (libasterix's strict rule), with its offset and
   reason;
4. time: ``t = midnight(date) + tod + 86400 d`` where the day count ``d`` starts at 0 and steps by +1
   (-1) whenever the time of day, taken in stream order over all records, jumps back (forward) by more
   than 43,200 s (midnight roll-over; a late record from before midnight steps back for itself only);
5. sensors: the (SAC, SIC) of I0xx/010 name the ``sensors.json`` sensor of the category's kind
   (CAT048/034 radars, CAT021 ADS-B, CAT020 WAM); unmatched records are counted and dropped;
6. tables with the contract's columns; everything dropped is counted in :class:`AsterixSummary`.

Heights: ADS-B ``geometric_height_m`` from I021/140 and WAM ``geometric_height_m`` from I020/105 (both
6.25 ft, above the WGS-84 ellipsoid; converted with 1 ft = 0.3048 m), empty where the item is absent.

Radar channel from I048/020 TYP: 1 -> psr; 2, 3 (PSR+SSR combined) -> ssr; 4-7 (Mode S all-call /
roll-call, alone or with PSR) -> modes; TYP 0 (no detection) carries no plot. Range = RHO * 1852 m,
azimuth = THETA. Reports flagged simulated (SIM) or test (TST) are dropped; garbled (G) Mode 3/A codes and
flight levels are left empty; PSR plots carry neither.
"""

from __future__ import annotations

import datetime as _dt
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from estimator.types import AdsbReports, RadarPlots, SensorSetup, WamReports
from recording.asterix import walker
from recording.asterix.capture import DEFAULT_DEDUP_WINDOW_S, Segments
from recording.asterix.stream import GZIP_MAGIC, Loaded, load_gzip, load_plain
from recording.asterix.extract import EXTRACTORS, FIELDS, FT_M, NM_M
from recording.asterix.specs import EDITIONS, layout
from recording.asterix.summary import (
    MAX_LISTED_SKIPS,
    AsterixResult,
    AsterixSummary,
    RotationStats,
    SkippedBlock,
    Skips,
)
from recording.errors import RecordingError
from recording.limits import DEFAULT_LIMITS, Limits
from recording.tablefiles import bytes_exceeded, rows_exceeded

HANDLED_CATEGORIES = (20, 21, 34, 48)

DAY_S = 86400.0
ROLLOVER_S = 43200.0

CHANNEL_OF_TYP = np.array(["", "psr", "ssr", "ssr", "modes", "modes", "modes", "modes"])
MODE3A_STRINGS = np.array([f"{c:04o}" for c in range(4096)])


# ------------------------------------------------------------------------------------------------
# record decoding engines
# ------------------------------------------------------------------------------------------------


@dataclass
class _Decoded:
    fields: dict[str, np.ndarray]
    rec_pos: np.ndarray  # int64 buffer positions
    blk_status: np.ndarray  # per block: 0 ok, else walker error code (negative: libasterix reason index)
    blk_err_pos: np.ndarray
    reasons: dict[int, str]


def _decode_fast(buf: np.ndarray, bs: np.ndarray, be: np.ndarray, cat: int, edition: str) -> _Decoded:
    lay = layout(cat, edition)
    rec_pos, _rec_blk, off, ln, status, err_pos, _nrec = walker.walk(buf, bs, be, lay)
    fields = EXTRACTORS[(cat, edition)](buf, off, ln, lay.columns)
    return _Decoded(fields, rec_pos, status, err_pos, walker.ERRORS)


def _decode_libasterix(buf: np.ndarray, bs: np.ndarray, be: np.ndarray, cat: int, edition: str) -> _Decoded:
    from asterix.base import Bits, RawDatablock

    from recording.asterix.reference import REFERENCE, _FLOAT
    from recording.asterix.specs import spec_class

    spec = spec_class(cat, edition)
    conv = REFERENCE[(cat, edition)]
    raw = buf.tobytes()
    rows: list[dict] = []
    pos: list[int] = []
    status = np.zeros(len(bs), np.int32)
    err_pos = np.full(len(bs), -1, np.int64)
    reasons: dict[str, int] = {}
    for k, (s, e) in enumerate(zip(bs.tolist(), be.tolist())):
        db = RawDatablock.parse_single(Bits.from_bytes(raw[s:e]))[0]
        records = spec.cv_uap.parse(db.get_raw_records())
        if isinstance(records, ValueError):
            status[k] = -reasons.setdefault(f"libasterix: {records}", len(reasons) + 1)
            err_pos[k] = s
            continue
        p = s + 3
        for r in records:
            rows.append(conv(r))
            pos.append(p)
            p += len(r.unparse().to_bytes())
    fields = {n: np.array([d[n] for d in rows], dtype=np.float64 if n in _FLOAT else np.int64) for n in FIELDS[cat]}
    return _Decoded(fields, np.asarray(pos, np.int64), status, err_pos, {-v: k for k, v in reasons.items()})


ENGINES = {"fast": _decode_fast, "libasterix": _decode_libasterix}


# ------------------------------------------------------------------------------------------------
# decode_asterix
# ------------------------------------------------------------------------------------------------


def _midnight(date: str, filename: str) -> float:
    try:
        d = _dt.date.fromisoformat(date)
    except (TypeError, ValueError) as e:
        raise RecordingError(filename, f"sensors.json date {date!r} is not YYYY-MM-DD ({e})", column="date") from e
    return float(_dt.datetime(d.year, d.month, d.day, tzinfo=_dt.timezone.utc).timestamp())


def _matcher(setup: SensorSetup, kind: str) -> dict[int, str]:
    sensors = {"radar": setup.radars, "adsb": setup.adsb, "wam": setup.wam}[kind]
    return {(s.sac << 8) | s.sic: s.id for s in sensors if s.sac is not None and s.sic is not None}


def _match(fields: dict[str, np.ndarray], table: dict[int, str], ids: list[str]) -> np.ndarray:
    """Index into ``ids`` of each record's sensor, -1 where SAC/SIC is absent or unknown."""
    key = np.where(fields["sac"] >= 0, (fields["sac"] << 8) | np.maximum(fields["sic"], 0), -1)
    out = np.full(key.shape[0], -1, np.int64)
    for code, sid in table.items():
        out[key == code] = ids.index(sid)
    return out


def _height_m(gh_ft: np.ndarray) -> np.ndarray:
    """Geometric height in metres; the raw value 0x7FFF (I021/140: "greater than 150,000 ft") is no
    measurement and is left empty."""
    return np.where(gh_ft == 0x7FFF * 6.25, np.nan, gh_ft * FT_M)


def _hex_addresses(addr: np.ndarray) -> np.ndarray:
    out = np.full(addr.shape[0], "", dtype="<U6")
    have = addr >= 0
    if have.any():
        uniq, inv = np.unique(addr[have], return_inverse=True)
        out[have] = np.array([f"{a:06X}" for a in uniq.tolist()], dtype="<U6")[inv]
    return out


def _codes(code: np.ndarray, usable: np.ndarray) -> np.ndarray:
    out = np.full(code.shape[0], "", dtype="<U4")
    m = usable & (code >= 0)
    out[m] = MODE3A_STRINGS[code[m]]
    return out


def decode_asterix(
    data: bytes,
    setup: SensorSetup,
    filename: str = "<bytes>",
    *,
    editions: dict[int, str] | None = None,
    dedup_window_s: float = DEFAULT_DEDUP_WINDOW_S,
    engine: str = "fast",
    wam_reference: dict[str, tuple[float, float]] | None = None,
    limits: Limits = DEFAULT_LIMITS,
) -> AsterixResult:
    """Decode an ASTERIX file's bytes (raw data blocks, pcap or pcapng) into measurement tables.

    Parameters
    ----------
    data:      file content (gzip-compressed content is decompressed as a stream, :mod:`.stream`).
    setup:     sensor configuration; ``setup.date`` is the UTC day of the first record (without it the
               capture time stamps of a pcap resolve the day; a raw file without date is an error).
    filename:  name used in the summary and errors.
    editions:  parsing edition per category (``{21: "0.26"}``); default :data:`.specs.EDITIONS`, CAT021
               chosen per file among 2.7 / 0.26 / 0.23: the one that decodes the most blocks, then the most
               records naming a configured ADS-B sensor and carrying a time of day below 24 h.
    dedup_window_s: captures: a datagram equal to one seen at most this long before is a duplicate.
    engine:    ``"fast"`` (numba walker + numpy) or ``"libasterix"`` (reference codec, slow); both give the
               same result.
    wam_reference: WAM sensor id -> (lat_deg, lon_deg) of its system reference point, needed to place
               CAT020 reports that carry only I020/042 (Cartesian, taken on the stereographic plane tangent
               at that point).
    limits:    :class:`recording.limits.Limits` (decompressed octets; blocks, records and packets).

    Returns an :class:`AsterixResult`; never raises for bad content (everything skipped is in the
    summary). Raises :class:`RecordingError` only for an unusable ``date``,
    :class:`~recording.errors.LimitExceeded` for a file past ``limits``, and ``ValueError`` for an
    unknown ``engine`` or edition.
    """
    _check_options(engine, editions)
    if data[:2] == GZIP_MAGIC:
        loaded = load_gzip(io.BytesIO(data), len(data), filename, limits, dedup_window_s, HANDLED_CATEGORIES)
    else:
        loaded = load_plain(data, filename, limits, dedup_window_s)
    return _decode_loaded(loaded, setup, filename, editions, engine, wam_reference, limits)


def _check_options(engine: str, editions: dict[int, str] | None) -> None:
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {sorted(ENGINES)}, not {engine!r}")
    if editions:
        for c, e in editions.items():
            if c not in EDITIONS:
                raise ValueError(f"category {c} is not decoded")
            if (c, e) not in EXTRACTORS:
                raise ValueError(f"CAT{c:03d} edition {e} is not a parsing edition; use one of {EDITIONS[c]}")


def _decode_loaded(
    loaded: Loaded,
    setup: SensorSetup,
    filename: str,
    editions: dict[int, str] | None,
    engine: str,
    wam_reference: dict[str, tuple[float, float]] | None,
    limits: Limits,
) -> AsterixResult:
    eds = {c: EDITIONS[c][0] for c in EDITIONS}
    eds.update(editions or {})
    fixed21 = editions is not None and 21 in editions
    seg = loaded.seg
    summary = AsterixSummary(
        file=filename,
        container=seg.container,
        size=loaded.size,
        packets=seg.packets,
        datagrams=seg.datagrams,
        duplicate_datagrams=seg.duplicates,
        capture_problems=list(seg.problems),
        compression=loaded.compression,
        capture_problems_total=seg.problems.total,
        capture_problems_by_reason=dict(seg.problems.by_reason),
    )
    if loaded.gz_problem is not None:
        summary.capture_problems.append((loaded.octets, loaded.gz_problem))
        summary.capture_problems_total += 1
        summary.capture_problems_by_reason[loaded.gz_problem] = 1
    buf = seg.buf
    bs, be, bseg, pp, pc, pk = walker.split_blocks(
        buf, seg.seg_start, seg.seg_end, seg.resync, np.array(HANDLED_CATEGORIES, dtype=np.uint8)
    )
    summary.blocks = int(loaded.blocks or len(bs))
    if summary.blocks > limits.max_rows:
        raise rows_exceeded(filename, limits, "data blocks")
    skips = Skips()
    for sk in loaded.skips:
        skips.add(sk.offset, sk.category, sk.length, sk.reason)
    for code in np.unique(pc).tolist():
        m = pc == code
        p = pp[m]
        skips.add(
            seg.file_offset(p), np.where(p < len(buf), buf[np.minimum(p, len(buf) - 1)], -1), pk[m], walker.ERRORS[code]
        )
    cats = buf[bs] if len(bs) else np.zeros(0, np.uint8)
    for c in sorted(set(np.unique(cats).tolist()) - set(HANDLED_CATEGORIES)):
        k = np.flatnonzero(cats == c)
        skips.add(
            seg.file_offset(bs[k]),
            c,
            be[k] - bs[k],
            f"category {c} is not decoded (only {', '.join(map(str, HANDLED_CATEGORIES))})",
        )

    decode = ENGINES[engine]
    decoded: dict[int, _Decoded] = {}
    for cat in HANDLED_CATEGORIES:
        sel = np.flatnonzero(cats == cat)
        if not len(sel):
            continue
        candidates = (eds[cat],) if (cat != 21 or fixed21) else EDITIONS[21]
        best: _Decoded | None = None
        best_score: tuple[int, int] = (-1, -1)
        for ed in candidates:
            d = decode(buf, bs[sel], be[sel], cat, ed)
            score = _plausibility(d, setup) if len(candidates) > 1 else (0, 0)
            if score > best_score:
                best, best_score, eds[cat] = d, score, ed
            if score == (len(sel), 2 * len(d.rec_pos)):
                break  # every block decodes and every record is plausible: no better candidate
        assert best is not None
        decoded[cat] = best
        summary.editions[cat] = eds[cat]
        ok = best.blk_status == 0
        summary.blocks_decoded[cat] = int(np.count_nonzero(ok))
        summary.records[cat] = int(len(best.rec_pos))
        if sum(summary.records.values()) > limits.max_rows:
            raise rows_exceeded(filename, limits, "records")
        for code in np.unique(best.blk_status[~ok]).tolist():
            k = np.flatnonzero(best.blk_status == code)
            b = sel[k]
            skips.add(
                seg.file_offset(bs[b]),
                cat,
                be[b] - bs[b],
                f"CAT{cat:03d} {eds[cat]}: {best.reasons[int(code)]}",
                seg.file_offset(best.blk_err_pos[k]),
            )
    summary.set_skipped(skips)

    _resolve_times(decoded, seg, setup, filename, summary)
    for cat, d in decoded.items():
        d.fields["file_offset"] = np.asarray(seg.file_offset(d.rec_pos), dtype=np.int64)

    diagnostics: dict[str, dict[str, np.ndarray]] = {}
    radar = _radar_table(decoded.get(48), setup, summary, diagnostics)
    adsb = _adsb_table(decoded.get(21), setup, summary, diagnostics)
    wam = _wam_table(decoded.get(20), setup, summary, diagnostics, wam_reference or {})
    if 34 in decoded:
        _rotation(decoded[34].fields, setup, summary)
    return AsterixResult(
        radar=radar,
        adsb=adsb,
        wam=wam,
        summary=summary,
        diagnostics=diagnostics,
        fields={c: d.fields for c, d in decoded.items()},
    )


def _plausibility(d: _Decoded, setup: SensorSetup) -> tuple[int, int]:
    """Score of an edition candidate: (blocks decoded, records naming a configured ADS-B sensor + records
    with a time of day in [0, 86400) s). Data of another edition often still splits into records, but
    their SAC/SIC and times are then garbage."""
    f = d.fields
    codes = np.array(list(_matcher(setup, "adsb")), dtype=np.int64)
    key = np.where(f["sac"] >= 0, (f["sac"] << 8) | np.maximum(f["sic"], 0), -1)
    tod = _record_tod(21, f)
    valid = np.count_nonzero(np.isin(key, codes)) + np.count_nonzero((tod >= 0) & (tod < DAY_S))
    return int(np.count_nonzero(d.blk_status == 0)), int(valid)


def _record_tod(cat: int, f: dict[str, np.ndarray]) -> np.ndarray:
    if cat != 21:
        return f["tod"]
    t = f["t_position"].copy()
    for alt in ("t_reception", "t_transmission", "tod"):
        t = np.where(np.isnan(t), f[alt], t)
    return t


def _resolve_times(
    decoded: dict[int, _Decoded], seg: Segments, setup: SensorSetup, filename: str, summary: AsterixSummary
) -> None:
    """Add ``time`` (UTC epoch seconds, nan without time of day) to every category's fields."""
    if not decoded:
        return
    parts = [(cat, _record_tod(cat, d.fields), d.rec_pos) for cat, d in decoded.items()]
    pos = np.concatenate([p for _, _, p in parts])
    tod = np.concatenate([t for _, t, _ in parts])
    order = np.argsort(pos, kind="stable")
    have = order[~np.isnan(tod[order])]
    time_all = np.full(pos.shape[0], np.nan)
    if len(have):
        seq = tod[have]
        step = np.diff(seq)
        jumps = np.where(step < -ROLLOVER_S, 1, np.where(step > ROLLOVER_S, -1, 0))
        day = np.concatenate([[0], np.cumsum(jumps)])
        summary.day_rollovers = int(np.count_nonzero(jumps > 0) - np.count_nonzero(jumps < 0))
        cap = np.full(pos.shape[0], np.nan)
        if seg.container != "raw" and len(seg.seg_start):
            segi = np.searchsorted(seg.seg_start, pos, side="right") - 1
            cap = seg.seg_time[segi]
        if setup.date is not None:
            time_all[have] = _midnight(setup.date, filename) + seq + DAY_S * day
        elif np.isfinite(cap[have]).any():
            c = cap[have]
            ok = np.isfinite(c)
            t = np.full(seq.shape[0], np.nan)
            t[ok] = seq[ok] + DAY_S * np.round((c[ok] - seq[ok]) / DAY_S)
            time_all[have] = t
        else:
            raise RecordingError(
                filename,
                "sensors.json has no 'date': ASTERIX carries only the time of day, "
                "so the UTC day of the recording is needed",
                column="date",
            )
        dt = cap[have] - time_all[have]
        if np.isfinite(dt).any():
            summary.capture_clock_offset_s = float(np.nanmedian(dt))
    start = 0
    for cat, t, _p in parts:
        decoded[cat].fields["time"] = time_all[start : start + len(t)]
        start += len(t)


def _common(f: dict[str, np.ndarray], cat: int, kind: str, setup: SensorSetup, summary: AsterixSummary):
    table = _matcher(setup, kind)
    ids = sorted(set(table.values()))
    sidx = _match(f, table, ids)
    unmatched = sidx < 0
    if unmatched.any():
        key = np.where(f["sac"] >= 0, f["sac"] * 256 + f["sic"], -1)[unmatched]
        uniq, counts = np.unique(key, return_counts=True)
        for k, n in zip(uniq.tolist(), counts.tolist()):
            sac, sic = (k >> 8, k & 0xFF) if k >= 0 else (-1, -1)
            summary.unmatched[(cat, sac, sic)] = summary.unmatched.get((cat, sac, sic), 0) + n
    no_time = np.isnan(f["time"])
    summary.drop(f"CAT{cat:03d}: no time of day", np.count_nonzero(no_time & ~unmatched))
    keep = ~unmatched & ~no_time
    sim = keep & (f["sim"] == 1)
    summary.drop(f"CAT{cat:03d}: simulated target (SIM)", np.count_nonzero(sim))
    tst = keep & ~sim & (f["tst"] == 1)
    summary.drop(f"CAT{cat:03d}: test target (TST)", np.count_nonzero(tst))
    keep &= ~sim & ~tst
    return keep, sidx, np.array(ids if ids else [""])


def _diag(f: dict[str, np.ndarray], idx: np.ndarray, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    return {n: f[n][idx] for n in ("file_offset", "sac", "sic", "track_number", *names)}


def _radar_table(d: _Decoded | None, setup: SensorSetup, summary: AsterixSummary, diag: dict) -> RadarPlots | None:
    if d is None:
        return None
    f = d.fields
    keep, sidx, ids = _common(f, 48, "radar", setup, summary)
    typ0 = keep & (f["typ"] <= 0)
    summary.drop("CAT048: TYP 0, no detection (track-only report)", np.count_nonzero(typ0))
    keep &= ~typ0
    nopos = keep & np.isnan(f["rho_nm"])
    summary.drop("CAT048: no I048/040 measured position", np.count_nonzero(nopos))
    keep &= ~nopos
    idx = np.flatnonzero(keep)
    channel = CHANNEL_OF_TYP[f["typ"][idx]]
    secondary = channel != "psr"
    fl = np.where(secondary & (f["fl_g"][idx] != 1), f["fl"][idx], np.nan)
    summary.drop(
        "CAT048: garbled flight level left empty (kept the plot)", np.count_nonzero(secondary & (f["fl_g"][idx] == 1))
    )
    summary.drop(
        "CAT048: garbled Mode 3/A code left empty (kept the plot)", np.count_nonzero(secondary & (f["m3a_g"][idx] == 1))
    )
    sensor = ids[sidx[idx]] if len(idx) else np.zeros(0, dtype="<U1")
    table = RadarPlots(
        time=f["time"][idx],
        sensor=sensor.astype(str),
        channel=channel.astype(str),
        range_m=f["rho_nm"][idx] * NM_M,
        azimuth_deg=f["theta_deg"][idx],
        flight_level=fl,
        mode3a=_codes(f["m3a"][idx], secondary & (f["m3a_g"][idx] != 1)),
        address=_hex_addresses(np.where(secondary, f["address"][idx], -1)),
        track=np.full(len(idx), "", dtype="<U1"),
    )
    diag["radar"] = _diag(f, idx, ("typ", "rab", "spi", "m3a_v", "m3a_l", "fl_v"))
    summary.rows["radar"] = len(table)
    configured = {r.id: set(r.channels) for r in setup.radars}
    ch_code = np.searchsorted(np.array(["modes", "psr", "ssr"]), channel)
    combos, counts = np.unique(sidx[idx] * 3 + ch_code, return_counts=True)
    for code, n in zip(combos.tolist(), counts.tolist()):
        s, ch = str(ids[code // 3]), ("modes", "psr", "ssr")[code % 3]
        summary.channels[(s, ch)] = int(n)
        if ch not in configured.get(s, set()):
            summary.unconfigured_channels[(s, ch)] = int(n)
    return table


def _adsb_table(d: _Decoded | None, setup: SensorSetup, summary: AsterixSummary, diag: dict) -> AdsbReports | None:
    if d is None:
        return None
    f = d.fields
    keep, sidx, ids = _common(f, 21, "adsb", setup, summary)
    lat = np.where(np.isnan(f["lat_hr_deg"]), f["lat_deg"], f["lat_hr_deg"])
    lon = np.where(np.isnan(f["lon_hr_deg"]), f["lon_deg"], f["lon_hr_deg"])
    nopos = keep & np.isnan(lat)
    summary.drop("CAT021: no I021/130 or I021/131 position", np.count_nonzero(nopos))
    keep &= ~nopos
    idx = np.flatnonzero(keep)
    src = np.select(
        [~np.isnan(f["t_position"][idx]), ~np.isnan(f["t_reception"][idx]), ~np.isnan(f["t_transmission"][idx])],
        [0, 1, 2],
        3,
    )
    names = (
        "I021/071 time of applicability",
        "I021/073 time of reception",
        "I021/077 time of transmission",
        "I021/030 time of day",
    )
    summary.adsb_time_source = {names[k]: int(n) for k, n in zip(*np.unique(src, return_counts=True))}
    nacp = f["nacp"][idx].astype(np.float64)
    nacp[nacp < 0] = np.nan
    sensor = ids[sidx[idx]] if len(idx) else np.zeros(0, dtype="<U1")
    table = AdsbReports(
        time=f["time"][idx],
        sensor=sensor.astype(str),
        address=_hex_addresses(f["address"][idx]),
        lat_deg=lat[idx],
        lon_deg=lon[idx],
        flight_level=f["fl"][idx],
        nacp=nacp,
        track=np.full(len(idx), "", dtype="<U1"),
        geometric_height_m=_height_m(f["gh_ft"][idx]),
    )
    diag["adsb"] = _diag(f, idx, ("atp", "nic", "pa"))
    diag["adsb"]["time_source"] = src
    summary.rows["adsb"] = len(table)
    return table


def _wam_table(
    d: _Decoded | None,
    setup: SensorSetup,
    summary: AsterixSummary,
    diag: dict,
    reference: dict[str, tuple[float, float]],
) -> WamReports | None:
    if d is None:
        return None
    f = d.fields
    keep, sidx, ids = _common(f, 20, "wam", setup, summary)
    lat = f["lat_deg"].copy()
    lon = f["lon_deg"].copy()
    cart = keep & np.isnan(lat) & ~np.isnan(f["x_m"])
    if cart.any():
        from pyproj import Transformer

        for k, sid in enumerate(ids.tolist()):
            m = cart & (sidx == k)
            if m.any() and sid in reference:
                rlat, rlon = reference[sid]
                tr = Transformer.from_crs(
                    f"+proj=sterea +lat_0={rlat} +lon_0={rlon} +k_0=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m",
                    "EPSG:4326",
                    always_xy=True,
                )
                lon[m], lat[m] = tr.transform(f["x_m"][m], f["y_m"][m])
    nopos = keep & np.isnan(lat)
    summary.drop(
        "CAT020: no I020/041 position (and no I020/042 with a known WAM reference point)", np.count_nonzero(nopos)
    )
    keep &= ~nopos
    idx = np.flatnonzero(keep)
    sensor = ids[sidx[idx]] if len(idx) else np.zeros(0, dtype="<U1")
    table = WamReports(
        time=f["time"][idx],
        sensor=sensor.astype(str),
        address=_hex_addresses(f["address"][idx]),
        mode3a=_codes(f["m3a"][idx], f["m3a_g"][idx] != 1),
        lat_deg=lat[idx],
        lon_deg=lon[idx],
        flight_level=np.where(f["fl_g"][idx] != 1, f["fl"][idx], np.nan),
        track=np.full(len(idx), "", dtype="<U1"),
        geometric_height_m=_height_m(f["gh_ft"][idx]),
    )
    diag["wam"] = _diag(f, idx, ("ssr", "ms"))
    summary.rows["wam"] = len(table)
    return table


def _rotation(f: dict[str, np.ndarray], setup: SensorSetup, summary: AsterixSummary) -> None:
    table = _matcher(setup, "radar")
    key = np.where(f["sac"] >= 0, f["sac"] * 256 + np.maximum(f["sic"], 0), -1)
    for k in np.unique(key).tolist():
        m = key == k
        sac, sic = (k >> 8, k & 0xFF) if k >= 0 else (-1, -1)
        sid = table.get(k)
        if sid is None:
            summary.unmatched[(34, sac, sic)] = summary.unmatched.get((34, sac, sic), 0) + int(np.count_nonzero(m))
        t = f["time"][m]
        typ = f["msg_type"][m]
        nm = np.sort(t[(typ == 1) & ~np.isnan(t)])
        dt = np.diff(nm)
        med = float(np.median(dt)) if len(dt) else float("nan")
        good = dt[(dt > 0.5 * med) & (dt < 1.5 * med)] if len(dt) else dt
        sc = (typ == 2) & ~np.isnan(t) & ~np.isnan(f["sector_deg"][m])
        order = np.argsort(t[sc], kind="stable")
        ts, az = t[sc][order], f["sector_deg"][m][sc][order]
        d_az = np.mod(np.diff(az), 360.0)
        d_t = np.diff(ts)
        ok = (d_az > 0) & (d_t > 0)
        sdt = d_t[ok] * 360.0 / d_az[ok]
        cfg = f["cfg_psr"][m] >= 0
        channels = None
        nogo = None
        if cfg.any():
            j = np.flatnonzero(cfg)[-1]
            names = [n for n, c in (("psr", "cfg_psr"), ("ssr", "cfg_ssr"), ("modes", "cfg_mds")) if f[c][m][j] == 1]
            channels = tuple(names)
            nogo = None if f["cfg_nogo"][m][j] < 0 else bool(f["cfg_nogo"][m][j])
        pos = None
        have_pos = ~np.isnan(f["lat_deg"][m])
        if have_pos.any():
            j = np.flatnonzero(have_pos)[-1]
            pos = (float(f["lat_deg"][m][j]), float(f["lon_deg"][m][j]), float(f["height_m"][m][j]))
        coll = None
        have_coll = ~np.isnan(f["coll_range_nm"][m])
        if have_coll.any():
            j = np.flatnonzero(have_coll)[-1]
            coll = (float(f["coll_range_nm"][m][j] * NM_M), float(f["coll_azimuth_deg"][m][j]))
        declared = f["rotation_s"][m]
        configured = float("nan")
        if sid is not None:
            configured = float(setup.radar(sid).rotation_period_s)
        summary.rotation[sid if sid is not None else f"SAC/SIC {sac}/{sic}"] = RotationStats(
            sensor=sid,
            sac=sac,
            sic=sic,
            north_markers=int(len(nm)),
            sector_crossings=int(np.count_nonzero(sc)),
            period_s=med,
            period_std_s=float(np.std(good)) if len(good) > 1 else float("nan"),
            period_min_s=float(good.min()) if len(good) else float("nan"),
            period_max_s=float(good.max()) if len(good) else float("nan"),
            missed_markers=int(np.count_nonzero(dt >= 1.5 * med)) if len(dt) else 0,
            sector_period_s=float(np.median(sdt)) if len(sdt) else float("nan"),
            declared_period_s=float(np.nanmedian(declared)) if np.isfinite(declared).any() else float("nan"),
            configured_period_s=configured,
            channels=channels,
            nogo=nogo,
            position=pos,
            collimation=coll,
        )


# ------------------------------------------------------------------------------------------------
# read_asterix
# ------------------------------------------------------------------------------------------------


def read_asterix(path: str | Path, setup: SensorSetup, **options) -> list[RadarPlots | AdsbReports | WamReports]:
    """The measurement tables of an ASTERIX file (``.ast``, ``.asterix``, ``.raw``, ``.bin``, ``.pcap``,
    ``.pcapng``): see :func:`decode_asterix` (``options`` are passed on). Only non-empty tables are listed
    (a file of CAT034 service messages alone gives ``[]``).

    Raises :class:`RecordingError` (file name, offset, reason) if nothing at all can be decoded, or if
    records were decoded but none names a sensor of ``sensors.json`` (the reason lists their SAC/SIC).
    """
    result = read_asterix_result(path, setup, **options)
    return result.tables()


def read_asterix_result(
    path: str | Path,
    setup: SensorSetup,
    *,
    limits: Limits = DEFAULT_LIMITS,
    editions: dict[int, str] | None = None,
    dedup_window_s: float = DEFAULT_DEDUP_WINDOW_S,
    engine: str = "fast",
    wam_reference: dict[str, tuple[float, float]] | None = None,
) -> AsterixResult:
    """Like :func:`read_asterix` but returns the whole :class:`AsterixResult` (summary, diagnostics).

    A gzip file is decompressed as a stream, never whole (:mod:`.stream`); an uncompressed one larger than
    ``limits.max_decompressed_bytes`` is refused before it is read.
    """
    _check_options(engine, editions)
    p = Path(path)
    try:
        with open(p, "rb") as f:
            if f.read(2) == GZIP_MAGIC:
                f.seek(0)
                loaded = load_gzip(f, p.stat().st_size, p.name, limits, dedup_window_s, HANDLED_CATEGORIES)
            else:
                if p.stat().st_size > limits.max_decompressed_bytes:
                    raise bytes_exceeded(p.name, limits, "the file has")
                f.seek(0)
                loaded = load_plain(f.read(), p.name, limits, dedup_window_s)
    except FileNotFoundError:
        raise RecordingError(p.name, "file not found") from None
    except IsADirectoryError:
        raise RecordingError(p.name, "is a directory, not an ASTERIX file") from None
    result = _decode_loaded(loaded, setup, p.name, editions, engine, wam_reference, limits)
    s = result.summary
    if any(s.records.values()) and not any(s.rows.values()) and s.unmatched:
        names = "; ".join(f"CAT{c:03d} SAC/SIC {a}/{b} ({n} records)" for (c, a, b), n in sorted(s.unmatched.items()))
        raise RecordingError(
            p.name, f"no decoded record names a sensor of sensors.json by its sac/sic: {names}", column="sac/sic"
        )
    if not any(result.summary.records.values()):
        s = result.summary
        if s.skipped:
            first = s.skipped[0]
            reason = (
                f"no ASTERIX record could be decoded: {s.skipped_total} data blocks skipped; first at offset "
                f"{first.offset}: {first.reason}"
            )
            offset = first.offset
        elif s.container != "raw" and not s.datagrams:
            reason = f"the {s.container} capture holds no UDP datagram"
            if s.capture_problems:
                n = max(s.capture_problems_total, len(s.capture_problems))
                reason += f" ({n} packets skipped, first: {s.capture_problems[0][1]})"
            offset = s.capture_problems[0][0] if s.capture_problems else None
        else:
            reason = "no ASTERIX data block found (empty file)"
            offset = None
        raise RecordingError(p.name, reason, offset=offset)
    return result

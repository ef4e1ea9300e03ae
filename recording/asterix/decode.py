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
6. tables with the contract's columns (:mod:`.tables`); everything dropped is counted in :class:`AsterixSummary`.

Steps 3-6 run on groups of consecutive data blocks (:func:`stream_asterix`, :data:`GROUP_OCTETS` at a time; the
upload parser's way) or on the whole file at once (:func:`decode_asterix`, :func:`read_asterix_result`, which
also keep every record's fields and diagnostics), with the same result: what spans the file is carried from
group to group (the day count of step 4, the capture clock's offset as a median over every record, the CAT034
rotation statistics) or decided on the whole file first (the CAT021 edition, scored over every group: with
several groups CAT021 is decoded once more for it), and the summary's counts add up.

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
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from estimator.types import AdsbReports, RadarPlots, SensorSetup, WamReports
from recording.asterix import walker
from recording.asterix.capture import DEFAULT_DEDUP_WINDOW_S, Segments
from recording.asterix.stream import GZIP_MAGIC, Loaded, load_gzip, load_plain
from recording.asterix.extract import EXTRACTORS, FIELDS
from recording.asterix.specs import EDITIONS, layout
from recording.asterix.summary import AsterixResult, AsterixSummary, Skips
from recording.asterix.tables import adsb_table, matcher, radar_table, rotation_stats, wam_table
from recording.errors import RecordingError
from recording.limits import DEFAULT_LIMITS, Limits
from recording.tablefiles import bytes_exceeded, rows_exceeded
from recording.tables import table_kind_of

HANDLED_CATEGORIES = (20, 21, 34, 48)

DAY_S = 86400.0
ROLLOVER_S = 43200.0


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


GROUP_OCTETS = 1 << 23
"""Octets of data blocks decoded at a time by :func:`stream_asterix` (8 MiB: about 400,000 CAT048 plots); the
decoder's memory is that of one group (its records' fields and tables), plus the file's kept data blocks."""


@dataclass
class _Framed:
    """A file split into data blocks: ``bs``/``be`` (block start/end in ``buf``, in stream order), ``cats``."""

    seg: Segments
    summary: AsterixSummary
    skips: Skips
    bs: np.ndarray
    be: np.ndarray
    cats: np.ndarray


def _framed(loaded: Loaded, filename: str, limits: Limits) -> _Framed:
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
    return _Framed(seg, summary, skips, bs, be, cats)


def _block_groups(fr: _Framed, group_octets: int | None) -> list[tuple[int, int]]:
    """Consecutive block ranges ``[k0, k1)`` of about ``group_octets`` octets each (None: one group). Blocks
    out of stream order (none that the framers make) keep the file in one group, whose records the time
    resolution sorts by position."""
    n = len(fr.bs)
    if group_octets is None or n < 2 or not bool(np.all(np.diff(fr.bs) > 0)):
        return [(0, n)]
    cum = np.cumsum(fr.be - fr.bs)
    cuts = np.searchsorted(cum, np.arange(group_octets, int(cum[-1]), group_octets), side="right")
    edges = np.unique(np.r_[0, cuts, n])
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def _category_blocks(fr: _Framed, group: tuple[int, int], cat: int) -> np.ndarray:
    k0, k1 = group
    return k0 + np.flatnonzero(fr.cats[k0:k1] == cat)


def _editions(
    fr: _Framed,
    setup: SensorSetup,
    editions: dict[int, str] | None,
    decode,
    groups: list[tuple[int, int]],
    kept: dict[tuple[int, int], _Decoded],
) -> dict[int, str]:
    """The parsing edition of each category: the given or default one, and for CAT021 (unless given) the
    candidate of :data:`.specs.EDITIONS` whose records are the most plausible over the whole file
    (:func:`_plausibility`, summed over the groups: the same choice as on the file at once). With one group
    the chosen candidate's records are kept in ``kept`` for the decoding; with several, CAT021 is decoded once
    more to choose."""
    eds = {c: EDITIONS[c][0] for c in EDITIONS}
    eds.update(editions or {})
    if (editions is not None and 21 in editions) or not (fr.cats == 21).any():
        return eds
    perfect = (int(np.count_nonzero(fr.cats == 21)), 0)
    best_score: tuple[int, int] = (-1, -1)
    for ed in EDITIONS[21]:
        score, records = (0, 0), 0
        for g, group in enumerate(groups):
            sel = _category_blocks(fr, group, 21)
            if not len(sel):
                continue
            d = decode(fr.seg.buf, fr.bs[sel], fr.be[sel], 21, ed)
            blocks, valid = _plausibility(d, setup)
            score, records = (score[0] + blocks, score[1] + valid), records + len(d.rec_pos)
            if len(groups) == 1:
                candidate = d
        if score > best_score:
            best_score, eds[21] = score, ed
            if len(groups) == 1:
                kept[(21, 0)] = candidate
        if score == (perfect[0], 2 * records):
            break  # every block decodes and every record is plausible: no better candidate
    return eds


@dataclass
class _Clock:
    """What the time resolution carries from one group to the next (:func:`_resolve_times`)."""

    last_tod: float | None = None  # the last record's time of day, in stream order
    day: int = 0  # its day count
    timed: bool = False  # some record had a time of day
    captured: bool = False  # ... and a capture time (captures without sensors.json date)
    offsets: list[np.ndarray] = field(default_factory=list)  # capture − decoded time, finite ones


def _decoded_groups(
    fr: _Framed,
    setup: SensorSetup,
    filename: str,
    editions: dict[int, str] | None,
    engine: str,
    wam_reference: dict[str, tuple[float, float]] | None,
    limits: Limits,
    group_octets: int | None,
) -> Iterator[tuple[list[RadarPlots | AdsbReports | WamReports], dict, dict[int, dict[str, np.ndarray]]]]:
    """Decode the file group of blocks by group (:func:`_block_groups`), in stream order: per group its tables
    (radar, ADS-B, WAM: those of categories present), their diagnostics and the decoded fields. The summary
    (``fr.summary``) adds up the groups; once the last group is given it is complete (skips listed, rotation
    statistics of CAT034, the capture clock's offset)."""
    decode = ENGINES[engine]
    groups = _block_groups(fr, group_octets)
    kept: dict[tuple[int, int], _Decoded] = {}
    eds = _editions(fr, setup, editions, decode, groups, kept)
    summary, skips, seg = fr.summary, fr.skips, fr.seg
    clock = _Clock()
    service: list[dict[str, np.ndarray]] = []
    for g, group in enumerate(groups):
        decoded: dict[int, _Decoded] = {}
        for cat in HANDLED_CATEGORIES:
            sel = _category_blocks(fr, group, cat)
            if not len(sel):
                continue
            d = kept.pop((cat, g), None) or decode(seg.buf, fr.bs[sel], fr.be[sel], cat, eds[cat])
            decoded[cat] = d
            summary.editions[cat] = eds[cat]
            ok = d.blk_status == 0
            summary.blocks_decoded[cat] = summary.blocks_decoded.get(cat, 0) + int(np.count_nonzero(ok))
            summary.records[cat] = summary.records.get(cat, 0) + int(len(d.rec_pos))
            if sum(summary.records.values()) > limits.max_rows:
                raise rows_exceeded(filename, limits, "records")
            for code in np.unique(d.blk_status[~ok]).tolist():
                k = np.flatnonzero(d.blk_status == code)
                b = sel[k]
                skips.add(
                    seg.file_offset(fr.bs[b]),
                    cat,
                    fr.be[b] - fr.bs[b],
                    f"CAT{cat:03d} {eds[cat]}: {d.reasons[int(code)]}",
                    seg.file_offset(d.blk_err_pos[k]),
                )
        _resolve_times(decoded, seg, setup, filename, summary, clock, last=g == len(groups) - 1)
        for d in decoded.values():
            d.fields["file_offset"] = np.asarray(seg.file_offset(d.rec_pos), dtype=np.int64)
        diagnostics: dict[str, dict[str, np.ndarray]] = {}
        tables: list[RadarPlots | AdsbReports | WamReports] = []
        if 48 in decoded:
            tables.append(radar_table(decoded[48].fields, setup, summary, diagnostics))
        if 21 in decoded:
            tables.append(adsb_table(decoded[21].fields, setup, summary, diagnostics))
        if 20 in decoded:
            tables.append(wam_table(decoded[20].fields, setup, summary, diagnostics, wam_reference or {}))
        if 34 in decoded:
            service.append(decoded[34].fields)
        yield tables, diagnostics, {c: d.fields for c, d in decoded.items()}
    if service:
        rotation_stats(_joined(service), setup, summary)
    summary.set_skipped(skips)
    if clock.offsets:
        summary.capture_clock_offset_s = float(np.median(np.concatenate(clock.offsets)))


def _joined(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return parts[0] if len(parts) == 1 else {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _decode_loaded(
    loaded: Loaded,
    setup: SensorSetup,
    filename: str,
    editions: dict[int, str] | None,
    engine: str,
    wam_reference: dict[str, tuple[float, float]] | None,
    limits: Limits,
) -> AsterixResult:
    """The whole file's :class:`AsterixResult`, decoded at once (:func:`_decoded_groups` with one group)."""
    fr = _framed(loaded, filename, limits)
    found: dict[str, list] = {"radar": [], "adsb": [], "wam": []}
    diagnostics: dict[str, list[dict[str, np.ndarray]]] = {}
    fields: dict[int, list[dict[str, np.ndarray]]] = {}
    for tables, diag, decoded in _decoded_groups(fr, setup, filename, editions, engine, wam_reference, limits, None):
        for t in tables:
            found[table_kind_of(t)].append(t)
        for kind, d in diag.items():
            diagnostics.setdefault(kind, []).append(d)
        for cat, f in decoded.items():
            fields.setdefault(cat, []).append(f)
    joined = {k: None if not ts else ts[0] if len(ts) == 1 else type(ts[0]).concat(ts) for k, ts in found.items()}
    return AsterixResult(
        radar=joined["radar"],
        adsb=joined["adsb"],
        wam=joined["wam"],
        summary=fr.summary,
        diagnostics={k: _joined(v) for k, v in diagnostics.items()},
        fields={c: _joined(v) for c, v in sorted(fields.items())},
    )


def _plausibility(d: _Decoded, setup: SensorSetup) -> tuple[int, int]:
    """Score of an edition candidate: (blocks decoded, records naming a configured ADS-B sensor + records
    with a time of day in [0, 86400) s). Data of another edition often still splits into records, but
    their SAC/SIC and times are then garbage."""
    f = d.fields
    codes = np.array(list(matcher(setup, "adsb")), dtype=np.int64)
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
    decoded: dict[int, _Decoded],
    seg: Segments,
    setup: SensorSetup,
    filename: str,
    summary: AsterixSummary,
    clock: _Clock,
    last: bool = True,
) -> None:
    """Add ``time`` (UTC epoch seconds, nan without time of day) to every category's fields of one group;
    ``clock`` carries the stream order's time of day and day count from the group before, so that the
    groups of a file get the times the whole file would (module docstring, step 4)."""
    parts = [(cat, _record_tod(cat, d.fields), d.rec_pos) for cat, d in decoded.items()]
    if parts:
        pos = np.concatenate([p for _, _, p in parts])
        tod = np.concatenate([t for _, t, _ in parts])
        order = np.argsort(pos, kind="stable")
        have = order[~np.isnan(tod[order])]
        time_all = np.full(pos.shape[0], np.nan)
    else:
        have = np.zeros(0, np.int64)
    if len(have):
        clock.timed = True
        seq = tod[have]
        if clock.last_tod is None:
            step = np.diff(seq)
            start = [clock.day]
        else:
            step = np.diff(seq, prepend=clock.last_tod)
            start = []
        jumps = np.where(step < -ROLLOVER_S, 1, np.where(step > ROLLOVER_S, -1, 0))
        day = np.concatenate([start, clock.day + np.cumsum(jumps)]).astype(np.int64)
        clock.last_tod, clock.day = float(seq[-1]), int(day[-1])
        summary.day_rollovers += int(np.count_nonzero(jumps > 0) - np.count_nonzero(jumps < 0))
        cap = np.full(pos.shape[0], np.nan)
        if seg.container != "raw" and len(seg.seg_start):
            segi = np.searchsorted(seg.seg_start, pos, side="right") - 1
            cap = seg.seg_time[segi]
        if setup.date is not None:
            time_all[have] = _midnight(setup.date, filename) + seq + DAY_S * day
        elif np.isfinite(cap[have]).any():
            clock.captured = True
            c = cap[have]
            ok = np.isfinite(c)
            t = np.full(seq.shape[0], np.nan)
            t[ok] = seq[ok] + DAY_S * np.round((c[ok] - seq[ok]) / DAY_S)
            time_all[have] = t
        dt = cap[have] - time_all[have]
        if np.isfinite(dt).any():
            clock.offsets.append(dt[np.isfinite(dt)])
    if last and setup.date is None and clock.timed and not clock.captured:
        raise RecordingError(
            filename,
            "sensors.json has no 'date': ASTERIX carries only the time of day, "
            "so the UTC day of the recording is needed",
            column="date",
        )
    start = 0
    for cat, t, _p in parts:
        decoded[cat].fields["time"] = time_all[start : start + len(t)]
        start += len(t)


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
    ``limits.max_decompressed_bytes`` is refused before it is read. The records are decoded at once (their
    memory grows with the file; :func:`stream_asterix` decodes them group by group).
    """
    _check_options(engine, editions)
    p = Path(path)
    result = _decode_loaded(
        _load_file(p, limits, dedup_window_s), setup, p.name, editions, engine, wam_reference, limits
    )
    _check_decoded(result.summary, p.name)
    return result


def stream_asterix(
    path: str | Path,
    setup: SensorSetup,
    emit: Callable[[RadarPlots | AdsbReports | WamReports], None],
    *,
    limits: Limits = DEFAULT_LIMITS,
    editions: dict[int, str] | None = None,
    dedup_window_s: float = DEFAULT_DEDUP_WINDOW_S,
    engine: str = "fast",
    wam_reference: dict[str, tuple[float, float]] | None = None,
    group_octets: int | None = None,
) -> AsterixSummary:
    """:func:`read_asterix_result` group by group: the data blocks are decoded ``group_octets`` octets at a time
    (:data:`GROUP_OCTETS`), in stream order, and each group's non-empty tables handed to ``emit`` (radar, then
    ADS-B, then WAM) before the next group is decoded (None: :data:`GROUP_OCTETS`); returns the file's summary. The tables of a kind, joined
    in the order given, are those of :func:`read_asterix_result` (the same rows, values and summary: the time
    of day's roll-overs and the CAT021 edition are resolved over the whole file), but only one group's records
    are held at a time, besides the file's kept data blocks (the size of the file, or of its decoded categories
    for a gzip file or a capture). No diagnostics or decoded fields are kept.

    The errors are :func:`read_asterix_result`'s, raised once the file is read (``emit`` may have been given
    tables by then: the caller drops them).
    """
    _check_options(engine, editions)
    group_octets = GROUP_OCTETS if group_octets is None else group_octets
    if group_octets < 1:
        raise ValueError(f"group_octets must be a positive integer, got {group_octets!r}")
    p = Path(path)
    fr = _framed(_load_file(p, limits, dedup_window_s), p.name, limits)
    for tables, _diag, _fields in _decoded_groups(
        fr, setup, p.name, editions, engine, wam_reference, limits, group_octets
    ):
        del _diag, _fields
        for t in tables:
            if len(t):
                emit(t)
        del tables
    _check_decoded(fr.summary, p.name)
    return fr.summary


def _load_file(p: Path, limits: Limits, dedup_window_s: float) -> Loaded:
    try:
        with open(p, "rb") as f:
            if f.read(2) == GZIP_MAGIC:
                f.seek(0)
                return load_gzip(f, p.stat().st_size, p.name, limits, dedup_window_s, HANDLED_CATEGORIES)
            if p.stat().st_size > limits.max_decompressed_bytes:
                raise bytes_exceeded(p.name, limits, "the file has")
            f.seek(0)
            return load_plain(f.read(), p.name, limits, dedup_window_s)
    except FileNotFoundError:
        raise RecordingError(p.name, "file not found") from None
    except IsADirectoryError:
        raise RecordingError(p.name, "is a directory, not an ASTERIX file") from None


def _check_decoded(s: AsterixSummary, name: str) -> None:
    """Raise :class:`RecordingError` for a file whose records name no sensor, or with no record at all."""
    if any(s.records.values()) and not any(s.rows.values()) and s.unmatched:
        names = "; ".join(f"CAT{c:03d} SAC/SIC {a}/{b} ({n} records)" for (c, a, b), n in sorted(s.unmatched.items()))
        raise RecordingError(
            name, f"no decoded record names a sensor of sensors.json by its sac/sic: {names}", column="sac/sic"
        )
    if not any(s.records.values()):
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
        raise RecordingError(name, reason, offset=offset)

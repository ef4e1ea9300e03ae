"""What one ASTERIX file gave and what was skipped: :class:`AsterixSummary` (kept with the recording, shown by
the CLI, the upload response and the report), :class:`AsterixResult` (tables, summary and per-row
diagnostics) and the bounded list of skipped blocks behind them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimator.types import AdsbReports, RadarPlots, WamReports

MAX_LISTED_SKIPS = 1000
"""How many skipped blocks :class:`AsterixSummary` lists one by one (all are counted)."""


@dataclass(frozen=True)
class SkippedBlock:
    """Data that was not decoded: ``length`` octets at file ``offset``."""

    offset: int
    category: int | None
    length: int
    reason: str
    error_offset: int | None = None  # file offset of the failing record or item inside the block


@dataclass(frozen=True)
class RotationStats:
    """CAT034 service messages of one radar.

    ``period_s`` is the median interval between consecutive north markers, ``period_std_s`` the standard
    deviation of the intervals within 0.5-1.5 times the median (missed markers excluded and counted in
    ``missed_markers``). ``sector_period_s`` is the median over consecutive sector crossings of
    ``dt * 360 / d_azimuth`` (d_azimuth the sector step modulo 360 deg): usable on captures shorter than a
    scan.
    """

    sensor: str | None
    sac: int
    sic: int
    north_markers: int
    sector_crossings: int
    period_s: float
    period_std_s: float
    period_min_s: float
    period_max_s: float
    missed_markers: int
    sector_period_s: float
    declared_period_s: float  # I034/041, median; nan if not sent
    configured_period_s: float  # sensors.json rotation_period_s; nan if unknown sensor
    channels: tuple[str, ...] | None  # from I034/050 (psr/ssr/modes subfields present); None if not sent
    nogo: bool | None  # I034/050 COM NOGO
    position: tuple[float, float, float] | None  # I034/120 (lat_deg, lon_deg, height_m)
    collimation: tuple[float, float] | None  # I034/090 (range error m, azimuth error deg)


@dataclass
class AsterixSummary:
    """What was read from one ASTERIX file and exactly what was skipped."""

    file: str
    container: str
    size: int  # octets of the file (compressed size for a gzip file)
    packets: int = 0
    datagrams: int = 0
    duplicate_datagrams: int = 0
    capture_problems: list[tuple[int, str]] = field(default_factory=list)  # the first 1000
    capture_problems_total: int = 0  # all packet problems (and a gzip problem)
    capture_problems_by_reason: dict[str, int] = field(default_factory=dict)
    blocks: int = 0
    blocks_decoded: dict[int, int] = field(default_factory=dict)
    records: dict[int, int] = field(default_factory=dict)
    editions: dict[int, str] = field(default_factory=dict)
    skipped: list[SkippedBlock] = field(default_factory=list)
    skipped_total: int = 0
    skipped_bytes: int = 0
    skipped_by_reason: dict[str, int] = field(default_factory=dict)
    unmatched: dict[tuple[int, int, int], int] = field(default_factory=dict)  # (cat, sac, sic) -> records
    dropped: dict[str, int] = field(default_factory=dict)  # record-level drops by reason
    rows: dict[str, int] = field(default_factory=dict)
    channels: dict[tuple[str, str], int] = field(default_factory=dict)  # (sensor, channel) -> plots
    unconfigured_channels: dict[tuple[str, str], int] = field(default_factory=dict)
    adsb_time_source: dict[str, int] = field(default_factory=dict)
    rotation: dict[str, RotationStats] = field(default_factory=dict)
    day_rollovers: int = 0
    capture_clock_offset_s: float | None = None  # median(capture time - decoded time)
    compression: str | None = None  # "gzip" if the file was gzip-compressed (offsets: decompressed data)

    def set_skipped(self, skips: "Skips") -> None:
        """Fill the skip fields: all counted, the first :data:`MAX_LISTED_SKIPS` by offset listed."""
        off, cat, length, reason, err = skips.listed()
        self.skipped_total = int(sum(skips.counts.values()))
        self.skipped_bytes = int(skips.octets)
        self.skipped_by_reason = {skips.reasons[i]: n for i, n in sorted(skips.counts.items())}
        self.skipped = [
            SkippedBlock(
                int(off[i]),
                None if cat[i] < 0 else int(cat[i]),
                int(length[i]),
                skips.reasons[int(reason[i])],
                None if err[i] < 0 else int(err[i]),
            )
            for i in range(len(off))
        ]

    def drop(self, reason: str, n: int) -> None:
        if n:
            self.dropped[reason] = self.dropped.get(reason, 0) + int(n)

    def describe(self) -> str:
        """Human-readable multi-line summary."""
        lines = [
            f"{self.file}: {self.container}{' (' + self.compression + ')' if self.compression else ''}, "
            f"{self.size} bytes"
        ]
        if self.container != "raw":
            lines.append(
                f"  packets {self.packets}, UDP datagrams {self.datagrams}, "
                f"duplicates dropped {self.duplicate_datagrams}"
            )
        for off, reason in self.capture_problems[:10]:
            lines.append(f"  offset {off}: {reason}")
        more = max(self.capture_problems_total, len(self.capture_problems)) - 10
        if more > 0:
            lines.append(f"  ... {more} more packet problems")
        lines.append(
            f"  data blocks {self.blocks}, decoded {dict(sorted(self.blocks_decoded.items()))}, "
            f"records {dict(sorted(self.records.items()))}, editions {self.editions}"
        )
        lines.append(f"  rows {self.rows}")
        if self.skipped_total:
            lines.append(f"  skipped {self.skipped_total} blocks ({self.skipped_bytes} bytes):")
            lines += [f"    {n} x {r}" for r, n in sorted(self.skipped_by_reason.items(), key=lambda x: -x[1])]
            lines += [f"    offset {s.offset}: CAT{s.category} {s.length} bytes: {s.reason}" for s in self.skipped[:10]]
        for (cat, sac, sic), n in sorted(self.unmatched.items()):
            lines.append(f"  unmatched CAT{cat:03d} SAC/SIC {sac}/{sic}: {n} records")
        for r, n in sorted(self.dropped.items()):
            lines.append(f"  dropped {n} records: {r}")
        for (sensor, ch), n in sorted(self.unconfigured_channels.items()):
            lines.append(f"  {n} plots of channel {ch} not configured for {sensor}")
        for key, st in sorted(self.rotation.items()):
            lines.append(
                f"  {key}: {st.north_markers} north markers, period {st.period_s:.4f} s "
                f"(std {st.period_std_s:.4f} s, {st.missed_markers} missed); {st.sector_crossings} sector "
                f"crossings, period {st.sector_period_s:.4f} s; configured {st.configured_period_s:g} s, "
                f"declared (I034/041) {st.declared_period_s:g} s"
            )
        return "\n".join(lines)


class Skips:
    """Skipped data, counted per reason; the first :data:`MAX_LISTED_SKIPS` by offset kept (a damaged file can
    have millions of bad blocks: the memory stays that of the listed ones)."""

    def __init__(self) -> None:
        self.reasons: list[str] = []
        self._ids: dict[str, int] = {}
        self.counts: dict[int, int] = {}
        self.octets = 0
        self._listed: tuple[np.ndarray, ...] = tuple(np.zeros(0, np.int64) for _ in range(5))

    def add(self, offset, category, length, reason: str, error_offset=None) -> None:
        rid = self._ids.setdefault(reason, len(self.reasons))
        if rid == len(self.reasons):
            self.reasons.append(reason)
        off = np.atleast_1d(np.asarray(offset, np.int64))
        n = len(off)
        if not n:
            return
        full = lambda v: np.broadcast_to(np.asarray(-1 if v is None else v, np.int64), (n,))
        part = (off, full(category), full(length), np.full(n, rid, np.int64), full(error_offset))
        self.counts[rid] = self.counts.get(rid, 0) + n
        self.octets += int(part[2].sum())
        merged = tuple(np.concatenate([a, b]) for a, b in zip(self._listed, part))
        first = np.argsort(merged[0], kind="stable")[:MAX_LISTED_SKIPS]
        self._listed = tuple(a[first] for a in merged)

    def listed(self) -> tuple[np.ndarray, ...]:
        """(offset, category, length, reason id, error offset) of the first skips by offset."""
        return self._listed


@dataclass
class AsterixResult:
    """Decoded tables (``None`` where the file has no such data), summary and per-row diagnostics.

    ``diagnostics[kind]`` holds arrays aligned with the rows of the table ``kind`` (``"radar"``, ``"adsb"``,
    ``"wam"``): ``file_offset`` of the record, ``sac``, ``sic``, ``track_number`` (I048/161, I021/161,
    I020/161; -1 if absent: ASTERIX track numbers are not association labels, so ``track`` stays empty) and
    category-specific flags. ``fields[cat]`` holds every decoded record of the category (all
    :data:`recording.asterix.extract.FIELDS`, plus ``file_offset`` and ``time``), before any filtering.
    """

    radar: RadarPlots | None
    adsb: AdsbReports | None
    wam: WamReports | None
    summary: AsterixSummary
    diagnostics: dict[str, dict[str, np.ndarray]]
    fields: dict[int, dict[str, np.ndarray]]

    def tables(self) -> list[RadarPlots | AdsbReports | WamReports]:
        return [t for t in (self.radar, self.adsb, self.wam) if t is not None and len(t)]

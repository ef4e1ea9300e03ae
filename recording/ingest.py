"""What loading a recording read, kept and dropped: the :class:`IngestSummary` shown with every upload.

A recording can load without error and still lose data silently: a radar whose ``sic`` is wrong in
``sensors.json`` matches none of its ASTERIX records, which the decoder drops. The summary says, per file, how
many records were read, how many rows were kept and what was skipped for which reason, and lists warnings that
let the user fix ``sensors.json`` in one go:

==========================  ===================================================================================
warning ``kind``            meaning
==========================  ===================================================================================
``sensor_without_data``     a sensor of sensors.json has no row in any file (with a hint when the binary data
                            holds records of the same category from a SAC/SIC no sensor claims)
``channel_without_data``    a radar has rows, but none on one of its configured channels
``unmatched_sac_sic``       ASTERIX records of a SAC/SIC that names no sensor of sensors.json (per category,
                            with the record count and the files); they were dropped
``channel_not_configured``  ASTERIX plots of a radar on a channel sensors.json does not list for it (kept)
==========================  ===================================================================================

:meth:`IngestSummary.to_dict` is JSON-serialisable; :meth:`IngestSummary.describe` is the text for a terminal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimator.types import RADAR_CHANNELS, Recording, SensorSetup

__all__ = ["FileIngest", "IngestSummary", "summarise", "summarise_seen"]

KIND_OF_CATEGORY = {48: "radar", 34: "radar", 21: "adsb", 20: "wam"}
_KIND_NAME = {"radar": "radar", "adsb": "ADS-B", "wam": "WAM"}


@dataclass
class FileIngest:
    """One measurement file: ``records_read`` (table rows, or decoded ASTERIX records of every category),
    ``rows_kept`` (rows in the recording's tables) and ``skipped`` (what was dropped, by reason: a count of
    data blocks, records or packets as the reason says)."""

    file: str
    format: str  # csv | csv.gz | parquet | asterix raw | asterix pcap | asterix pcapng (+ " gzip")
    records_read: int
    rows_kept: int
    skipped: dict[str, int] = field(default_factory=dict)
    unmatched: dict[tuple[int, int, int], int] = field(default_factory=dict)  # (cat, sac, sic) -> records
    unconfigured_channels: dict[tuple[str, str], int] = field(default_factory=dict)  # (radar, channel) -> plots

    def to_dict(self) -> dict[str, Any]:
        return {
            "file": self.file,
            "format": self.format,
            "records_read": int(self.records_read),
            "rows_kept": int(self.rows_kept),
            "skipped": {k: int(v) for k, v in self.skipped.items()},
        }


@dataclass
class IngestSummary:
    """Per file what was read and kept (:class:`FileIngest`), and ``warnings`` (module docstring): dicts with
    ``kind``, ``message`` and the fields of that kind."""

    files: list[FileIngest]
    warnings: list[dict[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        return {"files": [f.to_dict() for f in self.files], "warnings": [dict(w) for w in self.warnings]}

    def describe(self) -> str:
        lines = []
        for f in self.files:
            lines.append(f"{f.file} ({f.format}): {f.records_read} records read, {f.rows_kept} rows kept")
            lines += [f"  skipped {n}: {reason}" for reason, n in sorted(f.skipped.items(), key=lambda x: -x[1])]
        lines += [f"warning: {w['message']}" for w in self.warnings]
        return "\n".join(lines)


def asterix_file(summary) -> FileIngest:
    """The :class:`FileIngest` of an ASTERIX file from the decoder's ``AsterixSummary``."""
    fmt = f"asterix {summary.container}" + (f" {summary.compression}" if summary.compression else "")
    skipped: dict[str, int] = {}

    def add(reason: str, n: int) -> None:
        if n:
            skipped[reason] = skipped.get(reason, 0) + int(n)

    for reason, n in summary.skipped_by_reason.items():
        add(f"data blocks skipped: {reason}", n)
    for reason, n in summary.capture_problems_by_reason.items():
        add(f"packets skipped: {reason}", n)
    add("duplicate datagrams dropped (redundant LAN)", summary.duplicate_datagrams)
    for (cat, sac, sic), n in sorted(summary.unmatched.items()):
        who = f"SAC/SIC {sac}/{sic}" if sac >= 0 else "no SAC/SIC"
        add(f"records dropped: CAT{cat:03d} {who} names no sensor of sensors.json", n)
    for reason, n in summary.dropped.items():
        if "(kept the plot)" not in reason:
            add(f"records dropped: {reason}", n)
    return FileIngest(
        file=summary.file,
        format=fmt,
        records_read=sum(summary.records.values()),
        rows_kept=sum(summary.rows.values()),
        skipped=skipped,
        unmatched=dict(summary.unmatched),
        unconfigured_channels=dict(summary.unconfigured_channels),
    )


def table_file(name: str, fmt: str, rows: int) -> FileIngest:
    """A CSV or Parquet table: read all or nothing, so every row read is kept."""
    return FileIngest(file=name, format=fmt, records_read=rows, rows_kept=rows)


def summarise(recording: Recording, files: list[FileIngest]) -> IngestSummary:
    """The warnings of a loaded recording (module docstring)."""
    present: dict[str, set[str]] = {}
    channels: dict[str, set[str]] = {}
    for kind in ("radar", "adsb", "wam"):
        t = getattr(recording, kind)
        present[kind] = set(np.unique(t.sensor).tolist()) if t is not None and len(t) else set()
    if recording.radar is not None and len(recording.radar):
        sids, si = np.unique(recording.radar.sensor, return_inverse=True)
        chs, ci = np.unique(recording.radar.channel, return_inverse=True)
        for code in np.unique(si * len(chs) + ci).tolist():
            channels.setdefault(str(sids[code // len(chs)]), set()).add(str(chs[code % len(chs)]))
    return summarise_seen(recording.setup, present, channels, files)


def summarise_seen(
    setup: SensorSetup, present: dict[str, set[str]], channels: dict[str, set[str]], files: list[FileIngest]
) -> IngestSummary:
    """The warnings of a recording read chunk by chunk, from what it held: ``present`` (table kind -> the
    sensors with rows) and ``channels`` (radar -> the channels with rows)."""
    warnings: list[dict[str, Any]] = []

    unmatched: dict[tuple[int, int, int], dict[str, Any]] = {}
    for f in files:
        for key, n in f.unmatched.items():
            u = unmatched.setdefault(key, {"records": 0, "files": []})
            u["records"] += int(n)
            if f.file not in u["files"]:
                u["files"].append(f.file)

    for kind, sensors in (("radar", setup.radars), ("adsb", setup.adsb), ("wam", setup.wam)):
        for s in sensors:
            if s.id in present[kind]:
                continue
            code = f", SAC/SIC {s.sac}/{s.sic}" if s.sac is not None else ""
            msg = f"{_KIND_NAME[kind]} sensor {s.id!r}{code} has no data in any file"
            strays: dict[tuple[int, int], list[str]] = {}
            for (cat, sac, sic), v in sorted(unmatched.items(), key=lambda x: (x[0][1], x[0][2], -x[0][0])):
                if KIND_OF_CATEGORY.get(cat) == kind and sac >= 0:
                    strays.setdefault((sac, sic), []).append(f"{v['records']} CAT{cat:03d}")
            if strays:
                listed = ", ".join(
                    f"{sac}/{sic} ({' and '.join(parts)} records)" for (sac, sic), parts in list(strays.items())[:5]
                )
                msg += (
                    f"; the files hold {_KIND_NAME[kind]} records of SAC/SIC that no sensor claims: {listed} - "
                    "if they are this sensor's, correct its sac/sic in sensors.json"
                )
            warnings.append(
                {
                    "kind": "sensor_without_data",
                    "sensor": s.id,
                    "sensor_kind": kind,
                    "sac": s.sac,
                    "sic": s.sic,
                    "message": msg,
                }
            )

    for r in setup.radars:
        if r.id not in present["radar"]:
            continue
        for ch in r.channels:
            if ch not in channels.get(r.id, set()):
                warnings.append(
                    {
                        "kind": "channel_without_data",
                        "sensor": r.id,
                        "channel": ch,
                        "message": f"radar {r.id!r} has data, but none on its configured channel {ch!r}",
                    }
                )

    for (cat, sac, sic), u in sorted(unmatched.items()):
        kind = KIND_OF_CATEGORY.get(cat, "")
        files_txt = ", ".join(u["files"])
        if sac < 0:
            msg = (
                f"{u['records']} CAT{cat:03d} records without SAC/SIC (I{cat:03d}/010) in {files_txt} were "
                "dropped: they name no sensor"
            )
        else:
            msg = (
                f"{u['records']} CAT{cat:03d} records of SAC/SIC {sac}/{sic} in {files_txt} name no sensor of "
                f'sensors.json and were dropped; add a {_KIND_NAME.get(kind, kind)} sensor with "sac": {sac}, '
                f'"sic": {sic} or correct the sac/sic of an existing one'
            )
        warnings.append(
            {
                "kind": "unmatched_sac_sic",
                "category": cat,
                "sac": sac,
                "sic": sic,
                "records": u["records"],
                "files": list(u["files"]),
                "message": msg,
            }
        )

    configured: dict[tuple[str, str], int] = {}
    for f in files:
        for key, n in f.unconfigured_channels.items():
            configured[key] = configured.get(key, 0) + int(n)
    for (sid, ch), n in sorted(configured.items(), key=lambda x: (x[0][0], RADAR_CHANNELS.index(x[0][1]))):
        warnings.append(
            {
                "kind": "channel_not_configured",
                "sensor": sid,
                "channel": ch,
                "plots": n,
                "message": f"{n} ASTERIX plots of radar {sid!r} are on channel {ch!r}, which sensors.json "
                "does not list for it (the plots are kept); list the channel in sensors.json if the radar has it",
            }
        )
    return IngestSummary(files=files, warnings=warnings)

"""Loading a whole recording: ``sensors.json`` plus measurement files, all or nothing.

Every measurement file is read and checked against the sensor setup; if any file has a problem, nothing is
returned and one :class:`RecordingError` / :class:`RecordingErrors` lists the problems of all files (each
failing file is represented). Files of the same table kind are concatenated in the order given.

Routing by file: a suffix ``.ast``, ``.asterix``, ``.raw``, ``.bin``, ``.pcap`` or ``.pcapng`` (anywhere in the
name, e.g. ``x.pcap.gz``), or content that is neither text, gzip nor Parquet, goes to
``recording.asterix.read_asterix_result``; everything else to :func:`recording.tables.read_table`.

Every file is read within ``limits`` (:class:`recording.limits.Limits`). :func:`load_recording_with_summary`
and :func:`load_recording_dir_with_summary` also return the :class:`~recording.ingest.IngestSummary`: per file
what was read, kept and skipped, and warnings (sensors without data, SAC/SIC codes no sensor claims).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from estimator.types import AdsbReports, RadarPlots, Recording, SensorSetup, WamReports

from .errors import MAX_ERRORS, RecordingError, RecordingErrors
from .ingest import FileIngest, IngestSummary, asterix_file, summarise, summarise_seen, table_file
from .limits import DEFAULT_LIMITS, Limits
from .sensors import SENSORS_FILENAME, load_sensors
from .stored import TableParts
from .tablefiles import DEFAULT_CHUNK_ROWS, read_head
from .tables import TABLE_COLUMNS, TABLE_TYPES, Table, read_table, sniff_format, stream_table, table_kind_of

__all__ = [
    "load_recording",
    "load_recording_dir",
    "load_recording_with_summary",
    "load_recording_dir_with_summary",
    "ingest_recording",
    "Ingested",
    "ASTERIX_SUFFIXES",
    "TABLE_SUFFIXES",
    "is_binary_surveillance",
]

ASTERIX_SUFFIXES = frozenset({".ast", ".asterix", ".raw", ".bin", ".pcap", ".pcapng"})
TABLE_SUFFIXES = frozenset({".csv", ".gz", ".parquet", ".pq"})


def is_binary_surveillance(path: Path) -> bool:
    """True if ``path`` goes to the ASTERIX reader (by suffix, or by content that is no table format)."""
    if {s.lower() for s in path.suffixes} & ASTERIX_SUFFIXES:
        return True
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return False  # read_table reports the problem
    return sniff_format(head) == "binary"


def _asterix_reader(path: Path):  # noqa: ANN202 (the recording.asterix module)
    try:
        reader = importlib.import_module("recording.asterix")
    except ImportError as exc:
        if exc.name != "recording.asterix":  # a problem inside the reader itself is not the user's
            raise
        raise RecordingError(
            path.name,
            "ASTERIX input is not available in this installation (the ASTERIX reader "
            "is missing); upload CSV, CSV.gz or Parquet tables instead",
        ) from None
    return reader


def _stream_asterix(path: Path, setup: SensorSetup, limits: Limits, emit: Callable[[Table], None]) -> FileIngest:
    """An ASTERIX file's tables handed to ``emit`` group of data blocks by group (``recording.asterix.
    stream_asterix``: the memory of a group, not of the file); its :class:`FileIngest`."""
    return asterix_file(_asterix_reader(path).stream_asterix(path, setup, emit, limits=limits))


def _read_asterix(path: Path, setup: SensorSetup, limits: Limits) -> tuple[list[Table], FileIngest]:
    result = _asterix_reader(path).read_asterix_result(path, setup, limits=limits)
    tables = result.tables()
    for t in tables:
        if not isinstance(t, (RadarPlots, AdsbReports, WamReports)):
            raise TypeError(f"read_asterix_result returned a {type(t).__name__}, not a measurement table")
    return list(tables), asterix_file(result.summary)


_TABLE_FORMAT = {"parquet": "parquet", "gzip": "csv.gz", "text": "csv"}


def _table_format(path: Path) -> str:
    return _TABLE_FORMAT.get(sniff_format(read_head(path)), "table")


def _read_table(
    path: Path, setup: SensorSetup, limits: Limits, chunk_rows: int = DEFAULT_CHUNK_ROWS
) -> tuple[list[Table], FileIngest]:
    table = read_table(path, setup, limits=limits, chunk_rows=chunk_rows)
    return [table], table_file(path.name, _table_format(path), len(table))


def _combine(errors: list[RecordingError]) -> RecordingError:
    """One error for several failing files: each file gets a share of the MAX_ERRORS kept errors."""
    if len(errors) == 1:
        return errors[0]
    per_file = [e.errors if isinstance(e, RecordingErrors) else [e] for e in errors]
    total = sum(e.total if isinstance(e, RecordingErrors) else 1 for e in errors)
    quota = max(1, MAX_ERRORS // len(per_file))
    kept = [lst[:quota] for lst in per_file]
    room = MAX_ERRORS - sum(len(k) for k in kept)
    for i, lst in enumerate(per_file):  # fill the remaining room in file order
        extra = lst[quota : quota + max(room, 0)]
        kept[i] += extra
        room -= len(extra)
    return RecordingErrors([e for k in kept for e in k][:MAX_ERRORS], total=total)


def load_recording(
    sensors_path: str | Path, measurement_paths: Sequence[str | Path], *, limits: Limits = DEFAULT_LIMITS
) -> Recording:
    """Read ``sensors.json`` and every measurement file into one :class:`~estimator.types.Recording`.

    All or nothing: any problem in any file raises (naming file, row/offset, column, reason), and no partial
    recording is returned. Several files of one table kind are concatenated in the order given; a table kind
    without files is ``None``. Each file is read within ``limits``.
    """
    return load_recording_with_summary(sensors_path, measurement_paths, limits=limits)[0]


def _opened(
    sensors_path: str | Path,
    measurement_paths: Sequence[str | Path],
    progress: Callable[[Path | None], None] | None,
) -> tuple[Callable[[Path | None], None], SensorSetup, list[Path]]:
    """``(progress or a no-op, the sensor setup, the measurement paths)``: ``sensors.json`` reported and read
    first; no measurement file is an error."""
    report = progress or (lambda path: None)
    report(Path(sensors_path))
    setup = load_sensors(sensors_path)
    paths = [Path(p) for p in measurement_paths]
    if not paths:
        raise RecordingError("", "no measurement files: a recording needs at least one radar, ADS-B or WAM file")
    return report, setup, paths


def load_recording_with_summary(
    sensors_path: str | Path,
    measurement_paths: Sequence[str | Path],
    *,
    limits: Limits = DEFAULT_LIMITS,
    progress: Callable[[Path | None], None] | None = None,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
) -> tuple[Recording, IngestSummary]:
    """:func:`load_recording`, and the :class:`~recording.ingest.IngestSummary` of what was read and dropped.

    ``progress``, if given, is called with each file (``sensors.json`` first) before it is read, and with None
    once every file is read (the tables of a kind are then put together): whoever runs the loader in another
    process can name the file it was reading if it dies there. Tables are read ``chunk_rows`` rows at a time
    (:func:`recording.tables.stream_table`); the recording is the same whatever ``chunk_rows``.
    """
    report, setup, paths = _opened(sensors_path, measurement_paths, progress)
    found: dict[str, list[Table]] = {k: [] for k in TABLE_TYPES}
    errors: list[RecordingError] = []
    files: list[FileIngest] = []
    for p in paths:
        report(p)
        try:
            if is_binary_surveillance(p):
                tables, ingest = _read_asterix(p, setup, limits)
            else:
                tables, ingest = _read_table(p, setup, limits, chunk_rows)
        except RecordingError as exc:
            errors.append(exc)
            continue
        files.append(ingest)
        for t in tables:
            found[table_kind_of(t)].append(t)
    report(None)
    if errors:
        raise _combine(errors)
    out: dict[str, Table | None] = {}
    for kind, tables in found.items():
        if not tables:
            out[kind] = None
        elif len(tables) == 1:
            out[kind] = tables[0]
        else:
            out[kind] = TABLE_TYPES[kind].concat(tables)
    recording = Recording(setup=setup, **out)
    return recording, summarise(recording, files)


@dataclass
class Ingested:
    """What :func:`ingest_recording` read and wrote."""

    setup: SensorSetup
    tables: dict[str, int]
    """Rows per table kind with rows (as :meth:`~estimator.types.Recording.table_counts`)."""
    summary: IngestSummary
    parts: TableParts
    """The stored parts (:mod:`recording.stored`) and their manifest in ``parts.directory``."""


def ingest_recording(
    sensors_path: str | Path,
    measurement_paths: Sequence[str | Path],
    out_dir: str | Path,
    *,
    limits: Limits = DEFAULT_LIMITS,
    progress: Callable[[Path | None], None] | None = None,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
) -> Ingested:
    """:func:`load_recording_with_summary` that writes the checked tables to ``out_dir`` in the stored form of
    :mod:`recording.stored` instead of returning them, ``chunk_rows`` rows at a time: the memory it takes is that
    of a chunk, not of the recording (CSV, CSV.gz and Parquet; an ASTERIX file is decoded group of data blocks by
    group, :func:`recording.asterix.stream_asterix`, each group's tables written in chunks). The same checks, errors (raised, naming file, row in the file and column; no part is left in
    ``out_dir`` then) and ingest summary; :func:`recording.stored.read_stored` of the parts gives
    the recording :func:`load_recording` gives.
    """
    if chunk_rows < 1:
        raise ValueError(f"chunk_rows must be a positive integer, got {chunk_rows!r}")
    report, setup, paths = _opened(sensors_path, measurement_paths, progress)
    parts = TableParts(out_dir)
    errors: list[RecordingError] = []
    files: list[FileIngest] = []
    for p in paths:
        report(p)
        parts.begin(p.name)
        try:
            if is_binary_surveillance(p):

                def emit_table(t: Table) -> None:
                    kind = table_kind_of(t)
                    cols = {c: getattr(t, c) for c in TABLE_COLUMNS[kind]}
                    for start in range(0, len(t), chunk_rows):
                        parts.emit(kind, {c: v[start : start + chunk_rows] for c, v in cols.items()})

                ingest = _stream_asterix(p, setup, limits, emit_table)
            else:
                rows = [0]

                def emit(kind: str, cols: dict, rows: list[int] = rows) -> None:
                    if not errors:  # once a file failed, the others are only checked
                        parts.emit(kind, cols)
                    rows[0] += len(cols["time"])  # numbers are always numpy arrays

                def restart(rows: list[int] = rows) -> None:
                    parts.restart()
                    rows[0] = 0

                stream_table(p, setup, emit, limits=limits, chunk_rows=chunk_rows, restart=restart, arrow_text=True)
                ingest = table_file(p.name, _table_format(p), rows[0])
        except RecordingError as exc:
            parts.drop()
            errors.append(exc)
            continue
        except BaseException:
            parts.drop()
            raise
        parts.end()
        files.append(ingest)
    report(None)
    if errors:
        parts.clear()
        raise _combine(errors)
    parts.write_manifest()
    return Ingested(setup, parts.counts(), summarise_seen(setup, parts.sensors, parts.channels, files), parts)


def load_recording_dir(directory: str | Path, *, limits: Limits = DEFAULT_LIMITS) -> Recording:
    """Load ``directory/sensors.json`` and every table or binary surveillance file next to it.

    Files are taken in name order; those whose name starts with ``.`` and those with a suffix that is neither a
    table format (``.csv``, ``.csv.gz``, ``.parquet``, ``.pq``) nor a binary surveillance one
    (:data:`ASTERIX_SUFFIXES`) are left out (e.g. a simulator's ``truth.json``); subdirectories are not read.
    """
    return load_recording_dir_with_summary(directory, limits=limits)[0]


def load_recording_dir_with_summary(
    directory: str | Path, *, limits: Limits = DEFAULT_LIMITS
) -> tuple[Recording, IngestSummary]:
    """:func:`load_recording_dir`, and the :class:`~recording.ingest.IngestSummary`."""
    directory = Path(directory)
    if not directory.is_dir():
        raise RecordingError(directory.name, "not a directory")
    sensors = directory / SENSORS_FILENAME
    if not sensors.is_file():
        raise RecordingError(SENSORS_FILENAME, f"file not found in directory {directory.name}")
    files = []
    for p in sorted(directory.iterdir()):
        if p.name == SENSORS_FILENAME or p.name.startswith(".") or not p.is_file():
            continue
        suffixes = {s.lower() for s in p.suffixes}
        if suffixes & (TABLE_SUFFIXES | ASTERIX_SUFFIXES):
            files.append(p)
    if not files:
        raise RecordingError(
            directory.name, "no measurement files (.csv, .csv.gz, .parquet or ASTERIX/pcap) in the directory"
        )
    return load_recording_with_summary(sensors, files, limits=limits)

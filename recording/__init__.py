"""Reading and writing recordings in the contract formats (shared/contract/recording.md).

``sensors.json`` (:mod:`recording.sensors`), measurement tables in CSV, CSV.gz and Parquet
(:mod:`recording.tables`, :mod:`recording.tablefiles`, :mod:`recording.writers`), whole recordings
(:mod:`recording.load`), the stored form the service keeps of a checked upload (:mod:`recording.stored`); binary surveillance formats live in :mod:`recording.asterix`. Every reader takes
per-file :class:`Limits` (:mod:`recording.limits`) and enforces them while streaming its input.
"""

from .errors import LimitExceeded, RecordingError, RecordingErrors
from .limits import DEFAULT_LIMITS, Limits
from .ingest import FileIngest, IngestSummary
from .load import (
    Ingested,
    ingest_recording,
    load_recording,
    load_recording_dir,
    load_recording_dir_with_summary,
    load_recording_with_summary,
)
from .sensors import load_sensors, parse_sensors, sensors_to_json, write_sensors_json
from .stored import read_manifest, read_stored, read_stored_rows, read_stored_window
from .tables import read_table
from .writers import parquet_to_csv, write_recording, write_table

__all__ = [
    "DEFAULT_LIMITS",
    "FileIngest",
    "Ingested",
    "IngestSummary",
    "LimitExceeded",
    "ingest_recording",
    "Limits",
    "RecordingError",
    "RecordingErrors",
    "load_recording",
    "load_recording_dir",
    "load_recording_dir_with_summary",
    "load_recording_with_summary",
    "load_sensors",
    "parquet_to_csv",
    "parse_sensors",
    "read_manifest",
    "read_stored",
    "read_stored_rows",
    "read_stored_window",
    "read_table",
    "sensors_to_json",
    "write_recording",
    "write_sensors_json",
    "write_table",
]

"""ASTERIX recordings: CAT048/CAT034 (radar), CAT021 (ADS-B), CAT020 (WAM), raw or in pcap/pcapng captures.

Public API
----------
- :func:`read_asterix` (path, setup) -> list of ``RadarPlots`` / ``AdsbReports`` / ``WamReports``
- :func:`read_asterix_result` (path, setup) -> :class:`AsterixResult` (tables, summary, diagnostics)
- :func:`decode_asterix` (data, setup, filename) -> :class:`AsterixResult`
- :func:`stream_asterix` (path, setup, emit) -> :class:`AsterixSummary`: the tables handed to ``emit`` group of
  data blocks by group, so that only one group's records are held at a time (what the upload parser uses)
- :func:`write_asterix` (recording, directory) -> list of written paths (CAT048+CAT034, CAT021, CAT020)
- :func:`recording.asterix.corrected.write_corrected_asterix` (source, setup, path): a corrected table (the
  corrected values in the place of the measured ones) as one ASTERIX file, read in slices

Decoding runs on a numba walker over the record structure derived from libasterix (the reference codec,
``engine="libasterix"`` decodes through it instead and gives identical results); writing goes through
libasterix.
"""

from recording.asterix.decode import decode_asterix, read_asterix, read_asterix_result, stream_asterix
from recording.asterix.summary import AsterixResult, AsterixSummary, RotationStats, SkippedBlock
from recording.asterix.encode import write_asterix

ASTERIX_SUFFIXES = (".ast", ".asterix", ".raw", ".bin", ".pcap", ".pcapng")
"""File suffixes the recording reader hands to :func:`read_asterix`."""

__all__ = [
    "ASTERIX_SUFFIXES",
    "AsterixResult",
    "AsterixSummary",
    "RotationStats",
    "SkippedBlock",
    "decode_asterix",
    "read_asterix",
    "read_asterix_result",
    "stream_asterix",
    "write_asterix",
]

"""Limits on the size of one input file, which hold for every format.

An upload is untrusted: a gzip file of a few MB can decompress to terabytes, and a Parquet file with run-length
encoding can declare billions of rows. Every reader streams its input and stops with a
:class:`~recording.errors.LimitExceeded` (``code == "limit_exceeded"``, naming the file and the limit) as soon as
a limit is passed, before the data would be held in memory:

==========================  =================================================================================
limit                       counted as
==========================  =================================================================================
``max_decompressed_bytes``  CSV: octets of text after gzip decompression (the file size for plain CSV);
                            Parquet: the size of the decoded table in memory (8 octets per number, the
                            octets of every string); ASTERIX: octets after gzip decompression (the file size
                            for an uncompressed file)
``max_rows``                CSV: line breaks after the header (empty lines included); Parquet: the rows the
                            file declares; ASTERIX: data blocks, records and capture packets, each
==========================  =================================================================================

The defaults are sized for a day of a national network (about 50 sensors, a few hundred thousand reports an
hour each); the service passes its own settings.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Limits", "DEFAULT_LIMITS"]


@dataclass(frozen=True)
class Limits:
    """Per-file input limits (see the module docstring for how each is counted)."""

    max_decompressed_bytes: int = 8 << 30
    max_rows: int = 200_000_000

    def __post_init__(self) -> None:
        for name in ("max_decompressed_bytes", "max_rows"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"Limits.{name} must be a positive integer, got {v!r}")


DEFAULT_LIMITS = Limits()

"""ASTERIX input within limits: gzip files are decompressed as a stream and framed window by window.

An uncompressed file is read whole (its size is the upload's, and is checked against
``max_decompressed_bytes`` first) and handed to :func:`.capture.open_container`. A gzip file is never
decompressed into memory: :func:`gunzip_windows` inflates it incrementally (each ``inflate`` call bounded to
one window of :data:`WINDOW` octets, several members allowed), counting the octets against
``max_decompressed_bytes``, and each window goes to the framer of the container, which keeps only what the
decoder needs and carries an incomplete block or packet over to the next window:

- raw data blocks: :func:`.walker.split_raw_window` finds exactly the blocks and problems that
  :func:`.walker.split_blocks` finds on the whole file; the blocks of the decoded categories are copied out
  (laid end to end, one segment per run of adjacent blocks), the others and the problems are only counted;
- pcap: the packet records of each window (:func:`.capture.scan_pcap_records`), keeping the UDP payloads;
- pcapng: :class:`.capture.PcapngReader` block by block.

So the memory a file costs is that of the data kept (blocks of decoded categories, UDP payloads) plus one
window, not that of the decompressed file: 1 GB of zeros in a gzip file costs one window. Data blocks,
records and packets are counted against ``max_rows``; either limit raises
:class:`~recording.errors.LimitExceeded`.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import BinaryIO

import numpy as np

from recording.asterix import walker
from recording.asterix.capture import (
    FastPayloads,
    PcapngReader,
    Segments,
    _gather,
    _UdpCollector,
    detect_container,
    finish,
    open_container,
    pcap_header,
    report_bad_pcap_end,
    scan_pcap_records,
    MAX_BLOCK,
)
from recording.limits import Limits
from recording.tablefiles import bytes_exceeded, rows_exceeded

WINDOW = 1 << 22
"""Octets of decompressed data framed at a time (at least)."""
PIECE = 1 << 20
"""Most octets one ``inflate`` call returns."""
GZIP_MAGIC = b"\x1f\x8b"


@dataclass
class Skip:
    """Data dropped while framing: file offsets, first octet (category; -1 unknown), octets skipped, reason."""

    offset: np.ndarray
    category: np.ndarray
    length: np.ndarray
    reason: str


@dataclass
class Loaded:
    """A file's segments ready for block splitting, plus what framing found on the way."""

    seg: Segments
    size: int  # octets of the file
    octets: int  # octets after decompression
    compression: str | None = None
    gz_problem: str | None = None
    skips: list[Skip] = field(default_factory=list)
    blocks: int = 0  # data blocks framed (streamed raw files; 0 otherwise: split_blocks counts them)


def load_plain(data: bytes, name: str, limits: Limits, dedup_window_s: float) -> Loaded:
    if len(data) > limits.max_decompressed_bytes:
        raise bytes_exceeded(name, limits, "the file has")
    seg = open_container(data, dedup_window_s)
    _check_packets(seg.packets, name, limits)
    return Loaded(seg=seg, size=len(data), octets=len(data))


def _check_packets(n: int, name: str, limits: Limits) -> None:
    if n > limits.max_rows:
        raise rows_exceeded(name, limits, "capture packets")


def gunzip_windows(f: BinaryIO, name: str, limits: Limits, problem: list[str]) -> Iterator[bytes]:
    """Decompressed data of a gzip file in pieces of at most :data:`PIECE` (and :data:`WINDOW`) octets.

    Several members are read one after the other (data after the last member that is not gzip is ignored).
    A corrupt or truncated stream ends the data; the reason is appended to ``problem``.
    """
    total = 0
    rest = b""
    eof_input = False
    while True:
        d = zlib.decompressobj(wbits=31)
        pending = rest
        while True:
            if not pending and not eof_input:
                pending = f.read(1 << 16)
                eof_input = not pending
            if not pending:
                break
            try:
                out = d.decompress(pending, min(PIECE, WINDOW))
            except zlib.error as e:
                problem.append(f"gzip stream corrupt after {total} decompressed octets ({e})")
                return
            pending = d.unconsumed_tail
            if out:
                total += len(out)
                if total > limits.max_decompressed_bytes:
                    raise bytes_exceeded(name, limits)
                yield out
            if d.eof:
                break
        if not d.eof:
            tail = d.flush()
            if tail:
                total += len(tail)
                if total > limits.max_decompressed_bytes:
                    raise bytes_exceeded(name, limits)
                yield tail
            problem.append(f"gzip stream truncated after {total} decompressed octets")
            return
        rest = d.unused_data  # (at the end of a member zlib leaves the rest in unconsumed_tail too)
        if len(rest) < 2 and not eof_input:
            rest += f.read(1 << 16)
            eof_input = len(rest) < 2
        if rest[:2] != GZIP_MAGIC:
            return


def _windows(pieces: Iterator[bytes]) -> Iterator[tuple[list[bytes], bool]]:
    """Pieces regrouped into windows of at least :data:`WINDOW` octets, each with ``final`` (the last one)."""
    buf: list[bytes] = []
    size = 0
    for p in pieces:
        buf.append(p)
        size += len(p)
        if size >= WINDOW:
            nxt = next(pieces, None)
            while nxt is not None and not nxt:
                nxt = next(pieces, None)
            if nxt is None:
                yield buf, True
                return
            yield buf, False
            buf, size = [nxt], len(nxt)
    yield buf, True


def _join(carry: np.ndarray | bytes, pieces: list[bytes]) -> np.ndarray:
    """``carry`` and the window's pieces in one buffer (one copy)."""
    parts = [np.frombuffer(carry, np.uint8) if isinstance(carry, bytes) else carry]
    parts += [np.frombuffer(p, np.uint8) for p in pieces]
    parts = [p for p in parts if len(p)]
    if len(parts) == 1:
        return parts[0]
    return np.concatenate(parts) if parts else np.zeros(0, np.uint8)


class _RawFramer:
    """Raw data blocks, window by window (module docstring)."""

    def __init__(self, name: str, limits: Limits, handled: np.ndarray) -> None:
        self.name, self.limits, self.handled = name, limits, handled
        self.carry = np.zeros(0, np.uint8)
        self.base = 0
        self.pend = (-1, 0, -1)
        self.parts: list[np.ndarray] = []  # kept blocks, laid end to end
        self.kept = 0  # octets kept so far
        self.run_start: list[np.ndarray] = []  # per window: start of each new run in the kept octets
        self.run_foff: list[np.ndarray] = []  # and its file offset
        self.file_end: int | None = None  # file offset just after the last kept block
        self.skips: list[Skip] = []
        self.blocks = 0

    def feed(self, pieces: list[bytes], final: bool) -> None:
        buf = _join(self.carry, pieces)
        bs, be, pp, pc, pk, pt, stop, *pend = walker.split_raw_window(buf, self.base, final, *self.pend, self.handled)
        self.pend = tuple(int(x) for x in pend)
        self.blocks += len(bs)
        if self.blocks > self.limits.max_rows:
            raise rows_exceeded(self.name, self.limits, "data blocks")
        for code in np.unique(pc).tolist():
            m = pc == code
            self.skips.append(Skip(pp[m], pt[m], pk[m], walker.ERRORS[code]))
        cats = buf[bs]
        ok = np.isin(cats, self.handled)
        if not ok.all():
            for c in np.unique(cats[~ok]).tolist():
                k = np.flatnonzero(cats == c)
                self.skips.append(
                    Skip(self.base + bs[k], np.full(len(k), c, np.int64), be[k] - bs[k], _not_decoded(c, self.handled))
                )
        bs, be = bs[ok], be[ok]
        if len(bs):
            kept, start = _gather(buf, bs, be - bs)
            foff = self.base + bs
            # one segment per run of blocks adjacent in the file (the last run of a window may go on)
            new_run = np.ones(len(bs), bool)
            new_run[1:] = bs[1:] != be[:-1]
            if self.file_end is not None and foff[0] == self.file_end:
                new_run[0] = False
            first = np.flatnonzero(new_run)
            self.run_start.append(start[first] + self.kept)
            self.run_foff.append(foff[first])
            self.file_end = int(foff[-1] + (be[-1] - bs[-1]))
            self.parts.append(kept)
            self.kept += len(kept)
        self.carry = buf[stop:].copy() if stop < len(buf) else np.zeros(0, np.uint8)
        self.base += stop

    def segments(self) -> Segments:
        buf = np.concatenate(self.parts) if self.parts else np.zeros(0, np.uint8)
        start = np.concatenate(self.run_start) if self.run_start else np.zeros(0, np.int64)
        foff = np.concatenate(self.run_foff) if self.run_foff else np.zeros(0, np.int64)
        end = np.append(start[1:], len(buf)).astype(np.int64)
        n = len(start)
        return Segments(
            container="raw",
            buf=buf,
            seg_start=start,
            seg_end=end,
            seg_time=np.full(n, np.nan),
            seg_file_offset=foff,
            resync=np.zeros(n, bool),
        )


def _not_decoded(c: int, handled: np.ndarray) -> str:
    return f"category {c} is not decoded (only {', '.join(map(str, sorted(handled.tolist())))})"


class _PcapFramer:
    """Classic pcap records, window by window."""

    def __init__(self, name: str, limits: Limits) -> None:
        self.name, self.limits = name, limits
        self.py = _UdpCollector()
        self.header: tuple[str, float, int] | None = None
        self.carry = np.zeros(0, np.uint8)
        self.base = 0  # file offset of carry[0]
        self.packets = 0
        self.parts: list[np.ndarray] = []
        self.kept = 0
        self.fast: list[tuple[np.ndarray, ...]] = []  # (idx, off in kept, len, t, file offset)
        self.stopped = False

    def feed(self, pieces: list[bytes], final: bool) -> None:
        if self.stopped:
            return
        buf = _join(self.carry, pieces)
        raw = memoryview(buf)
        o0 = 0
        if self.header is None:
            self.header = pcap_header(bytes(raw[:24]))
            o0 = 24
        endian, tick, linktype = self.header
        (idx, ps, ln, t), n, bad_off, bad_kind = scan_pcap_records(
            buf, o0, endian, tick, linktype, self.py, self.base, self.packets
        )
        self.packets += n
        _check_packets(self.packets, self.name, self.limits)
        if len(idx):
            kept, start = _gather(buf, ps, ln)
            self.fast.append((idx, start + self.kept, ln, t, self.base + ps))
            self.parts.append(kept)
            self.kept += len(kept)
        stop = len(buf)
        if bad_kind:
            incl = (
                int.from_bytes(bytes(raw[bad_off + 8 : bad_off + 12]), "little" if endian == "<" else "big")
                if bad_kind == 2
                else 0
            )
            if final:
                report_bad_pcap_end(self.py, self.base + bad_off, bad_kind)
            elif incl > MAX_BLOCK:
                self.py.problems.append(
                    (
                        self.base + bad_off,
                        f"pcap packet of {incl} octets, longer than any "
                        "snap length; the rest of the capture is not read",
                    )
                )
                self.stopped = True
            else:
                stop = bad_off
        self.carry = buf[stop:].copy()
        self.base += stop

    def segments(self, window: float) -> Segments:
        cat = lambda k, dt: np.concatenate([f[k] for f in self.fast]) if self.fast else np.zeros(0, dt)
        src = np.concatenate(self.parts) if self.parts else np.zeros(0, np.uint8)
        fast = FastPayloads(
            src,
            cat(0, np.int64),
            cat(1, np.int64),
            cat(2, np.int64),
            cat(3, np.float64),
            cat(4, np.int64),
            self.packets,
        )
        return finish("pcap", fast, self.py, window)


class _PcapngFramer:
    """pcapng blocks, window by window."""

    def __init__(self, name: str, limits: Limits) -> None:
        self.name, self.limits = name, limits
        self.py = _UdpCollector()
        self.reader = PcapngReader(self.py)
        self.carry = b""
        self.base = 0

    def feed(self, pieces: list[bytes], final: bool) -> None:
        raw = b"".join([self.carry, *pieces])
        used = self.reader.feed(raw, self.base, final)
        _check_packets(self.py.packets, self.name, self.limits)
        self.carry = raw[used:]
        self.base += used

    def segments(self, window: float) -> Segments:
        return finish("pcapng", FastPayloads.none(self.py.packets), self.py, window)


def load_gzip(
    f: BinaryIO, size: int, name: str, limits: Limits, dedup_window_s: float, handled: tuple[int, ...]
) -> Loaded:
    """Stream a gzip-compressed ASTERIX file (module docstring)."""
    problem: list[str] = []
    windows = _windows(gunzip_windows(f, name, limits, problem))
    first, final = next(windows)
    kind = detect_container(b"".join(p[:64] for p in first)[:64])
    framer: _RawFramer | _PcapFramer | _PcapngFramer
    if kind == "raw":
        framer = _RawFramer(name, limits, np.array(sorted(handled), dtype=np.uint8))
    elif kind == "pcap":
        framer = _PcapFramer(name, limits)
    else:
        framer = _PcapngFramer(name, limits)
    octets = sum(map(len, first))
    framer.feed(first, final)
    del first
    for pieces, final in windows:
        octets += sum(map(len, pieces))
        framer.feed(pieces, final)
        del pieces
    if isinstance(framer, _RawFramer):
        seg = framer.segments()
        return Loaded(
            seg=seg,
            size=size,
            octets=octets,
            compression="gzip",
            gz_problem=problem[0] if problem else None,
            skips=framer.skips,
            blocks=framer.blocks,
        )
    seg = framer.segments(dedup_window_s)
    return Loaded(seg=seg, size=size, octets=octets, compression="gzip", gz_problem=problem[0] if problem else None)

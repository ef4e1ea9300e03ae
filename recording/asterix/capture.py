"""Containers of ASTERIX data: raw concatenated data blocks, pcap and pcapng captures.

:func:`open_container` turns the bytes of a file into *segments*: byte ranges of one contiguous buffer that
each hold whole data blocks. A raw file is one segment (the file itself). A capture yields one segment per
UDP datagram (Ethernet with VLAN tags, Linux cooked capture v1/v2, raw IP and BSD loopback link layers;
IPv4 with fragment reassembly, IPv6); the payloads are laid end to end in a new buffer in capture order.

Redundant LANs: surveillance networks send every datagram on two LANs, and a capture taken on both holds
each payload twice, milliseconds apart (different IP addresses, identical UDP payload). A datagram whose
payload equals one seen at most ``dedup_window_s`` seconds earlier is dropped and counted.

Anything else is taken as raw data blocks: recorder framings that wrap each block in a header of their
own (e.g. the "final" format) are not unwrapped, and show up as skipped data.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numba as nb
import numpy as np

PCAP_MAGIC = {
    b"\xd4\xc3\xb2\xa1": ("<", 1e-6),
    b"\xa1\xb2\xc3\xd4": (">", 1e-6),
    b"\x4d\x3c\xb2\xa1": ("<", 1e-9),
    b"\xa1\xb2\x3c\x4d": (">", 1e-9),
}
PCAPNG_MAGIC = b"\x0a\x0d\x0d\x0a"

LINKTYPE_NULL = 0
LINKTYPE_ETHERNET = 1
LINKTYPE_RAW = (101, 12, 14)
LINKTYPE_LINUX_SLL = 113
LINKTYPE_LINUX_SLL2 = 276
LINKTYPE_IPV4 = 228
LINKTYPE_IPV6 = 229

DEFAULT_DEDUP_WINDOW_S = 1.0


@dataclass
class Segments:
    """Byte ranges of ``buf`` holding data blocks, one per datagram (or one for a raw file)."""

    container: str  # "raw" | "pcap" | "pcapng"
    buf: np.ndarray  # uint8
    seg_start: np.ndarray  # int64 (n_seg,)
    seg_end: np.ndarray  # int64 (n_seg,)
    seg_time: np.ndarray  # float64 (n_seg,) capture time, UTC seconds since the epoch; nan for raw
    seg_file_offset: np.ndarray  # int64 (n_seg,) file offset of the segment's first byte
    resync: np.ndarray  # bool (n_seg,): search for the next block after a bad LEN (raw files)
    packets: int = 0
    datagrams: int = 0
    duplicates: int = 0
    problems: "Problems" = field(default_factory=lambda: Problems())  # (file offset, reason) of skipped packets
    identity: bool = False  # buffer positions are file offsets (an uncompressed raw file)

    def file_offset(self, pos: np.ndarray | int) -> np.ndarray | int:
        """File offset of buffer positions ``pos``."""
        if self.identity:
            return pos
        p = np.asarray(pos)
        seg = np.searchsorted(self.seg_start, p, side="right") - 1
        seg = np.clip(seg, 0, max(len(self.seg_start) - 1, 0))
        out = self.seg_file_offset[seg] + (p - self.seg_start[seg]) if len(self.seg_start) else p
        return int(out) if np.ndim(out) == 0 else out


MAX_LISTED_PROBLEMS = 1000
"""How many packet problems a capture lists one by one (all are counted, per reason)."""


class Problems(list):
    """``(file offset, reason)`` of skipped packets: the first :data:`MAX_LISTED_PROBLEMS` listed, all counted
    (``total``, ``by_reason``), so that a capture of millions of bad packets costs no more memory than a few."""

    def __init__(self, keep: int = MAX_LISTED_PROBLEMS) -> None:
        super().__init__()
        self.keep = keep
        self.total = 0
        self.by_reason: dict[str, int] = {}

    def append(self, item: tuple[int, str]) -> None:
        self.total += 1
        self.by_reason[item[1]] = self.by_reason.get(item[1], 0) + 1
        if len(self) < self.keep:
            super().append(item)

    def add_many(self, offsets: np.ndarray, reason: str) -> None:
        """The same problem at each of ``offsets`` (in order), as that many :meth:`append` calls would."""
        n = len(offsets)
        if not n:
            return
        self.total += n
        self.by_reason[reason] = self.by_reason.get(reason, 0) + n
        room = self.keep - len(self)
        if room > 0:
            self.extend((int(o), reason) for o in offsets[:room].tolist())


def _short_frame_rule(linktype: int) -> tuple[int, str] | None:
    """(shortest frame the link layer can parse, reason given for a shorter one), as in ``_UdpCollector.frame``;
    used to skip such frames in bulk (a capture of millions of empty packets)."""
    if linktype == LINKTYPE_ETHERNET:
        return 14, "Ethernet frame shorter than its header"
    if linktype == LINKTYPE_LINUX_SLL:
        return 16, "Linux cooked header truncated"
    if linktype == LINKTYPE_LINUX_SLL2:
        return 20, "Linux cooked v2 header truncated"
    if linktype in LINKTYPE_RAW or linktype in (LINKTYPE_IPV4, LINKTYPE_IPV6):
        return 1, "empty packet"
    if linktype == LINKTYPE_NULL:
        return 4, "loopback header truncated"
    return 1 << 62, f"unsupported link type {linktype}"


def detect_container(data: bytes) -> str:
    """``"pcap"``, ``"pcapng"`` or ``"raw"`` from the first octets."""
    if len(data) >= 24 and data[:4] in PCAP_MAGIC:
        endian = PCAP_MAGIC[data[:4]][0]
        if struct.unpack(endian + "H", data[4:6])[0] == 2:  # version 2.x
            return "pcap"
    if len(data) >= 12 and data[:4] == PCAPNG_MAGIC and data[8:12] in (b"\x4d\x3c\x2b\x1a", b"\x1a\x2b\x3c\x4d"):
        return "pcapng"
    return "raw"


def open_container(data: bytes, dedup_window_s: float = DEFAULT_DEDUP_WINDOW_S) -> Segments:
    """Segments of a raw file, pcap or pcapng capture (see the module docstring)."""
    kind = detect_container(data)
    file_buf = np.frombuffer(data, dtype=np.uint8)
    if kind == "raw":
        n = len(data)
        m = 1 if n else 0
        return Segments(
            container="raw",
            buf=file_buf,
            seg_start=np.zeros(m, np.int64),
            seg_end=np.full(m, n, np.int64),
            seg_time=np.full(m, np.nan),
            seg_file_offset=np.zeros(m, np.int64),
            resync=np.ones(m, bool),
            identity=True,
        )
    py = _UdpCollector()
    if kind == "pcap":
        idx, ps, ln, t, n_packets = _read_pcap(data, file_buf, py)
        fast = FastPayloads(file_buf, idx, ps, ln, t, ps, n_packets)
    else:
        PcapngReader(py).feed(data, 0, final=True)
        fast = FastPayloads.none(py.packets)
    return finish(kind, fast, py, dedup_window_s)


@dataclass
class FastPayloads:
    """UDP payloads found by the numba path: ``src[off:off + ln]``, packet index ``idx`` (capture order),
    capture time ``t`` and file offset ``foff`` of each; ``packets`` counts every packet of the capture."""

    src: np.ndarray
    idx: np.ndarray
    off: np.ndarray
    ln: np.ndarray
    t: np.ndarray
    foff: np.ndarray
    packets: int

    @staticmethod
    def none(packets: int) -> "FastPayloads":
        z = np.zeros(0, np.int64)
        return FastPayloads(np.zeros(0, np.uint8), z, z, z, np.zeros(0), z, packets)


def finish(kind: str, fast: FastPayloads, py: "_UdpCollector", window: float) -> Segments:
    """Merge the fast-path and Python-path payloads in capture order, drop duplicates, lay them end to end."""
    src = fast.src
    p_len = np.fromiter((len(p) for p in py.payloads), dtype=np.int64, count=len(py.payloads))
    p_off = np.zeros(0, np.int64)
    if len(p_len):
        extra = np.frombuffer(b"".join(py.payloads), dtype=np.uint8)
        p_off = len(src) + np.cumsum(p_len) - p_len
        src = np.concatenate([src, extra])
    n_packets = fast.packets
    idx = np.concatenate([fast.idx, np.asarray(py.order, np.int64)])
    off = np.concatenate([fast.off, p_off])
    ln = np.concatenate([fast.ln, p_len])
    t = np.concatenate([fast.t, np.asarray(py.times, np.float64)])
    foff = np.concatenate([fast.foff, np.asarray(py.offsets, np.int64)])
    order = np.argsort(idx, kind="stable")
    off, ln, t, foff = off[order], ln[order], t[order], foff[order]
    keep = _dedup(src, off, ln, t, float(window))
    buf, start = _gather(src, off[keep], ln[keep])
    n = int(np.count_nonzero(keep))
    return Segments(
        container=kind,
        buf=buf,
        seg_start=start,
        seg_end=start + ln[keep],
        seg_time=t[keep],
        seg_file_offset=foff[keep],
        resync=np.zeros(n, bool),
        packets=int(n_packets),
        datagrams=int(len(ln)),
        duplicates=int(len(ln) - n),
        problems=py.problems,
    )


@nb.njit(cache=True)
def _dedup(src, off, ln, t, window):
    """Keep mask: a payload equal (same octets) to a kept one at most ``window`` s earlier is dropped.

    Payloads are hashed (FNV-1a, 64 bit) into an open-addressing table that holds, per hash, the last
    kept payload; equal hashes are confirmed octet by octet."""
    n = off.shape[0]
    keep = np.ones(n, np.bool_)
    size = 1
    while size < 2 * n + 2:
        size *= 2
    slot_hash = np.zeros(size, np.uint64)
    slot_item = np.full(size, -1, np.int64)
    mask = np.uint64(size - 1)
    for i in range(n):
        h = np.uint64(14695981039346656037)
        for k in range(off[i], off[i] + ln[i]):
            h = (h ^ np.uint64(src[k])) * np.uint64(1099511628211)
        j = h & mask
        while slot_item[j] >= 0 and slot_hash[j] != h:
            j = (j + np.uint64(1)) & mask
        prev = slot_item[j]
        if prev >= 0 and t[i] - t[prev] <= window and ln[prev] == ln[i]:
            same = True
            for k in range(ln[i]):
                if src[off[i] + k] != src[off[prev] + k]:
                    same = False
                    break
            if same:
                keep[i] = False
                continue
        slot_hash[j] = h
        slot_item[j] = i
    return keep


@nb.njit(cache=True)
def _gather(src, off, ln):
    """The payloads laid end to end, and the start of each."""
    n = off.shape[0]
    start = np.empty(n, np.int64)
    total = 0
    for i in range(n):
        start[i] = total
        total += ln[i]
    out = np.empty(total, np.uint8)
    for i in range(n):
        out[start[i] : start[i] + ln[i]] = src[off[i] : off[i] + ln[i]]
    return out, start


@nb.njit(cache=True)
def _u16(b, p):
    return (np.int64(b[p]) << 8) | np.int64(b[p + 1])


@nb.njit(cache=True)
def _u32(b, p, little):
    if little:
        return (np.int64(b[p + 3]) << 24) | (np.int64(b[p + 2]) << 16) | (np.int64(b[p + 1]) << 8) | np.int64(b[p])
    return (np.int64(b[p]) << 24) | (np.int64(b[p + 1]) << 16) | (np.int64(b[p + 2]) << 8) | np.int64(b[p + 3])


@nb.njit(cache=True)
def _fast_udp(b, p0, end, linktype):
    """UDP payload range of the common frames (Ethernet +VLAN / Linux cooked / raw IP; unfragmented IPv4 or
    IPv6 without extension headers): (1, start, stop), or (0, 0, 0) for anything else (the Python path
    parses those and gives the reason)."""
    if linktype == 1:
        if end - p0 < 14:
            return 0, 0, 0
        etype = _u16(b, p0 + 12)
        p = p0 + 14
        while etype == 0x8100 or etype == 0x88A8 or etype == 0x9100:
            if p + 4 > end:
                return 0, 0, 0
            etype = _u16(b, p + 2)
            p += 4
    elif linktype == 113:
        if end - p0 < 16:
            return 0, 0, 0
        etype = _u16(b, p0 + 14)
        p = p0 + 16
    elif linktype == 276:
        if end - p0 < 20:
            return 0, 0, 0
        etype = _u16(b, p0)
        p = p0 + 20
    elif linktype == 101 or linktype == 12 or linktype == 14 or linktype == 228 or linktype == 229:
        if end - p0 < 1:
            return 0, 0, 0
        v = b[p0] >> 4
        etype = 0x0800 if v == 4 else (0x86DD if v == 6 else -1)
        p = p0
    else:
        return 0, 0, 0
    if etype == 0x0800:
        if end - p < 20 or (b[p] >> 4) != 4:
            return 0, 0, 0
        ihl = np.int64(b[p] & 15) * 4
        total = _u16(b, p + 2)
        if ihl < 20 or end - p < ihl:
            return 0, 0, 0
        if _u16(b, p + 6) & 0x3FFF:
            return 0, 0, 0
        if b[p + 9] != 17:
            return 0, 0, 0
        bs = p + ihl
        be = min(p + total, end) if total >= ihl else end
    elif etype == 0x86DD:
        if end - p < 40 or b[p + 6] != 17:
            return 0, 0, 0
        bs = p + 40
        be = min(p + 40 + _u16(b, p + 4), end)
    else:
        return 0, 0, 0
    if be - bs < 8:
        return 0, 0, 0
    ulen = _u16(b, bs + 4)
    stop = min(bs + ulen, be) if ulen >= 8 else be
    return 1, bs + 8, max(stop, bs + 8)


@nb.njit(cache=True)
def _scan_pcap(b, little, tick, linktype, o0):
    """Packet records of a classic pcap from offset ``o0`` of ``b`` (24 after the file header): per packet
    its data offset, included and original length, time, and the UDP payload range when :func:`_fast_udp`
    handles it (``ok`` 0 otherwise). Also returns the offset and kind (1 truncated header, 2 data past the
    end) of a bad last record, or (-1, 0)."""
    n = b.shape[0]
    cap = max(16, n // 64)
    start = np.empty(cap, np.int64)
    incl = np.empty(cap, np.int64)
    orig = np.empty(cap, np.int64)
    t = np.empty(cap, np.float64)
    ok = np.empty(cap, np.bool_)
    ps = np.empty(cap, np.int64)
    pe = np.empty(cap, np.int64)
    k = 0
    o = o0
    bad_off = -1
    bad_kind = 0
    while o < n:
        if n - o < 16:
            bad_off, bad_kind = o, 1
            break
        sec = _u32(b, o, little)
        frac = _u32(b, o + 4, little)
        il = _u32(b, o + 8, little)
        ol = _u32(b, o + 12, little)
        s0 = o + 16
        if s0 + il > n:
            bad_off, bad_kind = o, 2
            break
        if k == cap:
            cap *= 2
            start = _grow_i(start, cap)
            incl = _grow_i(incl, cap)
            orig = _grow_i(orig, cap)
            ps = _grow_i(ps, cap)
            pe = _grow_i(pe, cap)
            t2 = np.empty(cap, np.float64)
            t2[:k] = t[:k]
            t = t2
            ok2 = np.empty(cap, np.bool_)
            ok2[:k] = ok[:k]
            ok = ok2
        r, a, z = _fast_udp(b, s0, s0 + il, linktype)
        start[k] = s0
        incl[k] = il
        orig[k] = ol
        t[k] = sec + frac * tick
        ok[k] = r == 1 and il >= ol
        ps[k] = a
        pe[k] = z
        k += 1
        o = s0 + il
    return start[:k], incl[:k], orig[:k], t[:k], ok[:k], ps[:k], pe[:k], bad_off, bad_kind


@nb.njit(cache=True)
def _grow_i(a, cap):
    out = np.empty(cap, np.int64)
    out[: a.shape[0]] = a
    return out


class _UdpCollector:
    """Gathers UDP payloads from link-layer frames (the general, per-packet Python path) and reassembles
    IPv4 fragments. Duplicates are removed afterwards, over all payloads, by :func:`_dedup`."""

    def __init__(self) -> None:
        self.payloads: list[bytes] = []
        self.times: list[float] = []
        self.offsets: list[int] = []
        self.order: list[int] = []  # packet index of each payload (capture order)
        self.packets = 0
        self.index = 0
        self.problems = Problems()
        self._fragments: dict[tuple, dict] = {}

    # ---- link layer -------------------------------------------------------------------------------
    def frame(self, linktype: int, frame: bytes, t: float, offset: int, truncated: bool) -> None:
        self.packets += 1
        self.index += 1
        if truncated:
            self.problems.append((offset, "packet truncated by the capture's snap length"))
        try:
            if linktype == LINKTYPE_ETHERNET:
                if len(frame) < 14:
                    raise _Skip("Ethernet frame shorter than its header")
                etype = int.from_bytes(frame[12:14], "big")
                p = 14
                while etype in (0x8100, 0x88A8, 0x9100):
                    if len(frame) < p + 4:
                        raise _Skip("truncated VLAN tag")
                    etype = int.from_bytes(frame[p + 2 : p + 4], "big")
                    p += 4
                self._network(etype, frame[p:], t, offset + p)
            elif linktype == LINKTYPE_LINUX_SLL:
                if len(frame) < 16:
                    raise _Skip("Linux cooked header truncated")
                self._network(int.from_bytes(frame[14:16], "big"), frame[16:], t, offset + 16)
            elif linktype == LINKTYPE_LINUX_SLL2:
                if len(frame) < 20:
                    raise _Skip("Linux cooked v2 header truncated")
                self._network(int.from_bytes(frame[0:2], "big"), frame[20:], t, offset + 20)
            elif linktype in LINKTYPE_RAW or linktype in (LINKTYPE_IPV4, LINKTYPE_IPV6):
                if not frame:
                    raise _Skip("empty packet")
                version = frame[0] >> 4
                self._network(0x0800 if version == 4 else 0x86DD if version == 6 else -1, frame, t, offset)
            elif linktype == LINKTYPE_NULL:
                if len(frame) < 4:
                    raise _Skip("loopback header truncated")
                family = max(int.from_bytes(frame[:4], "little"), int.from_bytes(frame[:4], "big"))
                etype = 0x0800 if family == 2 else 0x86DD if family in (10, 24, 28, 30) else -1
                self._network(etype, frame[4:], t, offset + 4)
            else:
                raise _Skip(f"unsupported link type {linktype}")
        except _Skip as e:
            self.problems.append((offset, str(e)))

    # ---- network / transport ----------------------------------------------------------------------
    def _network(self, etype: int, pkt: bytes, t: float, offset: int) -> None:
        if etype == 0x0800:
            if len(pkt) < 20 or pkt[0] >> 4 != 4:
                raise _Skip("malformed IPv4 header")
            ihl = (pkt[0] & 15) * 4
            total = int.from_bytes(pkt[2:4], "big")
            if ihl < 20 or len(pkt) < ihl:
                raise _Skip("malformed IPv4 header")
            body = pkt[ihl:total] if total >= ihl else pkt[ihl:]
            proto = pkt[9]
            frag = int.from_bytes(pkt[6:8], "big")
            more, frag_off = bool(frag & 0x2000), (frag & 0x1FFF) * 8
            if more or frag_off:
                body = self._reassemble((pkt[12:20], int.from_bytes(pkt[4:6], "big"), proto), frag_off, more, body)
                if body is None:
                    return
            if proto != 17:
                raise _Skip(f"IP protocol {proto} is not UDP")
            self._udp(body, t, offset + ihl)
        elif etype == 0x86DD:
            if len(pkt) < 40:
                raise _Skip("malformed IPv6 header")
            nxt = pkt[6]
            p = 40
            while nxt in (0, 43, 60):
                if len(pkt) < p + 8:
                    raise _Skip("truncated IPv6 extension header")
                nxt, p = pkt[p], p + (pkt[p + 1] + 1) * 8
            if nxt == 44:
                raise _Skip("fragmented IPv6 datagram (not reassembled)")
            if nxt != 17:
                raise _Skip(f"IPv6 next header {nxt} is not UDP")
            plen = int.from_bytes(pkt[4:6], "big")
            self._udp(pkt[p : 40 + plen], t, offset + p)
        else:
            raise _Skip(f"ether type 0x{etype & 0xFFFF:04x} is not IP")

    def _reassemble(self, key: tuple, frag_off: int, more: bool, body: bytes) -> bytes | None:
        entry = self._fragments.setdefault(key, {"parts": {}, "total": None})
        entry["parts"][frag_off] = body
        if not more:
            entry["total"] = frag_off + len(body)
        total = entry["total"]
        if total is None:
            return None
        out = bytearray()
        for off in sorted(entry["parts"]):
            if off != len(out):
                return None
            out += entry["parts"][off]
        if len(out) != total:
            return None
        del self._fragments[key]
        return bytes(out)

    def _udp(self, seg: bytes, t: float, offset: int) -> None:
        if len(seg) < 8:
            raise _Skip("truncated UDP header")
        ulen = int.from_bytes(seg[4:6], "big")
        payload = seg[8:ulen] if ulen >= 8 else seg[8:]
        if not payload:
            return
        self.payloads.append(payload)
        self.times.append(t)
        self.offsets.append(offset + 8)
        self.order.append(self.index)


class _Skip(Exception):
    """A packet that carries no usable UDP payload (the reason is recorded, the capture goes on)."""


def pcap_header(data: bytes) -> tuple[str, float, int]:
    """(struct endian, time tick in s, link type) of a classic pcap file header (24 octets)."""
    endian, tick = PCAP_MAGIC[data[:4]]
    _snaplen, linktype = struct.unpack(endian + "II", data[16:24])
    return endian, tick, linktype & 0x0FFFFFFF


def scan_pcap_records(
    buf: np.ndarray,
    o0: int,
    endian: str,
    tick: float,
    linktype: int,
    out: _UdpCollector,
    base: int = 0,
    first_packet: int = 0,
):
    """Packet records of ``buf`` from ``o0``: the common UDP packets through :func:`_scan_pcap`, the others
    through ``out`` (file offsets are ``base`` + buffer positions, packet indices start at ``first_packet``).

    Returns the fast path's payloads as (packet index, buffer position, length, time), the number of
    packets, and the buffer position and kind of a bad last record (-1, 0 if none)."""
    start, incl, orig, t, ok, ps, pe, bad_off, bad_kind = _scan_pcap(buf, endian == "<", tick, linktype, o0)
    bad = np.flatnonzero(~ok)
    min_len, reason = _short_frame_rule(linktype)
    short = (incl[bad] < min_len) & (incl[bad] >= orig[bad])  # unparsable and not truncated: no Python needed
    cuts = np.flatnonzero(np.diff(short.astype(np.int8))) + 1
    for lo, hi in zip(np.concatenate([[0], cuts]).tolist(), np.concatenate([cuts, [len(bad)]]).tolist()):
        if hi <= lo:
            continue
        if short[lo]:
            out.packets += hi - lo
            out.problems.add_many(base + start[bad[lo:hi]], reason)
            continue
        for k in bad[lo:hi].tolist():
            s0, n = int(start[k]), int(incl[k])
            out.index = first_packet + k
            out.frame(linktype, buf[s0 : s0 + n].tobytes(), float(t[k]), base + s0, n < int(orig[k]))
    idx = np.flatnonzero(ok & (pe > ps))
    # Python-path payloads are tagged with index + 1 (frame() increments); align the fast ones likewise
    return (first_packet + idx + 1, ps[idx], (pe - ps)[idx], t[idx]), len(start), int(bad_off), int(bad_kind)


def report_bad_pcap_end(out: _UdpCollector, offset: int, kind: int) -> None:
    if kind == 1:
        out.problems.append((offset, "truncated pcap packet header at the end of the file"))
    elif kind == 2:
        out.problems.append((offset, "pcap packet runs past the end of the file"))


def _read_pcap(data: bytes, buf: np.ndarray, out: _UdpCollector):
    """Classic pcap: returns the fast path's payloads as (packet index, offset, length, time, number of packets)."""
    endian, tick, linktype = pcap_header(data)
    (idx, ps, ln, t), n_packets, bad_off, bad_kind = scan_pcap_records(buf, 24, endian, tick, linktype, out)
    report_bad_pcap_end(out, bad_off, bad_kind)
    return idx, ps, ln, t, n_packets


MAX_BLOCK = 1 << 26
"""Longest pcap packet record or pcapng block read from a streamed (gzip) capture: far above any snap length
(262,144 octets); a longer one is taken as damage and ends the capture."""


class PcapngReader:
    """pcapng blocks fed in pieces (:meth:`feed`): section headers, interface descriptions, enhanced, simple
    and obsolete packet blocks; UDP payloads go to ``out``. State (byte order, interfaces) carries over."""

    def __init__(self, out: _UdpCollector) -> None:
        self.out = out
        self.endian = "<"
        self.interfaces: list[tuple[int, float, float]] = []  # (linktype, tick, offset_s)
        self.stopped = False

    def feed(self, data: bytes, base: int, final: bool) -> int:
        """Read the whole blocks of ``data`` (file offset ``base``); returns how many octets were consumed
        (the rest, an incomplete block, is to be fed again with more data unless ``final``)."""
        out = self.out
        o, n = 0, len(data)
        while o < n and not self.stopped:
            if n - o < 12:
                if not final:
                    return o
                out.problems.append((base + o, "truncated pcapng block at the end of the file"))
                break
            if data[o : o + 4] == PCAPNG_MAGIC:
                bom = data[o + 8 : o + 12]
                if bom == b"\x4d\x3c\x2b\x1a":
                    self.endian = "<"
                elif bom == b"\x1a\x2b\x3c\x4d":
                    self.endian = ">"
                else:
                    out.problems.append((base + o, "pcapng section header with an unknown byte-order magic"))
                    break
                self.interfaces = []
            endian = self.endian
            btype, blen = struct.unpack_from(endian + "II", data, o)
            if blen < 12 or blen % 4 or (o + blen > n and (final or blen > MAX_BLOCK)):
                out.problems.append((base + o, f"pcapng block length {blen} invalid"))
                break
            if o + blen > n:
                return o
            self._block(btype, data[o + 8 : o + blen - 4], base + o)
            o += blen
        if o < n:  # a fatal problem: the rest of the capture is not read
            self.stopped = True
        return n

    def _block(self, btype: int, body: bytes, o: int) -> None:
        out, endian, interfaces = self.out, self.endian, self.interfaces
        if btype == 1:  # interface description
            linktype = struct.unpack_from(endian + "H", body, 0)[0] if len(body) >= 8 else -1
            tick, tsoff = 1e-6, 0.0
            p = 8
            while p + 4 <= len(body):
                code, length = struct.unpack_from(endian + "HH", body, p)
                val = body[p + 4 : p + 4 + length]
                if code == 0:
                    break
                if code == 9 and length >= 1:
                    v = val[0]
                    tick = 2.0 ** -(v & 0x7F) if v & 0x80 else 10.0**-v
                elif code == 14 and length >= 8:
                    tsoff = float(struct.unpack(endian + "q", val[:8])[0])
                p += 4 + (length + 3) // 4 * 4
            interfaces.append((linktype, tick, tsoff))
        elif btype in (6, 2):  # enhanced packet / obsolete packet
            if len(body) < 20:
                out.problems.append((o, "truncated enhanced packet block" if btype == 6 else "truncated packet block"))
                return
            if btype == 6:
                iface, hi, lo, incl, orig = struct.unpack_from(endian + "IIIII", body, 0)
            else:
                iface, _drops, hi, lo, incl, orig = struct.unpack_from(endian + "HHIIII", body, 0)
            if iface >= len(interfaces):
                out.problems.append((o, f"packet of undeclared interface {iface}"))
            elif 20 + incl > len(body):
                out.problems.append((o, "packet data runs past its block"))
            else:
                linktype, tick, tsoff = interfaces[iface]
                t = ((hi << 32) | lo) * tick + tsoff
                out.frame(linktype, body[20 : 20 + incl], t, o + 28, incl < orig)
        elif btype == 3:  # simple packet (interface 0, no time stamp)
            if interfaces and len(body) >= 4:
                orig = struct.unpack_from(endian + "I", body, 0)[0]
                pkt = body[4 : 4 + orig]
                out.frame(interfaces[0][0], pkt, float("nan"), o + 12, len(pkt) < orig)
            else:
                out.problems.append((o, "simple packet block without interface"))

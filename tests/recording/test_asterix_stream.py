"""ASTERIX gzip input streamed window by window: the same result as decoding the whole file, limits enforced
while streaming, and a gzip bomb that costs one window of memory."""

from __future__ import annotations

import gzip
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from recording.asterix import decode_asterix, read_asterix_result, stream, write_asterix
from recording.errors import LimitExceeded, RecordingError
from recording.limits import Limits
from tests.recording.test_asterix_decode import _recording
from tests.recording.test_asterix_support import assert_fields_equal, make_pcap, make_pcapng, udp_ipv4_frame

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    rec = _recording(n=600, seed=21)
    d = tmp_path_factory.mktemp("ast")
    return rec, {p.name: p.read_bytes() for p in write_asterix(rec, d, engine="fast", records_per_block=5)}


def _blocks(data: bytes) -> list[bytes]:
    out, o = [], 0
    while o < len(data):
        n = int.from_bytes(data[o + 1 : o + 3], "big")
        out.append(data[o : o + n])
        o += n
    return out


def _damaged_raw(files) -> bytes:
    """Good blocks of every category with damage between them: random junk, a long zero run (a resync
    across many windows), a block of an undecoded category, a bad LEN, and a truncated last block."""
    rng = np.random.default_rng(5)
    blocks = _blocks(files["radar.ast"]) + _blocks(files["adsb.ast"]) + _blocks(files["wam.ast"])
    parts = []
    for k, b in enumerate(blocks):
        parts.append(b)
        if k % 17 == 3:  # junk behind a bad header, so that the reader resyncs on the next block
            parts.append(b"\x30\x00\x01" + rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes())
        if k == 40:
            parts.append(b"\x00" * 300_000)
        if k % 23 == 5:
            parts.append(bytes([62, 0, 8]) + b"\x01" * 5)  # CAT062: not decoded
        if k == 70:
            parts.append(bytes([48, 0, 2]))  # LEN < 3
    parts.append(blocks[0][:-3])
    return b"".join(parts)


def _assert_same(a, b) -> None:
    """Two AsterixResults of the same content (one streamed from gzip)."""
    sa, sb = a.summary, b.summary
    for name in (
        "container",
        "blocks",
        "blocks_decoded",
        "records",
        "editions",
        "skipped_total",
        "skipped_bytes",
        "skipped_by_reason",
        "skipped",
        "unmatched",
        "dropped",
        "rows",
        "packets",
        "datagrams",
        "duplicate_datagrams",
        "capture_problems",
        "capture_problems_total",
    ):
        assert getattr(sa, name) == getattr(sb, name), name
    assert a.fields.keys() == b.fields.keys()
    for cat in a.fields:
        assert_fields_equal(a.fields[cat], b.fields[cat])
    assert len(a.tables()) == len(b.tables())
    for x, y in zip(a.tables(), b.tables()):
        for c in x.columns():
            u, v = getattr(x, c), getattr(y, c)
            assert np.array_equal(u, v, equal_nan=u.dtype.kind == "f"), c


@pytest.mark.parametrize("window", [1000, 65_536 + 17, 1 << 24])
def test_streamed_raw_file_decodes_like_the_whole_file(files, monkeypatch, window):
    rec, f = files
    raw = _damaged_raw(f)
    whole = decode_asterix(raw, rec.setup, "x.ast")
    s = whole.summary
    assert s.skipped_total > 10 and len(s.skipped_by_reason) >= 4 and sum(s.records.values()) > 300
    assert any("category 62" in r for r in s.skipped_by_reason) and any(b.length >= 300_000 for b in s.skipped)
    monkeypatch.setattr(stream, "WINDOW", window)
    z = gzip.compress(raw, compresslevel=1)
    streamed = decode_asterix(z, rec.setup, "x.ast")
    _assert_same(whole, streamed)
    assert streamed.summary.compression == "gzip" and streamed.summary.size == len(z)
    # several gzip members are one stream
    cut = len(raw) // 3
    two = gzip.compress(raw[:cut]) + gzip.compress(raw[cut:])
    _assert_same(whole, decode_asterix(two, rec.setup, "x.ast"))


@pytest.mark.parametrize("window", [700, 1 << 24])
@pytest.mark.parametrize("container", ["pcap", "pcapng"])
def test_streamed_captures_decode_like_the_whole_file(files, monkeypatch, window, container):
    rec, f = files
    frames = []
    for k, b in enumerate(_blocks(f["radar.ast"]) + _blocks(f["adsb.ast"])):
        t = 1796342400.0 + 3600 + 0.01 * k
        frames.append((t, udp_ipv4_frame(b)))
        if k % 9 == 0:
            frames.append((t + 0.001, udp_ipv4_frame(b, src="10.0.0.2")))  # the redundant LAN's copy
        if k % 13 == 0:
            frames.append((t, b"\x00" * 10))  # shorter than an Ethernet header
    data = (make_pcap if container == "pcap" else make_pcapng)(frames)
    data = data[:-7]  # truncated last packet
    whole = decode_asterix(data, rec.setup, "c." + container)
    assert whole.summary.duplicate_datagrams > 10 and whole.summary.capture_problems_total > 10
    monkeypatch.setattr(stream, "WINDOW", window)
    _assert_same(whole, decode_asterix(gzip.compress(data), rec.setup, "c." + container))


def test_truncated_and_corrupt_gzip_keep_what_was_decompressed(files, tmp_path):
    rec, f = files
    raw = f["radar.ast"]
    z = gzip.compress(raw)
    cut = tmp_path / "cut.ast.gz"
    cut.write_bytes(z[: len(z) // 2])
    res = read_asterix_result(cut, rec.setup)
    assert any("gzip stream truncated after" in r for _, r in res.summary.capture_problems)
    assert 0 < sum(res.summary.records.values()) < sum(decode_asterix(raw, rec.setup).summary.records.values())
    bad = bytearray(z)
    bad[len(z) // 2 : len(z) // 2 + 50] = b"\xff" * 50
    res = decode_asterix(bytes(bad), rec.setup, "bad.ast.gz")
    assert any("gzip stream corrupt after" in r for _, r in res.summary.capture_problems)


# --------------------------------------------------------------------------------------------
# limits
# --------------------------------------------------------------------------------------------


def test_gzip_bomb_stops_at_the_decompressed_limit(files, tmp_path):
    rec, _ = files
    bomb = tmp_path / "bomb.ast.gz"
    bomb.write_bytes(gzip.compress(b"\x00" * (64 << 20), compresslevel=9))
    assert bomb.stat().st_size < 200_000
    limits = Limits(max_decompressed_bytes=10 << 20)
    with pytest.raises(LimitExceeded) as info:
        read_asterix_result(bomb, rec.setup, limits=limits)
    err = info.value
    assert (err.file, err.code, err.limit, err.value) == (
        "bomb.ast.gz",
        "limit_exceeded",
        "max_decompressed_bytes",
        10 << 20,
    )
    assert "decompresses to more than 10485760 octets (10 MiB)" in err.reason
    assert err.to_details()["code"] == "limit_exceeded"
    # within the limit it is decoded (and is no ASTERIX at all)
    with pytest.raises(RecordingError) as info:
        read_asterix_result(bomb, rec.setup)
    assert not isinstance(info.value, LimitExceeded) and "no ASTERIX record could be decoded" in info.value.reason


def test_uncompressed_file_above_the_limit_is_refused_before_reading(files, tmp_path):
    rec, f = files
    p = tmp_path / "radar.ast"
    p.write_bytes(f["radar.ast"])
    with pytest.raises(LimitExceeded, match="the file has more than 1000 octets"):
        read_asterix_result(p, rec.setup, limits=Limits(max_decompressed_bytes=1000))


def test_row_limit_counts_blocks_records_and_packets(files, tmp_path):
    rec, f = files
    raw = f["adsb.ast"]
    n_blocks = len(_blocks(raw))
    n_records = sum(decode_asterix(raw, rec.setup).summary.records.values())
    assert n_records > n_blocks
    decode_asterix(raw, rec.setup, limits=Limits(max_rows=n_records))
    with pytest.raises(LimitExceeded, match="more than .* records"):
        decode_asterix(raw, rec.setup, "a.ast", limits=Limits(max_rows=n_records - 1))
    with pytest.raises(LimitExceeded, match="data blocks"):
        decode_asterix(gzip.compress(raw), rec.setup, "a.ast.gz", limits=Limits(max_rows=n_blocks - 1))
    pcap = make_pcap([(1796342400.0 + k, udp_ipv4_frame(b)) for k, b in enumerate(_blocks(raw))])
    with pytest.raises(LimitExceeded, match="capture packets") as info:
        decode_asterix(pcap, rec.setup, "a.pcap", limits=Limits(max_rows=n_blocks - 1))
    assert info.value.limit == "max_rows"


_RSS_SCRIPT = textwrap.dedent("""
    import gzip, json, resource, sys, time
    from recording.asterix import read_asterix_result
    from recording.errors import RecordingError
    from tests.recording.test_asterix_support import demo_setup
    read_asterix_result  # imports and numba kernels loaded before the baseline
    path = sys.argv[1]
    setup = demo_setup()
    with open(path, "wb") as f:  # gzip of zeros, written without holding them
        with gzip.GzipFile(fileobj=f, mode="wb", compresslevel=1) as g:
            block = bytes(1 << 24)
            for _ in range(int(sys.argv[2]) >> 24):
                g.write(block)
        del block
    try:  # warm up the numba kernels on a small file first
        read_asterix_result(path.replace(".ast.gz", ".small.ast"), setup)
    except RecordingError:
        pass
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    try:
        read_asterix_result(path, setup)
        outcome = "decoded"
    except RecordingError as e:
        outcome = e.reason
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"before_kib": before, "after_kib": after, "seconds": time.perf_counter() - t0,
                      "outcome": outcome}))
""")


def test_a_gzip_bomb_costs_a_window_not_its_decompressed_size(tmp_path):
    """256 MiB of zeros behind gzip: the peak resident memory of reading it grows by far less than that."""
    size = 256 << 20
    (tmp_path / "bomb.small.ast").write_bytes(b"\x00" * 1000)
    out = subprocess.run(
        [sys.executable, "-c", _RSS_SCRIPT, str(tmp_path / "bomb.ast.gz"), str(size)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin"},
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    m = json.loads(out.stdout)
    assert "no ASTERIX record could be decoded" in m["outcome"]
    grew_mib = (m["after_kib"] - m["before_kib"]) / 1024
    assert grew_mib < 80, m  # one window is 16 MiB; the whole stream would be 256 MiB


def test_unparsable_packets_are_listed_in_capture_order(files):
    """Frames too short for their link layer are skipped in bulk; the problems keep the capture's order and
    the truncated ones are reported as such."""
    rec, f = files
    good = udp_ipv4_frame(_blocks(f["adsb.ast"])[0])
    frames = [good, b"", b"\x01" * 10, good, b"\x02" * 13, good[:10] + b"\x00" * 100]
    data = make_pcap([(1796342400.0 + 3600 + k, fr) for k, fr in enumerate(frames)], snaplen=20)
    s = decode_asterix(data, rec.setup, "c.pcap").summary
    offsets = np.cumsum([24 + 16] + [16 + min(len(fr), 20) for fr in frames[:-1]]).tolist()
    truncated = "packet truncated by the capture's snap length"
    short = "Ethernet frame shorter than its header"
    assert s.capture_problems == [
        (offsets[0], truncated),
        (offsets[0], "malformed IPv4 header"),
        (offsets[1], short),
        (offsets[2], short),
        (offsets[3], truncated),
        (offsets[3], "malformed IPv4 header"),
        (offsets[4], short),
        (offsets[5], truncated),
        (offsets[5], "ether type 0x0000 is not IP"),
    ]
    assert s.capture_problems_total == 9 and s.capture_problems_by_reason[short] == 3 and s.packets == 6

"""Speed of the ASTERIX decoder (target: >= 200,000 records/s on one core) against libasterix.

Run: ``.venv/bin/python bench/bench_asterix.py [copies]``. Simulates the ``paper`` scenario (~105,000 plots
of 5 radars), writes it as CAT048 + CAT034 (fast encoder, 32 records per block), lays ``copies`` (default 5)
copies end to end, and times ``decode_asterix`` on it as a raw file and as a pcap capture of two
redundant LANs (every datagram twice). The libasterix reference decodes a 5,000-record slice of the same
data; the fast path's values on that slice are checked identical record by record. Encoding speed of both
encoder engines is measured too. Times are CPU seconds of this process (single-threaded code), best of 3.
"""

from __future__ import annotations

import sys
import tempfile
import time
from dataclasses import replace as dc_replace
from pathlib import Path

import numpy as np


def _best(fn, repeat: int = 3) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t0)
    return best, out


def _datagrams(data: bytes) -> list[bytes]:
    out, o = [], 0
    while o < len(data):
        n = int.from_bytes(data[o + 1 : o + 3], "big")
        out.append(data[o : o + n])
        o += n
    return out


def _pcap(datagrams: list[bytes], t0: float) -> bytes:
    import struct

    out = [struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1)]
    for k, dg in enumerate(datagrams):
        for lan in (1, 2):
            udp = struct.pack(">HHHH", 5000, 8600, 8 + len(dg), 0) + dg
            ip = struct.pack(
                ">BBHHHBBH4s4s",
                0x45,
                0,
                20 + len(udp),
                k & 0xFFFF,
                0,
                64,
                17,
                0,
                bytes([10, 0, lan, 1]),
                bytes([232, lan, 1, 1]),
            )
            frame = b"\x01\x00\x5e\x01\x01\x01\x00\x11\x22\x33\x44\x55\x08\x00" + ip + udp
            t = t0 + 0.001 * k + 0.0002 * lan
            sec = int(t)
            out.append(struct.pack("<IIII", sec, int((t - sec) * 1e6), len(frame), len(frame)) + frame)
    return b"".join(out)


def main(argv: list[str] | None = None) -> dict[str, float]:
    argv = sys.argv[1:] if argv is None else argv
    copies = int(argv[0]) if argv else 5
    from recording.asterix import decode_asterix, write_asterix
    from simulator.core import simulate

    sim = simulate("paper", 1)
    rec = sim.recording
    setup = rec.setup
    with tempfile.TemporaryDirectory() as d:
        t_enc_fast, paths = _best(lambda: write_asterix(rec, Path(d), engine="fast", records_per_block=32), 1)
        one = paths[0].read_bytes()
    data = one * copies
    n_plots = len(rec.radar)
    decode_asterix(one[:20000], setup, "warm")  # numba compilation (cached on disk after the first run)

    t_raw, res = _best(lambda: decode_asterix(data, setup, "bench.ast"))
    n_raw = sum(res.summary.records.values())
    cap = _pcap(_datagrams(data), float(res.radar.time[0]))
    t_cap, res_cap = _best(lambda: decode_asterix(cap, setup, "bench.pcap"))
    n_cap = sum(res_cap.summary.records.values())
    assert n_cap == n_raw and res_cap.summary.duplicate_datagrams == len(_datagrams(data))

    # libasterix on a slice of ~5,000 records (whole blocks), and the identity check on that slice
    dgs = _datagrams(one)
    sizes = np.cumsum([len(x) for x in dgs])
    part = b"".join(dgs[: int(np.searchsorted(sizes, 100_000)) + 1])  # ~100 kB
    t_lib, slow = _best(lambda: decode_asterix(part, setup, "slice.ast", engine="libasterix"), 1)
    fast = decode_asterix(part, setup, "slice.ast")
    n_lib = sum(slow.summary.records.values())
    identical = 0
    for cat, f in fast.fields.items():
        g = slow.fields[cat]
        same = np.ones(len(f["sac"]), bool)
        for k in f:
            a, b = f[k], g[k]
            same &= (a == b) | (np.isnan(a) & np.isnan(b)) if a.dtype.kind == "f" else (a == b)
        identical += int(np.count_nonzero(same))

    small = dc_replace(rec, radar=rec.radar.take(np.arange(3000)))
    with tempfile.TemporaryDirectory() as d:
        t_enc_lib, _ = _best(lambda: write_asterix(small, Path(d), engine="libasterix"), 1)

    figures = {
        "records_raw": n_raw,
        "fast_raw_records_per_s": n_raw / t_raw,
        "fast_pcap_records_per_s": n_cap / t_cap,
        "libasterix_records_per_s": n_lib / t_lib,
        "speedup": (n_raw / t_raw) / (n_lib / t_lib),
        "identical_records": identical,
        "compared_records": n_lib,
        "encode_fast_records_per_s": n_plots / t_enc_fast,
        "encode_libasterix_records_per_s": 3000 / t_enc_lib,
    }
    print(f"ASTERIX decoding, {copies} x paper scenario ({n_plots} plots + north markers each), one core:")
    print(
        f"  fast path, raw file ({len(data) / 1e6:.1f} MB): {n_raw:,} records in {t_raw:.3f} s = "
        f"{figures['fast_raw_records_per_s']:,.0f} records/s (target >= 200,000)"
    )
    print(
        f"  fast path, pcap of 2 redundant LANs ({len(cap) / 1e6:.1f} MB, {res_cap.summary.packets:,} packets): "
        f"{n_cap:,} records in {t_cap:.3f} s = {figures['fast_pcap_records_per_s']:,.0f} records/s"
    )
    print(
        f"  libasterix reference: {n_lib:,} records in {t_lib:.3f} s = {figures['libasterix_records_per_s']:,.0f} "
        f"records/s (fast path {figures['speedup']:.0f}x faster)"
    )
    print(f"  identical to libasterix: {identical:,} of {n_lib:,} records (every field)")
    print(
        f"  encoding: fast {figures['encode_fast_records_per_s']:,.0f} plots/s, libasterix "
        f"{figures['encode_libasterix_records_per_s']:,.0f} plots/s"
    )
    return figures


if __name__ == "__main__":
    main()

"""Helpers of the ASTERIX tests: capture writers, a structural random-record generator, the asterix-decoder
sample and cross-check, and field comparison. (The tests at the bottom check the helpers themselves.)

asterix-decoder (GPL, test-only) is never imported into the test process: it is installed apart from the
venv's site-packages (its top-level package is also called ``asterix`` and would shadow libasterix) with

    .venv/bin/python -m pip install --no-deps --target .venv/asterix-decoder asterix-decoder==0.7.11

and run in a subprocess with that directory on PYTHONPATH. ``ASTERIX_DECODER_DIR`` overrides the location.
Without it the tests that need it are skipped, except under CI (``CI=true``) where they fail.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from estimator.types import AdsbSensor, RadarSite, SensorSetup, WamSensor
from recording.asterix.specs import (
    KIND_COMPOUND,
    KIND_EXPLICIT,
    KIND_EXTENDED,
    KIND_FIXED,
    KIND_REP,
    KIND_REPFX,
    Layout,
)

REPO = Path(__file__).resolve().parents[2]
SAMPLE_NAME = "cat_034_048.pcap"
SAMPLE_SICS = (11, 12, 13, 14, 201, 204, 205)
SAMPLE_SAC = 25


# ------------------------------------------------------------------------------------------------
# asterix-decoder (test-only, out of process)
# ------------------------------------------------------------------------------------------------


def asterix_decoder_dir() -> Path:
    d = Path(os.environ.get("ASTERIX_DECODER_DIR", REPO / ".venv" / "asterix-decoder"))
    if not (d / "asterix" / "sample_data" / SAMPLE_NAME).is_file():
        msg = (
            f"asterix-decoder not found in {d}; install it with `.venv/bin/python -m pip install --no-deps "
            f"--target .venv/asterix-decoder asterix-decoder==0.7.11`"
        )
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return d


def sample_pcap() -> Path:
    return asterix_decoder_dir() / "asterix" / "sample_data" / SAMPLE_NAME


_DECODER_SCRIPT = r"""
import json, sys
import asterix
payloads = json.load(sys.stdin)
out = [asterix.parse(bytes.fromhex(p)) for p in payloads]
json.dump(out, sys.stdout)
"""


def asterix_decoder_parse(payloads: list[bytes]) -> list[list[dict]]:
    """asterix-decoder's parse of each payload (its JSON-like records), run in a subprocess."""
    d = asterix_decoder_dir()
    env = dict(os.environ, PYTHONPATH=str(d))
    proc = subprocess.run(
        [sys.executable, "-c", _DECODER_SCRIPT],
        input=json.dumps([p.hex() for p in payloads]),
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=True,
    )
    return json.loads(proc.stdout)


def sample_setup() -> SensorSetup:
    """Sensors of the asterix-decoder sample: 7 radars SAC 25, SIC 11-14 and 201/204/205."""
    radars = tuple(
        RadarSite(
            id=f"R{sic}",
            lat_deg=45.0,
            lon_deg=16.0,
            alt_m=100.0,
            rotation_period_s=5.0,
            channels=("psr", "ssr", "modes"),
            sac=SAMPLE_SAC,
            sic=sic,
        )
        for sic in SAMPLE_SICS
    )
    return SensorSetup(projection_center=(45.0, 16.0), radars=radars, date="2016-05-05")


def demo_setup() -> SensorSetup:
    """A setup with two radars, one ADS-B and one WAM sensor (SAC 20)."""
    return SensorSetup(
        projection_center=(46.6, 7.9),
        radars=(
            RadarSite("RA", 46.9, 6.5, 420.0, 4.0, ("psr", "ssr"), sac=20, sic=1),
            RadarSite("RB", 46.2, 8.9, 1500.0, 6.0, ("ssr", "modes"), sac=20, sic=2),
        ),
        adsb=(AdsbSensor("ADSB", sac=20, sic=200),),
        wam=(WamSensor("WAM", sac=20, sic=100),),
        date="2026-12-04",
    )


# ------------------------------------------------------------------------------------------------
# capture writers
# ------------------------------------------------------------------------------------------------


def udp_ipv4_frame(
    payload: bytes,
    src: str = "10.0.0.1",
    dst: str = "232.1.1.1",
    sport: int = 5000,
    dport: int = 8600,
    vlan: int | None = None,
    ident: int = 1,
) -> bytes:
    """An Ethernet frame (optionally 802.1Q tagged) carrying ``payload`` in UDP over IPv4."""
    udp = struct.pack(">HHHH", sport, dport, 8 + len(payload), 0) + payload
    ip = struct.pack(
        ">BBHHHBBH4s4s",
        0x45,
        0,
        20 + len(udp),
        ident,
        0,
        64,
        17,
        0,
        bytes(map(int, src.split("."))),
        bytes(map(int, dst.split("."))),
    )
    eth = b"\x01\x00\x5e\x01\x01\x01" + b"\x00\x11\x22\x33\x44\x55"
    if vlan is not None:
        eth += struct.pack(">HH", 0x8100, vlan)
    return eth + b"\x08\x00" + ip + udp


def ipv4_fragments(payload: bytes, mtu_payload: int, ident: int = 7) -> list[bytes]:
    """Ethernet frames of one UDP datagram split into IPv4 fragments of ``mtu_payload`` octets (x 8)."""
    udp = struct.pack(">HHHH", 5000, 8600, 8 + len(payload), 0) + payload
    frames = []
    step = mtu_payload // 8 * 8
    for off in range(0, len(udp), step):
        part = udp[off : off + step]
        more = off + step < len(udp)
        flags = (0x2000 if more else 0) | (off // 8)
        ip = struct.pack(
            ">BBHHHBBH4s4s", 0x45, 0, 20 + len(part), ident, flags, 64, 17, 0, b"\x0a\x00\x00\x01", b"\xe8\x01\x01\x01"
        )
        frames.append(b"\x01\x00\x5e\x01\x01\x01\x00\x11\x22\x33\x44\x55\x08\x00" + ip + part)
    return frames


def make_pcap(
    frames: list[tuple[float, bytes]], linktype: int = 1, nanos: bool = False, endian: str = "<", snaplen: int = 65535
) -> bytes:
    magic = 0xA1B23C4D if nanos else 0xA1B2C3D4
    out = [struct.pack(endian + "IHHiIII", magic, 2, 4, 0, 0, snaplen, linktype)]
    for t, frame in frames:
        sec = int(np.floor(t))
        frac = int(round((t - sec) * (1e9 if nanos else 1e6)))
        data = frame[:snaplen]
        out.append(struct.pack(endian + "IIII", sec, frac, len(data), len(frame)) + data)
    return b"".join(out)


def make_pcapng(frames: list[tuple[float, bytes]], linktype: int = 1, tsresol: int = 6) -> bytes:
    def block(btype: int, body: bytes) -> bytes:
        body += b"\x00" * (-len(body) % 4)
        n = len(body) + 12
        return struct.pack("<II", btype, n) + body + struct.pack("<I", n)

    shb = block(0x0A0D0D0A, struct.pack("<IHHq", 0x1A2B3C4D, 1, 0, -1))
    opt = struct.pack("<HHB3x", 9, 1, tsresol) + struct.pack("<HH", 0, 0)
    idb = block(1, struct.pack("<HHI", linktype, 0, 65535) + opt)
    out = [shb, idb]
    for t, frame in frames:
        ticks = int(round(t * 10**tsresol))
        out.append(block(6, struct.pack("<IIIII", 0, ticks >> 32, ticks & 0xFFFFFFFF, len(frame), len(frame)) + frame))
    return b"".join(out)


# ------------------------------------------------------------------------------------------------
# random records from a layout (valid by construction)
# ------------------------------------------------------------------------------------------------


def _random_simple(lay: Layout, node: int, rng: np.random.Generator) -> bytes:
    kind, a, b, _c = (int(x) for x in lay.nodes[node])
    if kind == KIND_FIXED:
        return rng.integers(0, 256, a, dtype=np.uint8).tobytes()
    if kind == KIND_EXTENDED:
        groups = [int(x) for x in lay.ext_nbytes[a : a + b]]
        fx = [int(x) for x in lay.ext_fx[a : a + b]]
        n = int(rng.integers(1, b + 1))
        out = bytearray()
        for g in range(n):
            part = bytearray(rng.integers(0, 256, groups[g], dtype=np.uint8).tobytes())
            if fx[g]:
                part[-1] = (part[-1] & 0xFE) | (1 if g < n - 1 else 0)
            out += part
        return bytes(out)
    if kind == KIND_REP:
        cnt = int(rng.integers(0, 4))
        return cnt.to_bytes(a, "big") + rng.integers(0, 256, cnt * b, dtype=np.uint8).tobytes()
    if kind == KIND_REPFX:
        cnt = int(rng.integers(1, 4))
        out = bytearray()
        for k in range(cnt):
            part = bytearray(rng.integers(0, 256, a, dtype=np.uint8).tobytes())
            part[-1] = (part[-1] & 0xFE) | (1 if k < cnt - 1 else 0)
            out += part
        return bytes(out)
    if kind == KIND_EXPLICIT:
        n = int(rng.integers(1, 8))
        return bytes([n]) + rng.integers(0, 256, n - 1, dtype=np.uint8).tobytes()
    raise AssertionError(kind)


def _random_item(lay: Layout, node: int, rng: np.random.Generator) -> bytes:
    kind, a, b, c = (int(x) for x in lay.nodes[node])
    if kind != KIND_COMPOUND:
        return _random_simple(lay, node, rng)
    children = [int(x) for x in lay.comp_children[b : b + c]]
    chosen = [k for k, ch in enumerate(children) if ch >= 0 and rng.random() < 0.5]
    nbytes = max(1, (max(chosen) // 7 + 1) if chosen else 1)
    prim = bytearray(nbytes)
    for k in chosen:
        prim[k // 7] |= 0x80 >> (k % 7)
    for k in range(nbytes - 1):
        prim[k] |= 1
    return bytes(prim) + b"".join(_random_simple(lay, children[k], rng) for k in chosen)


def random_record(
    lay: Layout, rng: np.random.Generator, always: tuple[str, ...] = ("010",), p_item: float = 0.5
) -> bytes:
    """One structurally valid record of ``lay``: items ``always`` plus each other defined item with
    probability ``p_item``, contents random (FX bits and lengths consistent)."""
    frns = [k for k, n in enumerate(lay.names) if n is not None and (n in always or rng.random() < p_item)]
    if not frns:
        frns = [0]
    nbytes = max(frns) // 7 + 1
    fspec = bytearray(nbytes)
    for k in frns:
        fspec[k // 7] |= 0x80 >> (k % 7)
    for k in range(nbytes - 1):
        fspec[k] |= 1
    return bytes(fspec) + b"".join(_random_item(lay, int(lay.uap[k]), rng) for k in frns)


def random_blocks(lay: Layout, rng: np.random.Generator, n_blocks: int, max_records: int = 5, **kw) -> bytes:
    out = []
    for _ in range(n_blocks):
        body = b"".join(random_record(lay, rng, **kw) for _ in range(int(rng.integers(1, max_records + 1))))
        out.append(bytes([lay.category]) + (len(body) + 3).to_bytes(2, "big") + body)
    return b"".join(out)


# ------------------------------------------------------------------------------------------------
# comparison
# ------------------------------------------------------------------------------------------------


def assert_fields_equal(a: dict[str, np.ndarray], b: dict[str, np.ndarray], names=None) -> None:
    """Exact equality (nan == nan) of the fields ``names`` (default: all of ``b``)."""
    for k in names or b.keys():
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.shape == y.shape, (k, x.shape, y.shape)
        if x.dtype.kind == "f":
            same = (x == y) | (np.isnan(x) & np.isnan(y))
        else:
            same = x == y
        assert same.all(), (
            f"field {k}: first difference at record {int(np.flatnonzero(~same)[0])}: {x[~same][:3]} vs {y[~same][:3]}"
        )


# ------------------------------------------------------------------------------------------------
# tests of the helpers
# ------------------------------------------------------------------------------------------------


def test_random_records_are_accepted_by_libasterix():
    from asterix.base import Bits, RawDatablock

    from recording.asterix.specs import layout, spec_class

    rng = np.random.default_rng(5)
    for cat, ed in ((48, "1.32"), (34, "1.29"), (21, "2.7"), (21, "0.26"), (21, "0.23"), (20, "1.10")):
        lay = layout(cat, ed)
        data = random_blocks(lay, rng, 20, p_item=0.6)
        o = 0
        while o < len(data):
            n = int.from_bytes(data[o + 1 : o + 3], "big")
            db = RawDatablock.parse_single(Bits.from_bytes(data[o : o + n]))[0]
            recs = spec_class(cat, ed).cv_uap.parse(db.get_raw_records())
            assert not isinstance(recs, ValueError), (cat, ed, recs)
            o += n


def test_pcap_writer_round_trips_through_the_capture_reader():
    from recording.asterix.capture import open_container

    payloads = [bytes([48, 0, 5, 0x80, i]) for i in range(4)]
    t0 = 1796371200.25
    for data in (
        make_pcap([(t0 + i, udp_ipv4_frame(p)) for i, p in enumerate(payloads)]),
        make_pcap([(t0 + i, udp_ipv4_frame(p)) for i, p in enumerate(payloads)], nanos=True, endian=">"),
        make_pcapng([(t0 + i, udp_ipv4_frame(p, vlan=3)) for i, p in enumerate(payloads)]),
        make_pcapng([(t0 + i, udp_ipv4_frame(p)) for i, p in enumerate(payloads)], tsresol=9),
    ):
        seg = open_container(data)
        got = [seg.buf[s:e].tobytes() for s, e in zip(seg.seg_start, seg.seg_end)]
        assert got == payloads
        np.testing.assert_allclose(seg.seg_time, t0 + np.arange(4), rtol=0, atol=1e-6)

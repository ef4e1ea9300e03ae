"""ASTERIX decoding: fast path vs libasterix, containers, time of day, sensor matching, robustness."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from estimator.types import AdsbReports, RadarPlots, Recording, WamReports
from recording.asterix import decode_asterix, read_asterix, read_asterix_result, write_asterix
from recording.asterix.extract import EXTRACTORS
from recording.asterix.reference import reference_decode
from recording.asterix.specs import layout
from recording.asterix.walker import split_blocks, walk
from recording.errors import RecordingError
from tests.recording.test_asterix_support import (
    assert_fields_equal,
    ipv4_fragments,
    make_pcap,
    make_pcapng,
    random_blocks,
    demo_setup,
    udp_ipv4_frame,
)

EDITIONS = ((48, "1.32"), (34, "1.29"), (21, "2.7"), (21, "0.26"), (21, "0.23"), (20, "1.10"))
MIDNIGHT = dt.datetime(2026, 12, 4, tzinfo=dt.timezone.utc).timestamp()


def _fast_fields(data: bytes, cat: int, ed: str):
    buf = np.frombuffer(data, np.uint8)
    bs, be, _seg, pp, _pc, _pk = split_blocks(
        buf, np.zeros(1, np.int64), np.array([len(buf)], np.int64), np.ones(1, bool), np.array([cat], np.uint8)
    )
    assert len(pp) == 0
    lay = layout(cat, ed)
    rec_pos, _rb, off, ln, status, _ep, _n = walk(buf, bs, be, lay)
    return rec_pos, status, EXTRACTORS[(cat, ed)](buf, off, ln, lay.columns)


@pytest.mark.parametrize("cat,ed", EDITIONS)
def test_fast_path_equals_libasterix_on_random_valid_records(cat, ed):
    """Every item of the UAP present at random (BDS registers, compounds, SP/RE, extents...): the walker
    finds exactly libasterix's record boundaries and the extracted values are identical."""
    rng = np.random.default_rng(1000 + cat)
    data = random_blocks(layout(cat, ed), rng, 120, max_records=5, p_item=0.5)
    rec_pos, status, fields = _fast_fields(data, cat, ed)
    ref = reference_decode([(0, data)], {cat: ed})
    assert not ref.rejected and np.all(status == 0)
    assert len(rec_pos) > 300
    np.testing.assert_array_equal(rec_pos, ref.positions[(cat, ed)])
    assert_fields_equal(fields, ref.fields[(cat, ed)])


def _recording(n: int = 400, seed: int = 3) -> Recording:
    """Radar, ADS-B and WAM tables of the test setup with random but encodable values."""
    rng = np.random.default_rng(seed)
    setup = demo_setup()
    t0 = MIDNIGHT + 3600.0
    t = np.sort(t0 + rng.uniform(0, 600, n))
    ch = rng.choice(["psr", "ssr", "modes"], n)
    sensor = np.where(ch == "psr", "RA", np.where(ch == "modes", "RB", rng.choice(["RA", "RB"], n)))
    secondary = ch != "psr"
    radar = RadarPlots(
        time=t,
        sensor=sensor,
        channel=ch,
        range_m=rng.uniform(1000, 400_000, n),
        azimuth_deg=rng.uniform(0, 360, n),
        flight_level=np.where(secondary, np.round(rng.uniform(10, 450, n) * 4) / 4, np.nan),
        mode3a=np.where(secondary, np.array([f"{c:04o}" for c in rng.integers(0, 4096, n)]), ""),
        address=np.where(ch == "modes", np.array([f"{a:06X}" for a in rng.integers(0, 1 << 24, n)]), ""),
        track=np.array([f"T{k}" for k in rng.integers(0, 20, n)]),
    )
    m = n // 2
    ta = np.sort(t0 + rng.uniform(0, 600, m))
    adsb = AdsbReports(
        time=ta,
        sensor=np.full(m, "ADSB"),
        address=np.array([f"{a:06X}" for a in rng.integers(0, 1 << 24, m)]),
        lat_deg=rng.uniform(44, 49, m),
        lon_deg=rng.uniform(5, 11, m),
        flight_level=np.round(rng.uniform(-10, 450, m) * 4) / 4,
        nacp=np.where(rng.random(m) < 0.8, rng.integers(0, 12, m), np.nan).astype(float),
        track=np.full(m, ""),
        geometric_height_m=np.where(rng.random(m) < 0.7, rng.uniform(-400, 15000, m), np.nan),
    )
    wam = WamReports(
        time=ta,
        sensor=np.full(m, "WAM"),
        address=np.where(rng.random(m) < 0.5, np.array([f"{a:06X}" for a in rng.integers(0, 1 << 24, m)]), ""),
        mode3a=np.array([f"{c:04o}" for c in rng.integers(0, 4096, m)]),
        lat_deg=rng.uniform(44, 49, m),
        lon_deg=rng.uniform(5, 11, m),
        flight_level=np.round(rng.uniform(0, 450, m) * 4) / 4,
        track=np.full(m, ""),
        geometric_height_m=np.where(rng.random(m) < 0.5, rng.uniform(-400, 15000, m), np.nan),
    )
    return Recording(setup=setup, radar=radar, adsb=adsb, wam=wam)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    rec = _recording()
    d = tmp_path_factory.mktemp("ast")
    return rec, {p.name: p for p in write_asterix(rec, d)}


def test_engines_give_identical_tables(written):
    rec, files = written
    for name, path in files.items():
        data = path.read_bytes()
        fast = decode_asterix(data, rec.setup, name)
        slow = decode_asterix(data, rec.setup, name, engine="libasterix")
        assert fast.summary.records == slow.summary.records and sum(fast.summary.records.values()) > 0
        for cat in fast.fields:
            assert_fields_equal(fast.fields[cat], slow.fields[cat])
        for a, b in zip(fast.tables(), slow.tables()):
            assert type(a) is type(b)
            for c in a.columns():
                x, y = getattr(a, c), getattr(b, c)
                assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), c


def test_each_kind_lands_in_its_table(written):
    rec, files = written
    assert [type(t) for t in read_asterix(files["radar.ast"], rec.setup)] == [RadarPlots]
    assert [type(t) for t in read_asterix(files["adsb.ast"], rec.setup)] == [AdsbReports]
    assert [type(t) for t in read_asterix(files["wam.ast"], rec.setup)] == [WamReports]
    res = read_asterix_result(files["radar.ast"], rec.setup)
    assert res.summary.editions == {48: "1.32", 34: "1.29"}
    assert res.summary.rows == {"radar": len(rec.radar)}
    assert set(np.unique(res.radar.sensor)) == {"RA", "RB"}
    # the setup's channels: RA psr+ssr, RB ssr+modes; the random table also puts ssr plots on RA and RB only
    assert res.summary.unconfigured_channels == {}


# ------------------------------------------------------------------------------------------------
# containers
# ------------------------------------------------------------------------------------------------


def _datagrams(data: bytes) -> list[bytes]:
    out, o = [], 0
    while o < len(data):
        n = int.from_bytes(data[o + 1 : o + 3], "big")
        out.append(data[o : o + n])
        o += n
    return out


@pytest.mark.parametrize("container", ["pcap", "pcap-ns-be", "pcapng", "pcap-vlan", "pcap-raw-ip", "pcap-sll"])
def test_captures_with_redundant_lans_decode_like_the_raw_file(written, container):
    rec, files = written
    raw = files["radar.ast"].read_bytes()
    ref = decode_asterix(raw, rec.setup, "radar.ast")
    frames = []
    for k, dg in enumerate(_datagrams(raw)):
        t = MIDNIGHT + 3600.0 + 0.01 * k
        if container == "pcap-raw-ip":
            f = udp_ipv4_frame(dg)[14:]
        elif container == "pcap-sll":
            f = b"\x00\x00\x00\x01\x00\x06" + b"\x00" * 8 + b"\x08\x00" + udp_ipv4_frame(dg)[14:]
        else:
            f = udp_ipv4_frame(dg, vlan=5 if container == "pcap-vlan" else None)
        frames.append((t, f))
        frames.append(
            (
                t + 0.0003,
                udp_ipv4_frame(dg, src="10.0.1.1", dst="232.2.1.1")
                if container not in ("pcap-raw-ip", "pcap-sll")
                else f,
            )
        )  # the second LAN
    frames.append((MIDNIGHT + 3700.0, udp_ipv4_frame(b"", dport=9)))  # empty datagram: ignored
    linktype = {"pcap-raw-ip": 101, "pcap-sll": 113}.get(container, 1)
    if container == "pcapng":
        data = make_pcapng(frames)
    else:
        data = make_pcap(
            frames, linktype=linktype, nanos=container == "pcap-ns-be", endian=">" if container == "pcap-ns-be" else "<"
        )
    res = decode_asterix(data, rec.setup, "cap")
    n = len(_datagrams(raw))
    assert res.summary.duplicate_datagrams == n
    assert res.summary.records == ref.summary.records
    assert not res.summary.skipped
    for a, b in zip(res.tables(), ref.tables()):
        for c in a.columns():
            assert np.array_equal(getattr(a, c), getattr(b, c), equal_nan=getattr(a, c).dtype.kind == "f"), c
    # file offsets point at the records inside the capture (the first record follows its block header)
    off = int(res.fields[48]["file_offset"][0])
    ref_off = int(ref.fields[48]["file_offset"][0])
    assert data[off - 3] == 48 and data[off : off + 12] == raw[ref_off : ref_off + 12]


def test_identical_datagrams_further_apart_than_the_window_are_kept(written):
    rec, files = written
    dg = _datagrams(files["radar.ast"].read_bytes())[0]
    frames = [
        (MIDNIGHT + 10.0, udp_ipv4_frame(dg)),
        (MIDNIGHT + 10.5, udp_ipv4_frame(dg)),
        (MIDNIGHT + 12.0, udp_ipv4_frame(dg)),
    ]
    res = decode_asterix(make_pcap(frames), rec.setup, "cap")
    assert res.summary.duplicate_datagrams == 1
    assert res.summary.datagrams == 3
    res0 = decode_asterix(make_pcap(frames), rec.setup, "cap", dedup_window_s=0.0)
    assert res0.summary.duplicate_datagrams == 0


def test_fragmented_datagrams_are_reassembled(written):
    rec, files = written
    raw = files["radar.ast"].read_bytes()
    dgs = _datagrams(raw)
    big = b"".join(dgs[:20])
    frames = [(MIDNIGHT + 5.0, f) for f in ipv4_fragments(big, 120)]
    assert len(frames) > 2
    res = decode_asterix(make_pcap(frames), rec.setup, "cap")
    ref = decode_asterix(big, rec.setup, "raw")
    assert res.summary.records == ref.summary.records and sum(ref.summary.records.values()) > 20


def test_non_udp_packets_are_reported():
    setup = demo_setup()
    tcp = bytearray(udp_ipv4_frame(b"\x30\x00\x03"))
    tcp[14 + 9] = 6
    arp = b"\xff" * 12 + b"\x08\x06" + b"\x00" * 28
    data = make_pcap([(MIDNIGHT, bytes(tcp)), (MIDNIGHT, arp)])
    res = decode_asterix(data, setup, "cap")
    reasons = [r for _, r in res.summary.capture_problems]
    assert reasons == ["IP protocol 6 is not UDP", "ether type 0x0806 is not IP"]
    with pytest.raises(RecordingError) as e:
        read_asterix_result_bytes(data, setup)
    assert "holds no UDP datagram" in e.value.reason


def read_asterix_result_bytes(data: bytes, setup, name: str = "x.pcap"):
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / name
        p.write_bytes(data)
        return read_asterix_result(p, setup)


# ------------------------------------------------------------------------------------------------
# time of day, date
# ------------------------------------------------------------------------------------------------


def _plots(times: np.ndarray) -> RadarPlots:
    n = len(times)
    return RadarPlots(
        time=times,
        sensor=np.full(n, "RB"),
        channel=np.full(n, "modes"),
        range_m=np.full(n, 50_000.0),
        azimuth_deg=np.linspace(0, 359, n),
        flight_level=np.full(n, 300.0),
        mode3a=np.full(n, "1234"),
        address=np.full(n, "ABCDEF"),
        track=np.full(n, ""),
    )


def test_midnight_rollover_gives_the_next_day(tmp_path):
    setup = demo_setup()
    times = MIDNIGHT + 86400.0 - 30.0 + np.arange(0, 60, 0.5)  # 23:59:30 .. 00:00:29.5 next day
    rec = Recording(setup=setup, radar=_plots(times))
    path = write_asterix(rec, tmp_path, north_markers=False)[0]
    res = read_asterix_result(path, setup)
    np.testing.assert_allclose(res.radar.time, times, atol=1 / 256)
    assert res.summary.day_rollovers == 1


def test_late_record_from_before_midnight_keeps_its_day():
    """A record stamped 23:59:59.9 arriving after 00:00:00.2 belongs to the first day, and the records
    after it to the second."""
    setup = demo_setup()

    def rec048(tod_s: float) -> bytes:
        raw = int(round(tod_s * 128))
        # FSPEC 010 140 020 040 -> 0xF0; SAC/SIC 20/2; TYP 5
        return bytes([0xF0, 20, 2]) + raw.to_bytes(3, "big") + bytes([5 << 5]) + (1000).to_bytes(2, "big") + b"\x00\x10"

    tods = [86399.5, 0.2, 86399.9, 0.5, 1.0]
    body = b"".join(rec048(t) for t in tods)
    data = bytes([48]) + (len(body) + 3).to_bytes(2, "big") + body
    res = decode_asterix(data, setup, "x.ast")
    expect = MIDNIGHT + np.array([86399.5, 86400.2, 86399.9, 86400.5, 86401.0])
    np.testing.assert_allclose(res.radar.time, expect, atol=1e-9)


def test_without_date_a_capture_uses_its_time_stamps_and_a_raw_file_is_an_error(written):
    from dataclasses import replace

    rec, files = written
    raw = files["radar.ast"].read_bytes()
    nodate = replace(rec.setup, date=None)
    with pytest.raises(RecordingError) as e:
        decode_asterix(raw, nodate, "radar.ast")
    assert e.value.column == "date" and e.value.file == "radar.ast"
    frames = [(MIDNIGHT + 3600.0 + 0.01 * k, udp_ipv4_frame(dg)) for k, dg in enumerate(_datagrams(raw))]
    cap = make_pcap(frames)
    with_date = decode_asterix(cap, rec.setup, "c.pcap")
    without = decode_asterix(cap, nodate, "c.pcap")
    np.testing.assert_array_equal(with_date.radar.time, without.radar.time)
    assert abs(with_date.summary.capture_clock_offset_s) < 700


# ------------------------------------------------------------------------------------------------
# sensors, robustness
# ------------------------------------------------------------------------------------------------


def test_unknown_sac_sic_is_counted_and_dropped(written):
    from dataclasses import replace

    rec, files = written
    setup = rec.setup
    only_ra = replace(setup, radars=setup.radars[:1])
    res = decode_asterix(files["radar.ast"].read_bytes(), only_ra, "radar.ast")
    n_rb = int(np.count_nonzero(rec.radar.sensor == "RB"))
    assert res.summary.unmatched[(48, 20, 2)] == n_rb
    assert (34, 20, 2) in res.summary.unmatched
    assert set(res.radar.sensor.tolist()) == {"RA"}
    assert len(res.radar) == len(rec.radar) - n_rb
    assert "SAC/SIC 20/2" in res.summary.rotation and res.summary.rotation["SAC/SIC 20/2"].sensor is None
    # a file none of whose records names a configured sensor is an error listing the SAC/SIC found
    with pytest.raises(RecordingError) as e:
        read_asterix(files["radar.ast"], replace(setup, radars=()))
    assert "CAT048 SAC/SIC 20/1" in e.value.reason and "CAT048 SAC/SIC 20/2" in e.value.reason


def test_bad_blocks_are_skipped_with_offset_and_reason(written):
    rec, files = written
    raw = files["radar.ast"].read_bytes()
    dgs = _datagrams(raw)
    good = dgs[:30]
    unknown = bytes([62, 0, 6, 0x80, 1, 2])  # CAT062 with one record
    # CAT021 2.7: FSPEC of 7 octets whose last flags FRN 43, a spare FRN of the UAP
    bad_frn = bytes([21, 0, 10, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x80])
    short = bytearray(good[5][:-2])  # last record cut by two octets, LEN adjusted: record runs past the block
    short[1:3] = len(short).to_bytes(2, "big")
    parts = [*good[:5], unknown, bytes(short), *good[6:10], bad_frn, *good[10:]]
    data = b"".join(parts)
    offsets = np.cumsum([0] + [len(p) for p in parts])
    res = decode_asterix(data, rec.setup, "mixed.ast", editions={21: "2.7"})
    s = res.summary
    by_offset = {e.offset: e for e in s.skipped}
    assert set(by_offset) == {int(offsets[5]), int(offsets[6]), int(offsets[11])}
    assert by_offset[int(offsets[5])].category == 62
    assert "category 62 is not decoded" in by_offset[int(offsets[5])].reason
    e = by_offset[int(offsets[6])]
    assert e.category == good[5][0] and "past the end of the data block" in e.reason
    assert e.error_offset is not None and offsets[6] < e.error_offset < offsets[7]
    e = by_offset[int(offsets[11])]
    assert e.category == 21 and "does not define" in e.reason and e.error_offset == offsets[11] + 10
    assert sum(s.blocks_decoded.values()) == len(good) - 1  # every other block decoded
    assert s.skipped_total == len(s.skipped) == sum(s.skipped_by_reason.values())


def test_raw_stream_resyncs_after_a_corrupt_header(written):
    rec, files = written
    dgs = _datagrams(files["radar.ast"].read_bytes())
    garbage = bytes([0x30, 0x00, 0x01, 0x55, 0x66])  # CAT048 with LEN 1
    data = b"".join(dgs[:10]) + garbage + b"".join(dgs[10:40]) + dgs[40][: len(dgs[40]) // 2]
    res = decode_asterix(data, rec.setup, "x.ast")
    s = res.summary
    assert sum(s.blocks_decoded.values()) == 40
    reasons = [e.reason for e in s.skipped]
    assert any("LEN smaller than 3" in r for r in reasons)
    assert any("runs past the end of the data" in r for r in reasons)
    first = s.skipped[0]
    assert first.offset == sum(len(d) for d in dgs[:10]) and first.length == len(garbage)


def test_nothing_decodable_raises_recording_error(tmp_path):
    p = tmp_path / "noise.bin"
    p.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8)))
    with pytest.raises(RecordingError) as e:
        read_asterix(p, demo_setup())
    assert e.value.file == "noise.bin" and e.value.offset is not None
    assert "no ASTERIX record could be decoded" in e.value.reason
    q = tmp_path / "empty.ast"
    q.write_bytes(b"")
    with pytest.raises(RecordingError):
        read_asterix(q, demo_setup())


def test_cat021_edition_is_detected(tmp_path):
    """The same reports written in CAT021 0.26 and 0.23 (via libasterix) are found as such."""
    from recording.asterix.specs import spec_class

    setup = demo_setup()
    for ed, lsb in (("0.26", 180 / 2**25), ("0.23", 180 / 2**23)):
        spec = spec_class(21, ed)
        recs = cat021_records(spec, lsb)
        data = b"".join(spec.create(recs[i : i + 10]).unparse().to_bytes() for i in range(0, 30, 10))
        res = decode_asterix(data, setup, "a.ast")
        assert res.summary.editions == {21: ed}
        assert len(res.adsb) == 30
        np.testing.assert_allclose(res.adsb.time, MIDNIGHT + 3600 + np.arange(30))
        np.testing.assert_allclose(res.adsb.lat_deg, round(47.0 / lsb) * lsb)
        np.testing.assert_allclose(res.adsb.flight_level, 350.0)
        assert set(res.adsb.address.tolist()) == {"4B1234"}
        assert np.isnan(res.adsb.nacp).all() and (res.diagnostics["adsb"]["pa"] == 7).all()
        forced = decode_asterix(data, setup, "a.ast", editions={21: "2.7"})
        assert forced.summary.editions == {21: "2.7"}


def cat021_records(spec, lsb: float, n: int = 30) -> list:
    """``n`` CAT021 reports of one aircraft (SAC/SIC 20/200, one a second from 01:00, FL 350) in the old
    edition ``spec`` whose position LSB is ``lsb`` degrees."""
    return [
        spec.cv_record.create(
            {
                "010": (("SAC", 20), ("SIC", 200)),
                "040": 0,
                "030": (3600 + k) * 128,
                "130": (("LAT", int(round(47.0 / lsb))), ("LON", int(round(8.0 / lsb)) + k)),
                "080": 0x4B1234,
                "145": 1400,
                "090": 0x0007,
            }
        )
        for k in range(n)
    ]


# ------------------------------------------------------------------------------------------------
# interpretation of the items
# ------------------------------------------------------------------------------------------------


def _cat048(records: list[dict]) -> bytes:
    from recording.asterix.specs import spec_class

    spec = spec_class(48, "1.32")
    return spec.create([spec.cv_record.create(r) for r in records]).unparse().to_bytes()


def test_target_report_descriptor_channels_and_flags():
    """TYP 1 -> psr; 2, 3 (SSR + PSR combined) -> ssr; 4-7 -> modes; TYP 0, SIM and TST reports dropped;
    garbled (G) codes and flight levels left empty; PSR plots carry neither."""
    setup = demo_setup()
    base = {
        "010": (("SAC", 20), ("SIC", 2)),
        "140": 128 * 100,
        "040": (("RHO", 256 * 50), ("THETA", 16384)),
        "070": (("V", 0), ("G", 0), ("L", 0), 0, ("MODE3A", 0o1234)),
        "090": (("V", 0), ("G", 0), ("FL", 1400)),
        "220": 0xABC123,
    }
    recs = []
    for typ in range(8):
        recs.append({**base, "020": ((("TYP", typ), ("SIM", 0), ("RDP", 0), ("SPI", 0), ("RAB", 0), None),)})
    recs.append({**base, "020": ((("TYP", 5), ("SIM", 1), ("RDP", 0), ("SPI", 0), ("RAB", 0), None),)})
    recs.append(
        {
            **base,
            "020": (
                (("TYP", 5), ("SIM", 0), ("RDP", 0), ("SPI", 0), ("RAB", 0), None),
                (("TST", 1), ("ERR", 0), ("XPP", 0), ("ME", 0), ("MI", 0), ("FOEFRI", 0), None),
            ),
        }
    )
    recs.append(
        {
            **base,
            "020": ((("TYP", 2), 0, 0, 0, 0, None),),
            "070": (("V", 0), ("G", 1), ("L", 0), 0, ("MODE3A", 0o1234)),
            "090": (("V", 1), ("G", 1), ("FL", 1400)),
        }
    )
    res = decode_asterix(_cat048(recs), setup, "t.ast")
    r = res.radar
    assert r.channel.tolist() == ["psr", "ssr", "ssr", "modes", "modes", "modes", "modes", "ssr"]
    assert r.mode3a.tolist() == [""] + ["1234"] * 6 + [""]
    assert r.address.tolist() == [""] + ["ABC123"] * 7
    np.testing.assert_array_equal(r.flight_level, [np.nan] + [350.0] * 6 + [np.nan])
    np.testing.assert_allclose(r.range_m, 50 * 1852.0)
    np.testing.assert_allclose(r.azimuth_deg, 90.0)
    assert np.all(r.sensor == "RB") and np.all(r.time == MIDNIGHT + 100.0)
    d = res.summary.dropped
    assert d["CAT048: TYP 0, no detection (track-only report)"] == 1
    assert d["CAT048: simulated target (SIM)"] == 1 and d["CAT048: test target (TST)"] == 1
    assert d["CAT048: garbled flight level left empty (kept the plot)"] == 1
    assert d["CAT048: garbled Mode 3/A code left empty (kept the plot)"] == 1
    # RB is configured with ssr and modes only: its psr plot is reported
    assert res.summary.unconfigured_channels == {("RB", "psr"): 1}


def test_wam_cartesian_position_needs_the_reference_point():
    from pyproj import Transformer

    from recording.asterix.specs import spec_class

    setup = demo_setup()
    spec = spec_class(20, "1.10")
    recs = [
        spec.cv_record.create(
            {
                "010": (("SAC", 20), ("SIC", 100)),
                "020": (((("SSR", 1)), 0, 0, 0, 0, 0, 0, None),),
                "140": 128 * 50,
                "042": (("X", 2 * 10_000), ("Y", (-2 * 5_000) & 0xFFFFFF)),
            }
        )
    ]
    data = spec.create(recs).unparse().to_bytes()
    res = decode_asterix(data, setup, "w.ast")
    assert len(res.wam) == 0
    assert res.summary.dropped == {"CAT020: no I020/041 position (and no I020/042 with a known WAM reference point)": 1}
    res = decode_asterix(data, setup, "w.ast", wam_reference={"WAM": (47.0, 8.0)})
    tr = Transformer.from_crs(
        "EPSG:4326", "+proj=sterea +lat_0=47.0 +lon_0=8.0 +k_0=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m", always_xy=True
    )
    x, y = tr.transform(res.wam.lon_deg[0], res.wam.lat_deg[0])
    assert abs(x - 10_000.0) < 1e-6 and abs(y + 5_000.0) < 1e-6


def test_rotation_statistics_count_missed_north_markers():
    from recording.asterix.specs import spec_class

    setup = demo_setup()
    spec = spec_class(34, "1.29")
    rng = np.random.default_rng(4)
    times = 1000.0 + 4.0 * np.arange(50) + rng.normal(0, 0.002, 50)
    times = np.delete(times, [10, 30])  # two lost markers
    recs = [
        spec.cv_record.create({"010": (("SAC", 20), ("SIC", 1)), "000": 1, "030": int(round(t * 128))}) for t in times
    ]
    res = decode_asterix(spec.create(recs).unparse().to_bytes(), setup, "n.ast")
    st = res.summary.rotation["RA"]
    assert st.north_markers == 48 and st.missed_markers == 2
    assert abs(st.period_s - 4.0) < 0.01 and 0.001 < st.period_std_s < 0.006
    assert st.configured_period_s == 4.0 and np.isnan(st.declared_period_s)
    assert st.channels is None and st.position is None


def test_engines_identical_on_a_simulated_recording(tmp_path):
    from simulator.core import simulate

    rec = simulate("small", 3).recording
    data = write_asterix(rec, tmp_path, engine="fast")[0].read_bytes()
    fast = decode_asterix(data, rec.setup, "radar.ast")
    slow = decode_asterix(data, rec.setup, "radar.ast", engine="libasterix")
    assert fast.summary.records == slow.summary.records
    assert fast.summary.records[48] == len(rec.radar)
    for cat in (48, 34):
        assert_fields_equal(fast.fields[cat], slow.fields[cat])


def test_capture_order_is_kept_when_packets_take_the_slow_path(written):
    """Fragmented datagrams (Python path, reassembled) between ordinary ones (numba path) keep their
    place in capture order."""
    rec, files = written
    dgs = _datagrams(files["radar.ast"].read_bytes())[:60]
    frames = []
    for k, dg in enumerate(dgs):
        t = MIDNIGHT + 3600.0 + 0.01 * k
        if k % 3 == 1:
            frames += [(t, f) for f in ipv4_fragments(dg, 16, ident=k)]
        else:
            frames.append((t, udp_ipv4_frame(dg)))
    res = decode_asterix(make_pcap(frames), rec.setup, "c.pcap")
    ref = decode_asterix(b"".join(dgs), rec.setup, "r.ast")
    assert res.summary.datagrams == len(dgs)
    for cat in ref.fields:
        assert_fields_equal(
            {k: v for k, v in res.fields[cat].items() if k != "file_offset"},
            {k: v for k, v in ref.fields[cat].items() if k != "file_offset"},
        )


def test_gzip_compressed_files(written, tmp_path):
    import gzip

    rec, files = written
    raw = files["radar.ast"].read_bytes()
    ref = decode_asterix(raw, rec.setup, "radar.ast")
    frames = [(MIDNIGHT + 3600.0 + 0.01 * k, udp_ipv4_frame(dg)) for k, dg in enumerate(_datagrams(raw))]
    for name, content in (("radar.ast.gz", raw), ("radar.pcap.gz", make_pcap(frames))):
        p = tmp_path / name
        p.write_bytes(gzip.compress(content))
        res = read_asterix_result(p, rec.setup)
        assert res.summary.compression == "gzip" and res.summary.records == ref.summary.records
        assert np.array_equal(res.radar.range_m, ref.radar.range_m)
    # truncated gzip: what was decompressed is decoded, the damage is reported
    z = gzip.compress(raw)
    res = decode_asterix(z[: len(z) // 2], rec.setup, "cut.ast.gz")
    assert 0 < sum(res.summary.records.values()) < sum(ref.summary.records.values())
    assert any("gzip stream truncated" in r for _, r in res.summary.capture_problems)


def test_a_week_of_raw_asterix_and_tables_is_one_recording_with_days(tmp_path):
    """Raw ASTERIX over five days (a plot every 20 min, the roll-over followed each midnight) gives its times
    from ``date`` on, whatever ``days``; a table file beside it (ADS-B as CSV, absolute stamps) is checked
    against ``date`` - 2 d to ``date`` + ``days`` + 2 d: with ``"days": 5`` the five days are one recording,
    with the date alone the table's stamps past the third day fail, each named with its file, row and column."""
    from dataclasses import replace

    from recording import RecordingErrors, load_recording, write_table
    from recording.sensors import write_sensors_json
    from tests.recording.test_tables import make_adsb

    setup = replace(demo_setup(), date="2026-12-04")
    times = MIDNIGHT + 600.0 + np.arange(0.0, 5 * 86400.0, 1200.0)
    radar = write_asterix(Recording(setup=setup, radar=_plots(times)), tmp_path, north_markers=False)[0]
    adsb = make_adsb(np.random.default_rng(2), n=len(times)).replace(time=times + 7.0)
    table = write_table(adsb, tmp_path / "adsb.csv", "csv")
    week = write_sensors_json(replace(setup, days=5), tmp_path / "week" / "sensors.json")
    rec = load_recording(week, [radar, table])
    np.testing.assert_allclose(rec.radar.time, times, atol=1 / 256)
    np.testing.assert_array_equal(rec.adsb.time, times + 7.0)
    day = write_sensors_json(setup, tmp_path / "day" / "sensors.json")
    np.testing.assert_allclose(load_recording(day, [radar]).radar.time, times, atol=1 / 256)
    with pytest.raises(RecordingErrors) as info:
        load_recording(day, [radar, table])
    errors = info.value.errors
    first_late = int(np.argmax(times + 7.0 >= MIDNIGHT + 3 * 86400.0))  # rows are counted from 1
    assert first_late > 0 and [e.row for e in errors] == list(range(first_late + 1, first_late + 1 + len(errors)))
    assert all(e.file == "adsb.csv" and e.column == "time" for e in errors)
    assert "the sensors.json date 2026-12-04 +- 2 days" in errors[0].reason

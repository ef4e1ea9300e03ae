"""Real data the project did not write: the ``cat_034_048.pcap`` sample of the asterix-decoder package.

A 1.4-s capture of 7 Mode S radars (SAC 25, SIC 11-14 and 201/204/205) on two redundant LANs: 100 packets,
every UDP datagram twice (10.17.58.183 -> 232.1.x.x and 10.17.58.184 -> 232.2.x.x). Expected counts were
established with asterix-decoder's own parser (see the cross-check test) and are asserted as numbers.
"""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from recording.asterix import decode_asterix, read_asterix_result
from recording.asterix.capture import open_container
from recording.asterix.reference import reference_decode
from tests.recording.test_asterix_support import (
    SAMPLE_SAC,
    SAMPLE_SICS,
    asterix_decoder_parse,
    assert_fields_equal,
    sample_pcap,
    sample_setup,
)

RECORDS_048 = {11: 4, 12: 19, 13: 8, 14: 2, 201: 14, 204: 14, 205: 3}
RECORDS_034 = {11: 2, 12: 5, 13: 4, 14: 2, 201: 1, 204: 1, 205: 2}
MIDNIGHT = dt.datetime(2016, 5, 5, tzinfo=dt.timezone.utc).timestamp()


@pytest.fixture(scope="module")
def sample():
    path = sample_pcap()
    return path, read_asterix_result(path, sample_setup())


def test_sample_capture_structure(sample):
    _path, res = sample
    s = res.summary
    assert s.container == "pcap"
    assert (s.packets, s.datagrams, s.duplicate_datagrams) == (100, 100, 50)
    assert not s.capture_problems and not s.skipped and not s.unmatched
    assert s.records == {34: 17, 48: 64}
    assert s.blocks_decoded == {34: 17, 48: 43}


def test_sample_sensors_and_record_counts(sample):
    _path, res = sample
    for cat, expected in ((48, RECORDS_048), (34, RECORDS_034)):
        f = res.fields[cat]
        assert set(f["sac"].tolist()) == {SAMPLE_SAC}
        sics, counts = np.unique(f["sic"], return_counts=True)
        assert dict(zip(sics.tolist(), counts.tolist())) == expected
    assert set(res.radar.sensor.tolist()) == {f"R{s}" for s in SAMPLE_SICS}
    # one CAT048 record is a track-only report (TYP 0, no I048/040): not a plot
    assert res.summary.dropped == {"CAT048: TYP 0, no detection (track-only report)": 1}
    assert len(res.radar) == 63
    assert dict(zip(*[a.tolist() for a in np.unique(res.radar.channel, return_counts=True)])) == {"modes": 62, "ssr": 1}


def test_sample_values(sample):
    _path, res = sample
    r = res.radar
    # first plot: SIC 201, ToD 07:35:54.6015625, DLH65A
    assert r.sensor[0] == "R201"
    assert r.time[0] == MIDNIGHT + 27354.6015625
    assert r.range_m[0] == 197.68359375 * 1852.0
    assert r.azimuth_deg[0] == 340.13671875
    assert (r.channel[0], r.mode3a[0], r.address[0], r.flight_level[0]) == ("modes", "1000", "3C660C", 330.0)
    assert res.diagnostics["radar"]["track_number"][0] == 3563
    assert np.all(res.radar.track == "")
    # capture time stamps agree with the decoded times (the radars' clocks lead/lag by < 2 s)
    assert abs(res.summary.capture_clock_offset_s) < 2.0
    # CAT034 of radar SIC 12: north marker with rotation period, system configuration and position
    rot = res.summary.rotation["R12"]
    assert rot.north_markers == 1 and rot.sector_crossings == 4
    assert rot.declared_period_s == 4.9453125
    assert rot.sector_period_s == 5.0  # 11.25 deg sectors 0.15625 s apart
    assert rot.channels == ("modes",) and rot.nogo is False
    np.testing.assert_allclose(rot.position, (43.57102632522583, 16.4060640335083, 780.0))


def test_sample_fast_path_identical_to_libasterix(sample):
    path, res = sample
    seg = open_container(path.read_bytes())
    buf = seg.buf.tobytes()
    ref = reference_decode([(int(s), buf[s:e]) for s, e in zip(seg.seg_start, seg.seg_end)], {48: "1.32", 34: "1.29"})
    assert not ref.rejected
    for cat, ed in ((48, "1.32"), (34, "1.29")):
        np.testing.assert_array_equal(seg.file_offset(ref.positions[(cat, ed)]), res.fields[cat]["file_offset"])
        assert_fields_equal(res.fields[cat], ref.fields[(cat, ed)])
    slow = decode_asterix(path.read_bytes(), sample_setup(), path.name, engine="libasterix")
    for c in res.radar.columns():
        a, b = getattr(res.radar, c), getattr(slow.radar, c)
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), c


def test_sample_cross_check_with_asterix_decoder(sample):
    """asterix-decoder (an independent C++ decoder) on the same deduplicated datagrams: every CAT048 and
    CAT034 record has the same SAC/SIC, time of day, TYP, RHO/THETA, Mode 3/A, FL, address, track number,
    message type and sector azimuth."""
    path, res = sample
    seg = open_container(path.read_bytes())
    payloads = [seg.buf[s:e].tobytes() for s, e in zip(seg.seg_start, seg.seg_end)]
    parsed = [r for lst in asterix_decoder_parse(payloads) for r in lst]
    by_cat = {48: [r for r in parsed if r["category"] == 48], 34: [r for r in parsed if r["category"] == 34]}
    assert (len(by_cat[48]), len(by_cat[34])) == (64, 17)

    def val(r, item, sub, missing):
        return r[item][sub]["val"] if item in r else missing

    f = res.fields[48]
    for k, r in enumerate(by_cat[48]):
        assert (f["sac"][k], f["sic"][k]) == (val(r, "I010", "SAC", -1), val(r, "I010", "SIC", -1))
        assert f["tod"][k] == val(r, "I140", "ToD", None)
        assert f["typ"][k] == val(r, "I020", "TYP", -1)
        assert np.array_equal(f["rho_nm"][k], val(r, "I040", "RHO", np.nan), equal_nan=True)
        assert np.array_equal(f["theta_deg"][k], val(r, "I040", "THETA", np.nan), equal_nan=True)
        m3a = val(r, "I070", "Mode3A", None)
        assert f["m3a"][k] == (-1 if m3a is None else int(m3a, 8))
        assert np.array_equal(f["fl"][k], val(r, "I090", "FL", np.nan), equal_nan=True)
        addr = val(r, "I220", "ACAddr", None)
        assert f["address"][k] == (-1 if addr is None else int(addr, 16))
        assert f["track_number"][k] == val(r, "I161", "Tn", -1)
    f = res.fields[34]
    for k, r in enumerate(by_cat[34]):
        assert (f["sac"][k], f["sic"][k]) == (val(r, "I010", "SAC", -1), val(r, "I010", "SIC", -1))
        assert f["msg_type"][k] == val(r, "I000", "MsgTyp", -1)
        assert f["tod"][k] == val(r, "I030", "ToD", None)
        assert np.array_equal(f["sector_deg"][k], val(r, "I020", "Azi", np.nan), equal_nan=True)
        assert np.array_equal(f["rotation_s"][k], val(r, "I041", "RotS", np.nan), equal_nan=True)

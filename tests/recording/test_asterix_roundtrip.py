"""Recording -> write_asterix -> read_asterix: the same values within ASTERIX quantisation.

Tolerances are half an LSB (rounding to nearest): time 1/256 s, range 1852/512 m, azimuth 360/2^17 deg,
flight level 1/8 FL, I021/131 90/2^30 deg, I020/041 90/2^25 deg, geometric height (I021/140, I020/105)
3.125 ft = 0.9525 m.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from estimator.types import RadarPlots, Recording
from recording.asterix import read_asterix, read_asterix_result, write_asterix
from simulator.core import simulate
from tests.recording.test_asterix_decode import _recording
from tests.recording.test_asterix_support import demo_setup

HALF_T = 1 / 256
HALF_RANGE = 1852 / 512
HALF_AZ = 360 / 2**17
HALF_FL = 1 / 8
HALF_HEIGHT_M = 3.125 * 0.3048


def _assert_radar_close(a: RadarPlots, b: RadarPlots) -> None:
    """``a`` original (any order), ``b`` read back (time order of writing)."""
    a = a.take(np.argsort(a.time, kind="stable"))
    assert len(a) == len(b)
    assert np.max(np.abs(a.time - b.time)) <= HALF_T + 1e-9
    assert np.max(np.abs(a.range_m - b.range_m)) <= HALF_RANGE + 1e-9
    d_az = np.abs((a.azimuth_deg - b.azimuth_deg + 180) % 360 - 180)
    assert np.max(d_az) <= HALF_AZ + 1e-12
    assert np.all((b.azimuth_deg >= 0) & (b.azimuth_deg < 360))
    assert np.array_equal(np.isnan(a.flight_level), np.isnan(b.flight_level))
    assert np.nanmax(np.abs(a.flight_level - b.flight_level)) <= HALF_FL
    for c in ("sensor", "channel", "mode3a", "address"):
        assert np.array_equal(getattr(a, c), getattr(b, c)), c
    assert np.all(b.track == "")


def test_simulated_recording_round_trip(tmp_path):
    sim = simulate("small", 7)
    rec = sim.recording
    paths = write_asterix(rec, tmp_path)
    assert [p.name for p in paths] == ["radar.ast"]
    res = read_asterix_result(paths[0], rec.setup)
    _assert_radar_close(rec.radar, res.radar)
    assert res.summary.skipped_total == 0 and not res.summary.unmatched and not res.summary.dropped
    # track labels -> I048/161: equal labels, equal numbers; different labels, different numbers
    a = rec.radar.take(np.argsort(rec.radar.time, kind="stable"))
    tn = res.diagnostics["radar"]["track_number"]
    pairs = set(zip(a.track.tolist(), tn.tolist()))
    assert len(pairs) == len(set(a.track.tolist())) == len(set(tn.tolist()))


def test_north_markers_give_the_rotation_period_and_antenna_phase(tmp_path):
    sim = simulate("small", 7)
    rec = sim.recording
    res = read_asterix_result(write_asterix(rec, tmp_path)[0], rec.setup)
    f34 = res.fields[34]
    for radar in rec.setup.radars:
        st = res.summary.rotation[radar.id]
        T = radar.rotation_period_s
        assert st.north_markers > 10 and st.missed_markers == 0
        assert abs(st.period_s - T) <= 1 / 128
        assert st.period_std_s < 0.005  # marker times quantised to 1/128 s
        assert st.declared_period_s == T and st.configured_period_s == T
        assert st.channels == tuple(c for c in ("psr", "ssr", "modes") if c in radar.channels)
        np.testing.assert_allclose(st.position[:2], (radar.lat_deg, radar.lon_deg), atol=180 / 2**24)
        assert st.position[2] == round(radar.alt_m)
        # markers are phased on the circular mean of the plots' north-crossing times t - azimuth / 360 * T
        nm = np.sort(f34["time"][(f34["sic"] == radar.sic) & (f34["msg_type"] == 1)])
        m = rec.radar.sensor == radar.id
        north = rec.radar.time[m] - rec.radar.azimuth_deg[m] / 360.0 * T
        t0 = np.angle(np.mean(np.exp(2j * np.pi * north / T))) / (2 * np.pi) * T
        d = (nm - t0 + T / 2) % T - T / 2
        assert np.max(np.abs(d)) <= HALF_T + 1e-6
        assert nm[0] <= rec.radar.time[m].min() and nm[-1] > rec.radar.time[m].max() - T


def test_adsb_and_wam_round_trip(tmp_path):
    rec = _recording(n=600, seed=11)
    paths = {p.name: p for p in write_asterix(rec, tmp_path)}
    assert set(paths) == {"radar.ast", "adsb.ast", "wam.ast"}
    _assert_radar_close(rec.radar, read_asterix(paths["radar.ast"], rec.setup)[0])
    (adsb,) = read_asterix(paths["adsb.ast"], rec.setup)
    a = rec.adsb.take(np.argsort(rec.adsb.time, kind="stable"))
    assert np.max(np.abs(a.time - adsb.time)) <= HALF_T
    assert np.max(np.abs(a.lat_deg - adsb.lat_deg)) <= 90 / 2**30 + 1e-15
    assert np.max(np.abs(a.lon_deg - adsb.lon_deg)) <= 90 / 2**30 + 1e-15
    assert np.max(np.abs(a.flight_level - adsb.flight_level)) <= HALF_FL
    assert np.array_equal(a.nacp, adsb.nacp, equal_nan=True)
    assert np.array_equal(a.address, adsb.address) and np.all(adsb.sensor == "ADSB")
    _assert_heights_close(a.geometric_height_m, adsb.geometric_height_m)
    (wam,) = read_asterix(paths["wam.ast"], rec.setup)
    w = rec.wam.take(np.argsort(rec.wam.time, kind="stable"))
    assert np.max(np.abs(w.time - wam.time)) <= HALF_T
    assert np.max(np.abs(w.lat_deg - wam.lat_deg)) <= 90 / 2**25 + 1e-12
    assert np.max(np.abs(w.lon_deg - wam.lon_deg)) <= 90 / 2**25 + 1e-12
    assert np.max(np.abs(w.flight_level - wam.flight_level)) <= HALF_FL
    for c in ("address", "mode3a"):
        assert np.array_equal(getattr(w, c), getattr(wam, c)), c
    _assert_heights_close(w.geometric_height_m, wam.geometric_height_m)


def _assert_heights_close(want: np.ndarray, got: np.ndarray) -> None:
    assert np.array_equal(np.isnan(want), np.isnan(got)) and 0 < np.count_nonzero(np.isnan(got)) < len(got)
    assert np.nanmax(np.abs(want - got)) <= HALF_HEIGHT_M + 1e-9
    # decoded values are whole multiples of the LSB
    k = got[np.isfinite(got)] / (6.25 * 0.3048)
    assert np.max(np.abs(k - np.round(k))) < 1e-9


def test_fast_encoder_is_byte_identical_to_libasterix(tmp_path):
    rec = _recording(n=300, seed=5)
    slow = write_asterix(rec, tmp_path / "slow", records_per_block=7)
    fast = write_asterix(rec, tmp_path / "fast", engine="fast", records_per_block=7)
    assert [p.name for p in slow] == [p.name for p in fast]
    for a, b in zip(slow, fast):
        assert a.read_bytes() == b.read_bytes(), a.name
    sim = simulate("small", 2).recording
    a = write_asterix(sim, tmp_path / "s1")[0].read_bytes()
    b = write_asterix(sim, tmp_path / "s2", engine="fast")[0].read_bytes()
    assert a == b


def test_values_asterix_cannot_carry_are_rejected(tmp_path):
    rec = _recording(n=20, seed=1)
    far = rec.radar.replace(range_m=np.where(np.arange(20) == 4, 256 * 1852.0, rec.radar.range_m))
    with pytest.raises(ValueError, match="row 4, column range_m"):
        write_asterix(replace(rec, radar=far), tmp_path)
    bad = rec.radar.replace(mode3a=np.where(np.arange(20) == 2, "1289", rec.radar.mode3a))
    if rec.radar.channel[2] != "psr":
        with pytest.raises(ValueError, match="column mode3a"):
            write_asterix(replace(rec, radar=bad), tmp_path)
    high = rec.adsb.replace(flight_level=np.where(np.arange(len(rec.adsb)) == 3, 8192.0, rec.adsb.flight_level))
    with pytest.raises(ValueError, match="adsb table row 3, column flight_level"):
        write_asterix(replace(rec, adsb=high), tmp_path)
    tall = rec.adsb.replace(
        geometric_height_m=np.where(np.arange(len(rec.adsb)) == 5, 62_500.0, rec.adsb.geometric_height_m)
    )
    with pytest.raises(ValueError, match="adsb table row 5, column geometric_height_m"):
        write_asterix(replace(rec, adsb=tall), tmp_path)
    with pytest.raises(ValueError, match="setup.date"):
        write_asterix(replace(rec, setup=replace(rec.setup, date=None)), tmp_path)
    setup = demo_setup()
    nosac = replace(setup, radars=(replace(setup.radars[0], sac=None), setup.radars[1]))
    with pytest.raises(ValueError, match="no sac/sic"):
        write_asterix(Recording(setup=nosac, radar=rec.radar), tmp_path)
    early = rec.radar.replace(time=rec.radar.time - 86400.0)
    with pytest.raises(ValueError, match="before midnight"):
        write_asterix(replace(rec, radar=early, adsb=None, wam=None), tmp_path)

"""ASTERIX records -> the rows of the measurement tables (``RadarPlots``, ``AdsbReports``, ``WamReports``) and
the rotation statistics of CAT034, for :mod:`.decode`.

Each builder takes the decoded fields of one category (a whole file's records, or one group of consecutive
data blocks of it: :func:`.decode.stream_asterix`) and adds what it drops and keeps to the
:class:`AsterixSummary` (counts added, so the groups of a file sum to the file's summary).
"""

from __future__ import annotations

import numpy as np

from estimator.types import AdsbReports, RadarPlots, SensorSetup, WamReports
from recording.asterix.extract import FT_M, NM_M
from recording.asterix.summary import AsterixSummary, RotationStats

CHANNEL_OF_TYP = np.array(["", "psr", "ssr", "ssr", "modes", "modes", "modes", "modes"])
MODE3A_STRINGS = np.array([f"{c:04o}" for c in range(4096)])


def matcher(setup: SensorSetup, kind: str) -> dict[int, str]:
    sensors = {"radar": setup.radars, "adsb": setup.adsb, "wam": setup.wam}[kind]
    return {(s.sac << 8) | s.sic: s.id for s in sensors if s.sac is not None and s.sic is not None}


def _match(fields: dict[str, np.ndarray], table: dict[int, str], ids: list[str]) -> np.ndarray:
    """Index into ``ids`` of each record's sensor, -1 where SAC/SIC is absent or unknown."""
    key = np.where(fields["sac"] >= 0, (fields["sac"] << 8) | np.maximum(fields["sic"], 0), -1)
    out = np.full(key.shape[0], -1, np.int64)
    for code, sid in table.items():
        out[key == code] = ids.index(sid)
    return out


def _height_m(gh_ft: np.ndarray) -> np.ndarray:
    """Geometric height in metres; the raw value 0x7FFF (I021/140: "greater than 150,000 ft") is no
    measurement and is left empty."""
    return np.where(gh_ft == 0x7FFF * 6.25, np.nan, gh_ft * FT_M)


def _hex_addresses(addr: np.ndarray) -> np.ndarray:
    out = np.full(addr.shape[0], "", dtype="<U6")
    have = addr >= 0
    if have.any():
        uniq, inv = np.unique(addr[have], return_inverse=True)
        out[have] = np.array([f"{a:06X}" for a in uniq.tolist()], dtype="<U6")[inv]
    return out


def _codes(code: np.ndarray, usable: np.ndarray) -> np.ndarray:
    out = np.full(code.shape[0], "", dtype="<U4")
    m = usable & (code >= 0)
    out[m] = MODE3A_STRINGS[code[m]]
    return out


def _common(f: dict[str, np.ndarray], cat: int, kind: str, setup: SensorSetup, summary: AsterixSummary):
    table = matcher(setup, kind)
    ids = sorted(set(table.values()))
    sidx = _match(f, table, ids)
    unmatched = sidx < 0
    if unmatched.any():
        key = np.where(f["sac"] >= 0, f["sac"] * 256 + f["sic"], -1)[unmatched]
        uniq, counts = np.unique(key, return_counts=True)
        for k, n in zip(uniq.tolist(), counts.tolist()):
            sac, sic = (k >> 8, k & 0xFF) if k >= 0 else (-1, -1)
            summary.unmatched[(cat, sac, sic)] = summary.unmatched.get((cat, sac, sic), 0) + n
    no_time = np.isnan(f["time"])
    summary.drop(f"CAT{cat:03d}: no time of day", np.count_nonzero(no_time & ~unmatched))
    keep = ~unmatched & ~no_time
    sim = keep & (f["sim"] == 1)
    summary.drop(f"CAT{cat:03d}: simulated target (SIM)", np.count_nonzero(sim))
    tst = keep & ~sim & (f["tst"] == 1)
    summary.drop(f"CAT{cat:03d}: test target (TST)", np.count_nonzero(tst))
    keep &= ~sim & ~tst
    return keep, sidx, np.array(ids if ids else [""])


def _diag(f: dict[str, np.ndarray], idx: np.ndarray, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    return {n: f[n][idx] for n in ("file_offset", "sac", "sic", "track_number", *names)}


def radar_table(f: dict[str, np.ndarray], setup: SensorSetup, summary: AsterixSummary, diag: dict) -> RadarPlots:
    """The radar plots of CAT048 records ``f`` (``diag['radar']``: their diagnostics)."""
    keep, sidx, ids = _common(f, 48, "radar", setup, summary)
    typ0 = keep & (f["typ"] <= 0)
    summary.drop("CAT048: TYP 0, no detection (track-only report)", np.count_nonzero(typ0))
    keep &= ~typ0
    nopos = keep & np.isnan(f["rho_nm"])
    summary.drop("CAT048: no I048/040 measured position", np.count_nonzero(nopos))
    keep &= ~nopos
    idx = np.flatnonzero(keep)
    channel = CHANNEL_OF_TYP[f["typ"][idx]]
    secondary = channel != "psr"
    fl = np.where(secondary & (f["fl_g"][idx] != 1), f["fl"][idx], np.nan)
    summary.drop(
        "CAT048: garbled flight level left empty (kept the plot)", np.count_nonzero(secondary & (f["fl_g"][idx] == 1))
    )
    summary.drop(
        "CAT048: garbled Mode 3/A code left empty (kept the plot)", np.count_nonzero(secondary & (f["m3a_g"][idx] == 1))
    )
    sensor = ids[sidx[idx]] if len(idx) else np.zeros(0, dtype="<U1")
    table = RadarPlots(
        time=f["time"][idx],
        sensor=sensor.astype(str),
        channel=channel.astype(str),
        range_m=f["rho_nm"][idx] * NM_M,
        azimuth_deg=f["theta_deg"][idx],
        flight_level=fl,
        mode3a=_codes(f["m3a"][idx], secondary & (f["m3a_g"][idx] != 1)),
        address=_hex_addresses(np.where(secondary, f["address"][idx], -1)),
        track=np.full(len(idx), "", dtype="<U1"),
    )
    diag["radar"] = _diag(f, idx, ("typ", "rab", "spi", "m3a_v", "m3a_l", "fl_v"))
    summary.rows["radar"] = summary.rows.get("radar", 0) + len(table)
    configured = {r.id: set(r.channels) for r in setup.radars}
    ch_code = np.searchsorted(np.array(["modes", "psr", "ssr"]), channel)
    combos, counts = np.unique(sidx[idx] * 3 + ch_code, return_counts=True)
    for code, n in zip(combos.tolist(), counts.tolist()):
        s, ch = str(ids[code // 3]), ("modes", "psr", "ssr")[code % 3]
        summary.channels[(s, ch)] = summary.channels.get((s, ch), 0) + int(n)
        if ch not in configured.get(s, set()):
            summary.unconfigured_channels[(s, ch)] = summary.unconfigured_channels.get((s, ch), 0) + int(n)
    return table


def adsb_table(f: dict[str, np.ndarray], setup: SensorSetup, summary: AsterixSummary, diag: dict) -> AdsbReports:
    """The ADS-B reports of CAT021 records ``f`` (``diag['adsb']``: their diagnostics)."""
    keep, sidx, ids = _common(f, 21, "adsb", setup, summary)
    lat = np.where(np.isnan(f["lat_hr_deg"]), f["lat_deg"], f["lat_hr_deg"])
    lon = np.where(np.isnan(f["lon_hr_deg"]), f["lon_deg"], f["lon_hr_deg"])
    nopos = keep & np.isnan(lat)
    summary.drop("CAT021: no I021/130 or I021/131 position", np.count_nonzero(nopos))
    keep &= ~nopos
    idx = np.flatnonzero(keep)
    src = np.select(
        [~np.isnan(f["t_position"][idx]), ~np.isnan(f["t_reception"][idx]), ~np.isnan(f["t_transmission"][idx])],
        [0, 1, 2],
        3,
    )
    names = (
        "I021/071 time of applicability",
        "I021/073 time of reception",
        "I021/077 time of transmission",
        "I021/030 time of day",
    )
    for k, n in zip(*np.unique(src, return_counts=True)):
        summary.adsb_time_source[names[k]] = summary.adsb_time_source.get(names[k], 0) + int(n)
    nacp = f["nacp"][idx].astype(np.float64)
    nacp[nacp < 0] = np.nan
    sensor = ids[sidx[idx]] if len(idx) else np.zeros(0, dtype="<U1")
    table = AdsbReports(
        time=f["time"][idx],
        sensor=sensor.astype(str),
        address=_hex_addresses(f["address"][idx]),
        lat_deg=lat[idx],
        lon_deg=lon[idx],
        flight_level=f["fl"][idx],
        nacp=nacp,
        track=np.full(len(idx), "", dtype="<U1"),
        geometric_height_m=_height_m(f["gh_ft"][idx]),
    )
    diag["adsb"] = _diag(f, idx, ("atp", "nic", "pa"))
    diag["adsb"]["time_source"] = src
    summary.rows["adsb"] = summary.rows.get("adsb", 0) + len(table)
    return table


def wam_table(
    f: dict[str, np.ndarray],
    setup: SensorSetup,
    summary: AsterixSummary,
    diag: dict,
    reference: dict[str, tuple[float, float]],
) -> WamReports:
    """The WAM reports of CAT020 records ``f`` (``diag['wam']``: their diagnostics; ``reference``: WAM sensor id
    -> its system reference point, for reports with only I020/042)."""
    keep, sidx, ids = _common(f, 20, "wam", setup, summary)
    lat = f["lat_deg"].copy()
    lon = f["lon_deg"].copy()
    cart = keep & np.isnan(lat) & ~np.isnan(f["x_m"])
    if cart.any():
        from pyproj import Transformer

        for k, sid in enumerate(ids.tolist()):
            m = cart & (sidx == k)
            if m.any() and sid in reference:
                rlat, rlon = reference[sid]
                tr = Transformer.from_crs(
                    f"+proj=sterea +lat_0={rlat} +lon_0={rlon} +k_0=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m",
                    "EPSG:4326",
                    always_xy=True,
                )
                lon[m], lat[m] = tr.transform(f["x_m"][m], f["y_m"][m])
    nopos = keep & np.isnan(lat)
    summary.drop(
        "CAT020: no I020/041 position (and no I020/042 with a known WAM reference point)", np.count_nonzero(nopos)
    )
    keep &= ~nopos
    idx = np.flatnonzero(keep)
    sensor = ids[sidx[idx]] if len(idx) else np.zeros(0, dtype="<U1")
    table = WamReports(
        time=f["time"][idx],
        sensor=sensor.astype(str),
        address=_hex_addresses(f["address"][idx]),
        mode3a=_codes(f["m3a"][idx], f["m3a_g"][idx] != 1),
        lat_deg=lat[idx],
        lon_deg=lon[idx],
        flight_level=np.where(f["fl_g"][idx] != 1, f["fl"][idx], np.nan),
        track=np.full(len(idx), "", dtype="<U1"),
        geometric_height_m=_height_m(f["gh_ft"][idx]),
    )
    diag["wam"] = _diag(f, idx, ("ssr", "ms"))
    summary.rows["wam"] = summary.rows.get("wam", 0) + len(table)
    return table


def rotation_stats(f: dict[str, np.ndarray], setup: SensorSetup, summary: AsterixSummary) -> None:
    """``summary.rotation`` per radar from every CAT034 record of the file ``f`` (north markers, sector
    crossings, the last configuration, position and collimation seen)."""
    table = matcher(setup, "radar")
    key = np.where(f["sac"] >= 0, f["sac"] * 256 + np.maximum(f["sic"], 0), -1)
    for k in np.unique(key).tolist():
        m = key == k
        sac, sic = (k >> 8, k & 0xFF) if k >= 0 else (-1, -1)
        sid = table.get(k)
        if sid is None:
            summary.unmatched[(34, sac, sic)] = summary.unmatched.get((34, sac, sic), 0) + int(np.count_nonzero(m))
        t = f["time"][m]
        typ = f["msg_type"][m]
        nm = np.sort(t[(typ == 1) & ~np.isnan(t)])
        dt = np.diff(nm)
        med = float(np.median(dt)) if len(dt) else float("nan")
        good = dt[(dt > 0.5 * med) & (dt < 1.5 * med)] if len(dt) else dt
        sc = (typ == 2) & ~np.isnan(t) & ~np.isnan(f["sector_deg"][m])
        order = np.argsort(t[sc], kind="stable")
        ts, az = t[sc][order], f["sector_deg"][m][sc][order]
        d_az = np.mod(np.diff(az), 360.0)
        d_t = np.diff(ts)
        ok = (d_az > 0) & (d_t > 0)
        sdt = d_t[ok] * 360.0 / d_az[ok]
        cfg = f["cfg_psr"][m] >= 0
        channels = None
        nogo = None
        if cfg.any():
            j = np.flatnonzero(cfg)[-1]
            names = [n for n, c in (("psr", "cfg_psr"), ("ssr", "cfg_ssr"), ("modes", "cfg_mds")) if f[c][m][j] == 1]
            channels = tuple(names)
            nogo = None if f["cfg_nogo"][m][j] < 0 else bool(f["cfg_nogo"][m][j])
        pos = None
        have_pos = ~np.isnan(f["lat_deg"][m])
        if have_pos.any():
            j = np.flatnonzero(have_pos)[-1]
            pos = (float(f["lat_deg"][m][j]), float(f["lon_deg"][m][j]), float(f["height_m"][m][j]))
        coll = None
        have_coll = ~np.isnan(f["coll_range_nm"][m])
        if have_coll.any():
            j = np.flatnonzero(have_coll)[-1]
            coll = (float(f["coll_range_nm"][m][j] * NM_M), float(f["coll_azimuth_deg"][m][j]))
        declared = f["rotation_s"][m]
        configured = float("nan")
        if sid is not None:
            configured = float(setup.radar(sid).rotation_period_s)
        summary.rotation[sid if sid is not None else f"SAC/SIC {sac}/{sic}"] = RotationStats(
            sensor=sid,
            sac=sac,
            sic=sic,
            north_markers=int(len(nm)),
            sector_crossings=int(np.count_nonzero(sc)),
            period_s=med,
            period_std_s=float(np.std(good)) if len(good) > 1 else float("nan"),
            period_min_s=float(good.min()) if len(good) else float("nan"),
            period_max_s=float(good.max()) if len(good) else float("nan"),
            missed_markers=int(np.count_nonzero(dt >= 1.5 * med)) if len(dt) else 0,
            sector_period_s=float(np.median(sdt)) if len(sdt) else float("nan"),
            declared_period_s=float(np.nanmedian(declared)) if np.isfinite(declared).any() else float("nan"),
            configured_period_s=configured,
            channels=channels,
            nogo=nogo,
            position=pos,
            collimation=coll,
        )

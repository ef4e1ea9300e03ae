"""Monte Carlo of the full chain (radars, ADS-B, WAM), staged and joint modes side by side.

Per mode: ADS-B time bias per aircraft (RMS error, RMS normalised error, 95% coverage), WAM cell X/Y
(RMS error, normalised), WAM time bias, radar terms (RMS error and RMS error / CRLB per term), and
the check on corrected data: mean radar-minus-ADS-B residual per radar channel in range and azimuth.

    python -m bench.montecarlo_full --preset full --seeds 10
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from estimator.types import RADAR_TERMS

Z95 = 1.959963984540054


def corrected_residuals(recording, report) -> dict[str, tuple[float, float, int]]:
    """Mean (range m, azimuth deg) residual of corrected radar plots against corrected ADS-B positions.

    For each radar plot of an aircraft with ADS-B: its corrected range/azimuth/time against the ADS-B
    track of the same aircraft at the plot's corrected time (ADS-B positions at their corrected times,
    linearly interpolated, height from the ADS-B flight level), seen from the radar.
    """
    import estimator
    from estimator import geodesy

    cols = estimator.correct(recording, report)
    rad, adsb = recording.radar, recording.adsb
    plane = geodesy.StereographicPlane(*recording.setup.projection_center)
    xy_a = plane.to_plane(adsb.lat_deg, adsb.lon_deg)
    t_a = cols["adsb"]["time_corrected"]
    h_a = geodesy.flight_level_to_height_m(adsb.flight_level)
    out = {}
    for site in recording.setup.radars:
        geom = geodesy.RadarGeometry(site.lat_deg, site.lon_deg, site.alt_m, plane)
        for ch in site.channels:
            sel = np.flatnonzero((rad.sensor == site.id) & (rad.channel == ch) & (rad.track != ""))
            dr, da = [], []
            for label in np.unique(rad.track[sel]):
                ma = np.flatnonzero(adsb.track == label)
                if ma.size < 10:
                    continue
                order = ma[np.argsort(t_a[ma])]
                rows = sel[rad.track[sel] == label]
                tc = cols["radar"]["time_corrected"][rows]
                inside = (tc > t_a[order][0]) & (tc < t_a[order][-1])
                rows, tc = rows[inside], tc[inside]
                if rows.size == 0:
                    continue
                x = np.interp(tc, t_a[order], xy_a[order, 0])
                y = np.interp(tc, t_a[order], xy_a[order, 1])
                h = np.interp(tc, t_a[order], h_a[order])
                lat, lon = plane.to_geodetic(np.column_stack([x, y]))
                r_ref, a_ref, _ = geom.geodetic_to_polar(lat, lon, h)
                dr.append(cols["radar"]["range_m_corrected"][rows] - r_ref)
                da.append(geodesy.wrap_deg(cols["radar"]["azimuth_deg_corrected"][rows] - a_ref))
            if dr:
                dr, da = np.concatenate(dr), np.concatenate(da)
                out[f"{site.id}-{ch}"] = (float(dr.mean()), float(da.mean()), int(dr.size))
    return out


def run(preset: str = "full", seeds=range(10), modes=("staged", "joint"), verbose=False) -> dict:
    import estimator
    from simulator import simulate

    stats = {
        m: {
            "adsb_err": [],
            "adsb_z": [],
            "cell_err": [],
            "cell_z": [],
            "wam_time_z": [],
            "radar": {},
            "resid": {},
            "time": [],
        }
        for m in modes
    }
    for seed in seeds:
        sim = simulate(preset, seed=seed)
        truth = sim.truth.to_dict()
        tt = {t["target"]: t for t in truth["targets"]}
        tv = {(s["sensor"], s["channel"]): s for s in truth["sensors"]}
        tc = {(c["sensor"], tuple(c["cell"])): c for c in truth.get("cells", [])}
        for mode in modes:
            st = stats[mode]
            t0 = time.perf_counter()
            rep = estimator.estimate(sim.recording, {"mode": mode})
            st["time"].append(time.perf_counter() - t0)
            for tg in rep.targets:
                term = tg.terms.get("adsb_time_bias_s")
                true = tt.get(tg.target, {}).get("adsb_time_bias_s")
                if term is None or true is None or not term.observable:
                    continue
                st["adsb_err"].append(term.estimate - true)
                st["adsb_z"].append((term.estimate - true) / term.sigma)
            for c in rep.cells:
                true = tc.get((c.sensor, tuple(c.cell)))
                if true is None or not c.terms["x_bias_m"].observable:
                    continue
                for q in ("x_bias_m", "y_bias_m"):
                    st["cell_err"].append(c.terms[q].estimate - true[q])
                    st["cell_z"].append((c.terms[q].estimate - true[q]) / c.terms[q].sigma)
            for ch in rep.sensors:
                true = tv.get((ch.sensor, ch.channel))
                if ch.channel == "wam" and true is not None:
                    term = ch.terms["time_bias_s"]
                    st["wam_time_z"].append((term.estimate - true["time_bias_s"]) / term.sigma)
                if ch.channel not in ("psr", "ssr", "modes"):
                    continue
                for name in RADAR_TERMS:
                    term = ch.terms[name]
                    st["radar"].setdefault(name, []).append((term.estimate - true[name], term.sigma, term.crlb_sigma))
            for key, (r, a, n) in corrected_residuals(sim.recording, rep).items():
                st["resid"].setdefault(key, []).append((r, a))
        if verbose:
            print(f"seed {seed} done", flush=True)
    out = {}
    for mode, st in stats.items():
        e, z = np.array(st["adsb_err"]), np.array(st["adsb_z"])
        ce, cz = np.array(st["cell_err"]), np.array(st["cell_z"])
        wz = np.array(st["wam_time_z"])
        radar = {}
        for name, v in st["radar"].items():
            v = np.array(v, dtype=float)
            radar[name] = {
                "rms_error": float(np.sqrt(np.mean(v[:, 0] ** 2))),
                "rms_over_crlb": float(np.sqrt(np.mean(v[:, 0] ** 2)) / np.mean(v[:, 2])),
                "coverage95": float(np.mean(np.abs(v[:, 0]) <= Z95 * v[:, 1])),
            }
        out[mode] = {
            "median_estimate_s": float(np.median(st["time"])),
            "adsb": {
                "n": int(e.size),
                "rms_error_s": float(np.sqrt(np.mean(e**2))),
                "rms_normalised": float(np.sqrt(np.mean(z**2))),
                "coverage95": float(np.mean(np.abs(z) <= Z95)),
            },
            "cells": {
                "n": int(ce.size // 2),
                "rms_error_m": float(np.sqrt(np.mean(ce**2))),
                "rms_normalised": float(np.sqrt(np.mean(cz**2))),
                "coverage95": float(np.mean(np.abs(cz) <= Z95)),
            },
            "wam_time": {
                "n": int(wz.size),
                "max_abs_z": float(np.max(np.abs(wz))),
                "rms_normalised": float(np.sqrt(np.mean(wz**2))),
                "coverage95": float(np.mean(np.abs(wz) <= Z95)),
            },
            "radar": radar,
            "residuals": {
                k: {
                    "mean_range_m": float(np.mean([r for r, _ in v])),
                    "mean_azimuth_deg": float(np.mean([a for _, a in v])),
                    "max_abs_range_m": float(np.max(np.abs([r for r, _ in v]))),
                    "max_abs_azimuth_deg": float(np.max(np.abs([a for _, a in v]))),
                }
                for k, v in st["resid"].items()
            },
        }
    return out


def format_result(res: dict) -> str:
    lines = []
    for mode, r in res.items():
        a, c, w = r["adsb"], r["cells"], r["wam_time"]
        lines.append(f"[{mode}] median estimate {r['median_estimate_s']:.2f} s")
        lines.append(
            f"  ADS-B time bias: {a['n']} aircraft-runs, RMS error {a['rms_error_s']:.4f} s, "
            f"RMS z {a['rms_normalised']:.2f}, 95% coverage {a['coverage95']:.2f}"
        )
        lines.append(
            f"  WAM cells: {c['n']} cell-runs, RMS error {c['rms_error_m']:.2f} m, RMS z "
            f"{c['rms_normalised']:.2f}, 95% coverage {c['coverage95']:.2f}"
        )
        lines.append(
            f"  WAM time bias: max |z| {w['max_abs_z']:.2f}, RMS z {w['rms_normalised']:.2f}, 95% coverage {w['coverage95']:.2f}"
        )
        for name, s in r["radar"].items():
            lines.append(
                f"  radar {name:<22} RMS error {s['rms_error']:.4g}  RMS/CRLB {s['rms_over_crlb']:.2f}"
                f"  coverage {s['coverage95']:.2f}"
            )
        worst_r = max((abs(v["max_abs_range_m"]) for v in r["residuals"].values()), default=float("nan"))
        worst_a = max((abs(v["max_abs_azimuth_deg"]) for v in r["residuals"].values()), default=float("nan"))
        lines.append(
            f"  corrected radar − corrected ADS-B, worst per-channel mean over runs: {worst_r:.2f} m, {worst_a:.4f} deg"
        )
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--preset", default="full")
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args(argv)
    print(format_result(run(args.preset, range(args.seeds), verbose=True)))


if __name__ == "__main__":
    main()

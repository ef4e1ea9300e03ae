"""Monte Carlo of heights as they are: the estimator on non-standard days (atmosphere and geoid).

Two cases, each estimated twice on the same simulated data, with the ``atmosphere`` option as set and with
``atmosphere="ignore"`` (height = FL · 30.48 m, the former model) for comparison:

- ``paper_day`` (no ADS-B): the simulator's day written into sensors.json (``atmosphere`` and
  ``geoid_undulation_m``), option ``fixed``;
- ``full_day`` (ADS-B and WAM with ``geometric_height_m``): nothing given, option ``auto`` (it estimates
  ΔT, QNH and the geoid undulation from the geometric heights);
- ``--option radar`` (any preset): the day estimated from the radar geometry jointly with the biases
  (:mod:`estimator.day_from_radar`), only the geoid undulation given.

Printed per term class (the six radar terms over all channels, observable transponder delays, observable
ADS-B time biases): RMS error, RMS error / mean CRLB sigma, RMS of the errors in units of each term's own
bound (:meth:`bench.montecarlo.TermStats.summary`), RMS of normalised errors and the coverage of the 95 % band;
and the estimated atmosphere against the day (z = error / sigma).

    python -m bench.montecarlo_heights --preset paper_day --seeds 20
    python -m bench.montecarlo_heights --preset full_day --seeds 10 --ignore-seeds 3 --json out.json
    python -m bench.montecarlo_heights --preset full --seeds 10 --ignore-seeds 0   # the standard-day baseline
    python -m bench.montecarlo_heights --preset paper_day --option radar --seeds 20 --ignore-seeds 0
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from bench.montecarlo import TermStats, radar_data_bounds
from estimator.types import RADAR_TERMS

Z95 = 1.959963984540054


GIVE = ("day", "geoid", "nothing")
"""What of the simulator's day goes into sensors.json: the atmosphere and the geoid undulation, the geoid
undulation alone (a geoid model is static and known; the weather is not), or nothing."""


def recording_with_day(sim, give: str | bool):
    """The simulated recording, with ``give`` (:data:`GIVE`; True: ``day``) of the simulator's day in
    sensors.json."""
    from estimator.types import Atmosphere

    give = {True: "day", False: "nothing"}.get(give, give)  # type: ignore[call-overload]
    if give == "nothing":
        return sim.recording
    a = sim.truth.atmosphere
    setup = dataclasses.replace(sim.recording.setup, geoid_undulation_m=a.geoid_undulation_m)
    if give == "day":
        setup = dataclasses.replace(
            setup, atmosphere=Atmosphere(qnh_hpa=a.qnh_hpa, temperature_deviation_k=a.temperature_deviation_k)
        )
    return dataclasses.replace(sim.recording, setup=setup)


def collect(report, truth: dict, stats: dict[str, TermStats], own: dict | None = None) -> None:
    """Errors, sigmas and bounds of the report's terms into ``stats``; ``own``: the bound of the data the mode
    uses per term (:func:`bench.montecarlo.radar_data_bounds`), where it is not the report's."""
    own = own or {}
    tv = {(s["sensor"], s["channel"]): s for s in truth["sensors"]}
    for ch in report.sensors:
        if ch.channel not in ("psr", "ssr", "modes"):
            continue
        true = tv[(ch.sensor, ch.channel)]
        for name in RADAR_TERMS:
            term = ch.terms[name]
            stats.setdefault(name, TermStats()).add(
                term.estimate - true[name],
                term.sigma,
                term.crlb_sigma,
                term.observable,
                own.get((ch.sensor, ch.channel, name)),
            )
    tt = {t["target"]: t for t in truth["targets"]}
    for tg in report.targets:
        for name, term in tg.terms.items():
            true = tt.get(tg.target, {}).get(name)
            if true is None or not term.observable or term.reference:
                continue
            key = "transponder_delays" if name.endswith("transponder_delay_m") else name
            stats.setdefault(key, TermStats()).add(
                term.estimate - true, term.sigma, term.crlb_sigma, True, own.get((tg.target, name))
            )


def run(
    preset: str,
    seeds,
    option: str,
    ignore_seeds: int,
    verbose: bool = False,
    out_path: str | None = None,
    give: str | None = None,
    mode: str = "staged",
    own_bounds: bool = False,
):
    """Estimate ``seeds`` of ``preset`` with the ``atmosphere`` option (and ``ignore`` on the first
    ``ignore_seeds``); ``own_bounds``: also the bound of the data staged mode uses for the radar terms (an
    estimate without ADS-B/WAM per seed; its heights are those of ``option`` without the geometric heights,
    which moves a bound by far less than its own sampling error)."""
    import estimator
    from simulator import simulate

    if give is None:
        give = "geoid" if option == "radar" else ("day" if preset.startswith("paper") else "nothing")
    result: dict = {"preset": preset, "option": option, "mode": mode, "given_in_sensors_json": give, "seeds": []}
    stats: dict[str, dict[str, TermStats]] = {option: {}, "ignore": {}}
    atm_z: list[dict] = []
    for k, seed in enumerate(seeds):
        sim = simulate(preset, seed=seed)
        truth = sim.truth.to_dict()
        rec = recording_with_day(sim, give)
        runs = [option] + (["ignore"] if k < ignore_seeds else [])
        for opt in runs:
            t0 = time.perf_counter()
            rep = estimator.estimate(rec, {"atmosphere": opt, "mode": mode})
            dt = time.perf_counter() - t0
            own = radar_data_bounds(rec, {"atmosphere": opt, "mode": mode}) if opt == option and own_bounds else {}
            collect(rep, truth, stats[opt], own)
            if opt == option:
                a = rep.header["atmosphere"]
                day = sim.truth.atmosphere
                row = {"seed": seed, "seconds": dt, "used": a["used"]}
                for name in ("temperature_deviation_k", "qnh_hpa", "geoid_undulation_m"):
                    est, sig = a[name]["estimate"], a[name]["sigma"]
                    true = getattr(day, name)
                    row[name] = {
                        "true": true,
                        "estimate": est,
                        "sigma": sig,
                        "observable": a[name]["observable"],
                        "z": None if not sig else (est - true) / sig,
                    }
                atm_z.append(row)
            if verbose:
                print(f"seed {seed} {opt}: {dt:.1f} s", flush=True)
        result["seeds"] = atm_z
        result["summary"] = {o: {n: s.summary() for n, s in st.items()} for o, st in stats.items() if st}
        if out_path:
            with open(out_path, "w") as f:
                json.dump(result, f, indent=2)
    return result


def format_result(res: dict) -> str:
    lines = [
        f"preset {res['preset']}, mode {res.get('mode', 'staged')}, option {res['option']}, sensors.json gives: {res['given_in_sensors_json']}"
    ]
    for opt, terms in res["summary"].items():
        n = max((s["n"] for s in terms.values()), default=0)
        lines.append(f"atmosphere={opt} ({n} values per radar term)")
        lines.append(
            f"  {'term class':<28}{'n':>5}{'rms err':>11}{'rms/crlb':>9}{'e/crlb':>8}{'e/own':>7}{'rms z':>8}{'cov95':>7}"
        )
        for name, s in terms.items():
            lines.append(
                f"  {name:<28}{s['n']:5d}{s['rms_error']:11.4g}{s['rms_over_crlb']:9.2f}{s['rms_in_crlb']:8.2f}"
                f"{s['rms_in_own_crlb']:7.2f}"
                f"{s['rms_normalised']:8.2f}{100 * s['coverage95']:6.1f}%"
            )
    lines.append("atmosphere (estimate - true) / sigma per seed:")
    for row in res["seeds"]:
        parts = []
        for name in ("temperature_deviation_k", "qnh_hpa", "geoid_undulation_m"):
            v = row[name]
            z = "-" if v["z"] is None else f"{v['z']:+.2f}"
            parts.append(f"{name} {v['estimate']:.2f} (true {v['true']:.2f}, z {z})")
        lines.append(f"  seed {row['seed']} [{row['used']}]: " + "; ".join(parts))
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--preset", default="paper_day", choices=("paper_day", "full_day", "paper", "full"))
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument(
        "--option", default=None, help="atmosphere option (default: fixed for paper_day, auto for full_day)"
    )
    ap.add_argument(
        "--ignore-seeds", type=int, default=None, help="seeds also run with atmosphere=ignore (default all)"
    )
    ap.add_argument("--json", default=None, help="write the statistics here (updated after every seed)")
    ap.add_argument(
        "--give",
        default=None,
        choices=GIVE,
        help="what of the day sensors.json gives (default: geoid for --option radar, day for paper, else nothing)",
    )
    ap.add_argument("--mode", default="staged", choices=("staged", "joint"), help="the estimator's mode option")
    ap.add_argument(
        "--own-bounds", action="store_true", help="staged: also the bound of the radar data alone (e/own column)"
    )
    args = ap.parse_args(argv)
    option = args.option or ("fixed" if args.preset.startswith("paper") else "auto")
    res = run(
        args.preset,
        range(args.first_seed, args.first_seed + args.seeds),
        option,
        args.seeds if args.ignore_seeds is None else args.ignore_seeds,
        verbose=True,
        out_path=args.json,
        give=args.give,
        mode=args.mode,
        own_bounds=args.own_bounds,
    )
    print(format_result(res))


if __name__ == "__main__":
    main()

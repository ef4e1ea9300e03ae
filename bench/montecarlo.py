"""Monte Carlo check of the radar estimator against the simulator's truth.

For each seed: simulate the preset, estimate, and compare every channel term and transponder delay
with its true value. Printed per term: RMS error, mean reported sigma, mean CRLB sigma, the ratio
RMS error / CRLB sigma, the ratio to the bound of the data the mode uses for the term (``rms/own``: in staged
mode with ADS-B or WAM, radar terms other than time biases and transponder delays are estimated from the radar
data alone, the paper's order, so their own bound is that of the radar data; :func:`radar_data_bounds`), the RMS
of normalised errors (≈ 1 when sigmas are honest) and the coverage of the 95% band.

    python -m bench.montecarlo --preset paper --seeds 20
    python -m bench.montecarlo --preset paper --seeds 4 --noise-scale 0.2

At a reduced noise scale the same seed draws the same standard-normal noise, scaled: the normalised errors
(est − true)/σ repeat those of full noise unless a systematic error adds to them. ``python -m bench.systematic``
separates the two parts.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.stats

from estimator.types import RADAR_TERMS

SCALE = {
    "range_bias_m": (1.0, "m"),
    "range_gain": (1e6, "ppm"),
    "azimuth_bias_deg": (1.0, "deg"),
    "eccentricity_sin_deg": (1.0, "deg"),
    "eccentricity_cos_deg": (1.0, "deg"),
    "time_bias_s": (1.0, "s"),
}


@dataclass
class TermStats:
    errors: list = field(default_factory=list)
    sigmas: list = field(default_factory=list)
    crlbs: list = field(default_factory=list)
    observable: list = field(default_factory=list)
    own_crlbs: list = field(default_factory=list)

    def add(
        self, err: float, sigma: float, crlb: float | None, observable: bool, own_crlb: float | None = None
    ) -> None:
        """``crlb``: the report's bound (all the recording's data); ``own_crlb``: the bound of the data the mode
        uses for this term (staged radar terms: the radar data alone), the report's bound where that is all."""
        self.errors.append(err)
        self.sigmas.append(sigma)
        self.crlbs.append(np.nan if crlb is None else crlb)
        self.observable.append(observable)
        own = crlb if own_crlb is None else own_crlb
        self.own_crlbs.append(np.nan if own is None else own)

    def summary(self) -> dict:
        """Per class: ``rms_over_crlb`` = RMS(e) / mean(CRLB) (and of the own bound); ``rms_in_crlb`` = RMS(e_i /
        CRLB_i), the errors in units of each term's own bound (and ``rms_in_own_crlb``). Both are 1 for an
        efficient estimator on a class of equal bounds; on a class whose bounds differ (transponder delays and
        ADS-B latencies of short and long flights, PSR and Mode S range biases) the first exceeds 1 even then,
        by √(mean CRLB²) / mean CRLB, while the second stays 1: it is the efficiency figure of such a class."""
        e = np.asarray(self.errors)
        s = np.asarray(self.sigmas)
        c = np.asarray(self.crlbs)
        own = np.asarray(self.own_crlbs)
        return {
            "n": int(e.size),
            "rms_error": float(np.sqrt(np.mean(e**2))),
            "mean_sigma": float(np.mean(s)),
            "mean_crlb": float(np.nanmean(c)),
            "rms_over_crlb": float(np.sqrt(np.mean(e**2)) / np.nanmean(c)),
            "rms_over_own_crlb": float(np.sqrt(np.mean(e**2)) / np.nanmean(own)),
            "rms_in_crlb": rms_in_units(e, c),
            "rms_in_own_crlb": rms_in_units(e, own),
            "rms_normalised": float(np.sqrt(np.mean((e / s) ** 2))),
            "coverage95": float(np.mean(np.abs(e) <= 1.959963984540054 * s)),
            "observable_fraction": float(np.mean(self.observable)),
        }


def rms_in_units(errors: np.ndarray, bounds: np.ndarray) -> float:
    """RMS of errors (n,) in units of their own bounds (n,), over the terms with a finite positive bound."""
    ok = np.isfinite(bounds) & (bounds > 0)
    return float(np.sqrt(np.mean((errors[ok] / bounds[ok]) ** 2))) if ok.any() else float("nan")


def scaled_noise(preset, noise_scale: float):
    """The preset's scenario (``preset``: a preset name or a :class:`simulator.Scenario`) with every radar
    channel's range/azimuth noise (true and declared) scaled."""
    from dataclasses import replace

    from estimator.types import ChannelNoise
    from simulator import preset as make_preset

    sc = make_preset(preset) if isinstance(preset, str) else preset
    if noise_scale == 1.0:
        return sc

    def scale(ch):
        declared = ch.declared_noise
        return replace(
            ch,
            range_noise_m=ch.range_noise_m * noise_scale,
            azimuth_noise_deg=ch.azimuth_noise_deg * noise_scale,
            prior_noise=ChannelNoise(declared.range_m * noise_scale, declared.azimuth_deg * noise_scale),
        )

    return replace(sc, radars=tuple(replace(r, channels=tuple(scale(ch) for ch in r.channels)) for r in sc.radars))


def estimate_with_nees(recording, options, truth: dict):
    """The report (the one composition, :func:`estimator.pipeline.run`'s steps) and the NEES of the radar
    channel terms: eᵀ P⁺ e over the channel terms the data determine, P the fused covariance of the channel
    terms widened per channel like the reported sigmas, P⁺ its pseudo-inverse (the time-reference convention
    removes one direction: dof = rank of P)."""
    from estimator import pipeline
    from estimator.track_stage import chi2_inflation

    problem = pipeline.prepare(recording, options)
    state = pipeline.initial_state(problem)
    while not state.done:
        state = pipeline.fuse(
            problem, state, [pipeline.track_pass(problem, state, c) for c in pipeline.track_chunks(problem, 1)]
        )
    report = pipeline.finish(problem, state)
    tv = {(s["sensor"], s["channel"]): s for s in truth["sensors"]}
    err = np.concatenate(
        [
            [report.channel(sensor, ch).terms[n].estimate - tv[(sensor, ch)][n] for n in RADAR_TERMS]
            for sensor, ch in problem.channels
        ]
    )
    observable = np.concatenate(
        [[report.channel(sensor, ch).terms[n].observable for n in RADAR_TERMS] for sensor, ch in problem.channels]
    )
    scale = np.repeat(chi2_inflation(state.residual_sums), len(RADAR_TERMS))
    P = state.theta_cov * np.outer(scale, scale)
    keep = np.flatnonzero(observable)
    Pk = P[np.ix_(keep, keep)]
    dof = int(np.linalg.matrix_rank(Pk, tol=1e-9 * np.max(np.abs(np.diag(Pk)))))
    return report, float(err[keep] @ np.linalg.pinv(Pk, rcond=1e-9, hermitian=True) @ err[keep]), dof


def radar_data_bounds(recording, options: dict | None) -> dict[tuple[str, ...], float]:
    """The CRLB of every radar channel term given the radar data alone, where the mode estimates them from the
    radar data alone: staged mode on a recording with ADS-B or WAM (the paper's order, Fig. 1: radar biases
    first, from radar measurements only, then ADS-B and WAM against the corrected radars). Keys
    ``(sensor, channel, term)``; empty where the report's own bound is the one (joint mode, or radar data only).

    Time biases are left out: with ADS-B their reference is GPS time (fleet-mean ADS-B latency 0), which both
    modes take from the ADS-B data, while the radar data alone fix them only relative to each other (mean radar
    time bias 0), a bound of another quantity. They keep the report's bound. So do the transponder delays, which
    the staged ADS-B/WAM stage takes again on all of each aircraft's data."""
    from dataclasses import replace

    import estimator

    staged = (options or {}).get("mode", "staged") == "staged"
    if not staged or (recording.adsb is None and recording.wam is None):
        return {}
    report = estimator.estimate(replace(recording, adsb=None, wam=None), options)
    out: dict[tuple[str, ...], float] = {}
    for ch in report.sensors:
        for name in RADAR_TERMS:
            if name == "time_bias_s":
                continue
            if ch.channel in ("psr", "ssr", "modes") and ch.terms[name].crlb_sigma is not None:
                out[(ch.sensor, ch.channel, name)] = float(ch.terms[name].crlb_sigma)
    return out


def run_montecarlo(
    preset: str = "paper", seeds=range(20), options: dict | None = None, verbose: bool = False, noise_scale: float = 1.0
) -> dict:
    """Statistics per (sensor-channel, term), per term over all channels, and for transponder delays."""
    import estimator
    from simulator import simulate

    scenario = scaled_noise(preset, noise_scale)

    per_channel: dict[tuple[str, str, str], TermStats] = {}
    per_term: dict[str, TermStats] = {}
    delays = TermStats()
    noise_ratio: dict[tuple[str, str], list] = {}
    times = []
    nees: list[tuple[float, int]] = []
    for seed in seeds:
        sim = simulate(scenario, seed=seed)
        truth = sim.truth.to_dict()
        t0 = time.perf_counter()
        report, nees_value, nees_dof = estimate_with_nees(sim.recording, options, truth)
        times.append(time.perf_counter() - t0)
        own = radar_data_bounds(sim.recording, options)
        nees.append((nees_value, nees_dof))
        tv = {(s["sensor"], s["channel"]): s for s in truth["sensors"]}
        for ch in report.sensors:
            if ch.channel not in ("psr", "ssr", "modes"):
                continue
            true = tv[(ch.sensor, ch.channel)]
            noise_ratio.setdefault((ch.sensor, ch.channel), []).append(
                (ch.noise["range_m"] / true["noise"]["range_m"], ch.noise["azimuth_deg"] / true["noise"]["azimuth_deg"])
            )
            for name in RADAR_TERMS:
                term = ch.terms[name]
                err = term.estimate - true[name]
                own_crlb = own.get((ch.sensor, ch.channel, name))
                per_channel.setdefault((ch.sensor, ch.channel, name), TermStats()).add(
                    err, term.sigma, term.crlb_sigma, term.observable, own_crlb
                )
                per_term.setdefault(name, TermStats()).add(err, term.sigma, term.crlb_sigma, term.observable, own_crlb)
        tt = {t["target"]: t for t in truth["targets"]}
        for tg in report.targets:
            for name, term in tg.terms.items():
                if not name.endswith("transponder_delay_m") or not term.observable:
                    continue
                true = tt[tg.target].get(name)
                if true is None:
                    continue
                delays.add(
                    term.estimate - true, term.sigma, term.crlb_sigma, term.observable, own.get((tg.target, name))
                )
        if verbose:
            print(f"seed {seed}: {times[-1]:.2f} s", flush=True)
    total, dof = sum(v for v, _ in nees), sum(d for _, d in nees)
    nees_block = {
        "mean": total / max(len(nees), 1),
        "dof_per_seed": dof / max(len(nees), 1),
        "interval95": [
            float(scipy.stats.chi2.ppf(0.025, dof)) / max(len(nees), 1),
            float(scipy.stats.chi2.ppf(0.975, dof)) / max(len(nees), 1),
        ],
    }
    return {
        "preset": preset,
        "noise_scale": noise_scale,
        "seeds": len(times),
        "nees": nees_block,
        "median_estimate_s": float(np.median(times)),
        "per_channel": {f"{s}-{c}:{n}": v.summary() for (s, c, n), v in per_channel.items()},
        "per_term": {n: v.summary() for n, v in per_term.items()},
        "transponder_delays": delays.summary() if delays.errors else None,
        "noise_ratio": {f"{s}-{c}": np.mean(v, axis=0).tolist() for (s, c), v in noise_ratio.items()},
    }


def format_summary(result: dict) -> str:
    lines = [
        f"preset {result['preset']} (noise x{result.get('noise_scale', 1.0)}), {result['seeds']} seeds, "
        f"median estimate time "
        f"{result['median_estimate_s']:.2f} s",
        f"{'term':<34}{'rms err':>11}{'mean σ':>11}{'crlb σ':>11}{'rms/crlb':>9}{'rms/own':>8}{'e/crlb':>7}"
        f"{'e/own':>6}{'rms z':>7}{'cov95':>7}",
    ]
    for key, s in result["per_channel"].items():
        lines.append(
            f"{key:<34}{s['rms_error']:11.4g}{s['mean_sigma']:11.4g}{s['mean_crlb']:11.4g}"
            f"{s['rms_over_crlb']:9.2f}{s['rms_over_own_crlb']:8.2f}{s['rms_in_crlb']:7.2f}{s['rms_in_own_crlb']:6.2f}"
            f"{s['rms_normalised']:7.2f}{s['coverage95']:7.2f}"
        )
    lines.append("all channels per term:")
    for key, s in result["per_term"].items():
        lines.append(
            f"{key:<34}{s['rms_error']:11.4g}{s['mean_sigma']:11.4g}{s['mean_crlb']:11.4g}"
            f"{s['rms_over_crlb']:9.2f}{s['rms_over_own_crlb']:8.2f}{s['rms_in_crlb']:7.2f}{s['rms_in_own_crlb']:6.2f}"
            f"{s['rms_normalised']:7.2f}{s['coverage95']:7.2f}"
        )
    nb = result.get("nees")
    if nb:
        lines.append(
            f"NEES of the channel terms: mean {nb['mean']:.1f} per seed (dof {nb['dof_per_seed']:.1f}); "
            f"95% interval of the mean [{nb['interval95'][0]:.1f}, {nb['interval95'][1]:.1f}]"
        )
    d = result.get("transponder_delays")
    if d:
        lines.append(
            f"{'transponder delays (observable)':<34}{d['rms_error']:11.4g}{d['mean_sigma']:11.4g}"
            f"{d['mean_crlb']:11.4g}{d['rms_over_crlb']:9.2f}{d['rms_over_own_crlb']:8.2f}{d['rms_in_crlb']:7.2f}"
            f"{d['rms_in_own_crlb']:6.2f}{d['rms_normalised']:7.2f}{d['coverage95']:7.2f}"
        )
    if result.get("noise_ratio"):
        lines.append(
            "estimated / true noise (mean over seeds): "
            + ", ".join(f"{k} {r:.3f}/{a:.3f}" for k, (r, a) in result["noise_ratio"].items())
        )
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--options", default=None, help="estimation options as JSON")
    ap.add_argument("--noise-scale", type=float, default=1.0, help="scale every radar channel's noise")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the statistics here")
    args = ap.parse_args(argv)
    result = run_montecarlo(
        args.preset,
        range(args.first_seed, args.first_seed + args.seeds),
        json.loads(args.options) if args.options else None,
        verbose=True,
        noise_scale=args.noise_scale,
    )
    print(format_summary(result))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()

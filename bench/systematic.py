"""Systematic error left in the radar estimates: the part of each term's error that does not shrink with the noise.

For one seed the simulator draws the same standard-normal noise ε whatever the noise scale s (plot noise
s·σ·ε; trajectories, detections, transponder delays and Mode C do not depend on s), and the estimator is
linear in the noise to first order, so the error of channel term i at scale s is::

    e_i(s) = s · a_i + b_i

with a_i the effect of this seed's noise draw at full noise and b_i the systematic error (model errors:
kinematics, heights, time stamping — whatever does not scale with the noise). Two runs of the same seed, at
s = 1 and at s_low, separate them::

    b_i = (e_i(s_low) − s_low · e_i(1)) / (1 − s_low),        β_i = b_i / σ_i(s_low)

β is the systematic part in units of the term's reported sigma at low noise: "no systematic error left"
means |β| well below 1 for every term. b also collects whatever else differs between the two runs (a segment
cut or rejected at one noise level and not at the other, an association decision), so it bounds the model
error from above. It also holds every random error that does not scale with the plot noise: for the range
bias and gain of secondary channels the transponder delays (the same draw at every scale; their fleet mean
is a floor of those sigmas, estimation note 3), so there β ≈ 1 is expected and is not a model error. The
time biases, azimuth terms and eccentricities have no such floor.

Why not "no |z| beyond 3 at low noise": z_i(s_low) = (s_low a_i + b_i) / σ_i(s_low) ≈ z_i(1) + β_i, since
σ_i scales with s. With β small, the z of a term at one fifth of the noise is the z of the same seed at full
noise — one normal draw; among n honest terms P(max |z| > 3) = 1 − 0.9973ⁿ: 14 % for 56 terms (8 seeds of
the paper scenario's 7 channels), 31 % for 140 (20 seeds).

    python -m bench.systematic --preset paper --seeds 8 --noise-scale 0.2
    python -m bench.systematic --preset paper_day --seeds 6 --options '{"atmosphere": "radar"}' --give geoid
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass

import numpy as np

from estimator.types import RADAR_TERMS

Z95 = 1.959963984540054


@dataclass(frozen=True)
class TermErrors:
    """Errors and sigmas of the radar channel terms, shapes (n_seeds, n_channels, n_terms) (terms in
    :data:`estimator.types.RADAR_TERMS` order), at full noise (``*_full``) and at ``noise_scale``."""

    seeds: tuple[int, ...]
    channels: tuple[str, ...]  # "R1-psr", ...
    noise_scale: float
    error_full: np.ndarray
    sigma_full: np.ndarray
    error_low: np.ndarray
    sigma_low: np.ndarray

    @property
    def systematic(self) -> np.ndarray:
        """b = (e(s) − s e(1)) / (1 − s), same units as the terms."""
        s = self.noise_scale
        return (self.error_low - s * self.error_full) / (1.0 - s)

    @property
    def beta(self) -> np.ndarray:
        """Systematic part in units of the low-noise sigma, b / σ(s)."""
        return self.systematic / self.sigma_low

    @property
    def z_low(self) -> np.ndarray:
        return self.error_low / self.sigma_low

    @property
    def z_full(self) -> np.ndarray:
        return self.error_full / self.sigma_full


def channel_term_errors(preset, seed: int, noise_scale: float, options: dict | None = None, give: str = "nothing"):
    """(channels, errors (C, 6), sigmas (C, 6)) of the radar channel terms for one seed at ``noise_scale``
    (:func:`bench.montecarlo.scaled_noise`: true and declared range/azimuth noise scaled); ``preset`` is a
    preset name or a :class:`simulator.Scenario`; ``give``: what of the simulator's day sensors.json gives
    (:data:`bench.montecarlo_heights.GIVE`)."""
    import estimator
    from bench.montecarlo import scaled_noise
    from bench.montecarlo_heights import recording_with_day
    from simulator import simulate

    sim = simulate(scaled_noise(preset, noise_scale), seed=seed)
    report = estimator.estimate(recording_with_day(sim, give), options)
    truth = {(s["sensor"], s["channel"]): s for s in sim.truth.to_dict()["sensors"]}
    names, err, sig = [], [], []
    for ch in report.sensors:
        if ch.channel not in ("psr", "ssr", "modes"):
            continue
        true = truth[(ch.sensor, ch.channel)]
        names.append(f"{ch.sensor}-{ch.channel}")
        err.append([ch.terms[n].estimate - true[n] for n in RADAR_TERMS])
        sig.append([ch.terms[n].sigma for n in RADAR_TERMS])
    return tuple(names), np.array(err), np.array(sig)


def split_errors(
    preset="paper",
    seeds=range(8),
    noise_scale: float = 0.2,
    options: dict | None = None,
    verbose: bool = False,
    give: str = "nothing",
) -> TermErrors:
    """Run every seed at full noise and at ``noise_scale`` (module docstring)."""
    if not 0.0 < noise_scale < 1.0:
        raise ValueError("noise_scale must be in (0, 1)")
    seeds = tuple(int(s) for s in seeds)
    runs: dict[float, list] = {1.0: [], noise_scale: []}
    channels: tuple[str, ...] = ()
    for seed in seeds:
        for s in runs:
            names, err, sig = channel_term_errors(preset, seed, s, options, give)
            if channels and names != channels:
                raise RuntimeError(f"seed {seed}: channels {names} differ from {channels}")
            channels = names
            runs[s].append((err, sig))
        if verbose:
            print(f"seed {seed} done", flush=True)
    full, low = runs[1.0], runs[noise_scale]
    return TermErrors(
        seeds,
        channels,
        noise_scale,
        np.array([e for e, _ in full]),
        np.array([s for _, s in full]),
        np.array([e for e, _ in low]),
        np.array([s for _, s in low]),
    )


def summary(t: TermErrors) -> dict:
    """Per term class and per (channel, term): max and RMS of |β|, max |z| and RMS z at both noise levels,
    95 % band coverage at low noise."""

    def stats(sl) -> dict:
        beta, zl, zf = t.beta[sl], t.z_low[sl], t.z_full[sl]
        return {
            "n": int(beta.size),
            "max_abs_beta": float(np.max(np.abs(beta))),
            "rms_beta": float(np.sqrt(np.mean(beta**2))),
            "max_abs_z_low": float(np.max(np.abs(zl))),
            "rms_z_low": float(np.sqrt(np.mean(zl**2))),
            "coverage95_low": float(np.mean(np.abs(zl) <= Z95)),
            "max_abs_z_full": float(np.max(np.abs(zf))),
            "rms_z_full": float(np.sqrt(np.mean(zf**2))),
        }

    return {
        "seeds": list(t.seeds),
        "noise_scale": t.noise_scale,
        "per_term": {n: stats((slice(None), slice(None), k)) for k, n in enumerate(RADAR_TERMS)},
        "per_channel": {
            f"{c}:{n}": stats((slice(None), i, k)) for i, c in enumerate(t.channels) for k, n in enumerate(RADAR_TERMS)
        },
    }


def format_summary(s: dict) -> str:
    lines = [
        f"seeds {s['seeds']}, full noise and x{s['noise_scale']}: β = systematic error / σ(low noise)",
        f"{'term':<34}{'max|β|':>8}{'rms β':>8}{'max|z| low':>11}{'rms z low':>10}{'cov95 low':>10}"
        f"{'max|z| x1':>10}{'rms z x1':>9}",
    ]
    for block in ("per_channel", "per_term"):
        if block == "per_term":
            lines.append("all channels per term:")
        for key, v in s[block].items():
            lines.append(
                f"{key:<34}{v['max_abs_beta']:8.2f}{v['rms_beta']:8.2f}{v['max_abs_z_low']:11.2f}"
                f"{v['rms_z_low']:10.2f}{v['coverage95_low']:10.2f}{v['max_abs_z_full']:10.2f}{v['rms_z_full']:9.2f}"
            )
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--noise-scale", type=float, default=0.2)
    ap.add_argument("--options", default=None, help="estimation options as JSON")
    ap.add_argument("--json", default=None, help="also write the statistics here")
    ap.add_argument(
        "--give", default="nothing", choices=("day", "geoid", "nothing"), help="what of the day sensors.json gives"
    )
    args = ap.parse_args(argv)
    t = split_errors(
        args.preset,
        range(args.first_seed, args.first_seed + args.seeds),
        args.noise_scale,
        json.loads(args.options) if args.options else None,
        verbose=True,
        give=args.give,
    )
    s = summary(t)
    print(format_summary(s))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(s, f, indent=2)


if __name__ == "__main__":
    main()

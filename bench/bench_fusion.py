"""The fusion steps (the sensor and target stages, :mod:`estimator.sensor_fusion`) on a day of traffic: wall time
and peak memory, this checkout against an earlier commit, side by side in one run; then the same steps on a
week-sized problem, which only this checkout is run on.

``python -m bench.bench_fusion --baseline COMMIT [--flights 2000] [--hours 24] [--seed 1] [--runs 3]
[--copies 7]`` builds the labelled day of :mod:`bench.bench_report_day`, runs the one composition of the stages
(:func:`estimator.prepare`, :func:`estimator.track_pass`, :func:`estimator.fuse`) to its last radar pass and its
last ADS-B/WAM pass, and keeps what those two fuses take (the problem without its recording, the states, the
track parts). Each checkout then runs, in a fresh process of its own (baseline, this, baseline, this, ...
``--runs`` times each), ``fuse_radar`` on the radar pass and ``fuse_adsb_wam_staged`` with the joint bound on
the ADS-B/WAM pass, and prints each step's wall time and its peak of traced allocations (numpy and scipy
arrays, through ``tracemalloc``), then the medians, their ratios, and the worst difference between the two
checkouts' estimates and sigmas in units of sigma.

``--copies K`` (0 skips it) then repeats the day's aircraft K times (each copy its own transponder delays and
ADS-B time bias; the shared sensor terms the same), as the fusion of K such days would see them, and runs both
fuses on that in this checkout, printing the dense P × P array the former solve formed for comparison.

The kept steps are written with ``pickle`` to a temporary directory this bench makes and deletes, and read
back only by this bench's own child processes on the same machine.
"""

from __future__ import annotations

import argparse
import os
import pickle
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def capture(flights: int, hours: float, seed: int) -> dict:
    """The inputs of the day's last radar fuse and last ADS-B/WAM fuse (staged mode)."""
    import estimator
    from bench.bench_report_day import day_recording
    from estimator.sensor_fusion import time_columns

    problem = estimator.prepare(day_recording(flights, hours, seed)[0])
    state = estimator.initial_state(problem)
    chunks = estimator.track_chunks(problem, 4)
    radar = adsb = None
    while not state.done:
        parts = [estimator.track_pass(problem, state, c) for c in chunks]
        if state.phase == "adsb_wam":
            x = state.x.copy()
            x[time_columns(problem)] += state.time_shift_s  # the staged fuse works in the radar frame
            adsb = (x, parts, state.theta_cov, state.radar_sigma)
        else:
            radar = (state.x, parts)
        state = estimator.fuse(problem, state, parts)
    lean = replace(problem, recording=None, association=None, atmosphere=None)
    return {"problem": lean, "radar": radar, "adsb": adsb}


def run_steps(steps: dict) -> dict:
    """Time and traced peak of each fuse, and its estimate and sigmas."""
    from estimator.sensor_fusion import fuse_adsb_wam_staged, fuse_radar

    problem = steps["problem"]
    out: dict = {}
    for name, call in (
        ("radar", lambda: fuse_radar(problem, *steps["radar"])),
        ("adsb_wam", lambda: fuse_adsb_wam_staged(problem, *steps["adsb"], joint_bound=True)),
    ):
        tracemalloc.start()
        t0 = time.perf_counter()
        result = call()
        out[f"{name}_s"] = time.perf_counter() - t0
        out[f"{name}_peak_gb"] = tracemalloc.get_traced_memory()[1] / 1e9
        tracemalloc.stop()
        out[f"{name}_x"], out[f"{name}_sigma"] = result.x, result.sigma
        if result.crlb is not None:
            out[f"{name}_crlb"] = result.crlb
    return out


def _probe(steps_file: Path, out_file: Path) -> None:
    with steps_file.open("rb") as f:
        steps = pickle.load(f)
    out = run_steps(steps)
    out["maxrss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    np.savez(out_file, **out)


def replicate(steps: dict, copies: int) -> dict:
    """The day's fuse inputs with its aircraft repeated ``copies`` times: every block's own terms (delays, ADS-B
    time bias) moved to the copy's aircraft, the shared terms (channels, cells, WAM sensors) kept."""
    problem = steps["problem"]
    idx = problem.index
    T = idx.n_tracks
    new = replace(idx, n_tracks=copies * T, n_adsb=copies * idx.n_adsb)
    nt = 6 * idx.n_channels

    def move(p: np.ndarray, k: int) -> np.ndarray:
        p = np.asarray(p, dtype=np.int64)
        q = p.copy()
        d = (p >= nt) & (p < idx.radar_size)
        q[d] = p[d] + 2 * k * T
        a = (p >= idx.radar_size) & (p < idx.radar_size + idx.n_adsb)
        q[a] = new.radar_size + (p[a] - idx.radar_size) + k * T
        rest = p >= idx.radar_size + idx.n_adsb
        q[rest] = p[rest] - (idx.radar_size + idx.n_adsb) + new.radar_size + new.n_adsb
        return q

    def vector(v: np.ndarray) -> np.ndarray:
        out = np.zeros(new.size)
        for k in range(copies):
            out[move(np.arange(idx.size), k)] = v
        return out

    def parts(ps):
        out = []
        for k in range(copies):
            for part in ps:
                blocks = [replace(b, index=move(b.index, k), track=b.track + k * T) for b in part.blocks]
                out.append(replace(part, blocks=blocks))
        return out

    x_r, parts_r = steps["radar"]
    x_a, parts_a, theta_cov, radar_sigma = steps["adsb"]
    return {
        "problem": replace(problem, index=new),
        "radar": (vector(x_r), parts(parts_r)),
        "adsb": (vector(x_a), parts(parts_a), theta_cov, vector(radar_sigma)),
    }


def _worst_in_sigma(a: dict, b: dict) -> float:
    worst = 0.0
    for name in ("radar", "adsb_wam"):
        s = b[f"{name}_sigma"]
        worst = max(worst, float(np.max(np.abs(a[f"{name}_x"] - b[f"{name}_x"]) / s)))
        worst = max(worst, float(np.max(np.abs(a[f"{name}_sigma"] - s) / s)))
        if f"{name}_crlb" in a and f"{name}_crlb" in b:
            worst = max(worst, float(np.max(np.abs(a[f"{name}_crlb"] - b[f"{name}_crlb"]) / b[f"{name}_crlb"])))
    return worst


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", help="commit to compare against (checked out in a worktree)")
    parser.add_argument("--flights", type=int, default=2000)
    parser.add_argument("--hours", type=float, default=24.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--copies", type=int, default=7)
    parser.add_argument("--probe", nargs=2, metavar=("STEPS", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.probe:
        _probe(Path(args.probe[0]), Path(args.probe[1]))
        return
    if not args.baseline:
        parser.error("--baseline is required")
    with tempfile.TemporaryDirectory(prefix="atcbias_fusion_") as tmp:
        work = Path(tmp)
        t0 = time.perf_counter()
        steps = capture(args.flights, args.hours, args.seed)
        idx = steps["problem"].index
        print(
            f"day: {args.flights} flights, P = {idx.size} parameters ({idx}); passes run in {time.perf_counter() - t0:.0f} s"
        )
        steps_file = work / "steps.pkl"
        with steps_file.open("wb") as f:
            pickle.dump(steps, f, protocol=pickle.HIGHEST_PROTOCOL)
        base = work / "baseline"
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(base), args.baseline], cwd=ROOT, check=True, capture_output=True
        )
        try:
            results: dict[str, list[dict]] = {"baseline": [], "this": []}
            for run in range(args.runs):
                for name, checkout in (("baseline", base), ("this", ROOT)):
                    out = work / f"{name}{run}.npz"
                    env = {**os.environ, "PYTHONPATH": str(checkout)}
                    subprocess.run(
                        [sys.executable, str(Path(__file__).resolve()), "--probe", str(steps_file), str(out)],
                        cwd=checkout,
                        env=env,
                        check=True,
                    )
                    r = dict(np.load(out))
                    results[name].append(r)
                    print(
                        f"{name:8s} run {run}: radar fuse {float(r['radar_s']):6.2f} s, peak {float(r['radar_peak_gb']):.3f} GB; "
                        f"ADS-B/WAM fuse {float(r['adsb_wam_s']):6.2f} s, peak {float(r['adsb_wam_peak_gb']):.3f} GB; "
                        f"process max RSS {float(r['maxrss_gb']):.2f} GB",
                        flush=True,
                    )
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT, check=False)
        print("\nmedians            baseline     this    ratio")
        for key, unit in (
            ("radar_s", "s"),
            ("radar_peak_gb", "GB"),
            ("adsb_wam_s", "s"),
            ("adsb_wam_peak_gb", "GB"),
            ("maxrss_gb", "GB"),
        ):
            b = statistics.median(float(r[key]) for r in results["baseline"])
            t = statistics.median(float(r[key]) for r in results["this"])
            print(f"{key:18s} {b:8.3f} {unit:2s} {t:8.3f} {unit:2s}  ×{t / b:.3f}")
        print(
            f"worst difference of an estimate or sigma: {_worst_in_sigma(results['this'][0], results['baseline'][0]):.2e} σ"
        )
        if args.copies:
            big = replicate(steps, args.copies)
            del steps
            P = big["problem"].index.size
            r = run_steps(big)
            print(
                f"\n{args.copies} copies of the day's aircraft (P = {P}; a dense P × P array is {P * P * 8 / 1e9:.1f} GB): "
                f"radar fuse {r['radar_s']:.2f} s, peak {r['radar_peak_gb']:.3f} GB; "
                f"ADS-B/WAM fuse {r['adsb_wam_s']:.2f} s, peak {r['adsb_wam_peak_gb']:.3f} GB"
            )


if __name__ == "__main__":
    main()

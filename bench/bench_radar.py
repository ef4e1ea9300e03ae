"""Speed of the radar pipeline, measured side by side in one run.

Prints plots per second of
- the whole radar pipeline (``estimator.estimate``: preparation, segmentation, all passes, report);
- the track-bias stage alone (one information-form pass over every aircraft, at the converged state);
- the paper's coupled Kalman filter and the dense stacked Kalman filter on the same plots of a few aircraft
  (same linearised model), and the ratios of the information-form stage against them.
Medians over repeats; the machine is shared and noisy, so ratios matter more than absolute figures.

    python -m bench.bench_radar [--preset paper] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

N_TERMS = 6


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv=None) -> dict:
    import estimator
    from estimator import pipeline as pl
    from estimator.filters import TrackMeasurements, run_coupled_filter, run_dense_filter
    from estimator.sensor_fusion import PRIOR_SIGMA
    from estimator.track_stage import plot_model, track_pass
    from simulator import simulate

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--kf-tracks", type=int, default=4, help="aircraft run through the Kalman filters")
    args = ap.parse_args(argv)

    sim = simulate(args.preset, seed=args.seed)
    rec = sim.recording
    n_in = len(rec.radar)
    estimator.estimate(rec)  # warm-up: numba compilation, pyproj caches
    t_whole = _median_time(lambda: estimator.estimate(rec), max(1, args.repeats // 2))

    problem = pl.prepare(rec)
    state = pl.initial_state(problem)
    while not state.done:
        state = pl.fuse(problem, state, [pl.track_pass(problem, state, c) for c in pl.track_chunks(problem, 1)])
    all_tracks = np.arange(problem.index.n_tracks)
    n_used = problem.n_plots
    t_track = _median_time(
        lambda: track_pass(
            problem, state.x, state.noise, state.segment_velocity, all_tracks, segment_position=state.segment_position
        ),
        args.repeats,
    )

    # the same aircraft through the information form and through both Kalman filters
    plots_per_track = np.diff(problem.track_start)
    chosen = np.argsort(plots_per_track)[::-1][: args.kf_tracks]
    sel = np.concatenate([np.arange(problem.track_start[j], problem.track_start[j + 1]) for j in chosen])
    t_info_sub = _median_time(
        lambda: track_pass(
            problem, state.x, state.noise, state.segment_velocity, chosen, segment_position=state.segment_position
        ),
        args.repeats,
    )
    inputs = []
    for j in chosen:
        s = np.arange(problem.track_start[j], problem.track_start[j + 1])
        z, R, H, t, _ = plot_model(problem, state.x, state.noise, state.segment_velocity, s, state.segment_position)
        seg_ids, seg_local = np.unique(problem.segment[s], return_inverse=True)
        order = np.lexsort((t, seg_local))  # the filters take plots in corrected-time order
        z, R, H, t, seg_local, s = z[order], R[order], H[order], t[order], seg_local[order], s[order]
        tm = TrackMeasurements(
            t=t,
            z=z,
            R=R,
            key=problem.channel[s].astype(object),
            H_b=H,
            sizes=np.full(s.size, N_TERMS),
            segment=seg_local,
            segment_velocity=state.segment_velocity[seg_ids],
        )
        priors = {int(c): np.diag(PRIOR_SIGMA**2) for c in np.unique(problem.channel[s])}
        inputs.append((tm, priors))
    kf_repeats = max(1, args.repeats // 2)
    t_coupled = _median_time(lambda: [run_coupled_filter(tm, None, 500.0, 50.0, p) for tm, p in inputs], kf_repeats)
    t_dense = _median_time(lambda: [run_dense_filter(tm, None, 500.0, 50.0, p) for tm, p in inputs], kf_repeats)

    n_sub = sel.size
    out = {
        "plots_in_recording": n_in,
        "plots_used": n_used,
        "whole_pipeline_plots_per_s": n_in / t_whole,
        "whole_pipeline_s": t_whole,
        "track_stage_plots_per_s": n_used / t_track,
        "track_stage_s": t_track,
        "subset_plots": int(n_sub),
        "subset_information_plots_per_s": n_sub / t_info_sub,
        "subset_coupled_kf_plots_per_s": n_sub / t_coupled,
        "subset_dense_kf_plots_per_s": n_sub / t_dense,
    }
    print(
        f"radar pipeline, preset {args.preset} seed {args.seed}: {n_in} plots ({n_used} in segments), "
        f"medians of {args.repeats}"
    )
    print(f"  whole pipeline (estimate)          {t_whole:8.3f} s   {out['whole_pipeline_plots_per_s']:12,.0f} plots/s")
    print(f"  track-bias stage, one pass         {t_track:8.3f} s   {out['track_stage_plots_per_s']:12,.0f} plots/s")
    print(f"  same {len(chosen)} aircraft ({n_sub} plots):")
    print(
        f"    information form (track stage)   {t_info_sub:8.3f} s   {out['subset_information_plots_per_s']:12,.0f} plots/s"
    )
    print(
        f"    coupled Kalman filter (paper)    {t_coupled:8.3f} s   {out['subset_coupled_kf_plots_per_s']:12,.0f} plots/s"
        f"   information form ×{t_coupled / t_info_sub:,.0f} faster"
    )
    print(
        f"    dense stacked Kalman filter      {t_dense:8.3f} s   {out['subset_dense_kf_plots_per_s']:12,.0f} plots/s"
        f"   information form ×{t_dense / t_info_sub:,.0f} faster"
    )
    return out


if __name__ == "__main__":
    main()

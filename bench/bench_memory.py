"""Peak memory and wall time of the one-process estimate (``atcbias estimate``) on a day of traffic, this checkout
against an earlier commit, side by side in one run.

``python -m bench.bench_memory --baseline COMMIT [--flights 2000] [--hours 24] [--seed 1] [--runs 1]
[--unlabelled]`` builds the day of :mod:`bench.bench_report_day` (the ``full`` scenario repeated to ``--flights``
flights over ``--hours``; ``--unlabelled``: without track labels, so that the estimate associates it), writes it as Parquet, checks ``COMMIT`` out into a temporary ``git worktree`` and runs ``python -m cli.main
estimate DAY --out report.json`` from each checkout in turn (baseline, this, baseline, this, ... ``--runs`` times
each, after one warm-up of each on a small recording, which also fills the compiled-kernel cache of the new
worktree). Each run's wall time and peak resident memory (the child's ``ru_maxrss``) are printed, then the
medians, their ratios, the worst relative difference between the two reports' numbers (timings left out) and
the worst difference of a bias term in its sigma.
Then (``--worker-chunks N``, default 4; 0 skips it) one worker's track pass on the same day, chunk 0 of N, in one
batch as before and in batches (:func:`worker_pass`).

The copies of the day repeat the same noise: the numbers say nothing of accuracy, only of size and speed.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _estimate(checkout: Path, recording_dir: Path, out: Path) -> tuple[float, float]:
    """``(wall seconds, peak RSS in GB)`` of ``python -m cli.main estimate`` run from ``checkout``."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "cli.main", "estimate", str(recording_dir), "--out", str(out)],
        cwd=checkout,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    assert proc.stderr is not None
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"estimate from {checkout} failed ({proc.returncode}):\n{err.decode()[-2000:]}")
    return wall, usage.ru_maxrss / 1e6  # kB -> GB


def report_numbers(value, path=""):
    """Every number of a report's JSON, keyed by its path (timings left out: they are wall-clock)."""
    if isinstance(value, dict):
        for k, v in value.items():
            if "timing" not in k and "seconds" not in k:
                yield from report_numbers(v, f"{path}/{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from report_numbers(v, f"{path}/{i}")
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        yield path, float(value)


def worst_difference(a_path: Path, b_path: Path) -> tuple[float, int, int]:
    """(worst relative difference, numbers that differ, numbers) between two reports."""
    a = dict(report_numbers(json.loads(a_path.read_text())))
    b = dict(report_numbers(json.loads(b_path.read_text())))
    keys = a.keys() & b.keys()
    differ = [k for k in keys if a[k] != b[k] and not (np.isnan(a[k]) and np.isnan(b[k]))]
    worst = max((abs(a[k] - b[k]) / max(abs(b[k]), 1e-300) for k in differ), default=0.0)
    if a.keys() != b.keys():
        worst = float("inf")
    return worst, len(differ), len(keys)


def worst_sigma_difference(a_path: Path, b_path: Path) -> tuple[float, str]:
    """``(worst |a − b| / σ_b, where)`` over the bias terms of two reports (every ``estimate`` with a
    ``sigma`` of ``sensors``, ``targets`` and ``cells``, matched by path)."""

    def terms(report: dict) -> dict[str, tuple[float, float]]:
        out = {}
        for block in ("sensors", "targets", "cells"):
            for path, value in _with_sigma(report.get(block) or [], f"/{block}"):
                out[path] = value
        return out

    a, b = terms(json.loads(a_path.read_text())), terms(json.loads(b_path.read_text()))
    worst, where = 0.0, ""
    for key in a.keys() & b.keys():
        (ea, _), (eb, sb) = a[key], b[key]
        if sb > 0 and abs(ea - eb) / sb > worst:
            worst, where = abs(ea - eb) / sb, key
    return worst, where


def _with_sigma(value, path):
    if isinstance(value, dict):
        if isinstance(value.get("estimate"), (int, float)) and isinstance(value.get("sigma"), (int, float)):
            yield path, (float(value["estimate"]), float(value["sigma"]))
        for k, v in value.items():
            yield from _with_sigma(v, f"{path}/{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            key = v.get("sensor", "") + "/" + v.get("channel", "") if isinstance(v, dict) and "sensor" in v else i
            yield from _with_sigma(v, f"{path}/{key}")


def worker_pass(recording, chunks: int) -> None:
    """Working memory (tracemalloc peak) and time of one worker's track pass on this day: chunk 0 of ``chunks``
    (the service's ``ATCBIAS_CHUNKS``), radar and ADS-B/WAM phase, in one batch (as before) and in batches of
    :data:`estimator.track_stage.TRACK_PASS_ROWS` rows, side by side in this process."""
    import tracemalloc
    from dataclasses import replace as replace_state

    from estimator import track_stage
    from estimator.pipeline import initial_state, prepare, track_chunks, track_pass

    t0 = time.perf_counter()
    problem = prepare(recording, None)
    state = initial_state(problem)
    chunk = track_chunks(problem, chunks)[0]
    budget = track_stage.TRACK_PASS_ROWS
    reports = int(np.isin(problem.adsb_wam.track, chunk).sum()) if problem.adsb_wam is not None else 0
    plots = int(np.diff(problem.track_start)[chunk].sum())
    print(
        f"worker track pass: chunk 0 of {chunks} ({chunk.size} aircraft, {plots:,} plots, {reports:,} ADS-B/WAM "
        f"reports; problem prepared in {time.perf_counter() - t0:.0f} s)"
    )
    track_pass(problem, state, chunk[:2])  # compiled kernels loaded
    try:
        for phase in ("radar", "adsb_wam"):
            at = replace_state(state, phase=phase)
            for label, rows in (("one batch (before)", 10**12), (f"batches of {budget:,} rows", budget)):
                track_stage.TRACK_PASS_ROWS = rows
                t = time.perf_counter()
                track_pass(problem, at, chunk)
                wall = time.perf_counter() - t
                tracemalloc.start()
                track_pass(problem, at, chunk)
                peak = tracemalloc.get_traced_memory()[1]
                tracemalloc.stop()
                print(f"  {phase:<9} {label:<26} {wall:6.1f} s   working memory {peak / 1e9:5.2f} GB", flush=True)
    finally:
        track_stage.TRACK_PASS_ROWS = budget


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", required=True, help="commit to compare against (checked out in a worktree)")
    parser.add_argument("--flights", type=int, default=2000)
    parser.add_argument("--hours", type=float, default=24.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--unlabelled", action="store_true", help="the day without track labels (associated first)")
    parser.add_argument(
        "--worker-chunks", type=int, default=4, help="also measure a worker's track pass (chunk 0 of N); 0: not"
    )
    args = parser.parse_args(argv)

    import simulator
    from bench.bench_report_day import write_day
    from recording import write_recording

    commit = subprocess.run(
        ["git", "rev-parse", "--short", args.baseline], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="bench-memory-") as tmp_name:
        tmp = Path(tmp_name)
        day = tmp / "day"
        rec, summary = write_day(day, args.flights, args.hours, args.seed, unlabelled=args.unlabelled)
        small = tmp / "small"
        small_rec = simulator.simulate("small_full", args.seed).recording
        write_recording(small_rec, small, "parquet")
        del small_rec
        if not args.worker_chunks:
            del rec
        print(summary)
        base = tmp / "baseline"
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(base), commit], cwd=ROOT, check=True, capture_output=True
        )
        try:
            checkouts = {f"baseline {commit}": base, "this checkout": ROOT}
            for checkout in checkouts.values():  # warm-up: imports, compiled-kernel cache
                _estimate(checkout, small, tmp / "warm.json")
            results: dict[str, list[tuple[float, float]]] = {name: [] for name in checkouts}
            for k in range(args.runs):
                for i, (name, checkout) in enumerate(checkouts.items()):
                    wall, peak = _estimate(checkout, day, tmp / f"report-{i}.json")
                    results[name].append((wall, peak))
                    print(f"  run {k + 1} {name:<20} wall {wall:7.1f} s   peak RSS {peak:5.2f} GB", flush=True)
            print(f"medians of {args.runs} run(s) each, alternating (a shared 2-core machine):")
            medians = {}
            for name, values in results.items():
                wall = statistics.median(v[0] for v in values)
                peak = statistics.median(v[1] for v in values)
                medians[name] = (wall, peak)
                print(f"  {name:<20} wall {wall:7.1f} s   peak RSS {peak:5.2f} GB")
            (w0, p0), (w1, p1) = medians.values()
            print(f"  this / baseline: wall {w1 / w0:.2f}, peak RSS {p1 / p0:.2f}")
            worst, differ, total = worst_difference(tmp / "report-1.json", tmp / "report-0.json")
            print(f"reports: {differ} of {total} numbers differ; worst relative difference {worst:.1e}")
            sigmas, where = worst_sigma_difference(tmp / "report-1.json", tmp / "report-0.json")
            print(f"bias terms: worst difference {sigmas:.2g} sigma ({where or 'none'})")
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT, capture_output=True)
        if args.worker_chunks:
            worker_pass(rec, args.worker_chunks)


if __name__ == "__main__":
    main()

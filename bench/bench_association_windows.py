"""Whole against windowed association of a day, side by side: ``python -m bench.bench_association_windows
[--flights 2000] [--hours 24] [--seed 1] [--window-s 7200] [--overlap-s 900]``.

The day is :func:`bench.bench_report_day.day_recording` (copies of the ``full`` scenario, ``--flights`` flights over
``--hours``) with every ``track`` blanked, as an unlabelled upload. Each association runs in a fresh subprocess
(``--child whole`` with ``window_s`` larger than the day, ``--child windowed`` with the given windows), which
builds the day, associates a small slice first (compiled kernels loaded), then associates the day and writes
its tracks. Printed per run: association wall time, the child's peak RSS before the association (the day
itself) and at the end (``ru_maxrss``), aircraft; then the rows whose aircraft differs between the two
(:func:`estimator.pipeline._assignment_changes`) and each run's purity/completeness against the copies' true
labels (:func:`bench.bench_association._scores`).

``--load replicate`` takes :func:`bench.bench_association.replicate`'s copies instead (the simulator's own
unlabelled recording, copied). In both, each copy flies its own ICAO addresses
(:func:`bench.bench_report_day.copy_addresses`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TABLES = ("radar", "adsb", "wam")


def unlabelled_day(flights: int, hours: float, seed: int, load: str = "day"):
    """``(recording without labels, true labels per table)`` of :func:`bench.bench_report_day.day_recording`
    (``load="day"``) or of :func:`bench.bench_association.replicate` (``"replicate"``)."""
    if load == "replicate":
        from bench.bench_association import replicate

        rec, truth, _ = replicate("full", seed, flights, hours)
        return rec, truth
    from bench.bench_report_day import day_recording

    rec, _, _ = day_recording(flights, hours, seed)
    truth = {t: getattr(rec, t).track for t in TABLES if getattr(rec, t) is not None}
    blank = {t: getattr(rec, t).replace(track=np.full(len(getattr(rec, t)), "", dtype="<U1")) for t in truth}
    return dataclasses.replace(rec, **blank), truth


def child(args: argparse.Namespace) -> None:
    from estimator.association import AssociationOptions, associate, association_windows
    from estimator.types import Recording

    rec, _ = unlabelled_day(args.flights, args.hours, args.seed, args.load)
    if args.child == "whole":
        options = AssociationOptions(window_s=1e9, window_overlap_s=args.overlap_s)
    else:
        options = AssociationOptions(window_s=args.window_s, window_overlap_s=args.overlap_s)
    assert rec.radar is not None
    associate(Recording(setup=rec.setup, radar=rec.radar.take(np.arange(2000))))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    t0 = time.perf_counter()
    res = associate(rec, options)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    np.savez(args.out, **{t: getattr(res.recording, t).track for t in TABLES if getattr(res.recording, t) is not None})
    stats = {
        "wall_s": wall,
        "peak_before_gb": before,
        "peak_gb": peak,
        "aircraft": res.report.aircraft,
        "windows": len(association_windows(rec, options)),
        "rows": sum(rec.table_counts().values()),
        "timings": res.report.timings,
    }
    Path(args.out).with_suffix(".json").write_text(json.dumps(stats))


def run_child(mode: str, args: argparse.Namespace, out: Path) -> dict:
    """Run one association in a fresh interpreter; its stats plus the ``ru_maxrss`` that ``wait4`` reports."""
    cmd = [sys.executable, "-m", "bench.bench_association_windows", "--child", mode, "--out", str(out)]
    cmd += ["--flights", str(args.flights), "--hours", str(args.hours), "--seed", str(args.seed)]
    cmd += ["--window-s", str(args.window_s), "--overlap-s", str(args.overlap_s), "--load", args.load]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE)
    assert proc.stderr is not None
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{mode} failed:\n{err.decode()[-3000:]}")
    stats = json.loads(out.with_suffix(".json").read_text())
    stats["process_s"] = time.perf_counter() - t0
    stats["wait4_peak_gb"] = usage.ru_maxrss / 1e6
    return stats


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=2000)
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--window-s", type=float, default=7200.0)
    ap.add_argument("--overlap-s", type=float, default=900.0)
    ap.add_argument(
        "--load",
        choices=("day", "replicate"),
        default="day",
        help="day: bench_report_day's day, its labels blanked; replicate: bench_association's copies",
    )
    ap.add_argument("--child", choices=("whole", "windowed"), default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(args)
        return
    from bench.bench_association import _scores
    from estimator.pipeline import _assignment_changes

    with tempfile.TemporaryDirectory() as tmp:
        stats, tracks = {}, {}
        for mode in ("whole", "windowed"):
            out = Path(tmp) / f"{mode}.npz"
            stats[mode] = run_child(mode, args, out)
            with np.load(out, allow_pickle=False) as f:
                tracks[mode] = {k: f[k] for k in f.files}
            s = stats[mode]
            print(
                f"{mode:8} {s['windows']:3d} window(s): association {s['wall_s']:6.1f} s, peak RSS {s['peak_gb']:.2f} GB "
                f"(the day alone {s['peak_before_gb']:.2f} GB; wait4 {s['wait4_peak_gb']:.2f} GB), "
                f"{s['aircraft']} aircraft",
                flush=True,
            )
            print("  steps (s): " + ", ".join(f"{k} {v:.1f}" for k, v in s["timings"].items()), flush=True)
    rows = stats["whole"]["rows"]
    changed = sum(_assignment_changes(tracks["whole"][t], tracks["windowed"][t]) for t in tracks["whole"])
    print(
        f"{args.flights} flights over {args.hours:g} h, {rows:,} rows: rows whose aircraft differs {changed:,} "
        f"({100 * changed / rows:.3f} %)"
    )
    rec, truth = unlabelled_day(args.flights, args.hours, args.seed, args.load)
    for mode in ("whole", "windowed"):
        labelled = dataclasses.replace(rec, **{t: getattr(rec, t).replace(track=tracks[mode][t]) for t in tracks[mode]})
        sc = _scores(SimpleNamespace(recording=labelled), truth)
        print(
            f"  {mode:8} "
            + "  ".join(f"{k} purity {100 * p:.3f}% completeness {100 * c:.3f}%" for k, (p, c) in sc.items())
        )


if __name__ == "__main__":
    main()

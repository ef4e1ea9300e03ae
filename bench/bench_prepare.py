"""The preparation of the problem (:func:`estimator.problem.prepare`) on a day of traffic in chunks of whole
aircraft against all aircraft at once, side by side.

``python -m bench.bench_prepare [--flights 2000] [--days 1] [--seed 1] [--runs 3] [--chunks 0,500000]
[--baseline COMMIT]`` stores
the labelled day of :func:`bench.bench_report_day.write_day` (copies of the ``full`` scenario over
``days × 24`` h) as the upload parser stores it, then runs, in a fresh child process per run and alternated
(after one warm-up of each), the read of the stored tables (:func:`recording.read_stored`) and
``prepare(recording, plots_per_chunk=N)`` for each ``N`` of ``--chunks`` (0: every aircraft in one chunk, the
preparation as it was before it ran per chunk) and, with ``--baseline``, ``prepare(recording)`` of ``COMMIT``
checked out in a temporary ``git worktree`` (this file run as a script there, on that checkout's packages).

Printed per run and as medians: the read's and the preparation's seconds in the child, its wall time and peak
resident memory (``ru_maxrss``), and a digest of every array of the problem: every chunk size must give the
same problem, to the bit.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

ONE_CHUNK = 1 << 62
"""``plots_per_chunk`` of every aircraft in one chunk (``--chunks 0``)."""


def problem_digest(problem) -> str:
    """A digest of every array and number of ``problem`` (dtypes and shapes included), its recording, options
    and solution objects left out."""
    import numpy as np

    h = hashlib.sha256()

    def add(value) -> None:
        if isinstance(value, np.ndarray):
            h.update(f"{value.dtype}{value.shape}".encode())
            h.update(np.ascontiguousarray(value).tobytes())
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            for f in dataclasses.fields(value):
                if f.name not in ("recording", "options", "plane", "geometries", "atmosphere", "association"):
                    h.update(f.name.encode())
                    add(getattr(value, f.name))
        elif isinstance(value, dict):
            for k in sorted(value):
                h.update(str(k).encode())
                add(value[k])
        elif isinstance(value, (tuple, list)):
            for x in value:
                add(x)
        else:
            h.update(repr(value).encode())

    add(problem)
    return h.hexdigest()[:16]


def child(stored: Path, plots_per_chunk: int) -> None:
    """Read the recording stored in ``stored`` and prepare it; prints the seconds and the problem's digest."""
    import estimator
    import recording
    from estimator.problem import prepare

    setup = recording.load_sensors(stored / "sensors.json")
    parts = [
        (p["kind"], stored / "tables" / p["file"]) for p in recording.read_manifest(stored / "tables/manifest.json")
    ]
    t0 = time.perf_counter()
    rec = recording.read_stored(setup, parts)
    t1 = time.perf_counter()
    if plots_per_chunk < 0:  # a baseline checkout's own prepare
        problem = prepare(rec, estimator.EstimationOptions())
    else:
        problem = prepare(rec, estimator.EstimationOptions(), plots_per_chunk=plots_per_chunk or ONE_CHUNK)
    t2 = time.perf_counter()
    print(
        json.dumps(
            {
                "read_s": t1 - t0,
                "prepare_s": t2 - t1,
                "plots": problem.n_plots,
                "digest": problem_digest(problem),
                "rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
            }
        ),
        flush=True,
    )


def _store(directory: Path, flights: int, days: int, seed: int) -> str:
    """Write and ingest the labelled recording of ``days`` days; its summary line."""
    import shutil

    import recording
    from bench.bench_report_day import write_day

    files = directory / "files"
    _, summary = write_day(files, flights * days, 24.0 * days, seed)
    sensors = files / "sensors.json"
    if days > 1:
        recording.write_sensors_json(dataclasses.replace(recording.load_sensors(sensors), days=days), sensors)
    measured = sorted(p for p in files.iterdir() if p.name != "sensors.json")
    recording.ingest_recording(sensors, measured, directory / "tables")
    shutil.copy(sensors, directory / "sensors.json")
    shutil.rmtree(files)
    return summary


def _label(n: int) -> str:
    return "baseline" if n < 0 else "all" if n == 0 else str(n)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--flights", type=int, default=2000, help="flights per day")
    parser.add_argument("--days", type=int, default=1)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--chunks", default="0,500000", help="plots per chunk, comma-separated (0: one chunk)")
    parser.add_argument("--baseline", default=None, help="also run prepare of this commit")
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--stored", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child is not None:
        child(args.stored, args.child)
        return
    from bench.bench_ingest import Launcher
    from bench.bench_window_task import child_result

    sizes = ([-1] if args.baseline else []) + [int(c) for c in args.chunks.split(",") if c]
    launcher = Launcher()  # before anything big is in this process
    try:
        with tempfile.TemporaryDirectory(prefix="bench-prepare-") as tmp_name:
            tmp = Path(tmp_name)
            if args.baseline:
                base = tmp / "baseline"
                subprocess.run(["git", "worktree", "add", "--detach", str(base), args.baseline], cwd=ROOT, check=True)
            print(_store(tmp / "stored", args.flights, args.days, args.seed), flush=True)
            results: dict[int, list[dict]] = {n: [] for n in sizes}
            for run in range(args.runs + 1):
                for n in sizes:
                    child_args = ["--child", str(n), "--stored", str(tmp / "stored")]
                    what = "the baseline's prepare" if n < 0 else f"prepare, chunks of {n}"
                    checkout = base if n < 0 else None
                    r = child_result(launcher, "bench.bench_prepare", child_args, tmp, what, checkout=checkout)
                    if run:  # the first of each: a warm-up (compiled kernels loaded from the cache)
                        results[n].append(r)
                        print(
                            f"  chunk {_label(n):>8} run {run}: read {r['read_s']:6.2f} s, prepare {r['prepare_s']:6.2f} s,"
                            f" wall {r['wall_s']:6.2f} s, peak {r['peak_gb']:.2f} GB, {r['plots']:,} plots,"
                            f" problem {r['digest']}",
                            flush=True,
                        )
            fields = ("read_s", "prepare_s", "wall_s", "peak_gb")
            med = {n: {f: statistics.median(r[f] for r in rs) for f in fields} for n, rs in results.items()}
            first = sizes[0]
            print(f"  medians of {args.runs}: " + "  ".join(f"{_label(n):>14}" for n in sizes))
            for f, unit in (("read_s", "s"), ("prepare_s", "s"), ("wall_s", "s"), ("peak_gb", "GB")):
                cells = [
                    f"{med[n][f]:8.2f} {unit:2s}" + (f" x{med[n][f] / med[first][f]:.2f}" if n != first else "      ")
                    for n in sizes
                ]
                print(f"  {f:10s} " + "  ".join(cells))
            digests = {r["digest"] for rs in results.values() for r in rs}
            print(
                f"  the same problem for every chunk size: {'yes' if len(digests) == 1 else 'NO: ' + ', '.join(digests)}"
            )
            if len(digests) != 1:
                raise SystemExit(1)
    finally:
        launcher.close()
        if args.baseline:
            subprocess.run(["git", "worktree", "remove", "--force", str(tmp / "baseline")], cwd=ROOT, check=False)


if __name__ == "__main__":
    if str(Path.cwd()) not in sys.path:  # run as a script from a baseline checkout: its packages
        sys.path.insert(0, str(Path.cwd()))
    main()

"""One association window's task, its recording read whole against only its window's rows, side by side.

``python -m bench.bench_window_task [--flights 2000] [--days 1,3] [--seed 1] [--runs 3] [--window K]``
builds, per entry of ``--days``, ``days × flights`` flights over ``days × 24`` h (:func:`bench.bench_report_day.
write_day`: copies of the ``full`` scenario, unlabelled, each table in time order; beyond one day without the
``date`` of ``sensors.json``, which bounds the stamps to its day ± 2 days), stores them as the upload
parser does (:func:`recording.ingest_recording`: Parquet parts, a row group per 250,000 rows) and makes the
job's plan once (:func:`estimator.preparation.plan_of`, written as a :mod:`worker.artifacts` archive, as the
worker stores it). Then a fresh child process runs window ``K`` (default: the middle one) of the first
association round as a task does, ``--runs`` times each way, alternated, after one warm-up of each:

* ``whole``: the recording read whole (:func:`recording.read_stored`), then
  :func:`estimator.preparation.associate_part` (what a window task did before it read only its rows; what it
  still does for a recording stored without its tables);
* ``window``: only the window's rows (:func:`recording.read_stored_window`), then
  :func:`estimator.preparation.associate_rows` (what :func:`worker.preparation.associate_window` does).

Printed per run and as medians: the read's and the association's seconds, the child's peak resident memory
(``ru_maxrss``, the children started by :class:`bench.bench_ingest.Launcher` before anything big is in this
process) and the rows it read; both ways must give the same labels (a digest of every array).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _digest(labels) -> str:
    h = hashlib.sha256(np.ascontiguousarray(labels.aircraft_label).tobytes())
    for name in ("rows", "aircraft", "status", "core", "channel"):
        for table, a in sorted(getattr(labels, name).items()):
            h.update(f"{name}:{table}".encode())
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def child(way: str, stored: Path, k: int) -> None:
    """Window ``k`` of the stored recording in ``stored`` (``tables/``, ``plan.npz``), read ``way``."""
    import estimator
    import recording
    from estimator.preparation import Plan, associate_part, associate_rows
    from worker import artifacts

    setup = recording.load_sensors(stored / "sensors.json")
    parts = [
        (p["kind"], stored / "tables" / p["file"]) for p in recording.read_manifest(stored / "tables/manifest.json")
    ]
    plan = artifacts.load_file(stored / "plan.npz", Plan)
    options = estimator.EstimationOptions.from_dict(json.loads((stored / "options.json").read_text()))
    window = plan.windows[k]
    t0 = time.perf_counter()
    if way == "whole":
        rec = recording.read_stored(setup, parts)
        rows = sum(rec.table_counts().values())
        t1 = time.perf_counter()
        labels = associate_part(rec, options, plan.atmosphere, window)
    else:
        part, index = recording.read_stored_window(setup, parts, window.lo, window.hi, nonfinite=window.index == 0)
        rows = sum(len(i) for i in index.values())
        t1 = time.perf_counter()
        labels = associate_rows(part, index, options, plan.atmosphere, window)
    t2 = time.perf_counter()
    print(
        json.dumps(
            {
                "read_s": t1 - t0,
                "associate_s": t2 - t1,
                "rows_read": rows,
                "digest": _digest(labels),
                "rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
            }
        )
    )


def _store(directory: Path, flights: int, days: int, seed: int) -> tuple[str, int]:
    """Write, ingest and plan a recording of ``days`` days; ``(summary line, windows)``."""
    import shutil

    import estimator
    import recording
    from bench.bench_report_day import write_day
    from estimator.preparation import plan_of
    from worker import artifacts

    files = directory / "files"
    _, summary = write_day(files, flights * days, 24.0 * days, seed, unlabelled=True)
    sensors = files / "sensors.json"
    if days > 1:  # a date in sensors.json bounds the stamps to its day +- 2 days; tables need none
        recording.write_sensors_json(dataclasses.replace(recording.load_sensors(sensors), date=None), sensors)
    measured = sorted(p for p in files.iterdir() if p.name != "sensors.json")
    recording.ingest_recording(sensors, measured, directory / "tables")
    shutil.copy(sensors, directory / "sensors.json")
    options = estimator.EstimationOptions()
    (directory / "options.json").write_text(json.dumps(options.to_dict()))
    rec = recording.read_stored(
        recording.load_sensors(sensors),
        [
            (p["kind"], directory / "tables" / p["file"])
            for p in recording.read_manifest(directory / "tables/manifest.json")
        ],
    )
    plan = plan_of(rec, options)
    artifacts.dump_file(plan, directory / "plan.npz")
    shutil.rmtree(files)
    size = sum(p.stat().st_size for p in (directory / "tables").iterdir()) / 1e6
    return f"{summary}; stored {size:.0f} MB", len(plan.windows)


def child_result(launcher, module: str, args: list[str], tmp: Path, what: str, *, checkout: Path | None = None) -> dict:
    """Run ``python -m module args`` from this checkout in a fresh process (``launcher``, files in ``tmp``):
    the last JSON line it printed, with its ``wall_s`` and peak resident memory ``peak_gb``. ``checkout``:
    this checkout's file of ``module`` run as a script from that other checkout instead, on its packages (a
    baseline commit's)."""
    where = checkout or ROOT
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(where)
    command = ["-m", module] if checkout is None else [str(ROOT.joinpath(*module.split(".")).with_suffix(".py"))]
    (tmp / "empty").write_text("")
    done = launcher.run(
        [sys.executable, *command, *args], where, env, tmp / "empty", tmp / "child.out", tmp / "child.err"
    )
    lines = [x for x in (tmp / "child.out").read_text().splitlines() if x.startswith("{")]
    if done["rc"] != 0 or not lines:
        raise SystemExit(f"the {what} child failed ({done['rc']}):\n{(tmp / 'child.err').read_text()[-2000:]}")
    return {**json.loads(lines[-1]), "wall_s": done["wall"], "peak_gb": done["maxrss_kb"] / 1e6}


def _run(launcher, way: str, stored: Path, k: int, tmp: Path) -> dict:
    args = ["--child", way, "--stored", str(stored), "--window", str(k)]
    return child_result(launcher, "bench.bench_window_task", args, tmp, way)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--flights", type=int, default=2000, help="flights per day")
    parser.add_argument("--days", default="1,3")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--window", type=int, default=None, help="the window's index (default: the middle one)")
    parser.add_argument("--child", choices=("whole", "window"), help=argparse.SUPPRESS)
    parser.add_argument("--stored", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(args.child, args.stored, args.window)
        return
    from bench.bench_ingest import Launcher

    launcher = Launcher()  # before anything big is in this process
    try:
        for days in [int(d) for d in args.days.split(",") if d]:
            with tempfile.TemporaryDirectory(prefix="bench-window-") as tmp_name:
                tmp = Path(tmp_name)
                summary, n = _store(tmp / "stored", args.flights, days, args.seed)
                k = n // 2 if args.window is None else args.window
                print(f"\n{days} day(s): {summary}; {n} windows, window {k}", flush=True)
                results: dict[str, list[dict]] = {"whole": [], "window": []}
                for run in range(args.runs + 1):
                    for way in ("whole", "window"):
                        r = _run(launcher, way, tmp / "stored", k, tmp)
                        if run:  # the first of each: a warm-up (compiled kernels loaded from the cache)
                            results[way].append(r)
                            print(
                                f"  {way:6s} run {run}: read {r['read_s']:6.2f} s, associate {r['associate_s']:6.2f} s,"
                                f" wall {r['wall_s']:6.2f} s, peak {r['peak_gb']:.2f} GB, {r['rows_read']:,} rows,"
                                f" labels {r['digest']}",
                                flush=True,
                            )
                digests = {r["digest"] for rs in results.values() for r in rs}
                med = {
                    w: {f: statistics.median(r[f] for r in rs) for f in ("read_s", "associate_s", "wall_s", "peak_gb")}
                    for w, rs in results.items()
                }
                print(f"  medians of {args.runs}:        whole    window   ratio")
                for f, unit in (("read_s", "s"), ("associate_s", "s"), ("wall_s", "s"), ("peak_gb", "GB")):
                    a, b = med["whole"][f], med["window"][f]
                    print(f"  {f:12s} {a:8.2f} {unit:2s} {b:8.2f} {unit:2s}  x{b / a:.2f}")
                print(f"  the same labels both ways: {'yes' if len(digests) == 1 else 'NO: ' + ', '.join(digests)}")
                if len(digests) != 1:
                    raise SystemExit(1)
    finally:
        launcher.close()


if __name__ == "__main__":
    main()

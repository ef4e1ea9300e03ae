"""The preparation's plan and first-round serial step, the recording read whole against only the columns they
need, side by side.

``python -m bench.bench_serial_steps [--flights 2000] [--days 1] [--seed 1] [--runs 3]`` stores, per entry of
``--days``, the unlabelled recording of :func:`bench.bench_window_task._store` (copies of the ``full`` scenario
over ``days × 24`` h, as the upload parser stores it), associates every window of the first round once (their
labels written as :mod:`worker.artifacts` archives, as the window tasks store them), then runs each step in a
fresh child process ``--runs`` times each way, alternated, after one warm-up of each:

* ``plan`` (the job's first step, :func:`worker.preparation.plan_for`): ``whole`` reads every column
  (:func:`recording.read_stored`) then :func:`estimator.preparation.plan_of`, as before; ``columns`` reads only
  :data:`estimator.preparation.PLAN_COLUMNS`;
* ``round1`` (the first round's serial step, :func:`worker.preparation.prepare_round`): ``whole`` reads every
  column then :func:`estimator.preparation.first_round`, as before; ``columns`` reads only
  :data:`estimator.preparation.FIRST_ROUND_COLUMNS` and then the first estimate's plots whole
  (:func:`recording.read_stored_rows`, the ``radar_rows`` of ``first_round``).

Printed per run and as medians: the step's seconds in the child (read included), its wall time and peak
resident memory (``ru_maxrss``); both ways must give the same plan and the same first-estimate offsets.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import tempfile
import time
from pathlib import Path

STEPS = ("plan", "round1")
WAYS = ("whole", "columns")


def _stored_parts(stored: Path):
    import recording

    setup = recording.load_sensors(stored / "sensors.json")
    manifest = recording.read_manifest(stored / "tables/manifest.json")
    return setup, [(p["kind"], stored / "tables" / p["file"]) for p in manifest]


def child(step: str, way: str, stored: Path) -> None:
    """One ``step`` on the recording stored in ``stored``, read ``way``; prints its seconds and a digest."""
    import numpy as np

    import estimator
    import recording
    from estimator.association.windows import WindowLabels
    from estimator.preparation import FIRST_ROUND_COLUMNS, PLAN_COLUMNS, Plan, first_round, plan_of
    from worker import artifacts

    setup, parts = _stored_parts(stored)
    options = estimator.EstimationOptions()
    columns = None if way == "whole" else PLAN_COLUMNS if step == "plan" else FIRST_ROUND_COLUMNS
    if step == "round1":
        plan = artifacts.load_file(stored / "plan.npz", Plan)
        labels = [artifacts.load_file(stored / f"window-{w.index:04d}.npz", WindowLabels) for w in plan.windows]
    t0 = time.perf_counter()
    rec = recording.read_stored(setup, parts, columns=columns)
    if step == "plan":
        made = plan_of(rec, options)
        text = json.dumps([[w.index, w.lo, w.hi] for w in made.windows]) + made.atmosphere.used
        text += np.asarray(made.atmosphere.values).tobytes().hex()
    else:

        def radar_rows(rows):
            return recording.read_stored_rows(setup, parts, {"radar": rows}).radar

        first = first_round(rec, options, plan.atmosphere, labels, radar_rows=None if way == "whole" else radar_rows)
        assert first.offsets is not None
        text = first.offsets.to_json()
    seconds = time.perf_counter() - t0
    print(json.dumps({"step_s": seconds, "digest": hashlib.sha256(text.encode()).hexdigest()[:16]}), flush=True)


def _prepare(stored: Path) -> None:
    """The first round's window labels, stored beside the recording and its plan."""
    import estimator
    import recording
    from estimator.preparation import Plan, associate_rows
    from worker import artifacts

    setup, parts = _stored_parts(stored)
    options = estimator.EstimationOptions()
    plan = artifacts.load_file(stored / "plan.npz", Plan)
    for w in plan.windows:
        part, rows = recording.read_stored_window(setup, parts, w.lo, w.hi, nonfinite=w.index == 0)
        labels = associate_rows(part, rows, options, plan.atmosphere, w)
        artifacts.dump_file(labels, stored / f"window-{w.index:04d}.npz")


def _run(launcher, step: str, way: str, stored: Path, tmp: Path) -> dict:
    from bench.bench_window_task import child_result

    args = ["--child", f"{step}:{way}", "--stored", str(stored)]
    return child_result(launcher, "bench.bench_serial_steps", args, tmp, f"{step} {way}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--flights", type=int, default=2000, help="flights per day")
    parser.add_argument("--days", default="1")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--stored", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        step, way = args.child.split(":")
        child(step, way, args.stored)
        return
    from bench.bench_ingest import Launcher
    from bench.bench_window_task import _store

    launcher = Launcher()  # before anything big is in this process
    failed = False
    try:
        for days in [int(d) for d in args.days.split(",") if d]:
            with tempfile.TemporaryDirectory(prefix="bench-serial-") as tmp_name:
                tmp = Path(tmp_name)
                summary, n = _store(tmp / "stored", args.flights, days, args.seed)
                _prepare(tmp / "stored")
                print(f"\n{days} day(s): {summary}; {n} windows", flush=True)
                for step in STEPS:
                    results: dict[str, list[dict]] = {w: [] for w in WAYS}
                    for run in range(args.runs + 1):
                        for way in WAYS:
                            r = _run(launcher, step, way, tmp / "stored", tmp)
                            if run:  # the first of each: a warm-up (compiled kernels loaded from the cache)
                                results[way].append(r)
                                print(
                                    f"  {step:6s} {way:7s} run {run}: step {r['step_s']:6.2f} s, wall {r['wall_s']:6.2f}"
                                    f" s, peak {r['peak_gb']:.2f} GB, result {r['digest']}",
                                    flush=True,
                                )
                    med = {
                        w: {f: statistics.median(r[f] for r in rs) for f in ("step_s", "wall_s", "peak_gb")}
                        for w, rs in results.items()
                    }
                    print(f"  {step}, medians of {args.runs}:   whole   columns   ratio")
                    for f, unit in (("step_s", "s"), ("wall_s", "s"), ("peak_gb", "GB")):
                        a, b = med["whole"][f], med["columns"][f]
                        print(f"  {f:12s} {a:8.2f} {unit:2s} {b:8.2f} {unit:2s}  x{b / a:.2f}")
                    digests = {r["digest"] for rs in results.values() for r in rs}
                    print(f"  the same result both ways: {'yes' if len(digests) == 1 else 'NO: ' + ', '.join(digests)}")
                    failed |= len(digests) != 1
    finally:
        launcher.close()
    if failed:
        raise SystemExit(1)


if __name__ == "__main__":
    main()

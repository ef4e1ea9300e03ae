"""The preparation's plan and its rounds' serial steps, the recording read whole against only the columns they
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
  (:func:`recording.read_stored_rows`, the ``radar_rows`` of ``first_round``);
* ``round2`` (the second round's serial step, which makes the problem): ``whole`` reads every column, stitches
  both rounds' windows on it and makes the problem (:func:`estimator.preparation.problem_of`) with the first
  round's labels and the second round's windows still held, as before; ``columns`` stitches both rounds on
  :data:`estimator.preparation.STITCH_COLUMNS` alone, lets the windows' labels and the first round's go, then
  reads the recording whole and puts the labels on it (:func:`estimator.preparation.with_tracks`).

Printed per run and as medians: the step's seconds in the child (read included), its wall time and peak
resident memory (``ru_maxrss``); both ways must give the same plan, the same first-estimate offsets and the
same problem (every array, :func:`bench.bench_prepare.problem_digest`, and the labels of every row).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import tempfile
import time
from pathlib import Path

STEPS = ("plan", "round1", "round2")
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
    if step == "round2":
        t0 = time.perf_counter()
        text = _round2(stored, way)
        seconds = time.perf_counter() - t0
        print(json.dumps({"step_s": seconds, "digest": hashlib.sha256(text.encode()).hexdigest()[:16]}), flush=True)
        return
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


def _round2(stored: Path, way: str) -> str:
    """The second round's serial step on the stored recording, ``way`` (module docstring); the problem's digest
    and the labels' (the text hashed)."""
    import estimator
    import recording
    from bench.bench_prepare import problem_digest
    from estimator import preparation
    from estimator.association.windows import WindowLabels
    from worker import artifacts

    setup, parts = _stored_parts(stored)
    options = estimator.EstimationOptions()
    plan = artifacts.load_file(stored / "plan.npz", preparation.Plan)
    offsets = preparation.Offsets.from_json((stored / "offsets.json").read_text())

    def windows(round_: int) -> list:
        name = "window" if round_ == 1 else "window2"
        return [artifacts.load_file(stored / f"{name}-{w.index:04d}.npz", WindowLabels) for w in plan.windows]

    def rounds(rec) -> tuple:
        """Both rounds stitched on ``rec``: the labels, and the first round's labels and the second's windows."""
        first_parts = windows(1)
        stitched = preparation.stitched(rec, options, first_parts)
        first = preparation.Labels(stitched.recording, stitched.report, offsets)
        del stitched, first_parts
        second = windows(2)
        return preparation.second_round(rec, options, first, second), (first, second)

    if way == "whole":  # as the step was: the whole recording, the windows' and the first round's labels held
        labels, held = rounds(recording.read_stored(setup, parts))
        problem = preparation.problem_of(labels, options, plan.atmosphere)
        del held
    else:
        labels, held = rounds(recording.read_stored(setup, parts, columns=preparation.STITCH_COLUMNS))
        del held
        labels = preparation.with_tracks(labels, recording.read_stored(setup, parts))
        problem = preparation.problem_of(labels, options, plan.atmosphere)
    h = hashlib.sha256(problem_digest(problem).encode())
    for t in ("radar", "adsb", "wam"):
        h.update(getattr(labels.recording, t).track.tobytes())
    return h.hexdigest()


def _prepare(stored: Path) -> None:
    """Both rounds' window labels and the first estimate's offsets, stored beside the recording and its plan."""
    import estimator
    import recording
    from estimator.association.windows import WindowLabels
    from estimator.preparation import Plan, associate_rows, first_round
    from worker import artifacts

    setup, parts = _stored_parts(stored)
    options = estimator.EstimationOptions()
    plan = artifacts.load_file(stored / "plan.npz", Plan)
    for w in plan.windows:
        part, rows = recording.read_stored_window(setup, parts, w.lo, w.hi, nonfinite=w.index == 0)
        labels = associate_rows(part, rows, options, plan.atmosphere, w)
        artifacts.dump_file(labels, stored / f"window-{w.index:04d}.npz")
    windows = [artifacts.load_file(stored / f"window-{w.index:04d}.npz", WindowLabels) for w in plan.windows]
    offsets = first_round(recording.read_stored(setup, parts), options, plan.atmosphere, windows).offsets
    (stored / "offsets.json").write_text(offsets.to_json())
    del windows
    for w in plan.windows:
        part, rows = recording.read_stored_window(setup, parts, w.lo, w.hi, nonfinite=w.index == 0)
        labels = associate_rows(part, rows, options, plan.atmosphere, w, offsets)
        artifacts.dump_file(labels, stored / f"window2-{w.index:04d}.npz")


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

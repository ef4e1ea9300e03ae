"""The concluding step of an estimation on a day of traffic, part by part: what a worker's ``finish`` does after
the last pass (the radar − ADS-B comparison, the report, the HTML report's figure data, the corrected columns,
writing each corrected table as Parquet and storing it), with each part's time and peak memory.

``python -m bench.bench_conclude [--flights 2000] [--hours 24] [--seed 1] [--cache DIR] [--baseline REV]
[--repeat N]`` builds the day of :mod:`bench.bench_report_day` (the ``full`` scenario repeated to ``--flights``
flights over ``--hours``), prepares it and runs the passes (minutes on a day of 2,000 flights: ``--cache`` keeps
the prepared problem and the final state as worker artifacts and reuses them), then measures the concluding step
in a fresh process per run. With ``--baseline REV`` the same measurement runs on the estimator, recording and
worker code of commit ``REV`` (a temporary ``git worktree``) too, the runs alternating (baseline, this tree,
baseline, ...), and the table puts the medians side by side with the ratio; the corrected columns, the report and
the figure data of both are compared (largest difference).

Peak memory of a part: the process's resident high-water mark (``VmHWM``) reset before the part
(``/proc/self/clear_refs``), so each figure is that part's own peak over what the process held before it; the
process peak is the largest resident size of the measurement process during the parts (with the day loaded).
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
from pathlib import Path

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]
PARTS = (
    "adsb_comparison",
    "report",
    "figures",
    "correct",
    "write radar",
    "write adsb",
    "write wam",
    "store",
)


def _hwm_reset() -> None:
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def _status_mb(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _hwm_mb() -> float:
    return _status_mb("VmHWM")


def prepared_day(flights: int, hours: float, seed: int, cache: Path) -> tuple[Path, Path]:
    """The day's prepared problem and final state as artifact files in ``cache`` (made when missing)."""
    problem_file, state_file = cache / "problem.npz", cache / "state.npz"
    if problem_file.exists() and state_file.exists():
        return problem_file, state_file
    import estimator
    from bench.bench_report_day import day_recording
    from worker import artifacts

    rec, copies, span = day_recording(flights, hours, seed)
    print(f"day: {copies} copies of full seed {seed}, {span / 3600:.1f} h, {rec.table_counts()}", flush=True)
    t = time.perf_counter()
    problem = estimator.prepare(rec, None)
    state = estimator.initial_state(problem)
    while not state.done:
        parts = [estimator.track_pass(problem, state, c) for c in estimator.track_chunks(problem, 1)]
        state = estimator.fuse(problem, state, parts)
    print(f"prepared and estimated in {time.perf_counter() - t:.0f} s", flush=True)
    cache.mkdir(parents=True, exist_ok=True)
    artifacts.dump_file(problem, problem_file)
    artifacts.dump_file(state, state_file)
    return problem_file, state_file


def measure(source: Path, cache: Path, out: Path) -> None:
    """One run, in this process, on the code under ``source``: every part's seconds and peak MB into ``out``
    (JSON), the corrected columns beside it (``.npz``) and the report and figure data (``.report.json``)."""
    sys.path.insert(0, str(source))
    import numpy as np

    from atcbias.storage import LocalStorage
    from estimator.adsb_reference import adsb_comparison
    from estimator.correction import correct
    from estimator.figures import figure_data
    from estimator.reporting import build_report
    from recording import write_table
    from worker import artifacts
    from worker.jobs import json_safe

    problem = artifacts.load_file(cache / "problem.npz")
    state = artifacts.load_file(cache / "state.npz")
    times: dict[str, float] = {}
    peaks: dict[str, float] = {}
    highs: dict[str, float] = {}
    base = _status_mb("VmRSS")

    def part(name, fn, *args, **kw):
        _hwm_reset()
        before = _hwm_mb()
        t = time.perf_counter()
        value = fn(*args, **kw)
        times[name] = time.perf_counter() - t
        highs[name] = _hwm_mb()
        peaks[name] = highs[name] - before
        return value

    comparison = part("adsb_comparison", adsb_comparison, problem, state)
    report = part("report", build_report, problem, state, comparison)
    figures = part("figures", figure_data, problem, state, report, comparison)
    columns = part("correct", correct, problem.recording, report)
    with tempfile.TemporaryDirectory() as tmp:
        storage = LocalStorage(Path(tmp) / "store")
        written = {}
        for table in ("radar", "adsb", "wam"):
            if table in columns:
                path = Path(tmp) / f"{table}.parquet"
                part(f"write {table}", write_table, getattr(problem.recording, table), path, "parquet", columns[table])
                written[table] = path

        def store():
            for table, path in written.items():
                storage.put_file(f"jobs/bench/corrected/{table}.parquet", path, move=True)

        part("store", store)
    out.write_text(
        json.dumps({"times": times, "peaks_mb": peaks, "process_mb": highs, "rss_loaded_mb": base}, sort_keys=True)
    )
    np.savez(out.with_suffix(".npz"), **{f"{t}:{c}": v for t, cols in columns.items() for c, v in cols.items()})
    doc = {"report": json_safe(report.to_json()), "figures": json_safe(figures)}
    doc["report"].get("diagnostics", {}).pop("timings_s", None)
    doc["report"].get("header", {}).pop("software", None)
    out.with_suffix(".report.json").write_text(json.dumps(doc, sort_keys=True))


def _run(source: Path, cache: Path, out: Path) -> dict:
    subprocess.run(
        [sys.executable, str(HERE), "--measure", str(source), "--cache", str(cache), "--out", str(out)],
        cwd=source,
        check=True,
    )
    return json.loads(out.read_text())


def _differences(a: Path, b: Path) -> tuple[float, bool]:
    """Largest |difference| of the corrected columns of two runs, and whether report and figures are equal."""
    import numpy as np

    x, y = np.load(a.with_suffix(".npz")), np.load(b.with_suffix(".npz"))
    if set(x.files) != set(y.files):
        return float("inf"), False
    worst = max(float(np.nanmax(np.abs(x[k] - y[k]))) if x[k].size else 0.0 for k in x.files)
    same = a.with_suffix(".report.json").read_text() == b.with_suffix(".report.json").read_text()
    return worst, same


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--flights", type=int, default=2000)
    parser.add_argument("--hours", type=float, default=24.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--cache", type=Path, default=None, help="keep the prepared day here (and reuse it)")
    parser.add_argument("--baseline", default=None, help="a commit to measure beside this tree")
    parser.add_argument("--repeat", type=int, default=1, help="runs of each side (medians)")
    parser.add_argument("--measure", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.measure is not None:
        measure(args.measure, args.cache, args.out)
        return

    sys.path.insert(0, str(ROOT))
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        cache = args.cache or tmp / "day"
        prepared_day(args.flights, args.hours, args.seed, cache)
        sides: dict[str, Path] = {"this tree": ROOT}
        baseline_tree = None
        if args.baseline:
            baseline_tree = tmp / "baseline"
            subprocess.run(
                ["git", "worktree", "add", "--detach", str(baseline_tree), args.baseline],
                cwd=ROOT,
                check=True,
                capture_output=True,
            )
            sides = {f"baseline {args.baseline}": baseline_tree, **sides}
        try:
            runs: dict[str, list[dict]] = {name: [] for name in sides}
            outs: dict[str, Path] = {}
            for k in range(args.repeat):
                for side, (name, source) in enumerate(sides.items()):
                    outs[name] = tmp / f"run-{side}-{k}.json"
                    runs[name].append(_run(source, cache, outs[name]))
        finally:
            if baseline_tree is not None:
                subprocess.run(["git", "worktree", "remove", "--force", str(baseline_tree)], cwd=ROOT, check=False)
        names = list(sides)
        print(
            f"\nconcluding step, {args.flights} flights over {args.hours:g} h; medians of {args.repeat} run(s) per side"
        )
        head = f"{'part':18s}" + "".join(f"{n[:22]:>24s}{'peak MB':>10s}" for n in names)
        print(head + ("      ratio" if len(names) == 2 else ""))
        totals = {n: 0.0 for n in names}
        for p in PARTS:
            cells, meds = [], []
            for n in names:
                t = [r["times"][p] for r in runs[n] if p in r["times"]]
                if not t:
                    cells.append(f"{'-':>24s}{'-':>10s}")
                    meds.append(None)
                    continue
                med = statistics.median(t)
                peak = statistics.median(r["peaks_mb"][p] for r in runs[n] if p in r["peaks_mb"])
                totals[n] += med
                meds.append(med)
                cells.append(f"{med:23.2f}s{peak:10.0f}")
            ratio = f"{meds[0] / meds[1]:10.1f}x" if len(names) == 2 and None not in meds and meds[1] else ""
            print(f"{p:18s}" + "".join(cells) + ratio)
        total = "".join(f"{totals[n]:23.2f}s{'':10s}" for n in names)
        ratio = f"{totals[names[0]] / totals[names[1]]:10.1f}x" if len(names) == 2 else ""
        print(f"{'total':18s}" + total + ratio)
        high = "".join(
            f"{'':24s}{statistics.median(max(r['process_mb'].values()) for r in runs[n]):10.0f}" for n in names
        )
        print(f"{'process peak MB':18s}" + high)
        if len(names) == 2:
            worst, same = _differences(outs[names[0]], outs[names[1]])
            print(f"corrected columns: largest |difference| {worst:.3g}; report and figure data identical: {same}")
    print(f"(machine: {os.cpu_count()} cores, shared with other work)")


if __name__ == "__main__":
    main()

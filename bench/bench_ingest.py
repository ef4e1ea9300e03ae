"""Upload ingest (the parser child, ``python -m api.parse_upload``) of a day of traffic, whole-file against
chunked, side by side in one run.

``python -m bench.bench_ingest --baseline COMMIT [--flights 2000] [--hours 24] [--seed 1] [--runs 3]
[--chunk-rows 250000]`` builds the day of :mod:`bench.bench_report_day` (each table in time order, as
:mod:`bench.bench_memory` does), writes it as the recording contract's files twice, Parquet and CSV
(``sensors.json``, ``radar``, ``adsb``, ``wam``), checks ``COMMIT`` (the parser before tables were read in
chunks: each file whole) out into a temporary ``git worktree`` and runs the parser child of each checkout on
each format in turn (baseline, this, baseline, this, ... ``--runs`` times each, after one warm-up of each),
as the API runs it (JSON request on standard input, no address-space limit here). This checkout's child is
given ``out_dir``: it reads, checks and writes the stored tables ``--chunk-rows`` rows at a time; the
baseline's reads and checks each file whole and stores nothing (the API moved the uploaded files).

Printed per run and as medians: wall time, ingest MB/s (octets of the uploaded files per second) and rows/s,
and the child's peak resident memory (``ru_maxrss``); the rows and ingest summary of both must agree.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import shutil
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _parse(checkout: Path, request: dict) -> tuple[float, float, dict]:
    """``(wall seconds, peak RSS in GB, result)`` of ``python -m api.parse_upload`` run from ``checkout``."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(checkout)
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "api.parse_upload"],
        cwd=checkout,
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdin is not None and proc.stdout is not None and proc.stderr is not None
    data = json.dumps(request).encode()
    errors: list[bytes] = []

    def feed() -> None:
        assert proc.stdin is not None
        proc.stdin.write(data)
        proc.stdin.close()

    threads = [
        threading.Thread(target=feed),
        threading.Thread(target=lambda: errors.append(proc.stderr.read())),  # type: ignore[union-attr]
    ]
    for t in threads:
        t.start()
    out = proc.stdout.read()
    for t in threads:
        t.join()
    _, _status, usage = os.wait4(proc.pid, 0)  # the child's own peak, not that of every child so far
    wall = time.perf_counter() - t0
    lines = [json.loads(x) for x in out.decode().splitlines() if x.startswith("{")]
    results = [x for x in lines if "parsing" not in x]
    if not results or "ok" not in results[-1]:
        raise SystemExit(f"the parser of {checkout} failed:\n{results[-1:]}\n{b''.join(errors).decode()[-2000:]}")
    return wall, usage.ru_maxrss / 1e6, results[-1]["ok"]  # kB -> GB


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", required=True, help="commit to compare against (checked out in a worktree)")
    parser.add_argument("--flights", type=int, default=2000)
    parser.add_argument("--hours", type=float, default=24.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--chunk-rows", type=int, default=250_000)
    args = parser.parse_args(argv)

    from bench.bench_report_day import day_recording
    from recording import write_recording

    commit = subprocess.run(
        ["git", "rev-parse", "--short", args.baseline], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="bench-ingest-") as tmp_name:
        tmp = Path(tmp_name)
        rec, copies, span = day_recording(args.flights, args.hours, args.seed)
        rec = replace(
            rec,
            **{
                name: getattr(rec, name).take(np.argsort(getattr(rec, name).time, kind="stable"))
                for name in rec.table_counts()
            },
        )
        counts = rec.table_counts()
        rows = sum(counts.values())
        days = {}
        for fmt in ("parquet", "csv"):
            paths = write_recording(rec, tmp / fmt, fmt)  # type: ignore[arg-type]
            days[fmt] = (paths[0], paths[1:])
        small = {}
        for fmt in ("parquet", "csv"):
            small_rec = replace(rec, **{k: getattr(rec, k).take(np.arange(1000)) for k in counts})
            paths = write_recording(small_rec, tmp / f"small-{fmt}", fmt)  # type: ignore[arg-type]
            small[fmt] = (paths[0], paths[1:])
        del rec
        print(
            f"day: {copies} copies of full seed {args.seed}, {span / 3600:.1f} h, {rows:,} rows "
            f"({', '.join(f'{k} {v:,}' for k, v in counts.items())})"
        )
        for fmt, (_, files) in days.items():
            print(f"  {fmt}: {sum(f.stat().st_size for f in files) / 1e6:.0f} MB in {len(files)} files")
        base = tmp / "baseline"
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(base), commit], cwd=ROOT, check=True, capture_output=True
        )
        try:
            checkouts = {f"whole file ({commit})": base, f"chunked ({args.chunk_rows:,} rows)": ROOT}

            def request(checkout: Path, sensors: Path, files: list[Path], out: Path) -> dict:
                req = {"sensors": str(sensors), "files": [str(f) for f in files], "settings": {}}
                if checkout == ROOT:
                    req["settings"] = {"ingest_chunk_rows": args.chunk_rows}
                    req["out_dir"] = str(out)
                return req

            for checkout in checkouts.values():  # warm-up: imports, caches
                for fmt, (sensors, files) in small.items():
                    _parse(checkout, request(checkout, sensors, files, tmp / "warm" / fmt))
            summary: dict[str, list[tuple[str, float, float, float, float]]] = {}
            for fmt, (sensors, files) in days.items():
                octets = sum(f.stat().st_size for f in files)
                results: dict[str, list[tuple[float, float]]] = {name: [] for name in checkouts}
                seen: dict[str, dict] = {}
                for k in range(args.runs):
                    for name, checkout in checkouts.items():
                        out = tmp / "out" / f"{fmt}-{k}"
                        wall, peak, ok = _parse(checkout, request(checkout, sensors, files, out))
                        results[name].append((wall, peak))
                        seen[name] = {"tables": ok["tables"], "ingest": ok["ingest"]}
                        print(
                            f"  {fmt:<8} run {k + 1} {name:<26} wall {wall:6.1f} s  {octets / 1e6 / wall:6.1f} MB/s "
                            f"{rows / wall / 1e6:5.2f} M rows/s  peak RSS {peak:5.2f} GB",
                            flush=True,
                        )
                        shutil.rmtree(out, ignore_errors=True)
                a, b = seen.values()
                if a != b:
                    raise SystemExit(f"{fmt}: the two parsers disagree:\n{a}\n{b}")
                summary[fmt] = []
                for name, values in results.items():
                    wall = statistics.median(v[0] for v in values)
                    peak = statistics.median(v[1] for v in values)
                    summary[fmt].append((name, wall, octets / 1e6 / wall, rows / wall, peak))
            print(f"medians of {args.runs} run(s) each, alternating (a shared 2-core machine):")
            for fmt, lines in summary.items():
                for name, wall, mbs, rps, peak in lines:
                    print(
                        f"  {fmt:<8} {name:<26} wall {wall:6.1f} s  {mbs:6.1f} MB/s  {rps / 1e6:5.2f} M rows/s  "
                        f"peak RSS {peak:5.2f} GB"
                    )
                (_, w0, _, _, p0), (_, w1, _, _, p1) = lines
                print(f"  {fmt:<8} chunked / whole: wall {w1 / w0:.2f}, peak RSS {p1 / p0:.2f}")
            print("  (chunked includes writing the stored Parquet tables; the ingest summaries agree)")
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT, capture_output=True)


if __name__ == "__main__":
    main()

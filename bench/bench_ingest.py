"""Upload ingest (the parser child, ``python -m api.parse_upload``) of a day of traffic, whole-file against
chunked, side by side in one run.

``python -m bench.bench_ingest --baseline COMMIT [--flights 2000] [--hours 24] [--seed 1] [--runs 3]
[--chunk-rows 250000] [--formats parquet,csv,asterix] [--baseline-stores]`` builds the day of :mod:`bench.bench_report_day` (each table in time order, as
:mod:`bench.bench_memory` does), writes it as the recording contract's files twice, Parquet and CSV
(``sensors.json``, ``radar``, ``adsb``, ``wam``), checks ``COMMIT`` (the parser before tables were read in
chunks: each file whole) out into a temporary ``git worktree`` and runs the parser child of each checkout on
each format in turn (baseline, this, baseline, this, ... ``--runs`` times each, after one warm-up of each),
as the API runs it (JSON request on standard input, no address-space limit here). This checkout's child is
given ``out_dir``: it reads, checks and writes the stored tables ``--chunk-rows`` rows at a time; the
baseline's reads and checks each file whole and stores nothing (the API moved the uploaded files). With
``--baseline-stores`` the baseline is given ``out_dir`` too (a baseline that already stores its tables: e.g. one
that decoded ASTERIX whole before writing it in chunks). ``asterix`` among ``--formats`` writes the day as
ASTERIX too (``radar.ast`` with CAT048 and CAT034, ``adsb.ast`` CAT021, ``wam.ast`` CAT020).

Printed per run and as medians: wall time, ingest MB/s (octets of the uploaded files per second) and rows/s,
and the child's peak resident memory (its ``ru_maxrss``, the child started by a small launcher process); the rows and ingest summary of both must agree.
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
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


LAUNCHER = r"""
import json, os, subprocess, sys, time
for line in sys.stdin:
    job = json.loads(line)
    t0 = time.perf_counter()
    with open(job["stdin"], "rb") as i, open(job["stdout"], "wb") as o, open(job["stderr"], "wb") as e:
        proc = subprocess.Popen(job["args"], cwd=job["cwd"], env=job["env"], stdin=i, stdout=o, stderr=e)
        _, status, usage = os.wait4(proc.pid, 0)
    print(json.dumps({"wall": time.perf_counter() - t0, "maxrss_kb": usage.ru_maxrss,
                      "rc": os.waitstatus_to_exitcode(status)}), flush=True)
"""
"""Starts the parser children: a small process started before the day is built, because Linux keeps a
process's peak RSS across fork and exec (a child of the bench process would report at least the bench's own
size)."""


class Launcher:
    def __init__(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", LAUNCHER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )

    def run(self, args: list[str], cwd: Path, env: dict[str, str], stdin: Path, stdout: Path, stderr: Path) -> dict:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        job = {"args": args, "cwd": str(cwd), "env": env, "stdin": str(stdin), "stdout": str(stdout)}
        self.proc.stdin.write(json.dumps({**job, "stderr": str(stderr)}) + "\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait()


def _parse(launcher: Launcher, checkout: Path, request: dict, tmp: Path) -> tuple[float, float, dict]:
    """``(wall seconds, peak RSS in GB, result)`` of ``python -m api.parse_upload`` run from ``checkout``."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(checkout)
    (tmp / "request.json").write_text(json.dumps(request))
    done = launcher.run(
        [sys.executable, "-m", "api.parse_upload"],
        checkout,
        env,
        tmp / "request.json",
        tmp / "child.out",
        tmp / "child.err",
    )
    out = (tmp / "child.out").read_text()
    lines = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
    results = [x for x in lines if "parsing" not in x]
    if not results or "ok" not in results[-1]:
        err = (tmp / "child.err").read_text()[-2000:]
        raise SystemExit(f"the parser of {checkout} failed ({done['rc']}):\n{results[-1:]}\n{err}")
    return done["wall"], done["maxrss_kb"] / 1e6, results[-1]["ok"]  # kB -> GB


def _written(rec, directory: Path, fmt: str) -> tuple[Path, list[Path]]:
    """``(sensors.json, measurement files)`` of ``rec`` written as ``fmt`` (parquet, csv or asterix)."""
    from recording import write_recording, write_sensors_json
    from recording.asterix import write_asterix

    if fmt != "asterix":
        paths = write_recording(rec, directory, fmt)
        return paths[0], paths[1:]
    files = write_asterix(rec, directory, engine="fast")
    return write_sensors_json(rec.setup, directory / "sensors.json"), files


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", required=True, help="commit to compare against (checked out in a worktree)")
    parser.add_argument("--flights", type=int, default=2000)
    parser.add_argument("--hours", type=float, default=24.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--chunk-rows", type=int, default=250_000)
    parser.add_argument("--formats", default="parquet,csv", help="of parquet, csv, asterix; comma-separated")
    parser.add_argument("--baseline-stores", action="store_true", help="the baseline writes its stored tables too")
    args = parser.parse_args(argv)
    args.formats = [f for f in args.formats.split(",") if f]
    if not args.formats or set(args.formats) - {"parquet", "csv", "asterix"}:
        parser.error("--formats: parquet, csv and/or asterix")

    launcher = Launcher()  # before anything big is in this process
    try:
        _main(args, launcher)
    finally:
        launcher.close()


def _main(args: argparse.Namespace, launcher: Launcher) -> None:
    from bench.bench_report_day import day_recording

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
        days = {fmt: _written(rec, tmp / fmt, fmt) for fmt in args.formats}
        small_rec = replace(rec, **{k: getattr(rec, k).take(np.arange(1000)) for k in counts})
        small = {fmt: _written(small_rec, tmp / f"small-{fmt}", fmt) for fmt in args.formats}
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
            first = f"baseline ({commit})" if args.baseline_stores else f"whole file ({commit})"
            checkouts = {first: base, f"chunked ({args.chunk_rows:,} rows)": ROOT}

            def request(checkout: Path, sensors: Path, files: list[Path], out: Path) -> dict:
                req = {"sensors": str(sensors), "files": [str(f) for f in files], "settings": {}}
                if checkout == ROOT or args.baseline_stores:
                    req["settings"] = {"ingest_chunk_rows": args.chunk_rows}
                    req["out_dir"] = str(out)
                return req

            for checkout in checkouts.values():  # warm-up: imports, caches
                for fmt, (sensors, files) in small.items():
                    _parse(launcher, checkout, request(checkout, sensors, files, tmp / "warm" / fmt), tmp)
            summary: dict[str, list[tuple[str, float, float, float, float]]] = {}
            for fmt, (sensors, files) in days.items():
                octets = sum(f.stat().st_size for f in files)
                results: dict[str, list[tuple[float, float]]] = {name: [] for name in checkouts}
                seen: dict[str, dict] = {}
                for k in range(args.runs):
                    for name, checkout in checkouts.items():
                        out = tmp / "out" / f"{fmt}-{k}"
                        wall, peak, ok = _parse(launcher, checkout, request(checkout, sensors, files, out), tmp)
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
                print(f"  {fmt:<8} this / baseline: wall {w1 / w0:.2f}, peak RSS {p1 / p0:.2f}")
            print("  (chunked includes writing the stored Parquet tables; the ingest summaries agree)")
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT, capture_output=True)


if __name__ == "__main__":
    main()

"""Speed of reading and checking measurement tables (target: 1,000,000-row radar CSV in under ~5 s).

Run: ``.venv/bin/python bench/bench_recording_tables.py [rows]``. Writes a synthetic radar table (three radars,
three channels, 300 aircraft codes) in every format to a temporary directory, then times ``read_table`` on it,
plus the error path (a CSV with a few bad cells, which triggers the text re-read and the line scan).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from estimator.types import RadarPlots, RadarSite, SensorSetup
from recording import RecordingError, read_table, write_table


def synthetic(n: int, seed: int = 1) -> tuple[SensorSetup, RadarPlots]:
    rng = np.random.default_rng(seed)
    radars = tuple(
        RadarSite(
            id=f"R{k}",
            lat_deg=46.0 + k,
            lon_deg=7.0,
            alt_m=400.0,
            rotation_period_s=4.0,
            channels=("psr", "ssr", "modes"),
        )
        for k in range(3)
    )
    setup = SensorSetup(projection_center=(47.0, 7.0), radars=radars)
    codes = rng.integers(0, 300, n)
    plots = RadarPlots(
        time=np.sort(1.7e9 + rng.uniform(0.0, 10_800.0, n)),
        sensor=np.array(["R0", "R1", "R2"])[rng.integers(0, 3, n)],
        channel=np.array(["psr", "ssr", "modes"])[rng.integers(0, 3, n)],
        range_m=rng.uniform(1_000.0, 250_000.0, n),
        azimuth_deg=rng.uniform(0.0, 360.0, n),
        flight_level=np.round(rng.uniform(0.0, 400.0, n), 2),
        mode3a=np.array([f"{v:04o}" for v in rng.integers(0, 4096, 300)])[codes],
        address=np.array([f"{v:06X}" for v in rng.integers(0, 1 << 24, 300)])[codes],
        track=np.array([str(v) for v in range(300)])[codes],
    )
    return setup, plots


def timed(label: str, fn) -> float:
    t0 = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t0
    print(f"{label:<42s} {dt:7.2f} s")
    return out


def main(n: int) -> None:
    setup, plots = synthetic(n)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        for fmt in ("csv", "csv.gz", "parquet"):
            p = timed(f"write_table {fmt} ({n:,} rows)", lambda: write_table(plots, d / f"radar.{fmt}", fmt))
            t = timed(f"read_table  {fmt} ({p.stat().st_size / 1e6:.0f} MB)", lambda: read_table(p, setup))
            assert len(t) == n
        bad = d / "bad.csv"
        text = (d / "radar.csv").read_bytes()
        lines = text.split(b"\n")
        for k in (10, n // 2, n - 5):
            cells = lines[k].split(b",")
            cells[3] = b"abc"
            lines[k] = b",".join(cells)
        bad.write_bytes(b"\n".join(lines))

        def read_bad():
            try:
                read_table(bad, setup)
            except RecordingError as exc:
                return exc
            raise AssertionError("expected errors")

        err = timed("read_table csv with 3 bad cells (error path)", read_bad)
        print(str(err).splitlines()[0])


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1_000_000)

"""``python -m bench`` (``make bench``): the quick benchmarks in one run.

Radar pipeline and track-bias stage against the Kalman filters, ASTERIX decoding, table reading.
The longer ones run on their own: ``python -m bench.montecarlo``, ``python -m bench.montecarlo_full``,
``python -m bench.bench_association``, ``python -m bench.bench_association_windows``,
``python bench/bench_service.py``,
``python -m bench.bench_memory --baseline COMMIT``.
"""

from __future__ import annotations

from bench import bench_asterix, bench_radar, bench_recording_tables


def main() -> None:
    print("== radar pipeline ==", flush=True)
    bench_radar.main([])
    print("\n== ASTERIX decoding ==", flush=True)
    bench_asterix.main([])
    print("\n== recording tables (1,000,000 rows) ==", flush=True)
    bench_recording_tables.main(1_000_000)


if __name__ == "__main__":
    main()

"""Each task logs its seconds and its process's peak resident memory, saying when the task raised it
(``worker.tasks``): the line an operator reads to tell which step sets a worker's memory."""

from __future__ import annotations

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import logging, sys, types
    import numpy as np
    from worker import tasks

    logging.basicConfig(level=logging.INFO, stream=sys.stdout, format="%(message)s")
    tasks.get_runtime = lambda: None  # the steps below need no database or storage
    task = types.SimpleNamespace(name="atcbias.track_pass", request=types.SimpleNamespace(args=["job-1", 2, 5]))

    def big():
        a = np.ones(40_000_000)  # 0.32 GB, written: resident
        return float(a.sum())

    assert tasks._run(task, "job-1", big) == 40_000_000.0
    assert tasks._run(task, "job-1", lambda: 7) == 7
    print("peak", tasks.peak_rss_gb())
    """
)


def test_a_task_logs_its_seconds_and_its_process_peak_memory_and_when_it_raised_it():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300, check=True)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("job job-1:")]
    assert len(lines) == 2, out.stdout + out.stderr
    first, second = lines
    peak = float(out.stdout.split("peak ")[-1])
    assert first.startswith("job job-1: atcbias.track_pass 2 5 in ")
    assert f"process peak memory {peak:.2f} GB (raised from " in first and " GB resident at the start)" in first
    before = float(first.split("raised from ")[1].split(" GB")[0])
    assert 0.25 <= peak - before < 0.5  # the 0.32 GB the task held (the first 2 digits logged)
    assert second.endswith(f"process peak memory {peak:.2f} GB")  # the second task did not raise it

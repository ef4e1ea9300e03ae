"""The workers' parallel steps run with the linear-algebra libraries limited to ``ATCBIAS_PARALLEL_STEP_THREADS``
threads, and the limit ends with the step."""

from __future__ import annotations

import pytest

from atcbias.settings import Settings
from tests.service.conftest import blas_threads
from worker.runtime import Runtime


@pytest.mark.parametrize("threads", [1, 2])
def test_a_parallel_step_has_the_set_threads(threads):
    before = blas_threads()
    assert before, "numpy's BLAS is not seen by threadpoolctl"
    rt = Runtime(settings=Settings(parallel_step_threads=threads), storage=None)  # type: ignore[arg-type]
    with rt.parallel_step():
        assert blas_threads() == {threads}
    assert blas_threads() == before


def test_zero_leaves_the_libraries_count():
    before = blas_threads()
    rt = Runtime(settings=Settings(parallel_step_threads=0), storage=None)  # type: ignore[arg-type]
    with rt.parallel_step():
        assert blas_threads() == before

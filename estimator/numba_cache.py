"""One cache key for the compiled kernels of a package split over several modules.

Used by :mod:`estimator.segmentation` and :mod:`estimator.association`, whose kernels call each other across
modules.
"""

from __future__ import annotations

import hashlib


def stamp_kernel_caches(modules) -> None:
    """Key the on-disk cache of every compiled kernel of ``modules`` on all their sources.

    numba keys a cached kernel on its own file only, yet the cached object code of a caller holds its
    callees from the other modules (numba issue 1833): after an edit of one module the cached kernels
    of another that calls it would keep running the old code. One stamp (SHA-256 of the sources) for every kernel makes any
    edit invalidate them all. Without numba's ``_cache._cache_file._source_stamp`` (another numba version)
    the per-file default stays.
    """
    digest = hashlib.sha256()
    for module in modules:
        with open(module.__file__, "rb") as f:
            digest.update(f.read())
    stamp = digest.digest()
    for module in modules:
        for obj in vars(module).values():
            cache_file = getattr(getattr(obj, "_cache", None), "_cache_file", None)
            if cache_file is not None and hasattr(cache_file, "_source_stamp"):
                cache_file._source_stamp = stamp

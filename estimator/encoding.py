"""Codes of the text columns and WAM cells of a recording: ``np.unique(..., return_inverse=True)``'s result without
its sort of millions of strings or rows (measured on a day of 3.5 M radar plots: seconds per column saved in the
preparation and the correction).
"""

from __future__ import annotations

import numpy as np

FEW_DISTINCT = 16
"""Text columns with at most this many distinct values are factorised by comparisons with each value (sensor and
channel ids), others by hashing (track labels)."""


def factorize(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(values, return_inverse=True)`` of a 1-D array (the distinct values sorted, and each row's
    index into them), faster for text: no sort of the n strings.

    Text (numpy unicode) with at most :data:`FEW_DISTINCT` distinct values: one comparison of the column per
    distinct value. More: a 64-bit hash of each string (its code points), the distinct hashes sorted, and a check
    that every row equals its hash's first string (a collision falls back to ``np.unique``). Other dtypes:
    ``np.unique``."""
    values = np.asarray(values)
    n = int(values.shape[0])
    if values.dtype.kind != "U" or n == 0 or values.dtype.itemsize == 0:
        uniq, inverse = np.unique(values, return_inverse=True)
        return uniq, inverse.reshape(-1)
    code = np.full(n, -1, dtype=np.int64)
    reps: list[int] = []
    few = np.unique(values[:4096]).size <= FEW_DISTINCT  # else many distinct values: hash at once
    for k in range(FEW_DISTINCT if few else 0):
        first = int(np.argmax(code < 0))
        if code[first] >= 0:
            break
        code[values == values[first]] = k
        reps.append(first)
    else:
        if (code < 0).any():
            hashed, reps = _hash_codes(values)
            if hashed is None:
                uniq, inverse = np.unique(values, return_inverse=True)
                return uniq, inverse.reshape(-1)
            code = hashed
    uniq, rank = np.unique(values[np.asarray(reps, dtype=np.int64)], return_inverse=True)
    return uniq, rank.reshape(-1)[code]


def factorize_pairs(first: np.ndarray, second: np.ndarray) -> tuple[list[tuple[str, str]], np.ndarray]:
    """The distinct row pairs ``(first[i], second[i])`` of two text columns of one table, sorted by ``first`` then
    ``second``, and each row's index into them (e.g. a radar plot's (sensor, channel)): each column coded by
    :func:`factorize`, then one integer per row, so that no string of the rows is joined or sorted. Shapes:
    (n,), (n,) -> list of k pairs, (n,) int64."""
    first_u, first_code = factorize(first)
    second_u, second_code = factorize(second)
    width = max(len(second_u), 1)
    pairs, inverse = np.unique(first_code * width + second_code, return_inverse=True)
    names = [(str(first_u[p // width]), str(second_u[p % width])) for p in pairs.tolist()]
    return names, inverse.reshape(-1)


def _hash_codes(values: np.ndarray) -> tuple[np.ndarray | None, list[int]]:
    """(codes (n,), first row of each code) of a unicode array by hashing, or (None, []) on a hash collision."""
    a = np.ascontiguousarray(values)
    units = a.view(np.uint32).reshape(a.shape[0], a.dtype.itemsize // 4)
    h = np.zeros(a.shape[0], dtype=np.uint64)
    for c in range(units.shape[1]):
        h *= np.uint64(1_000_003)
        h ^= units[:, c]
    _, first, code = np.unique(h, return_index=True, return_inverse=True)
    code = code.reshape(-1)
    if not np.array_equal(a, a[first][code]):
        return None, []
    return code.astype(np.int64), list(first)


def distinct_cells(cells: np.ndarray) -> tuple[list[tuple[int, int]], np.ndarray]:
    """The distinct cells (i, j) of ``cells`` (n,2) int and each row's index into them, through one int64 key
    per row (``np.unique(cells, axis=0)`` sorts rows and takes seconds on a day of WAM reports)."""
    if not cells.shape[0]:
        return [], np.zeros(0, dtype=np.int64)
    lo, hi = cells.min(axis=0), cells.max(axis=0)
    width = int(hi[1]) - int(lo[1]) + 1
    if (int(hi[0]) - int(lo[0]) + 1) * width >= 2**62:  # cannot be one key: sort the rows
        distinct, inverse = np.unique(cells, axis=0, return_inverse=True)
    else:
        key = (cells[:, 0] - lo[0]) * width + (cells[:, 1] - lo[1])
        uniq, inverse = np.unique(key, return_inverse=True)
        distinct = np.column_stack([uniq // width + lo[0], uniq % width + lo[1]])
    return [(int(i), int(j)) for i, j in distinct], inverse.reshape(-1)

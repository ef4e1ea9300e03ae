"""Lookup of the piece (leg, vertical segment) of a piecewise motion law in force at given times."""

from __future__ import annotations

import numpy as np


def segment_index(
    offset: np.ndarray, t0: np.ndarray, t1: np.ndarray, aircraft: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Index of the piece of ``aircraft[i]`` in force at ``t[i]``, clamped to its first/last piece.

    Pieces of aircraft j are rows ``offset[j] : offset[j + 1]`` of the start/end time arrays ``t0``/``t1``
    (shapes (n_pieces,)), sorted by time. One ``searchsorted`` on the lexicographic key
    ``aircraft · S + t0`` with S = 4 · max |time| (so that keys of different aircraft never interleave).
    Shapes: ``aircraft``, ``t`` and the result (n,).
    """
    aircraft = np.asarray(aircraft, dtype=np.int64)
    t = np.asarray(t, dtype=np.float64)
    lo = offset[aircraft]
    hi = offset[aircraft + 1] - 1
    n_aircraft = offset.shape[0] - 1
    piece_aircraft = np.repeat(np.arange(n_aircraft), np.diff(offset))
    span = float(max(np.max(np.abs(t0)), np.max(np.abs(t1)), np.max(np.abs(t)) if t.size else 0.0, 1.0))
    scale = 4.0 * span
    keys = piece_aircraft * scale + t0
    k = np.searchsorted(keys, aircraft * scale + t, side="right") - 1
    return np.clip(k, lo, hi)

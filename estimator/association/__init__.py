"""Association of unlabelled rows into aircraft: the ``track`` column of a recording.

The bias estimator needs to know which rows belong to one aircraft (paper, introduction: opportunity
trajectory reconstruction "requires accurate measurement-to-reconstructed trajectory association").
Real recordings carry no ``track`` label; :func:`associate` groups every row with an empty ``track``
into aircraft and returns new tables with the label filled where it could be decided, together with an
account, per table and per channel, of what was associated and what was left out and why.

Method
------
All positions are worked on the system stereographic plane (:class:`estimator.geodesy.StereographicPlane`):
radar plots through :meth:`estimator.geodesy.RadarGeometry.to_plane` with their Mode C height
(``FL * 30.48``), ADS-B and WAM reports through :meth:`~estimator.geodesy.StereographicPlane.to_plane`.
Stamps are corrected first, ``time - time_offsets[(sensor, channel)]`` (and range/azimuth by
``position_offsets``), so that a second run on estimated biases works on aligned data.

1. **Local tracks ("strands")** within one virtual sensor (radar channel, ADS-B or WAM sensor), grouped by
   identity and tracked on noise-only gates; encounters of two same-code aircraft are cut out, swaps are cut
   from the other sensors' evidence, and each strand is smoothed into a trajectory ``x(t), P(t)``.
2. **Linking strands across sensors** by a gate on the rows of one strand against the other's trajectory
   with the sensors' bias tolerances, then joining them into aircraft in order of trust: (a) ICAO
   addresses, (b) Mode 3/A strands to those aircraft, (c) Mode A/C-only aircraft, (d) continuity across
   short gaps; aircraft too small are dissolved.
3. **Plot-level gating** of primary plots and left-over rows, one by one, against the aircraft nearby.

One module per part, each with its equations and array shapes:

=============================================  =================================================================
:mod:`estimator.association.rows`              every row on the plane: position, noise ``[xx, xy, yy]``,
                                               identity, per-row arrays (n,); the virtual sensors (channels)
:mod:`estimator.association.tracks`            step 1: local trackers, encounters, strands
:mod:`estimator.association.kalman`            step 1: Kalman filter and Rauch-Tung-Striebel smoother kernels
:mod:`estimator.association.swaps`             step 1: swapped local tracks cut from step 2's pair profiles
:mod:`estimator.association.trajectory`        a strand's trajectory at any time (Hermite interpolation,
                                               extrapolation) and the bias tolerances of every gate
:mod:`estimator.association.grid`              candidate strand pairs from a (time bucket, cell) grid
:mod:`estimator.association.links`             step 2: the pair test of two strands of different sensors
:mod:`estimator.association.clusters`          step 2a-2d: strands joined into aircraft; continuity
:mod:`estimator.association.gates`             step 3: plot-level gates (primary plots, rows left over)
:mod:`estimator.association.report`            row statuses (:data:`REASONS`), aircraft labels, the account
:mod:`estimator.association.options`           :class:`AssociationOptions`, every gate and tolerance
:mod:`estimator.association.driver`            :func:`associate`: the steps in order
:mod:`estimator.association.windows`           long recordings: time windows with overlap, associated one by
                                               one and stitched across their borders
=============================================  =================================================================

The numba kernels read their data as a few named tuples of arrays (numba passes them as they are and
resolves each field at compile time): the strands (:class:`~estimator.association.tracks.Strands`), the
channels (:class:`~estimator.association.rows.ChannelArrays`), the gate constants
(:class:`~estimator.association.trajectory.GateModel`), the search grid, and per kernel its input rows.
The small helpers those kernels call once per row or candidate take the few arrays they read instead:
numba pays for every field of a named tuple handed to a callee, on every call.

numba's cache (``cache=True``) is keyed by default on the file defining a cached kernel only, while a
caller's cached code holds its callees from other modules (``kalman``'s from ``tracks``, ``trajectory``'s
from ``links``, ``gates`` and ``clusters``): :func:`estimator.numba_cache.stamp_kernel_caches` keys every
kernel of the package on all its sources, so any edit recompiles them all.

Scale: every step is sort-based or a numba loop (``cache=True``) over sorted rows: projection, tracking
and smoothing are O(n) with a small number of live tracks per identity group, candidate pairs come from
one sort-merge join on (time bucket, grid cell) keys.
"""

from __future__ import annotations

from estimator.association import (
    clusters,
    driver,
    gates,
    grid,
    kalman,
    links,
    options,
    report,
    rows,
    swaps,
    trajectory,
    tracks,
    windows,
)
from estimator.association.driver import STEP_SHARES, associate
from estimator.association.options import AssociationOptions
from estimator.association.report import REASONS, AssociationReport, AssociationResult, ChannelAssociation
from estimator.association.windows import Window, WindowLabels, associate_window, association_windows, stitch
from estimator.numba_cache import stamp_kernel_caches

stamp_kernel_caches((clusters, driver, gates, grid, kalman, links, options, report, rows, swaps, trajectory, tracks))

__all__ = [
    "AssociationOptions",
    "AssociationResult",
    "AssociationReport",
    "ChannelAssociation",
    "REASONS",
    "STEP_SHARES",
    "Window",
    "WindowLabels",
    "associate",
    "associate_window",
    "association_windows",
    "stitch",
]

"""Constant-velocity (CV) segmentation of aircraft trajectories (paper sections 3 and 3.1).

The track bias filter (paper 3.1, eqs. 5-17) has no process noise: over one segment it is the weighted least
squares of a straight constant-speed line plus the stacked biases (estimation note 1). It may only be fed plots
taken while the aircraft flies at constant velocity; this package finds those intervals with statistical tests
on the residuals of CV fits, so that the threshold follows the measurement noise and is set by a false-alarm
probability (estimation note 10), not by a fixed heading-change limit.

Measurement model
-----------------
For one aircraft, plot ``k`` of channel (virtual sensor) ``c`` at time ``t_k`` is a position ``z_k`` (2,) on the
system stereographic plane with covariance ``R_k`` (2, 2), ``W_k = R_k^-1``. Before correction each channel
carries its own position bias, unknown but slowly varying; over one segment it is modelled as a straight line
in time, which absorbs a constant offset and a slow linear drift (a rotation or gain error seen along a straight
flight path is linear in position, hence in time). Hence one CV line per channel and, over an interval ``I``,
a chi-square statistic of its residuals::

    z_k = p_c + v_c * tau_k + n_k,   tau_k = t_k - t_ref,   n_k ~ N(0, R_k)                      (S1)
    T(I) = sum_c sum_{k in c} r_k^T W_k r_k  ~  chi2(dof),   dof = sum_c (2 n_c - 4)              (S2)

An interval that fails (S2) is split at the strongest local velocity change, the kink GLR (S3); the ends of a
segment are trimmed where the onset GLR of an acceleration (S4) is significant.

Modules
-------
- :mod:`~estimator.segmentation.lines`: per-channel CV line fits (S1), the statistic (S2) and its threshold,
  and the elimination of an added regressor common to all channels (the GLR used by (S3) and (S4));
- :mod:`~estimator.segmentation.kinks`: the kink test (S3) and the choice of a split;
- :mod:`~estimator.segmentation.onset`: the onset test (S4) and the trimming of segment ends;
- :mod:`~estimator.segmentation.core`: :class:`SegmentationOptions`, :class:`SegmentLabels`, the reason codes,
  :func:`segment_track` / :func:`segment_tracks` and the algorithm that combines the tests (binary
  segmentation, merge, end tests).
"""

from estimator.numba_cache import stamp_kernel_caches
from estimator.segmentation import core, kinks, lines, onset
from estimator.segmentation.core import (
    GAP,
    IN_SEGMENT,
    MANOEUVRE,
    REASON_NAMES,
    TOO_FEW_PLOTS,
    TOO_SHORT,
    SegmentationOptions,
    SegmentLabels,
    segment_track,
    segment_tracks,
)

__all__ = core.__all__  # the package's public names are those of its driver


stamp_kernel_caches((lines, kinks, onset, core))

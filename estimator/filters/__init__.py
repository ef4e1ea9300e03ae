"""Generic track bias estimator (paper section 3.1) and the independent references it is checked against.

Three implementations of one estimate
-------------------------------------
The track bias estimator of one aircraft estimates, jointly, the kinematic state of the current
constant-velocity segment, ``(x, y, vx, vy)`` on the system stereographic plane, and the bias vector of
every sensor that has fed the track.  Because there is no process noise (eq. 6 has no ``Q``), over the
whole track this is linear weighted least squares with priors (estimation note 1); three codes compute it:

* :func:`update` & co. / :func:`run_coupled_filter` -- the paper's *rearranged* Kalman filter, state
  held as the list ``estimate`` and the triangular list of lists ``covariance`` (Figures 2 and 3),
  equations (5)-(17) implemented one by one.  This is the reference for fidelity to the paper.
* :class:`DenseStackedFilter` / :func:`run_dense_filter` -- a textbook Kalman filter on the dense stacked
  state ``[x, y, vx, vy, biases of sensor 1, biases of sensor 2, ...]``, with dense ``F`` and ``H``.
* :func:`batch_information_solution` -- batch weighted least squares in information form over all
  segments' kinematic states and all biases at once, with the same priors.

For fixed (array) ``H_b`` all three give the same estimate and covariance up to rounding; for a
callable ``H_b`` (evaluated at the filter's own predicted kinematics) the two filters agree.

Notation and shapes
-------------------
``N`` = number of blocks of ``estimate`` (1 kinematic block + one block per sensor seen);
``m_n`` = size of the bias vector of the sensor in block ``n`` (``n >= 1``); ``C_{i,j}`` = cross
covariance of ``estimate[i]`` and ``estimate[j]``, shape ``(m_i, m_j)`` with ``m_0 = 4``; stored, for
``i <= j``, at ``covariance[i][j - i]`` (Figure 3), and ``C_{j,i} = C_{i,j}^T``.  The measurement
model of one plot (eqs. 2-4, 10, 11) is ``z = H_pos estimate[0] + H_b estimate[n] + noise``,
``noise ~ N(0, R)``, ``z`` the horizontal stereographic position (2,), ``R`` (2, 2), ``H_b`` (2, m_n).

Reading of the paper (section 3.1) where it leaves room
--------------------------------------------------------
* **Segment start.** ``estimate[0]`` is set to ``(x, y)`` of the *first measurement of the segment*
  and the rough velocity, ``covariance[0][0] = C_00`` of eq. (5), and ``covariance[0][i] = 0`` for
  every ``i >= 1``; the bias blocks and their covariances are kept.  The paper then says that *each*
  measurement of the segment is processed by the filter ("for each measurement in the constant velocity
  segment ... we must process it"), so the first one is filtered too, with ``T = 0`` (eq. 6 is then
  the identity).  Its position therefore enters twice, once as the prior mean and once as a
  measurement; with ``sigma_pos**2`` well above ``R`` (the paper's "quite big" initial values) the
  effect on the estimate is negligible, and the batch reference uses the same prior so that the three
  implementations agree exactly.  :func:`start_segment` accepts any ``z0``, so a caller who wants an
  independent position prior can supply one.
* **Time of the prediction.** ``T`` of eq. (6) is the time since the previous filtering step, or since
  :func:`start_segment` for the first measurement of a segment.  Times must not decrease within a
  segment.
* **Eq. (14).** As printed it uses ``covariance[i][i-n]`` (that is ``C_{i,2i-n}``); the block the
  Kalman algebra needs, ``(H P)_{:, i} = H_pos C_{0,i} + H_b C_{n,i}`` with ``C_{n,i}`` at
  ``covariance[n][i-n]`` for ``i >= n``, is used here (both agree for ``i = n``).
* **No bias terms.** A measurement whose sensor is already corrected has no ``H_b`` (paper 3.1: "an
  undefined matrix, and all the terms related with it ... must be neglected"): pass ``key=None`` and
  ``H_b=None``; eqs. (11)-(14) then keep only their ``H_pos`` terms.  Such a measurement still updates
  the biases through their correlation with the kinematics.
* **Symmetric diagonal blocks.** After eq. (17) each diagonal block ``covariance[i][0]`` is replaced by its
  symmetric part (see :func:`updated_blocks`): a no-op in exact arithmetic that keeps rounding errors from
  growing (without it the filter drifts from the dense one by ~1e-8 relative within one segment).
* **New sensor.** Appending the sensor (zero estimate, zero cross covariances, prior ``C_sensor``) and
  predicting commute (eq. 9 maps zero blocks to zero), so :func:`update` predicts first and appends
  second.
"""

from estimator.filters.batch import batch_information_solution
from estimator.filters.coupled import (
    CoupledState,
    CoupledTrackFilter,
    add_sensor,
    cross_covariances,
    full_state,
    initial_state,
    kalman_gains,
    predict,
    residual,
    residual_covariance,
    run_coupled_filter,
    start_segment,
    update,
    updated_blocks,
)
from estimator.filters.dense import DenseStackedFilter, run_dense_filter
from estimator.filters.measurements import TrackMeasurements, sensor_order
from estimator.filters.models import H_POS, initial_covariance, transition_matrix

__all__ = [
    "H_POS",
    "CoupledState",
    "CoupledTrackFilter",
    "DenseStackedFilter",
    "TrackMeasurements",
    "add_sensor",
    "batch_information_solution",
    "cross_covariances",
    "full_state",
    "initial_covariance",
    "initial_state",
    "kalman_gains",
    "predict",
    "residual",
    "residual_covariance",
    "run_coupled_filter",
    "run_dense_filter",
    "sensor_order",
    "start_segment",
    "transition_matrix",
    "update",
    "updated_blocks",
]

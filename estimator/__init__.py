"""atc-bias-estimator: the estimator (pure computation; arrays in, results out).

Public entry points
-------------------
``estimate(recording, options=None, progress=None) -> EstimationReport``
    The whole staged estimation of a :class:`~estimator.types.Recording`.
    ``progress(stage: str, fraction: float, step: str)`` is called as stages and their steps advance
    (``fraction`` of the whole run, :data:`estimator.pipeline.ProgressFn`).

``run(recording, options=None, progress=None, n_chunks=1, corrected=True) -> Outcome``
    The same, plus the recording as associated and its corrected columns (``Outcome.report``,
    ``Outcome.recording``, ``Outcome.corrected``): what the CLI and the benchmarks call.

``correct(recording, report) -> dict[str, dict[str, numpy.ndarray]]``
    Corrected columns per table (``range_m_corrected``, ``azimuth_deg_corrected``, ``time_corrected``, ...)
    of an associated recording.

Chunked form (what ``run`` does, exposed so that workers can spread track-level work; one composition,
:mod:`estimator.pipeline`)::

    problem = prepare(recording, options)        # deterministic: same recording+options -> same problem
    state = initial_state(problem)
    while not state.done:
        parts = [track_pass(problem, state, chunk) for chunk in track_chunks(problem, n_chunks)]
        state = fuse(problem, state, parts)       # sensor + target stages, noise update
    outcome = conclude(problem, state)           # report + corrected columns

Where each stage of the paper lives:

=================================  ===========================================================
paper                              module
=================================  ===========================================================
2.1–2.3 error models, eq. (2)      :mod:`estimator.measurement_models`, :mod:`estimator.geodesy`
3.1 generic track bias filter      :mod:`estimator.filters` (the paper's filter),
                                   :mod:`estimator.information` (its batch information form)
3.2 / 3.5 / 3.8 track stages       :mod:`estimator.track_stage`
3.3 / 3.6 / 3.9 sensor stages      :mod:`estimator.sensor_fusion`
3.4 / 3.7 target stages            :mod:`estimator.sensor_fusion` (same solve), :mod:`estimator.targets`
correction and re-projection       :mod:`estimator.correction`
segments, association              :mod:`estimator.segmentation`, :mod:`estimator.association`
=================================  ===========================================================

``state`` and every ``part`` are picklable plain data (numpy arrays, floats, str).
"""

from estimator.options import EstimationOptions
from estimator.results import CellResult, ChannelResult, EstimationReport, TargetResult, Term
from estimator.types import (
    AdsbReports,
    AdsbSensor,
    ChannelNoise,
    RadarPlots,
    RadarSite,
    Recording,
    SensorSetup,
    WamReports,
    WamSensor,
)

_PIPELINE_NAMES = (
    "estimate",
    "run",
    "correct",
    "prepare",
    "initial_state",
    "track_chunks",
    "track_pass",
    "fuse",
    "finish",
    "conclude",
    "corrected_table",
    "concluded_report",
    "figure_residual_spans",
    "figure_residuals",
    "concluded_figures",
    "pass_step",
    "Outcome",
)
"""Names loaded from :mod:`estimator.pipeline` on first use."""

__all__ = [
    "EstimationOptions",
    "EstimationReport",
    "ChannelResult",
    "TargetResult",
    "CellResult",
    "Term",
    "Recording",
    "SensorSetup",
    "RadarSite",
    "AdsbSensor",
    "WamSensor",
    "ChannelNoise",
    "RadarPlots",
    "AdsbReports",
    "WamReports",
    *_PIPELINE_NAMES,
]


def __getattr__(name):  # lazy: keeps ``import estimator`` cheap for the API process
    if name in _PIPELINE_NAMES:
        from estimator import pipeline

        return getattr(pipeline, name)
    raise AttributeError(name)

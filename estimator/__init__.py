"""atc-bias-estimator: the estimator (pure computation; arrays in, results out).

Public entry points
-------------------
``estimate(recording, options=None, progress=None) -> EstimationReport``
    The whole staged estimation of a :class:`~estimator.types.Recording`.
    ``progress(stage: str, fraction: float)`` is called as stages advance.

``correct(recording, report) -> dict[str, dict[str, numpy.ndarray]]``
    Corrected columns per table (``range_m_corrected``, ``azimuth_deg_corrected``, ``time_corrected``, ...).

Chunked form (what ``estimate`` does, exposed so that workers can spread track-level work)::

    problem = prepare(recording, options)        # deterministic: same recording+options -> same problem
    state = initial_state(problem)
    while not state.done:
        parts = [track_pass(problem, state, chunk) for chunk in track_chunks(problem, n_chunks)]
        state = fuse(problem, state, parts)       # sensor + target stages, noise update
    report = finish(problem, state)

``state`` and every ``part`` are picklable plain data (numpy arrays, floats, str).
"""

from estimator.options import EstimationOptions
from estimator.results import CellResult, ChannelResult, EstimationReport, TargetResult, Term
from estimator.types import (AdsbReports, AdsbSensor, ChannelNoise, RadarPlots, RadarSite, Recording,
                             SensorSetup, WamReports, WamSensor)

__all__ = [
    "EstimationOptions", "EstimationReport", "ChannelResult", "TargetResult", "CellResult", "Term",
    "Recording", "SensorSetup", "RadarSite", "AdsbSensor", "WamSensor", "ChannelNoise",
    "RadarPlots", "AdsbReports", "WamReports",
    "estimate", "correct", "prepare", "initial_state", "track_chunks", "track_pass", "fuse", "finish",
]


def __getattr__(name):  # lazy: keeps ``import estimator`` cheap for the API process
    if name in ("estimate", "correct", "prepare", "initial_state", "track_chunks", "track_pass", "fuse", "finish"):
        from estimator import pipeline
        return getattr(pipeline, name)
    raise AttributeError(name)

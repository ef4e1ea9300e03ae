"""The HTML report of an estimation: one self-contained page (:func:`render_report`).

Pure rendering: the JSON report (shared/contract/api.md) and, optionally, the figure data of
:func:`estimator.figures.figure_data` in, an HTML string out; likewise the bias history page of a sensor
(:func:`render_history`, the JSON of ``GET /sensors/{sensor}/history`` in). Imports nothing of the service.
"""

from htmlreport.history import render_history
from htmlreport.page import render_report

__all__ = ["render_history", "render_report"]

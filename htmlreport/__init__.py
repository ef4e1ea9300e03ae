"""The HTML report of an estimation: one self-contained page (:func:`render_report`).

Pure rendering: the JSON report (shared/contract/api.md) and, optionally, the figure data of
:func:`estimator.figures.figure_data` in, an HTML string out. Imports nothing of the service.
"""

from htmlreport.page import render_report

__all__ = ["render_report"]

"""The report read back from its JSON form (:meth:`estimator.results.EstimationReport.from_json`), as a user
reads a stored report to correct a recording with it: the same report, and the same corrected columns to the
bit."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import estimator
from estimator.correction import correct
from estimator.results import EstimationReport, Term
from simulator import simulate


@pytest.fixture(scope="module")
def outcome():
    return estimator.run(simulate("small_full", 1, labels=False).recording, {"iterations": 2})


def test_the_report_reads_back_as_it_was_written(outcome):
    written = json.loads(json.dumps(outcome.report.to_json(), allow_nan=True))
    read = EstimationReport.from_json(written)
    assert read.to_json() == outcome.report.to_json()
    assert [s.terms.keys() for s in read.sensors] == [s.terms.keys() for s in outcome.report.sensors]
    assert read.targets and read.cells  # the scenario has aircraft terms and WAM cells to read back
    for a, b in zip(read.sensors, outcome.report.sensors):
        for name, term in b.terms.items():
            assert a.terms[name].estimate == term.estimate and a.terms[name].sigma == term.sigma


def test_corrected_columns_from_the_read_report_equal_the_in_process_ones(outcome):
    read = EstimationReport.from_json(json.loads(json.dumps(outcome.report.to_json())))
    again = correct(outcome.recording, read)
    assert again.keys() == outcome.corrected.keys() == {"radar", "adsb", "wam"}
    for table, columns in outcome.corrected.items():
        for name, values in columns.items():
            assert np.array_equal(again[table][name], values, equal_nan=True), (table, name)


def test_a_term_written_without_a_number_reads_as_nan():
    written = Term(estimate=math.inf, sigma=math.nan, crlb_sigma=None, observable=False).to_json()
    assert written["estimate"] is None and written["sigma"] is None
    term = Term.from_json(json.loads(json.dumps(written)))
    assert math.isnan(term.estimate) and math.isnan(term.sigma) and term.crlb_sigma is None and not term.observable

"""The command line: simulate → estimate, report JSON, corrected tables, and a clear error for bad files."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from cli.main import app
from estimator.types import RADAR_TERMS

runner = CliRunner()


def test_simulate_then_estimate(tmp_path):
    rec_dir = tmp_path / "rec"
    r = runner.invoke(app, ["simulate", str(rec_dir), "--preset", "small_full", "--seed", "3"])
    assert r.exit_code == 0, r.output
    out = tmp_path / "report.json"
    corrected = tmp_path / "corrected"
    r = runner.invoke(app, ["estimate", str(rec_dir), "--out", str(out), "--corrected", str(corrected)])
    assert r.exit_code == 0, r.output
    assert "Range noise and range bias" in r.output
    report = json.loads(out.read_text())
    truth = json.loads((rec_dir / "truth.json").read_text())
    radar_rows = [s for s in report["sensors"] if s["channel"] in ("psr", "ssr", "modes")]
    assert {(s["sensor"], s["channel"]) for s in radar_rows} == \
        {(s["sensor"], s["channel"]) for s in truth["sensors"] if s["channel"] in ("psr", "ssr", "modes")}
    for s in radar_rows:
        for name in RADAR_TERMS:
            term = s[name]
            assert term["ci95"][0] <= term["estimate"] <= term["ci95"][1]
            assert term["crlb_sigma"] > 0 or term.get("observable") is False
    assert report["cells"] and any("adsb_time_bias_s" in t for t in report["targets"])
    header = (corrected / "radar_corrected.csv").read_text().splitlines()[0].split(",")
    assert {"range_m", "range_m_corrected", "azimuth_deg_corrected", "time_corrected"} <= set(header)
    assert (corrected / "adsb_corrected.csv").exists() and (corrected / "wam_corrected.csv").exists()


def test_estimate_names_the_bad_file_row_and_column(tmp_path):
    rec_dir = tmp_path / "rec"
    assert runner.invoke(app, ["simulate", str(rec_dir), "--preset", "small", "--seed", "1"]).exit_code == 0
    lines = (rec_dir / "radar.csv").read_text().splitlines()
    cols = lines[0].split(",")
    k = cols.index("azimuth_deg")
    row = lines[5].split(",")
    row[k] = "400.0"
    lines[5] = ",".join(row)
    (rec_dir / "radar.csv").write_text("\n".join(lines) + "\n")
    r = runner.invoke(app, ["estimate", str(rec_dir)])
    assert r.exit_code == 2
    assert "radar.csv" in r.output and "row 5" in r.output and "azimuth_deg" in r.output
    assert "Range noise" not in r.output  # the run stops before any estimation
